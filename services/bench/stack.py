"""`wblc-hil bench stack`: the whole stack in real time, every deployment process its own OS
process (one-host: the robot process with the plant, boards and bridge; estimator, planner,
wblc and recorder one each).

Runs `wblc-hil up --mode realtime` (the plant paced by the wall clock at the robot's control
rate, 1.5 kHz for Mercury) for `--duration` robot seconds and reports:

- misses: control periods that brought the boards no new command: the bridge's CAN cycle ran
  without one (the command computed from tick k was not in by tick k+1's cycle), or did not
  run at all (the robot process was still busy: `cycles_skipped`), or the plant lost the
  whole period (`overruns`); as a fraction of the periods;
- loop latency p50/p99/max (the bridge's LoopMeter): joint state of tick k out -> every board
  acknowledged the command computed from it;
- step jitter p99 (plant step start vs its deadline);
- the CPU budget per tick: each process's CPU (psutil, user + system, all its threads, over
  the run after the "go") in microseconds per tick, and inside it, per service, the loop time
  by stage (services.runtime.stages: encode, send, decode+validate, CAN, record, compute;
  wall time, so preemption counts in); "loop" is the CPU of the process's main thread (the
  service loop), the rest of "process" is Zenoh's threads (I/O, TLS);
- the deployment's `scheduling:` (applied by each process in real-time mode);
- the run's own summary (fell, landing errors, checks).

Bars: under 1 % misses and p99 latency under 1.5 ms, no fall, landing p50 under
1 cm. Prints the table and writes JSON (services.util.stats.write_result); with `--json` the
JSON is the only thing on stdout.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime.scheduling import fair_server, rt_throttling
from wblc_hil.services.util.cli import positive_seconds
from wblc_hil.services.util.stats import write_result

BAR_MISS_FRACTION = 0.01
BAR_P99_US = 1500.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument(
        "--scenario", default="step-in-place", help="scenario name or YAML (step-in-place)"
    )
    p.add_argument("--duration", type=positive_seconds, default=10.0, help="sim (= wall) seconds")
    p.add_argument("--deployment", default=None)
    p.add_argument("--keep", default=None, help="directory for the run's MCAP, summary, logs")
    p.add_argument("--out", default=None, help="JSON output (default bench-results/stack.json)")
    p.add_argument("--json", action="store_true", help="print the JSON result")


class CpuSampler:
    """CPU time (user + system) of every child service process, and of its main thread (the
    service loop; the rest is Zenoh's threads: I/O, TLS), sampled from `start()` on."""

    def __init__(self, root_pid: int, period_s: float = 0.2) -> None:
        import psutil

        self._psutil = psutil
        self.root = psutil.Process(root_pid)
        self.period_s = period_s
        # name -> (wall, process cpu, main-thread cpu) at the first and the last sample
        self.first: dict[str, tuple[float, float, float]] = {}
        self.last: dict[str, tuple[float, float, float]] = {}
        self._go = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cpu-sampler", daemon=True)
        self._thread.start()

    @staticmethod
    def _name(cmdline: list[str]) -> str | None:
        return cmdline[cmdline.index("run") + 1] if "run" in cmdline[:-1] else None

    def _sample(self) -> None:
        try:
            children = self.root.children(recursive=True)
        except self._psutil.Error:
            return
        now = time.monotonic()
        for c in children:
            try:
                name = self._name(c.cmdline())
                t = c.cpu_times()
                main = next((x for x in c.threads() if x.id == c.pid), None)
            except self._psutil.Error:
                continue
            if name is not None:
                m = main.user_time + main.system_time if main is not None else 0.0
                self.first.setdefault(name, (now, t.user + t.system, m))
                self.last[name] = (now, t.user + t.system, m)

    def _run(self) -> None:
        self._go.wait()
        while not self._stop.is_set():
            self._sample()
            self._stop.wait(self.period_s)

    def start(self) -> None:
        self._go.set()

    def stop(self) -> tuple[dict[str, float], dict[str, float], float]:
        """Percent of one core per process over the sampled window: (process, main thread,
        the window's length in seconds)."""
        self._stop.set()
        self._go.set()
        self._thread.join(2.0)
        out, main = {}, {}
        window = max((self.last[n][0] - self.first[n][0] for n in self.last), default=0.0)
        for name, (w1, c1, m1) in self.last.items():
            w0, c0, m0 = self.first[name]
            out[name] = round(100.0 * (c1 - c0) / (w1 - w0), 1) if w1 > w0 else None
            main[name] = round(100.0 * (m1 - m0) / (w1 - w0), 1) if w1 > w0 else None
        return out, main, window


def run_stack(args: argparse.Namespace, workdir: Path) -> tuple[dict, tuple, int]:
    """Start `up --mode realtime`; return (summary, (cpu % per process, of its main thread,
    the sampled window in s), exit code)."""
    log, summary = workdir / "stack.mcap", workdir / "stack.json"
    cmd = [
        sys.executable,
        "-m",
        "wblc_hil.services.cli",
        "up",
        "--robot",
        args.robot,
        "--mode",
        "realtime",
    ]
    cmd += ["--scenario", str(args.scenario), "--duration", repr(args.duration)]
    cmd += ["--log", str(log), "--summary", str(summary)]
    if args.deployment:
        cmd += ["--deployment", str(args.deployment)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    cpu = CpuSampler(proc.pid)
    tail: collections.deque[str] = collections.deque(maxlen=30)
    assert proc.stderr is not None
    for line in proc.stderr:  # progress lines; the "go" starts the CPU window
        tail.append(line.rstrip())
        if "; go" in line:
            cpu.start()
    rc = proc.wait()
    per_service = cpu.stop()
    if not summary.exists():
        raise SystemExit("bench stack: the stack wrote no summary:\n" + "\n".join(tail))
    return json.loads(summary.read_text()), per_service, rc


STAGES = ("compute", "encode", "send", "decode", "can", "record")


def cpu_table(
    summary: dict,
    cpu: dict[str, float],
    ticks: int,
    window_s: float | None,
    main: dict[str, float] | None = None,
) -> dict:
    """us of CPU per tick: per process (psutil), of its main thread (the service loop), and,
    inside the loop, per service and stage (wall time: preemption counts in)."""
    procs = summary.get("processes") or {}
    services = summary.get("services") or {}
    main = main or {}
    out: dict = {}

    def per_tick(pct: float | None) -> float | None:
        # the CPU was sampled from the "go" on, when the ticks start: not over the start-up
        ok = pct is not None and window_s and ticks
        return pct / 100.0 * window_s * 1e6 / ticks if ok else None

    for proc, names in procs.items():
        total = per_tick(cpu.get(proc))
        row: dict = {"cpu_us_per_tick": total, "loop_thread_us_per_tick": per_tick(main.get(proc)),
                     "services": {}}  # fmt: skip
        loop = 0.0
        for n in names:
            st = services.get(n, {}).get("stages_us", {})
            per = {k: st.get(k, 0.0) / ticks for k in (*STAGES, "total")} if ticks else {}
            row["services"][n] = per
            loop += per.get("total", 0.0)
        row["other_us_per_tick"] = None if total is None else max(total - loop, 0.0)
        out[proc] = row
    return out


def run(args: argparse.Namespace) -> int:
    if args.keep:
        workdir = Path(args.keep)
        workdir.mkdir(parents=True, exist_ok=True)
        summary, (cpu, main, window_s), rc = run_stack(args, workdir)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-stack-") as d:
            summary, (cpu, main, window_s), rc = run_stack(args, Path(d))
    deployment = load_deployment(args.deployment)
    loop = summary.get("loop", {})
    ticks = loop.get("ticks") or 0
    misses = loop.get("misses") or 0  # periods whose cycle brought no new command
    lat = loop.get("latency_us") or {}
    periods = loop.get("periods") or ticks
    frac = min(misses / periods, 1.0) if periods else None
    table = cpu_table(summary, cpu, ticks, window_s, main)
    cpu_per_tick = [r["cpu_us_per_tick"] for r in table.values() if r["cpu_us_per_tick"]]
    land = (summary.get("landing_error_m") or {}).get("p50")
    result = {
        "robot": args.robot,
        "scenario": str(args.scenario),
        "mode": "realtime",
        "duration_s": args.duration,
        "ticks": ticks,
        "misses": misses,
        "miss_fraction": frac,
        "overruns": loop.get("overruns"),
        "commands": loop.get("commands"),
        "latency_us": lat,
        "jitter_p99_us": loop.get("jitter_p99_us"),
        "cpu_percent": cpu,
        "loop_thread_cpu_percent": main,
        "cpu_window_s": window_s,
        "scheduling": {p: s.model_dump() for p, s in deployment.scheduling.items()},
        "rt_throttling": rt_throttling(),  # None: off (or not Linux)
        "fair_server": fair_server(),  # None: a kernel without it
        "cpu_total_cores": round(sum(v for v in cpu.values() if v) / 100.0, 2),
        "cpu_us_per_tick": table,
        "cpu_us_per_tick_total": sum(cpu_per_tick) if cpu_per_tick else None,
        "fell": summary.get("fell"),
        "landing_p50_m": land,
        "steps": summary.get("steps"),
        "checks_ok": summary.get("checks_ok"),
        # the fall and landing figures are the log's: they cover the whole run only if it does
        "log_complete": summary.get("log_complete"),
        "recorder_gaps": summary.get("recorder_gaps"),
        "recorder_lost": summary.get("recorder_lost"),
        "security": summary.get("security"),
        "services": summary.get("services"),
        "exit_code": rc,
        "load": os.getloadavg(),
        "bar": {
            "misses_under_1pct": frac is not None and frac < BAR_MISS_FRACTION,
            "p99_under_1500us": lat.get("p99") is not None and lat["p99"] < BAR_P99_US,
            # from the log: a log that stops early cannot say the robot did not fall later
            "no_fall": summary.get("fell") is False and summary.get("log_complete") is True,
            "landing_p50_under_1cm": land is not None and land < 0.01,
        },
    }
    out = sys.stderr if args.json else sys.stdout  # --json: stdout is the JSON alone
    head = f"stack real time: {ticks} ticks, {misses} misses ({100 * (frac or 0):.2f} %)"
    print(f"{head}, {loop.get('overruns')} overruns, {loop.get('commands')} command sets",
          file=out)  # fmt: skip
    if lat.get("p50") is not None:
        print(f"{'loop latency':<40s} p50 {lat['p50']:9.1f} us   p99 {lat['p99']:9.1f} us   "
              f"max {lat['max']:9.1f} us", file=out)  # fmt: skip
    print(f"{'CPU us/tick':<24s}{'process':>9s}{'loop':>7s}" + "".join(f"{s:>9s}" for s in STAGES)
          + f"{'other':>9s}", file=out)  # fmt: skip
    for proc, row in table.items():
        total, lt = row["cpu_us_per_tick"], row["loop_thread_us_per_tick"]
        for i, (svc, st) in enumerate(row["services"].items()):
            head = f"{proc if i == 0 else '':<12s}{svc:<12s}"
            tot = f"{total:9.1f}" if i == 0 and total is not None else " " * 9
            tot += f"{lt:7.0f}" if i == 0 and lt is not None else " " * 7
            other = row["other_us_per_tick"] if i == 0 else None
            print(head + tot + "".join(f"{st.get(s, 0.0):9.1f}" for s in STAGES)
                  + (f"{other:9.1f}" if other is not None else ""), file=out)  # fmt: skip
    if cpu_per_tick:
        print(f"{'all processes':<24s}{sum(cpu_per_tick):9.1f} us of CPU per tick "
              f"({len(cpu_per_tick)} processes)", file=out)  # fmt: skip
    print(f"fell {summary.get('fell')}, landing p50 {land}, bar: {result['bar']}", file=out)
    for g in summary.get("recorder_gaps") or []:
        span = f"{g['from_s']:.3f}-{g['to_s']:.3f} s ({g['segment']})"
        print(f"WARNING: the log misses robot time {span}: fall and landing figures cover "
              "only the rest", file=out)  # fmt: skip
    write_result(result, args.out, args.json, "stack")
    return 0 if rc == 0 else 1
