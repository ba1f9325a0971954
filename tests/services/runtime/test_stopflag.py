"""StopFlag: a stop signal that lands while the main thread holds the lock of the Event it
wakes still stops the process (the handler takes no lock; a watcher thread sets the flag)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wblc_hil.services.runtime.stopflag import StopFlag

ROOT = Path(__file__).resolve().parents[3]

# The main thread holds the loop Event's (non-reentrant) lock, as it does for a moment in
# each `loop.clear()` / `loop.wait()` of `run_process`, when the signal's handler runs.
SCRIPT = """
import os, signal, threading
from wblc_hil.services.runtime.stopflag import StopFlag
stop = StopFlag().install()
loop = threading.Event()
stop.on_set(loop.set)
with loop._cond:
    os.kill(os.getpid(), signal.{sig})
    sum(range(10000))  # bytecodes: the handler runs here, inside the lock
print("handler returned", flush=True)
assert loop.wait(10), "the loop was not woken"
assert stop.is_set() and stop.signal == signal.{sig}
print("stopped", flush=True)
"""


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_inside_the_loop_events_lock_stops_the_process(sig):
    code = textwrap.dedent(SCRIPT.format(sig=sig))
    try:
        p = subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30
        )
    except subprocess.TimeoutExpired as e:
        raise AssertionError(f"{sig} deadlocked the process: {e.stdout!r}") from None
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["handler", "returned", "stopped"]


def test_set_by_code_runs_the_wakes_once_each():
    stop, woken = StopFlag(), []
    stop.on_set(lambda: woken.append(1))
    assert not stop.is_set()
    stop.set()
    assert stop.is_set() and woken == [1] and stop.signal is None
