"""`wblc-hil up`: start the whole stack, one OS process per deployment process, watch it, stop
it cleanly.

    wblc-hil up --robot mercury --scenario step-in-place --duration 60 --mode lockstep \
                --log run.mcap --summary run.json

- The deployment says which services share a process (one-host: the robot process runs the
  plant and the bridge; every control-side service has its own). Its port-0 endpoints get
  free ports for this run (`resolve_ports`), written with the rest into `<logdir>/
  deployment.yaml`, which every child reads: two runs on one host never collide nor hear each
  other; a pinned port that is taken stops the start with one line.
- Each process runs as `python -m wblc_hil.services.cli run PROCESS ...`, its stdout+stderr in
  `<logdir>/<process>.log`, in its own process group (so Ctrl-C reaches the launcher only and
  the launcher decides the stop order) and with a parent-death signal (no orphan if the
  launcher itself is killed).
- Health: liveliness tokens (Zenoh) and Health messages; one live progress line (robot time
  of the total, ticks/s, ETA). Once every token is up the launcher publishes RobotInfo: the
  "go" for the plant.
- End: the plant's last Health (state "stopping": the scenario is over), a child exiting 0 (it
  finished), Ctrl-C/SIGTERM, or `--wall-timeout`. A child that dies with an error is reported
  (exit code, last log lines) and the rest keeps running (the boards' watchdog takes over),
  unless `--stop-on-death`.
- Stop: every process but the recorder's, then the recorder (so it logs the others' last
  words and finishes the MCAP): SIGINT, then SIGTERM, then SIGKILL, with the deployment's
  timeouts (the recorder's first one its own, longer). A process that needs the SIGTERM
  writes every thread's stack to its log first.
- `--single-process`: the same Service objects in this process (deterministic lockstep).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from pathlib import Path

from wblc_hil.services.launch.children import (
    Child,
    Progress,
    Watch,
    report_death,
    spawn,
    stop_children,
)
from wblc_hil.services.launch.run import STACK, add_common, resolve
from wblc_hil.services.launch.summary import EXIT_CODES, build_summary, exit_code, robot_or_none
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.mcap_io import segment_path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = "exit codes:\n" + "\n".join(f"  {k}  {v}" for k, v in EXIT_CODES.items())
    add_common(p)
    p.add_argument("--summary", default=None, help="summary JSON output")
    p.add_argument(
        "--services",
        default=None,
        help=f"comma list of services (default: {','.join(STACK)}); multi-process: the "
        "deployment's processes that run only these",
    )
    p.add_argument("--logdir", default=None, help="per-service logs (default: <log>.d/)")
    p.add_argument("--single-process", action="store_true", help="all services in this process")
    p.add_argument("--wall-timeout", type=float, default=None, help="stop after this wall time")
    p.add_argument("--stop-on-death", action="store_true", help="stop the stack if one dies")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--standby",
        action="store_true",
        help="also run a hot-standby wblc in its own process: it computes every command warm "
        "and takes over (a higher epoch) when the active one dies or falls silent",
    )
    p.add_argument(
        "--kill",
        default=None,
        metavar="PROCESS@S",
        help="fault injection: the process PROCESS kills itself (SIGKILL) at robot time S, "
        "e.g. wblc@8.0",
    )
    p.add_argument(
        "--viewer",
        action="store_true",
        help="mirror the ground truth into MuJoCo's viewer (where a display exists; the reason "
        "is printed where none does, and the run goes on)",
    )


def run(args: argparse.Namespace) -> int:
    from wblc_hil.services.config import ConfigError, resolve_robot_path
    from wblc_hil.services.config.deployment import load_deployment
    from wblc_hil.services.runtime.service import StopFlag

    names = args.services.split(",") if args.services else list(STACK)
    for n in names:
        resolve(n)  # fail fast on an unknown or broken service
    deployment = load_deployment(args.deployment)
    robot_name = resolve_robot_path(args.robot).stem
    if getattr(args, "standby", False):
        if args.single_process:
            raise ConfigError("--standby needs processes to fail over between: not with "
                              "--single-process")  # fmt: skip
        deployment, names = with_standby(deployment), [*names, "wblc-standby"]
    preflight(args, deployment)
    if args.kill:
        proc, _, at = args.kill.partition("@")
        try:
            ok = proc in deployment.processes and float(at) > 0
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(f"--kill {args.kill}: expected PROCESS@SECONDS with PROCESS one "
                              f"of {sorted(deployment.processes)}")  # fmt: skip
    if not args.single_process:
        missing = sorted(set(names) - set(deployment.services))
        if missing and not args.services:
            raise ConfigError(f"deployment '{deployment.name}': no process runs {missing}")
    stop = StopFlag().install()
    if args.single_process:
        result = _run_single(names, args, deployment, robot_name, stop)
    else:
        result = _run_multi(names, args, deployment, robot_name, stop)
    result["interrupted"] = stop.signal is not None or result.get("timed_out", False)
    summary = build_summary(args, result)
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=2))
        print(f"[up] summary -> {args.summary}", file=sys.stderr)
    return exit_code(summary)


def with_standby(deployment):
    """The deployment plus a process of its own for the hot-standby wblc (port picked per run
    unless the deployment already pins one)."""
    if "wblc-standby" in deployment.processes:
        return deployment
    proto = next(iter(deployment.endpoints.values())).partition("/")[0]
    processes = {**deployment.processes, "wblc-standby": ["wblc-standby"]}
    endpoints = {**deployment.endpoints, "wblc-standby": f"{proto}/127.0.0.1:0"}
    return deployment.with_processes(processes, endpoints)


def preflight(args: argparse.Namespace, deployment) -> None:
    """Everything that can be checked before a process starts, each a ConfigError (one line,
    exit 2): the robot and scenario (bodies of its disturbances included), the CAN section (the
    --can file, ranges against the robot), its real buses opened and closed again (an
    interface that is not there), and the deployment's pinned ports (taken or not)."""
    from wblc_hil.bridge.buses import BusOpenError, close_buses, open_bus
    from wblc_hil.bridge.config import can_config_for
    from wblc_hil.services.config import ConfigError, load_robot
    from wblc_hil.services.config.deployment import PortInUse, resolve_ports

    overrides = None
    if args.scenario:
        from wblc_hil.services.config.scenario import load_scenario

        sc = load_scenario(args.scenario, args.duration)
        sc.check_robot(args.robot)
        overrides = sc.robot_overrides()
    cfg = load_robot(args.robot, overrides)
    can = can_config_for(cfg, args.can)
    for bus in can.buses:
        if bus.interface in ("virtual", "udp_multicast"):
            continue  # emulated: opened by the stack itself
        try:
            close_buses({bus.name: open_bus(bus)})
        except BusOpenError as e:
            raise ConfigError(str(e)) from None
    if not args.single_process:
        try:
            resolve_ports(deployment)
        except PortInUse as e:
            raise ConfigError(str(e)) from None


def _run_single(names, args, deployment, robot_name, stop) -> dict:
    from wblc_hil.services.launch.run import options_of
    from wblc_hil.services.runtime.service import run_in_process

    t0 = time.monotonic()
    services = run_in_process(
        [resolve(n) for n in names],
        robot_name=robot_name,
        deployment=deployment,
        mode=args.mode,
        options=options_of(args),
        stop=stop,
    )
    health = {s.ctx.name: s.health() for s in services}
    wall = time.monotonic() - t0
    return {"health": health, "deaths": [], "exit_codes": {}, "wall_s": wall, "run_s": wall}


def _viewer(args, cfg, bus):
    """(LiveViewer, truth, plans) for --viewer, or None (the reason printed)."""
    from wblc_hil.services.analysis.viewer import ViewerUnavailable, open_live_viewer

    if cfg is None:
        print("[up] --viewer: no robot config to draw", file=sys.stderr)
        return None
    try:
        view = open_live_viewer(cfg)
    except ViewerUnavailable as e:
        print(f"[up] --viewer: {e}", file=sys.stderr)
        return None
    return view, bus.subscribe(K.GROUND_TRUTH, latest=True), bus.subscribe(K.PLAN, depth=64)


def run_keys(deployment, processes: dict, logdir: Path) -> Path | None:
    """The key directory of this run: fresh keys in <logdir>/keys ('auto': the CA key is never
    written), or the deployment's own, each process's identity checked. None: security off."""
    from wblc_hil.services.runtime.security import identities_of, identity_files, make_keys

    sec = deployment.security
    if not sec.on:
        what = "no authentication, no access control: any local process can command the joints"
        print(f"[up] SECURITY OFF (deployment '{deployment.name}'): {what}", file=sys.stderr)
        return None
    names = identities_of(processes)
    if sec.keys == "auto":
        return make_keys(logdir / "keys", names, keep_ca_key=False)
    keys = Path(sec.keys)
    for n in names:
        identity_files(keys / n)
    return keys


def run_deployment(deployment, robot, args) -> tuple:
    """The deployment of this run: free ports for its port-0 endpoints (and CAN UDP block),
    pinned ones checked. PortInUse (one line) if a pinned port is taken."""
    from wblc_hil.bridge.config import can_config_for
    from wblc_hil.services.config.deployment import resolve_ports

    n_buses = 0
    if deployment.can_udp_base_port == 0 and robot is not None:
        n_buses = len(can_config_for(robot, args.can).buses)
    return resolve_ports(deployment, n_buses)


def _run_multi(names, args, deployment, robot_name, stop) -> dict:
    import yaml

    from wblc_hil.services.config import ConfigError
    from wblc_hil.services.config.deployment import PortInUse
    from wblc_hil.services.runtime.keys import Keys
    from wblc_hil.services.runtime.service import robot_info
    from wblc_hil.services.runtime.transport import ZenohBus

    rt = deployment.runtime
    cfg = robot_or_none(args.robot)
    try:
        deployment = run_deployment(deployment, cfg, args)
    except PortInUse as e:
        raise ConfigError(str(e)) from None
    processes = {p: svcs for p, svcs in deployment.processes.items() if set(svcs) <= set(names)}
    logdir = Path(args.logdir) if args.logdir else Path(str(args.log) + ".d")
    logdir.mkdir(parents=True, exist_ok=True)
    dep_file = logdir / "deployment.yaml"
    dep_file.write_text(yaml.safe_dump(deployment.model_dump(mode="json"), sort_keys=False))
    keys_dir = run_keys(deployment, processes, logdir)
    ident = (lambda p: keys_dir / p) if keys_dir is not None else (lambda p: None)
    watch = Watch()
    bus = ZenohBus(
        deployment,
        Keys(robot_name, deployment.prefix),
        "launcher",
        process="launcher",
        identity=ident("launcher"),
    )
    children: list[Child] = []
    deaths: list[dict] = []
    restarts: list[dict] = []  # recorders that died and were started again
    t0 = time.monotonic()
    t_go: float | None = None
    run_s: float | None = None  # from the go to the end (no start-up, no shutdown)
    total = None
    if cfg is not None:
        from wblc_hil.services.config.scenario import load_scenario

        duration = args.duration
        if duration is None and args.scenario:
            duration = load_scenario(args.scenario).duration_s
        total = round(duration * cfg.wbc.rate_hz) if duration else None
    progress = Progress(total, cfg.wbc.rate_hz if cfg else 1.0, args.quiet)

    def say(msg: str) -> None:
        if not args.quiet:
            progress.end()
            print(f"[up {time.monotonic() - t0:7.1f}s] {msg}", file=sys.stderr, flush=True)

    view = None
    timed_out = False
    try:
        bus.watch_liveliness(watch.on_live)
        health_sub = bus.subscribe(K.HEALTH_ANY, depth=1024)
        go = bus.publisher(K.ROBOT_INFO)
        view = _viewer(args, cfg, bus) if args.viewer else None
        say("endpoints: " + ", ".join(f"{p} {loc}" for p, loc in deployment.endpoints.items()))
        for proc in processes:
            prefix = deployment.launch.get(proc)
            children.append(spawn(proc, args, logdir, dep_file, ident(proc), prefix=prefix))
            pid = f"pid {children[-1].proc.pid}" + (f" via {' '.join(prefix)}" if prefix else "")
            say(f"started {proc} ({pid}): {', '.join(processes[proc])}")
        expected = {n for svcs in processes.values() for n in svcs}

        def take_health() -> None:
            for m in health_sub.drain():
                with watch.lock:
                    watch.health[m.service] = m

        def check_deaths() -> bool:
            """Report new deaths; True if a child finished normally (exit 0). A recorder that
            died is started again, into the next segment of the log (run.1.mcap, ...)."""
            finished = False
            for i, c in enumerate(children):
                rc = c.proc.poll()
                if rc is not None and not c.reported:
                    if rc == 0:
                        say(f"{c.name} finished (exit 0)")
                        c.reported = True
                        finished = True
                    elif c.name == "recorder" and t_go is not None and not stop.is_set():
                        restarts.append(report_death(c))
                        n, seg = len(restarts), segment_path(args.log, len(restarts))
                        again = argparse.Namespace(**{**vars(args), "kill": None})  # once
                        children[i] = spawn(
                            c.name, again, logdir, dep_file, ident(c.name), log=seg,
                            text_log=f"recorder.{n}.log", prefix=deployment.launch.get(c.name),
                        )  # fmt: skip
                        say(f"recorder restarted (pid {children[i].proc.pid}) into {seg}")
                    else:
                        deaths.append(report_death(c))
            return finished

        # 1. every token up (or a child dies / times out)
        deadline = time.monotonic() + rt.startup_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            with watch.lock:
                missing = expected - watch.alive
            if not missing:
                break
            if check_deaths() or deaths:
                break
            time.sleep(0.02)
        with watch.lock:
            missing = expected - watch.alive
        if missing and not deaths and not stop.is_set():
            say(f"startup timeout: no liveliness from {sorted(missing)}")
            lost_procs = {p for p, svcs in processes.items() if set(svcs) & missing}
            deaths.extend(report_death(c) for c in children if c.name in lost_procs)
        if not deaths and not stop.is_set():
            say(f"all alive: {sorted(expected)}; go")
            info = robot_info(robot_name, args.mode, cfg)
            go.publish(info, 0)
            t_go = time.monotonic()
            # 2. run until the end: the process that finishes (the plant's, at the scenario's
            # end) exits 0; nothing a service says on Zenoh stops the stack
            next_progress = time.monotonic() + rt.health_period_s
            while not stop.is_set():
                if check_deaths():
                    break
                if deaths and args.stop_on_death:
                    break
                if args.wall_timeout is not None and time.monotonic() - t0 > args.wall_timeout:
                    say("wall timeout")
                    timed_out = True
                    break
                if time.monotonic() >= next_progress:
                    next_progress = time.monotonic() + rt.health_period_s
                    go.publish(robot_info(robot_name, args.mode), 0)  # late joiners get the go
                    take_health()
                    plant = watch.health.get("plant")
                    at_end = total is not None and plant is not None and plant.ticks >= total
                    running = {
                        n for c in children if c.proc.poll() is None for n in processes[c.name]
                    }
                    with watch.lock:  # a token gone while its process runs: hung, cut off
                        lost = sorted(watch.ever_alive & expected & running - watch.alive)
                        hs = list(watch.health.values())
                    lost = [] if at_end else lost  # the end: the robot process is stopping
                    progress.show(
                        plant.ticks if plant else 0,
                        sum(h.rejected for h in hs),
                        sum(h.errors for h in hs),
                        lost,
                    )
                if view is not None:
                    view[0].pull(*view[1:])
                time.sleep(0.02 if view is not None else 0.05)
        if t_go is not None:
            run_s = time.monotonic() - t_go
        if stop.is_set():
            say(f"signal {stop.signal}: stopping")
    finally:
        others = [c for c in children if c.name != "recorder"]
        rec = [c for c in children if c.name == "recorder"]
        stop_children(others, rt.stop_timeouts_s, say)
        time.sleep(min(0.2, rt.health_period_s))  # let the recorder take the last messages
        stop_children(rec, (rt.recorder_stop_timeout_s, rt.stop_timeouts_s[1]), say)
        for c in children:
            rc = c.proc.returncode
            if rc in (0, None, -signal.SIGINT, 130) or c.reported:
                continue
            if stop.is_set():  # the interrupt reached a child still starting (exit 1): asked
                say(f"{c.name} stopped by the interrupt (exit {rc})")
                c.reported = True
            else:
                deaths.append(report_death(c))
        with contextlib.suppress(Exception):
            take_health()
        if view is not None:
            view[0].close()
        bus.close()
    say("stopped")
    with watch.lock:
        health = dict(watch.health)
    return {
        "health": health,
        "deaths": deaths,
        "exit_codes": {c.name: c.proc.returncode for c in children},
        "wall_s": time.monotonic() - t0,
        "run_s": run_s,
        "timed_out": timed_out,
        "recorder_restarts": restarts,
        "security": deployment.security.mode,
        "endpoints": dict(deployment.endpoints),
        "processes": {p: list(v) for p, v in processes.items()},
    }
