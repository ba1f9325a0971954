"""The `Service` base class every process of the stack is built on, and its runners.

A service is a thin shell around core math: it declares typed publishers and subscriptions
(topics from services.runtime.keys), reacts in `step()` when input arrived (or every
`period_s` in real time), and counts ticks, errors, misses and rejected messages. The runtime
publishes its Health, holds its liveliness token and shuts it down cleanly.

- `run_process(services, stop)`: the services of one OS process (multi-process mode), in one
  thread, on one Zenoh session. Which services share a process is the deployment's choice
  (`Deployment.processes`): the robot process runs the plant and the bridge, whose CAN frames
  then cross python-can `virtual` buses in this same thread. Each service is stepped when its
  input arrived, in the process's order, until none is left; a periodic service (real time:
  the plant) is stepped at its wall-clock deadline, and serves input in between (`on_input`).
- `run_service(svc, stop)`: one service alone in its process.
- `run_in_process(services, stop)`: every service, one thread, a `LocalBus` each on a shared
  `LocalHub`, stepped in a fixed order until quiescent: deterministic (single-process mode).
  "No input arrived within the bounded wait" is `on_idle()` in both: after `idle_timeout_s` of
  wall time in a process, or when the whole in-process system is quiescent.

Start signal: services that drive time (the plant) should wait for `self.go`, which turns true
when the launcher (or the in-process runner) publishes RobotInfo once every service is alive.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from wblc_hil.services import msgs
from wblc_hil.services.config.deployment import Deployment
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.inbox import Subscription
from wblc_hil.services.runtime.keys import Keys, Topic
from wblc_hil.services.runtime.stages import STAGES, charge
from wblc_hil.services.runtime.stopflag import StopFlag
from wblc_hil.services.runtime.transport import (
    _DEFAULT,
    Bus,
    LocalBus,
    LocalHub,
)

log = logging.getLogger("wblc.runtime")

EXIT_OK = 0
EXIT_SETUP_FAILED = 3
EXIT_STEP_FAILED = 4


class WakeFlag:
    """A service's "input arrived" flag. Setting it (from any thread: a Zenoh callback, a CAN
    hook) also wakes the loop of the process the service runs in, if it has one."""

    __slots__ = ("_flag", "_loop")

    def __init__(self) -> None:
        self._flag = False
        self._loop: threading.Event | None = None

    def attach(self, loop: threading.Event) -> None:
        self._loop = loop

    def set(self) -> None:
        if self._flag:  # already flagged: the loop checks the flags after it clears its event
            return
        self._flag = True
        loop = self._loop
        if loop is not None:
            loop.set()

    def is_set(self) -> bool:
        return self._flag

    def clear(self) -> None:
        # cleared before the step drains its inputs: a sample that lands meanwhile sets it again
        self._flag = False


@dataclass
class ServiceContext:
    """Everything a service gets from the runtime."""

    name: str  # instance name (also its liveliness token and Health key)
    robot_name: str
    deployment: Deployment
    bus: Bus
    mode: str = "lockstep"  # "lockstep" | "realtime"
    single_process: bool = False
    options: dict[str, Any] = field(default_factory=dict)  # CLI/launcher extras (log path, ...)
    colocated: tuple[str, ...] = ()  # the other services of this OS process (deployment)
    _robot: Any = None
    _scenario: Any = None

    @property
    def robot(self):
        """The validated RobotConfig (loaded on first use)."""
        if self._robot is None:
            from wblc_hil.services.config import load_robot

            overrides = self.scenario.robot_overrides() if self.scenario else None
            self._robot = load_robot(self.options.get("robot_path") or self.robot_name, overrides)
        return self._robot

    @property
    def scenario(self):
        """The run's Scenario (`--scenario`, `--duration` applied), or None."""
        if self._scenario is None and self.options.get("scenario"):
            from wblc_hil.services.config.scenario import load_scenario

            self._scenario = load_scenario(self.options["scenario"], self.options.get("duration"))
            if not self.options.get("robot_path"):
                self._scenario.check_robot(self.robot_name)
        return self._scenario

    @property
    def keys(self) -> Keys:
        return self.bus.keys


class Service:
    """Base of every service. Subclasses set `name`, override `setup`, `step` (and maybe
    `on_idle`, `teardown`); they never touch Zenoh directly."""

    name: ClassVar[str] = "service"
    period_s: float | None = None  # real time: step() every period (wall clock), input or not
    idle_timeout_s: float | None = None  # on_idle() after this long with no input (process mode)

    def __init__(self, ctx: ServiceContext):
        self.ctx = ctx
        self.bus = ctx.bus
        self.ticks = 0
        self.errors = 0
        self.misses = 0
        self.overruns = 0  # real time: whole periods lost (the step came a period late)
        self.lateness_s = 0.0  # real time: how late the latest periodic step started
        self.last_error = ""
        self.state = "starting"
        self._wake = WakeFlag()
        self._done = False
        self._go = False
        self._t0 = time.monotonic()
        self._queues: list[tuple[str, Subscription]] = []  # their overflow goes into Health
        self._info: Subscription[msgs.RobotInfo] = self.bus.subscribe(
            K.ROBOT_INFO, latest=True, wake=self._wake.set
        )
        self._event_times: dict[str, tuple[float, int]] = {}
        self._reported: dict[tuple[str, str], int] = {}
        self._log_pub = None
        with contextlib.suppress(Exception):  # a test bus without a log topic: logging only
            self._log_pub = self._raw_log_publisher()

    def _raw_log_publisher(self):
        """Log messages carry no Header (a Foxglove schema): published as bytes on log/<name>."""
        topic = K.log(self.ctx.name)
        put = self.bus.put_raw
        return lambda m: put(topic, m.SerializeToString())

    def in_process_with(self, service: str) -> bool:
        """`service` runs in this OS process (single-process mode, or the deployment put it
        here): e.g. the plant's boards and the bridge then share `virtual` CAN buses."""
        return self.ctx.single_process or service in self.ctx.colocated

    # -- declaration helpers (call from setup) ------------------------------------------------
    def publisher(self, topic: Topic):
        return self.bus.publisher(topic)

    def latest(self, topic: Topic, *, max_age_s: float | None = _DEFAULT) -> Subscription:
        """Newest-value subscription for `topic` (`take()`, `peek()`); arrival wakes `step()`."""
        return self.bus.subscribe(topic, latest=True, wake=self._wake.set, max_age_s=max_age_s)

    def queue(
        self,
        topic: Topic,
        depth: int | None = None,
        *,
        max_age_s: float | None = _DEFAULT,
        wake: bool = True,
        pull: bool = False,
    ) -> Subscription:
        """Bounded FIFO subscription for `topic` (`drain()`; oldest dropped and counted when
        full); each arrival wakes `step()` unless `wake` is False. `pull`: no wake, and the
        samples wait in Zenoh's ring until drained (no Python call per sample in another
        process's stream: a GIL hand-off each)."""
        q = self.bus.subscribe(
            topic,
            depth=depth,
            wake=self._wake.set if wake and not pull else None,
            max_age_s=max_age_s,
            pull=pull,
        )
        self.count_overflow(self.ctx.keys.key(topic), q)
        return q

    def count_overflow(self, key: str, q) -> None:
        """Report `q`'s dropped messages in Health (reason "overflow", under `key`)."""
        self._queues.append((key, q))

    # -- events (Foxglove Log on log/<name>) --------------------------------------------------
    def event(self, level: str, text: str, what: str | None = None) -> None:
        """Publish one event on `log/<name>` (recorded in the MCAP as a Foxglove Log) and log it.
        `what` names its kind for the rate limit: one per kind per EVENT_PERIOD_S of wall time;
        the ones held back are counted into the next."""
        what = what or text
        now = time.monotonic()
        last, held = self._event_times.get(what, (-math.inf, 0))
        if now - last < EVENT_PERIOD_S:
            self._event_times[what] = (last, held + 1)
            return
        self._event_times[what] = (now, 0)
        if held:
            text += f" (and {held} more since the last)"
        getattr(log, level.lower(), log.info)("%s: %s", self.ctx.name, text)
        if self._log_pub is None:
            return
        stamp = self.bus.clock.now_ns() or 0
        m = msgs.Log(level=LOG_LEVELS[level], message=text, name=self.ctx.name)
        m.timestamp.seconds, m.timestamp.nanos = divmod(stamp, 1_000_000_000)
        with contextlib.suppress(Exception):
            self._log_pub(m)

    def report_rejects(self) -> None:
        """Refusals since the last report, one event per (key, reason), with the latest detail."""
        for key, reason, n in self.bus.rejects.items():
            before = self._reported.get((key, reason), 0)
            if n > before:
                self._reported[(key, reason)] = n
                detail = self.bus.rejects.detail(key, reason)
                self.event("WARNING", f"refused {n - before} on {key} ({reason}): {detail}",
                           what=f"reject {key} {reason}")  # fmt: skip

    # -- lifecycle overridables ---------------------------------------------------------------
    def setup(self) -> None:
        """Declare publishers and subscriptions."""

    def step(self) -> bool:
        """React to input. Return True if this was a tick of work (counted)."""
        return False

    def on_idle(self) -> None:
        """No input within the bounded wait (process) / system quiescent (in-process)."""

    def on_input(self) -> None:
        """Real time (`period_s` set, process mode): input arrived between two periodic steps
        (e.g. a CAN frame the plant's boards answer at once). Default: wait for the step."""

    def teardown(self) -> None:
        """Release resources (files, devices). Called exactly once, even after errors."""

    # -- state --------------------------------------------------------------------------------
    @property
    def go(self) -> bool:
        """True once the launcher (or in-process runner) has announced the stack is up."""
        if not self._go:
            self._go = self._info.peek() is not None
        return self._go

    @property
    def info(self) -> msgs.RobotInfo | None:
        return self._info.peek()

    @property
    def rejected(self) -> int:
        """Inputs not processed: rejected by validation, or dropped by a full queue."""
        return self.bus.rejects.total + sum(q.dropped for _, q in self._queues)

    def finish(self) -> None:
        """The service is done (e.g. the plant reached the scenario's end): the runner stops it."""
        self._done = True
        self._wake.set()

    @property
    def done(self) -> bool:
        return self._done

    def health(self) -> msgs.Health:
        h = msgs.Health(
            service=self.ctx.name,
            ticks=self.ticks,
            errors=self.errors,
            rejected=self.rejected,
            misses=self.misses + self.overruns,
            state=self.state,
            pid=os.getpid(),
            wall_time_s=time.monotonic() - self._t0,
            last_error=self.last_error or self.bus.rejects.last,
        )
        for key, reason, n in self.bus.rejects.items():
            h.rejects.add(key=key, reason=reason, count=n)
        for name, us in STAGES.of(self.ctx.name).items():
            h.stages.add(name=name, us=us)
        h.steps = STAGES.calls.get(self.ctx.name, 0)
        for key, q in self._queues:
            if q.dropped:
                h.rejects.add(key=key, reason="overflow", count=q.dropped)
        return h

    # -- used by the runners --------------------------------------------------------------------
    def _safe_step(self) -> None:
        try:
            if self.step():
                self.ticks += 1
        except Exception as e:  # counted and reported; the loop goes on unless it keeps failing
            self.errors += 1
            self.last_error = f"{type(e).__name__}: {e}"
            log.error("%s: step failed: %s\n%s", self.ctx.name, e, traceback.format_exc())
            raise

    def _safe_idle(self) -> None:
        self._guard(self.on_idle)

    def _safe_input(self) -> None:
        self._guard(self.on_input)

    def _guard(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as e:
            self.errors += 1
            self.last_error = f"{type(e).__name__}: {e}"
            log.error("%s: %s failed: %s", self.ctx.name, fn.__name__, e)
            raise


ServiceFactory = Callable[[ServiceContext], Service]


class _Stepper:
    """Shared bookkeeping: Health publishing and consecutive-failure limit."""

    MAX_CONSECUTIVE_ERRORS = 50  # a step that always throws is a dead service, not a busy one

    def __init__(self, svc: Service, robot_stamp: Callable[[], int]):
        self.svc = svc
        self.pub = svc.bus.publisher(K.health(svc.ctx.name))
        self.name = svc.ctx.name
        self.robot_stamp = robot_stamp
        self.consecutive = 0

    def publish_health(self) -> None:
        with contextlib.suppress(Exception):
            self.pub.publish(self.svc.health(), self.robot_stamp())
        with contextlib.suppress(Exception):
            self.svc.report_rejects()

    def guarded(self, fn: Callable[[], None]) -> None:
        try:
            charge(self.name, fn)
            self.consecutive = 0
        except Exception:
            self.consecutive += 1
            if self.consecutive >= self.MAX_CONSECUTIVE_ERRORS:
                raise


def _robot_stamp(svc: Service) -> int:
    return svc.bus.clock.now_ns() or 0


def run_service(svc: Service, stop: StopFlag) -> int:
    """One service alone in this process (see run_process)."""
    return run_process([svc], stop)


def run_process(svcs: Sequence[Service], stop: StopFlag, die_at_s: float | None = None) -> int:
    """Run the services of one OS process until `stop` or one of them calls `finish()`;
    returns the process exit code. One thread: input wakes the loop (a WakeFlag per service
    on one Event); a periodic service is stepped at its deadline. The buses are closed on
    every path, so the process never hangs at exit. `die_at_s` (fault injection): the process
    kills itself (SIGKILL: no teardown, no goodbye) once its robot clock reaches it."""
    loop = threading.Event()
    stop.on_set(loop.set)
    for s in svcs:
        s._wake.attach(loop)
        s.bus.lossless = s.ctx.mode == "lockstep"  # publishers wait rather than drop
    started: list[Service] = []
    try:
        try:
            for s in svcs:
                started.append(s)
                s.setup()
        except Exception as e:
            log.error("%s: setup failed: %s\n%s", s.ctx.name, e, traceback.format_exc())
            return EXIT_SETUP_FAILED
        steppers = [_Stepper(s, lambda s=s: _robot_stamp(s)) for s in svcs]
        for s, st in zip(svcs, steppers, strict=True):
            s.bus.declare_token(s.ctx.name)
            s.state = "running"
            st.publish_health()
        die_at = None if die_at_s is None else round(die_at_s * 1e9)
        hp = svcs[0].ctx.deployment.runtime.health_period_s
        _loop(svcs, steppers, stop, loop, hp, die_at)
        for s, st in zip(svcs, steppers, strict=True):
            s.state = "stopping"
            st.publish_health()
        return EXIT_OK
    except Exception as e:
        log.error("%s: stopped by repeated failures: %s", ",".join(s.ctx.name for s in svcs), e)
        return EXIT_STEP_FAILED
    finally:
        for s in reversed(started):
            with contextlib.suppress(Exception):
                s.teardown()
        for s in svcs:
            s.bus.close()


MAX_ROUNDS = 64  # input rounds per loop turn: co-located services wake each other (CAN ping-pong)


def _loop(svcs, steppers, stop, loop: threading.Event, health_period_s: float, die_at=None) -> None:
    pairs = list(zip(svcs, steppers, strict=True))
    periodic = [(s, st) for s, st in pairs if s.period_s is not None]
    now = time.monotonic()
    last_input = {id(s): now for s in svcs}
    next_period = {id(s): now + s.period_s for s, _ in periodic}
    next_health = now + health_period_s
    clock = time.monotonic
    while not stop.is_set() and not any(s.done for s in svcs):
        loop.clear()
        for _ in range(MAX_ROUNDS):  # serve input until no service is flagged
            served = False
            if die_at is not None and (svcs[0].bus.clock.now_ns() or 0) >= die_at:
                log.error("fault injection: killing this process at robot time %.4f s",
                          svcs[0].bus.clock.now_ns() / 1e9)  # fmt: skip
                os.kill(os.getpid(), signal.SIGKILL)
            for s, st in pairs:
                if s._wake.is_set() and not s.done:  # finish() wakes it: the loop then ends
                    s._wake.clear()
                    served = True
                    if s.period_s is not None:
                        st.guarded(s._safe_input)
                    else:
                        last_input[id(s)] = clock()
                        st.guarded(s._safe_step)
            if not served:
                break
        now = clock()
        for s, st in periodic:  # real time: a step at each deadline, input or not
            due = next_period[id(s)]
            if now >= due - SPIN_S and not s.done:
                _spin_until(due)
                s.lateness_s = clock() - due
                due += s.period_s
                if due < clock() - s.period_s:
                    s.overruns += 1  # overran a whole period: skip ahead, count it
                    due = clock() + s.period_s
                next_period[id(s)] = due
                s._wake.clear()
                st.guarded(s._safe_step)
        now = clock()
        for s, st in pairs:
            idle = s.idle_timeout_s
            if idle is not None and now - last_input[id(s)] >= idle:
                last_input[id(s)] = now
                st.guarded(s._safe_idle)
        if now >= next_health:
            for _, st in pairs:
                st.publish_health()
            next_health = now + health_period_s
        if any(s._wake.is_set() for s in svcs) or any(s.done for s in svcs):
            continue
        wake_at = next_health
        for s, _ in periodic:
            wake_at = min(wake_at, next_period[id(s)] - SPIN_S)
        for s in svcs:
            if s.idle_timeout_s is not None:
                wake_at = min(wake_at, last_input[id(s)] + s.idle_timeout_s)
        delay = wake_at - clock()
        if delay > 0:
            loop.wait(delay)


EVENT_PERIOD_S = 1.0  # at most one event of a kind per second (a flood of refusals, ...)
LOG_LEVELS = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
# Real time: a sleep overshoots; spin the rest to the deadline. An Event.wait under SCHED_FIFO
# wakes 25-35 us late (p99 55), so 75 us of spin start the step as punctually as 150 did (late
# p99 0.3 us either way over 7500 periods) and spin 50 us a tick, not 125 (SCHED_OTHER's 50 us
# timer slack: the step ~10 us late).
SPIN_S = 7.5e-5


def _spin_until(t: float) -> None:
    while time.monotonic() < t:
        pass


def robot_info(name: str, mode: str, cfg=None) -> msgs.RobotInfo:
    """The 'go' announcement: robot, joints and loop rate."""
    info = msgs.RobotInfo(robot=name, mode=mode)
    if cfg is not None:
        info.joint_names.extend(cfg.joint_names)
        info.sides.extend(cfg.sides)
        info.control_rate_hz = cfg.wbc.rate_hz
    return info


def run_in_process(
    factories: Sequence[ServiceFactory],
    *,
    robot_name: str,
    deployment: Deployment,
    mode: str = "lockstep",
    options: dict[str, Any] | None = None,
    stop: StopFlag | None = None,
    max_idle_rounds: int = 1,
    announce: bool = True,
) -> list[Service]:
    """Single-process mode: build every service on a shared LocalHub, step them in the given
    order until a service calls `finish()`, `stop` is set, or the system stays quiescent
    after `max_idle_rounds` rounds of `on_idle()`. Deterministic: no threads, no wall clock in
    the control flow. Returns the services (counters, recorded state) after teardown."""
    if mode != "lockstep":
        raise ValueError("single-process mode runs lockstep only (there is no wall-clock pacing)")
    stop = stop or StopFlag()
    hub = LocalHub()
    keys = Keys(robot_name, deployment.prefix)
    services: list[Service] = []
    steppers: list[_Stepper] = []
    try:
        for make in factories:
            name = getattr(make, "name", None) or "service"
            bus = LocalBus(hub, deployment, keys, name)
            ctx = ServiceContext(name, robot_name, deployment, bus, mode, True, dict(options or {}))
            services.append(make(ctx))
        for s in services:
            s.setup()
            s.bus.declare_token(s.ctx.name)
            s.state = "running"
            steppers.append(_Stepper(s, lambda s=s: _robot_stamp(s)))
        if announce:
            cfg = services[0].ctx._robot if services else None
            announcer = LocalBus(hub, deployment, keys, "launcher")
            announcer.publisher(K.ROBOT_INFO).publish(robot_info(robot_name, mode, cfg), 0)
            announcer.close()
        idle_rounds = 0
        while not stop.is_set() and not any(s.done for s in services):
            progressed = False
            for s, st in zip(services, steppers, strict=True):
                if s._wake.is_set():
                    s._wake.clear()
                    st.guarded(s._safe_step)
                    progressed = True
            if progressed:
                idle_rounds = 0
                continue
            if idle_rounds >= max_idle_rounds:
                break  # nothing moves even after the bounded waits expired: stop, don't spin
            idle_rounds += 1
            puts = hub.puts
            for s, st in zip(services, steppers, strict=True):
                st.guarded(s._safe_idle)
            if hub.puts != puts:  # a message went out (it may wake nobody yet): not stuck
                idle_rounds = 0
        for s, st in zip(services, steppers, strict=True):
            s.state = "stopping"
            st.publish_health()
        return services
    finally:
        for s in reversed(services):
            with contextlib.suppress(Exception):
                s.teardown()
            s.bus.close()
