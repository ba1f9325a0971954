"""Test-only services for the launcher tests: a lockstep Ping (the 'plant') and a Pong (the
'controller') that answers each tick. Not part of the product."""

from __future__ import annotations

import logging

from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, ServiceContext

log = logging.getLogger("pingpong")
PERIOD_NS = 1_000_000  # 1 ms of robot time per tick


class Ping(Service):
    """Publishes TickClock k, waits (bounded) for JointCommand k, counts a miss on timeout."""

    name = "ping"
    idle_timeout_s = 0.05

    def __init__(self, ctx: ServiceContext):
        super().__init__(ctx)
        self.n_ticks = round((ctx.options.get("duration") or 0.2) * 1e9 / PERIOD_NS)
        self.k = 0
        self.waiting = False

    def setup(self) -> None:
        self.tick_pub = self.publisher(K.TICK)
        self.replies = self.queue(K.JOINT_COMMAND)

    def _emit(self) -> None:
        self.k += 1
        done = self.k > self.n_ticks
        self.tick_pub.publish(
            msgs.TickClock(tick=self.k, period_ns=PERIOD_NS, done=done), self.k * PERIOD_NS
        )
        self.bus.clock.observe(self.k * PERIOD_NS)
        self.waiting = not done
        if done:
            log.info("ping: %d ticks, %d misses", self.n_ticks, self.misses)
            self.finish()

    def step(self) -> bool:
        if not self.go:
            return False
        if not self.waiting:
            self._emit()
            return True
        got = False
        for cmd in self.replies.drain():
            got = got or cmd.tick == self.k
        if got:
            self._emit()
        return got

    def on_idle(self) -> None:
        if self.go and self.waiting:
            self.misses += 1
            self._emit()


class Pong(Service):
    """Answers every TickClock with a JointCommand of the same tick."""

    name = "pong"

    def setup(self) -> None:
        self.ticks_in = self.queue(K.TICK)
        self.cmd_pub = self.publisher(K.JOINT_COMMAND)

    def step(self) -> bool:
        n = 0
        for t in self.ticks_in.drain():
            cmd = msgs.JointCommand(tick=t.tick, sensor_stamp_ns=t.header.stamp_ns)
            cmd.q_des.extend([0.0] * 6)
            self.cmd_pub.publish(cmd, t.header.stamp_ns)
            if t.tick % 50 == 0:
                print(f"pong tick {t.tick}", flush=True)
            n += 1
        return n > 0
