"""`wblc-hil bench stack`: the full multi-process stack in real time (issue 5 "Benchmark").

Runs `wblc-hil up --mode realtime` (every service its own process, the plant paced by the wall
clock at the robot's control rate, 1.5 kHz for Mercury) for `--duration` sim seconds and
reports what the plant measured (Health.loop, firmware_sim.service.LoopMeter):

- misses: plant steps with no complete new command set since the previous step (the boards
  stepped on with an old command), and overruns (whole periods lost by the plant itself);
- loop latency p50/p99/max: sensors of tick k published -> every board holds the command
  computed from them;
- step jitter p99 (plant step start vs its deadline);
- CPU per process (psutil, user + system, over the run after the "go"), in % of one core.

Bar (issue 5): under 1 % misses and p99 latency under 1.5 ms. Prints a table and writes JSON
(services.util.stats.write_result).
"""

from __future__ import annotations

import argparse
import collections
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from wblc_hil.services.util.cli import positive_seconds
from wblc_hil.services.util.stats import write_result

BAR_MISS_FRACTION = 0.01
BAR_P99_US = 1500.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--scenario", default="stand", help="scenario name or YAML (default stand)")
    p.add_argument("--duration", type=positive_seconds, default=10.0, help="sim (= wall) seconds")
    p.add_argument("--deployment", default=None)
    p.add_argument("--keep", default=None, help="directory for the run's MCAP, summary, logs")
    p.add_argument("--out", default=None, help="JSON output (default bench-results/stack.json)")
    p.add_argument("--json", action="store_true", help="print the JSON result")


class CpuSampler:
    """CPU time (user + system) of every child service process, sampled from `start()` on."""

    def __init__(self, root_pid: int, period_s: float = 0.2) -> None:
        import psutil

        self._psutil = psutil
        self.root = psutil.Process(root_pid)
        self.period_s = period_s
        self.first: dict[str, tuple[float, float]] = {}  # name -> (wall, cpu) at start
        self.last: dict[str, tuple[float, float]] = {}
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
            except self._psutil.Error:
                continue
            if name is not None:
                self.first.setdefault(name, (now, t.user + t.system))
                self.last[name] = (now, t.user + t.system)

    def _run(self) -> None:
        self._go.wait()
        while not self._stop.is_set():
            self._sample()
            self._stop.wait(self.period_s)

    def start(self) -> None:
        self._go.set()

    def stop(self) -> dict[str, float]:
        """Percent of one core per service over the sampled window."""
        self._stop.set()
        self._go.set()
        self._thread.join(2.0)
        out = {}
        for name, (w1, c1) in self.last.items():
            w0, c0 = self.first[name]
            out[name] = round(100.0 * (c1 - c0) / (w1 - w0), 1) if w1 > w0 else None
        return out


def run_stack(args: argparse.Namespace, workdir: Path) -> tuple[dict, dict, int]:
    """Start `up --mode realtime`; return (summary, cpu % per service, exit code)."""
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


def run(args: argparse.Namespace) -> int:
    if args.keep:
        workdir = Path(args.keep)
        workdir.mkdir(parents=True, exist_ok=True)
        summary, cpu, rc = run_stack(args, workdir)
    else:
        with tempfile.TemporaryDirectory(prefix="bench-stack-") as d:
            summary, cpu, rc = run_stack(args, Path(d))
    loop = summary.get("loop", {})
    ticks = loop.get("ticks") or 0
    misses = loop.get("misses") or 0
    lat = loop.get("latency_us") or {}
    frac = misses / ticks if ticks else None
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
        "cpu_total_cores": round(sum(v for v in cpu.values() if v) / 100.0, 2),
        "services": summary.get("services"),
        "fell": summary.get("fell"),
        "exit_code": rc,
        "bar": {
            "misses_under_1pct": frac is not None and frac < BAR_MISS_FRACTION,
            "p99_under_1500us": lat.get("p99") is not None and lat["p99"] < BAR_P99_US,
        },
    }
    print(f"stack real time: {ticks} ticks, {misses} misses ({100 * (frac or 0):.2f} %), "
          f"{loop.get('overruns')} overruns, {loop.get('commands')} command sets")  # fmt: skip
    if lat.get("p50") is not None:
        print(f"{'loop latency':<40s} p50 {lat['p50']:9.1f} us   p99 {lat['p99']:9.1f} us   "
              f"max {lat['max']:9.1f} us")  # fmt: skip
    for name, pct in sorted(cpu.items()):
        print(f"  cpu {name:<12s} {pct:6.1f} %")
    print(f"bar: {result['bar']}")
    write_result(result, args.out, args.json, "stack")
    return 0 if rc == 0 else 1
