"""Test-only harness: services in separate OS processes over Zenoh, a test 'launcher'.

`python -m tests.bridge.procs SPEC.json` runs one service (`spec`: module:Class, instance
name, robot, mode, deployment as JSON, options) with `services.runtime.service.run_service`, as
`wblc-hil run` does, but with arbitrary options (a CAN section on unique multicast ports).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from wblc_hil.services.config.deployment import free_udp_block

ROOT = Path(__file__).resolve().parents[2]


def free_udp_port_block(n: int) -> int:
    """A base port with n free consecutive UDP ports (the launcher's own finder)."""
    return free_udp_block(n)


def spawn(spec: dict, log_path: Path) -> subprocess.Popen:
    path = log_path.with_suffix(".json")
    path.write_text(json.dumps(spec))
    out = open(log_path, "wb")
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "tests.bridge.procs", str(path)],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)},
            start_new_session=True,
        )
    finally:
        out.close()


def stop(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    end = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(end - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def main(argv: list[str]) -> int:
    import logging

    from wblc_hil.services.config.deployment import Deployment
    from wblc_hil.services.launch.run import resolve
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.service import ServiceContext, StopFlag, run_service
    from wblc_hil.services.runtime.transport import ZenohBus

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    spec = json.loads(Path(argv[0]).read_text())
    dep = Deployment.model_validate(spec["deployment"])
    cls = resolve(spec["service"])
    stop_flag = StopFlag().install()
    bus = ZenohBus(dep, Keys(spec["robot"], dep.prefix), spec["instance"])
    ctx = ServiceContext(
        spec["instance"], spec["robot"], dep, bus, spec["mode"], False, spec["options"]
    )
    return run_service(cls(ctx), stop_flag)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
