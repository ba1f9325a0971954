"""`StopFlag`: the stop request of a process, set by SIGINT/SIGTERM or by code.

Python runs a signal handler in the main thread between two bytecodes, possibly while that
thread holds the lock of a `threading.Event` (inside its `set`, `clear` or `wait`), and that
lock is not reentrant. A handler that set an Event itself, or woke the process's loop Event,
would then wait forever for a lock its own thread holds: the process ignores SIGINT and
SIGTERM alike until it is SIGKILLed. So no Python code runs in the handler's place at all:
CPython's own C-level handler writes the signal's number to a pipe (`signal.set_wakeup_fd`,
async-signal-safe), and a watcher thread reads it and sets the flag, even while the main
thread is inside a long C call.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable


class StopFlag:
    """A threading.Event set by SIGINT/SIGTERM (handlers installed only in the main thread),
    or by `set()`; `on_set` callbacks run in the thread that sets it."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self._wakes: list[Callable[[], None]] = []

    def install(self) -> StopFlag:
        if threading.current_thread() is not threading.main_thread():
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)  # a full pipe holds a wake-up
        threading.Thread(target=self._watch, args=(r,), name="stop-signal", daemon=True).start()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _ignore)  # not SIG_IGN: the C handler must run to write the fd
        return self

    def _watch(self, r: int) -> None:
        while data := os.read(r, 64):
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self.signal = signum
                    self.set()

    def on_set(self, wake: Callable[[], None]) -> None:
        self._wakes.append(wake)

    def set(self) -> None:
        self.event.set()
        for w in self._wakes:
            w()

    def is_set(self) -> bool:
        return self.event.is_set()


def _ignore(_signum, _frame) -> None:
    """The Python-level handler: nothing (the wake-up fd did the work)."""
