"""`StopFlag`: the stop request of a process, set by SIGINT/SIGTERM or by code.

Python runs a signal handler in the main thread between two bytecodes, possibly while that
thread holds the lock of a `threading.Event` (inside its `set`, `clear` or `wait`), and that
lock is not reentrant. A handler that set an Event itself, or woke the process's loop Event,
would then wait forever for a lock its own thread holds: the process ignores SIGINT and
SIGTERM alike until it is SIGKILLed. So the handler only records the signal and writes one
byte to a pipe (`os.write` takes no Python lock); a watcher thread sets the flag.
"""

from __future__ import annotations

import contextlib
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
        self._pipe_w: int | None = None

    def install(self) -> StopFlag:
        if threading.current_thread() is not threading.main_thread():
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._pipe_w = w
        threading.Thread(target=self._watch, args=(r,), name="stop-signal", daemon=True).start()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum, _frame) -> None:
        self.signal = signum
        with contextlib.suppress(BlockingIOError):  # a full pipe already holds a wake-up
            os.write(self._pipe_w, b"\0")

    def _watch(self, r: int) -> None:
        while os.read(r, 64):
            self.set()

    def on_set(self, wake: Callable[[], None]) -> None:
        self._wakes.append(wake)

    def set(self) -> None:
        self.event.set()
        for w in self._wakes:
            w()

    def is_set(self) -> bool:
        return self.event.is_set()
