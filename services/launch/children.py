"""The launcher's children: one OS process per deployment process, its log, its death
reported with the last lines, stopped in order; what the launcher learns over Zenoh, and its
progress line."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from wblc_hil.services import msgs

TAIL_LINES = 20
DUMP_LINES = 400  # a faulthandler dump: a header and a few frames per thread
_HEADER = r"(Current thread|Thread) 0x[0-9a-f]+ \(most recent call first\):"
_DUMP_HEADER = re.compile(_HEADER)
_DUMP_LINE = re.compile(rf"^({_HEADER}|  File .*|  <no Python frame>|  \.\.\.|)$")


def _dump_start(lines: list[str]) -> int | None:
    """Where the last faulthandler dump in `lines` starts, if there is one."""
    last = next((i for i in range(len(lines) - 1, -1, -1) if _DUMP_HEADER.match(lines[i])), None)
    if last is None:
        return None
    while last > 0 and _DUMP_LINE.match(lines[last - 1]):
        last -= 1
    return last


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path
    reported: bool = False

    def tail(self, n: int = TAIL_LINES) -> list[str]:
        """The log's last `n` lines; from the start of its last thread dump (faulthandler, on
        SIGTERM) if it has one within DUMP_LINES, so every thread's stack is reported."""
        try:
            with open(self.log_path, errors="replace") as f:
                lines = [line.rstrip("\n") for line in deque(f, maxlen=DUMP_LINES)]
        except OSError:
            return []
        start = max(0, len(lines) - n)
        dump = _dump_start(lines)
        return lines[start if dump is None else min(start, dump) :]


def _set_pdeathsig() -> None:  # runs in the child before exec (Linux): die with the launcher
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def child_command(
    name: str,
    args: argparse.Namespace,
    deployment_file: Path,
    identity: Path | None = None,
    log: Path | None = None,
) -> list[str]:
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", name, "--robot", args.robot]
    cmd += ["--mode", args.mode, "--log", str(log or args.log)]
    cmd += ["--deployment", str(deployment_file)]
    if identity is not None:
        cmd += ["--identity", str(identity)]
    if args.kill and args.kill.partition("@")[0] == name:
        cmd += ["--die-at", args.kill.partition("@")[2]]
    if args.scenario:
        cmd += ["--scenario", str(args.scenario)]
    if args.duration is not None:
        cmd += ["--duration", repr(args.duration)]
    if args.can:
        cmd += ["--can", str(args.can)]
    return cmd


def spawn(
    name: str,
    args: argparse.Namespace,
    logdir: Path,
    deployment_file: Path,
    identity: Path | None = None,
    log: Path | None = None,
    text_log: str | None = None,
    prefix: list[str] | None = None,
) -> Child:
    """Start `run NAME` (after `prefix`, the deployment's launch command for it, if any)."""
    logdir.mkdir(parents=True, exist_ok=True)
    log_path = logdir / (text_log or f"{name}.log")
    out = open(log_path, "wb")
    try:
        proc = subprocess.Popen(
            [*(prefix or []), *child_command(name, args, deployment_file, identity, log)],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=_set_pdeathsig,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    finally:
        out.close()
    return Child(name, proc, log_path)


NOTE_AFTER_S = 2.0  # a stop that takes longer says what it waits for


def stop_children(
    children: list[Child],
    timeouts: tuple[float, float],
    say: Callable[[str], None] | None = None,
) -> None:
    """SIGINT, wait; SIGTERM, wait; SIGKILL. Always reaps, so no zombie or orphan is left.
    `say`: told once per signal when a child is still running NOTE_AFTER_S into its wait."""
    live = [c for c in children if c.proc.poll() is None]

    def wait_until(t: float) -> None:
        for c in live:
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.proc.wait(timeout=max(0.0, t - time.monotonic()))

    for sig, wait in (
        (signal.SIGINT, timeouts[0]),
        (signal.SIGTERM, timeouts[1]),
        (signal.SIGKILL, None),
    ):
        for c in live:
            with contextlib.suppress(ProcessLookupError):
                c.proc.send_signal(sig)
        t0 = time.monotonic()
        deadline = t0 + (wait if wait is not None else 10.0)
        if say is not None and deadline - t0 > NOTE_AFTER_S:
            wait_until(t0 + NOTE_AFTER_S)
            if slow := [c.name for c in live if c.proc.poll() is None]:
                left = deadline - time.monotonic()
                say(f"waiting up to {left:.0f} s more for {', '.join(slow)} to stop "
                    f"({signal.Signals(sig).name} sent)")  # fmt: skip
        wait_until(deadline)
        live = [c for c in live if c.proc.poll() is None]
        if not live:
            return


def report_death(c: Child, out=sys.stderr) -> dict:
    rc = c.proc.returncode
    how = f"signal {-rc}" if rc is not None and rc < 0 else f"exit code {rc}"
    lines = c.tail()
    print(f"[up] service '{c.name}' died ({how}); last log lines ({c.log_path}):", file=out)
    for line in lines:
        print(f"[up]   | {line}", file=out)
    out.flush()
    c.reported = True
    return {"service": c.name, "exit_code": rc, "log": str(c.log_path), "last_lines": lines}


@dataclass
class Watch:
    """What the launcher learns over Zenoh: liveliness (callbacks: only set updates) and the
    services' Health (drained by the launcher's own loop)."""

    alive: set[str] = field(default_factory=set)
    ever_alive: set[str] = field(default_factory=set)
    health: dict[str, msgs.Health] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_live(self, name: str, up: bool) -> None:
        with self.lock:
            (self.alive.add if up else self.alive.discard)(name)
            if up:
                self.ever_alive.add(name)


class Progress:
    """One live progress line: robot time of the total, ticks/s, ETA (a new line every 10 % when
    stderr is not a terminal). The legend is printed once."""

    def __init__(self, total_ticks: int | None, rate_hz: float, quiet: bool, out=sys.stderr):
        self.total, self.rate, self.quiet, self.out = total_ticks, rate_hz, quiet, out
        self.tty = out.isatty()
        self._t0: float | None = None
        self._last_decile = -1
        self._width = 0

    def show(self, ticks: int, rejected: int, errors: int, lost: list[str]) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
            legend = "robot time / total, ticks per wall second, time left; rejected inputs"
            print(f"[up] progress: {legend} and step errors, summed over services", file=self.out)
        wall = now - self._t0
        tps = ticks / wall if wall > 0 else 0.0
        t = ticks / self.rate
        if self.total:
            frac = min(ticks / self.total, 1.0)
            eta = (self.total - ticks) / tps if tps > 0 else float("inf")
            head = f"{t:7.2f} / {self.total / self.rate:.2f} s {100 * frac:5.1f} %"
            tail = f"ETA {eta:5.0f} s" if eta != float("inf") else "ETA    ? s"
            decile = int(10 * frac)
        else:
            head, tail, decile = f"{t:7.2f} s", "", self._last_decile + 1
        line = f"[up] {head} | {tps:6.0f} ticks/s | {tail} | rejected {rejected} errors {errors}"
        if lost:
            line += " | LOST " + ",".join(lost)
        if self.tty:
            print("\r" + line.ljust(self._width), end="", file=self.out, flush=True)
            self._width = len(line)
        elif decile > self._last_decile or lost:
            print(line, file=self.out, flush=True)
        self._last_decile = max(self._last_decile, decile)

    def end(self) -> None:
        if self.tty and self._width and not self.quiet:
            print(file=self.out, flush=True)
