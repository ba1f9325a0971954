"""`wblc-hil bench TARGET`: dispatch to each area's benchmark module.

Every benchmark prints p50/p99/max and writes JSON (`--out`, default bench-results/).
"""

from __future__ import annotations

import argparse
import importlib

TARGETS = {
    "plant": "firmware_sim.bench",
    "can": "bridge.bench",
    "wblc": "services.wbc.bench",
    "stack": "services.bench_stack",
    "estimator": "services.estimator.bench",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=sorted(TARGETS))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="arguments of the target benchmark")


def run(args: argparse.Namespace) -> int:
    mod = importlib.import_module(TARGETS[args.target])
    p = argparse.ArgumentParser(prog=f"wblc-hil bench {args.target}")
    mod.add_arguments(p)
    return int(mod.run(p.parse_args(args.rest)) or 0)
