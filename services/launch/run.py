"""`wblc-hil run NAME --robot R [--deployment FILE]`: run one process of the stack.

NAME is a process of the deployment (`Deployment.processes`: e.g. `robot` runs the plant and
the bridge together), or a service alone: a registry name (`SERVICES`) or
`package.module:Class` (any `Service` subclass, e.g. a test service). The process opens one
Zenoh session from the deployment, shared by its services; each holds a liveliness token
`<prefix>/<robot>/alive/<instance>` and publishes Health; SIGINT/SIGTERM stop it cleanly.
In real-time mode the process first takes the deployment's `scheduling:` for it.
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib
import logging
import signal
import sys
from pathlib import Path

from wblc_hil.services.runtime.service import Service, ServiceContext, StopFlag, run_process
from wblc_hil.services.util.cli import positive_seconds

# The ONE service registry: name -> "module:Class". Workers add their service here.
SERVICES: dict[str, str] = {
    "recorder": "wblc_hil.services.recorder.service:RecorderService",
    "plant": "wblc_hil.firmware_sim.service:PlantService",
    "bridge": "wblc_hil.bridge.service:BridgeService",
    "estimator": "wblc_hil.services.estimator.service:EstimatorService",
    "planner": "wblc_hil.services.planner.service:PlannerService",
    "wblc": "wblc_hil.services.wbc.service:WblcService",
    "wblc-standby": "wblc_hil.services.wbc.service:StandbyWblcService",
}
# Every service of a stack (`up --single-process` runs them in this order; `up` starts the
# deployment's processes in its order, the recorder first so it misses nothing).
STACK: tuple[str, ...] = ("recorder", "plant", "bridge", "estimator", "planner", "wblc")


def resolve(name: str) -> type[Service]:
    """The Service class of a registry name or a 'module:Class' spec; clear error otherwise."""
    spec = SERVICES.get(name, name)
    if ":" not in spec:
        raise SystemExit(
            f"wblc-hil: unknown service '{name}' (known: {sorted(SERVICES)}, or module:Class)"
        )
    module, _, cls_name = spec.partition(":")
    try:
        cls = getattr(importlib.import_module(module), cls_name)
    except (ImportError, AttributeError) as e:
        raise SystemExit(f"wblc-hil: service '{name}' -> {spec}: cannot load ({e})") from None
    if not (isinstance(cls, type) and issubclass(cls, Service)):
        raise SystemExit(f"wblc-hil: {spec} is not a Service subclass")
    return cls


def add_common(p: argparse.ArgumentParser) -> None:
    """Arguments shared by `run` and `up` (they are forwarded from `up` to each `run`)."""
    p.add_argument("--robot", default="mercury", help="robot name or robot YAML path")
    p.add_argument("--deployment", default=None, help="deployment name or YAML (default one-host)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--scenario", default=None, help="scenario name or YAML path")
    p.add_argument(
        "--duration", type=positive_seconds, default=None, help="sim seconds (overrides scenario)"
    )
    p.add_argument("--log", default="run.mcap", help="MCAP output (recorder)")
    p.add_argument(
        "--can",
        default=None,
        help="CAN section YAML for the bridge and the plant's boards (default: "
        "configs/protocol/<robot>_can.yaml); e.g. the same file with socketcan interfaces",
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "name",
        help=f"a process of the deployment (one-host: robot, ...) or a service: one of "
        f"{sorted(SERVICES)} or module:Class",
    )
    p.add_argument("--instance", default=None, help="instance name (default: the service's name)")
    p.add_argument(
        "--die-at",
        type=float,
        default=None,
        metavar="S",
        help="fault injection: this process kills itself (SIGKILL) at robot time S",
    )
    p.add_argument(
        "--identity",
        default=None,
        help="this process's key directory (ca.pem, cert.pem, key.pem), when the deployment "
        "has security on (`wblc-hil deploy keys DIR` makes DIR/<process>/)",
    )
    add_common(p)


def options_of(args: argparse.Namespace) -> dict:
    return {
        "robot_path": args.robot,
        "log": args.log,
        "scenario": args.scenario,
        "duration": args.duration,
        "mode": args.mode,
        **({"can": args.can} if args.can else {}),
    }


def process_services(name: str, deployment) -> tuple[str, list[str]]:
    """(process name, its services) for `run NAME`: a process of the deployment, or a service
    alone (in the process the deployment gives it if it is that process's only service)."""
    if name in deployment.processes:
        return name, list(deployment.processes[name])
    proc = deployment.process_of(name)
    if proc is not None and deployment.processes[proc] == [name]:
        return proc, [name]
    return name, [name]


def run(args: argparse.Namespace) -> int:
    from wblc_hil.services.config import ConfigError, resolve_robot_path
    from wblc_hil.services.config.deployment import load_deployment, port_of
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.transport import ZenohBus, close_session, open_session

    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    deployment = load_deployment(args.deployment)
    process, names = process_services(args.name, deployment)
    if args.instance and len(names) > 1:
        raise SystemExit(
            f"wblc-hil: --instance names one service; process '{process}' runs {names}"
        )
    auto = [n for n, loc in deployment.endpoints.items() if port_of(loc) == 0]
    if auto or deployment.can_udp_base_port == 0:
        raise ConfigError(
            f"deployment '{deployment.name}' picks its ports per run (port 0 for {auto or 'CAN'})"
            ": `wblc-hil up` fills them in; to start processes one by one (several hosts), use "
            "a deployment that pins every port"
        )
    classes = [resolve(n) for n in names]
    robot_name = resolve_robot_path(args.robot).stem
    keys = Keys(robot_name, deployment.prefix)
    stop = StopFlag().install()
    # SIGTERM comes from the launcher only when SIGINT did not stop this process in time: then
    # every thread's stack goes to the log (and the stop goes on), to show where it was stuck
    faulthandler.register(signal.SIGTERM, file=sys.stderr, all_threads=True, chain=True)
    identity = Path(args.identity) if args.identity else None
    if deployment.security.on and identity is None and deployment.security.keys != "auto":
        identity = Path(deployment.security.keys) / process
    if args.mode == "realtime" and process in deployment.scheduling:
        from wblc_hil.services.runtime.scheduling import SchedulingRefused, apply_scheduling

        try:  # before the session: Zenoh's threads inherit it
            apply_scheduling(deployment.scheduling[process], process)
        except SchedulingRefused as e:
            print(f"wblc-hil: {e}", file=sys.stderr)
            return 2
    session = open_session(deployment, process, identity)
    svcs: list[Service] = []
    try:
        instances = [args.instance or cls.name for cls in classes]
        for cls, instance in zip(classes, instances, strict=True):
            bus = ZenohBus(deployment, keys, instance, session=session)
            others = tuple(i for i in instances if i != instance)
            ctx = ServiceContext(
                instance, robot_name, deployment, bus, args.mode, False, options_of(args), others
            )
            svcs.append(cls(ctx))
        logging.getLogger("wblc.run").info("process %s up: %s", process, ", ".join(instances))
        return run_process(svcs, stop, die_at_s=args.die_at)
    finally:
        for s in svcs:
            s.bus.close()
        close_session(session)
