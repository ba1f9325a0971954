"""`wblc-hil run NAME --robot R [--deployment FILE]`: run one service in this process.

NAME is a registry name (`SERVICES`) or `package.module:Class` (any `Service` subclass, e.g. a
test service). The process opens its own Zenoh session from the deployment, holds a liveliness
token `<prefix>/<robot>/alive/<instance>`, publishes Health, and stops cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from wblc_hil.services.runtime.service import Service, ServiceContext, StopFlag, run_service
from wblc_hil.services.util.cli import positive_seconds

# The ONE service registry: name -> "module:Class". Workers add their service here.
SERVICES: dict[str, str] = {
    "recorder": "wblc_hil.services.recorder.service:RecorderService",
    "plant": "wblc_hil.firmware_sim.service:PlantService",
    "bridge": "wblc_hil.bridge.service:BridgeService",
    "estimator": "wblc_hil.services.estimator.service:EstimatorService",
    "planner": "wblc_hil.services.planner.service:PlannerService",
    "wblc": "wblc_hil.services.wbc.service:WblcService",
}
# Start order of `wblc-hil up` (the recorder first, so it misses nothing; it is stopped last).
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
    p.add_argument("name", help=f"service: one of {sorted(SERVICES)} or module:Class")
    p.add_argument("--instance", default=None, help="instance name (default: the service's name)")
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


def run(args: argparse.Namespace) -> int:
    from wblc_hil.services.config import resolve_robot_path
    from wblc_hil.services.config.deployment import load_deployment
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.transport import ZenohBus

    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    cls = resolve(args.name)
    instance = args.instance or cls.name
    deployment = load_deployment(args.deployment)
    robot_name = resolve_robot_path(args.robot).stem
    stop = StopFlag().install()
    bus = ZenohBus(deployment, Keys(robot_name, deployment.prefix), instance)
    try:
        ctx = ServiceContext(
            instance, robot_name, deployment, bus, args.mode, False, options_of(args)
        )
        svc = cls(ctx)
    except BaseException:
        bus.close()
        raise
    logging.getLogger("wblc.run").info("%s (%s) up, pid-level run", instance, cls.__name__)
    return run_service(svc, stop)
