"""Where a process's loop time goes, per service and per stage: the CPU budget of a tick.

The runner charges the wall time of each service's step (and on_input, on_idle) to that
service (`TOTAL`); inside it, the transport charges encoding (`ENCODE`), handing the bytes to
Zenoh or the in-process hub (`SEND`, which includes an in-process subscriber's enqueue), and
decoding and checking what a subscription takes (`DECODE`); the CAN side charges frames in and
out (`CAN`), the recorder writing (`RECORD`). `compute` is the rest of the step: the math
and the service's own bookkeeping. Everything runs in the process's one loop thread, so wall
time there is that thread's CPU unless the OS took the core away; what the process's other
threads (Zenoh's I/O) use shows as the process CPU (psutil) minus the sum of the totals.

Each service reports its counters in Health (`stages`), `wblc-hil bench stack` divides them by
the ticks. The clock is time.perf_counter_ns: ~60 ns a reading, a few readings per message.
"""

from __future__ import annotations

import time

ENCODE, SEND, DECODE, CAN, RECORD, TOTAL = range(6)
NAMES = ("encode", "send", "decode", "can", "record", "total")
clock = time.perf_counter_ns


class StageClock:
    """Nanoseconds per (service, stage) of this process; `now` is the running service's row."""

    def __init__(self) -> None:
        self.rows: dict[str, list[int]] = {}
        self.calls: dict[str, int] = {}
        self.now: list[int] = self.row("")

    def row(self, service: str) -> list[int]:
        r = self.rows.get(service)
        if r is None:
            r = self.rows[service] = [0] * len(NAMES)
            self.calls[service] = 0
        return r

    def of(self, service: str) -> dict[str, float]:
        """Microseconds per stage of one service, `compute` = total minus the others."""
        r = self.row(service)
        out = {n: r[i] / 1e3 for i, n in enumerate(NAMES)}
        out["compute"] = max(out["total"] - sum(out[n] for n in NAMES[:-1]), 0.0)
        return out


STAGES = StageClock()  # one per process: the runners switch `now` to the running service


def charge(service: str, fn) -> None:
    """Run `fn()` as `service`'s work: its wall time to TOTAL, the stages it hits to that row."""
    row = STAGES.row(service)
    prev, STAGES.now = STAGES.now, row
    t0 = clock()
    try:
        fn()
    finally:
        row[TOTAL] += clock() - t0
        STAGES.calls[service] += 1
        STAGES.now = prev


def timed(stage: int, fn, *args):
    """`fn(*args)`, its wall time charged to `stage` of the running service."""
    t0 = clock()
    try:
        return fn(*args)
    finally:
        STAGES.now[stage] += clock() - t0
