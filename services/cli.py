"""`wblc-hil`: one console command, one subcommand per job.

Each subcommand lives in its own module, which exposes `add_arguments(parser)` and
`run(args) -> int`; modules are imported only when their subcommand runs, so `--help` and
light commands start fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module, help). `bench` takes a target name as its first argument.
COMMANDS: dict[str, tuple[str, str]] = {
    "plant": (
        "wblc_hil.firmware_sim.plant_cli",
        "step the MuJoCo plant alone, joints held by a PD",
    ),
    "uncertainty": (
        "wblc_hil.services.analysis.uncertainty_cli",
        "TVR uncertainty analysis (paper 5.2)",
    ),
    "bench": ("wblc_hil.services.bench", "benchmarks: plant, can, wblc, estimator, stack"),
    "run": ("wblc_hil.services.launch.run", "run one service in this process"),
    "up": ("wblc_hil.services.launch.up", "start the whole stack, one process per service"),
    "deploy": ("wblc_hil.services.launch.deploy", "deployment keys: `deploy keys DIR`"),
    "attack": (
        "wblc_hil.services.analysis.attacks",
        "run the security review's attacks on a stack",
    ),
    "review": (
        "wblc_hil.services.analysis.review",
        "figures and numbers from a recorded run (MCAP)",
    ),
    "sweep": (
        "wblc_hil.services.analysis.sweep",
        "seeded sweeps: ball impacts, pushes at random gait phases",
    ),
    "can": (
        "wblc_hil.services.analysis.canlog",
        "summarise a CAN log: bus load, board round trips, faults, unknown ids",
    ),
    "experiment": (
        "wblc_hil.services.analysis.experiments",
        "paper measurements: contact-smoothness, spring-compensation",
    ),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wblc-hil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(
            name, help=help_text, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except Exception as e:  # a clear one-line error for config and input problems
        from wblc_hil.services.config import ConfigError

        if isinstance(e, ConfigError):
            print(f"wblc-hil: config error:\n{e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
