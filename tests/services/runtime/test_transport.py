"""Transport: typed pub/sub over real Zenoh on loopback (scouting off, explicit ports) and the
in-process bus; bad messages (wrong schema, undecodable, NaN/inf, stale, replayed) are
rejected and counted, never delivered."""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path

import pytest
import yaml

from wblc_hil.services import msgs
from wblc_hil.services.config.deployment import load_deployment, loopback_endpoints
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.inbox import BoundedQueue
from wblc_hil.services.runtime.keys import Keys
from wblc_hil.services.runtime.transport import (
    LocalBus,
    LocalHub,
    ZenohBus,
    _key_matches,
    zenoh_config,
)
from wblc_hil.services.runtime.validation import first_nonfinite

KEYS = Keys("mercury", "wblctest")


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def free_port_deployment(tmp: Path, security: bool = True) -> Path:
    """one-host.yaml on explicit free ports, as a file (security off if asked: a process run
    alone then needs no identity)."""
    dep = load_deployment()
    if not security:
        dep = dep.insecure()
    ports = free_ports(len(dep.endpoints))
    endpoints = {
        name: f"{loc.partition('/')[0]}/127.0.0.1:{port}"
        for (name, loc), port in zip(dep.endpoints.items(), ports, strict=True)
    }
    path = tmp / "deployment.yaml"
    path.write_text(yaml.safe_dump(dep.with_endpoints(endpoints).model_dump(mode="json")))
    return path


def wait_for(pred, timeout: float = 5.0) -> bool:
    """Bounded wait (no timing assert: only 'did it happen before the bound')."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


@pytest.fixture(params=["zenoh", "local"])
def pair(request):
    """(sender bus, receiver bus) on real Zenoh peers or on the in-process hub."""
    base = load_deployment().insecure()  # security itself: tests/services/runtime/test_security.py
    if request.param == "zenoh":
        p = free_ports(2)
        dep = base.with_endpoints({"a": f"tcp/127.0.0.1:{p[0]}", "b": f"tcp/127.0.0.1:{p[1]}"})
        a, b = ZenohBus(dep, KEYS, "a"), ZenohBus(dep, KEYS, "b")
    else:
        hub = LocalHub()
        a, b = LocalBus(hub, base, KEYS, "a"), LocalBus(hub, base, KEYS, "b")
    yield a, b
    a.close()
    b.close()


def _connected(a, b) -> None:
    """Zenoh peers need a moment to link and to learn the receiver's subscriptions: publish a
    probe until it lands. Call it AFTER the receiver's other subscriptions: declarations
    arrive in order, so those are known to the sender too."""
    probe = b.subscribe(K.USER_COMMAND, latest=True, max_age_s=None)
    pub = a.publisher(K.USER_COMMAND)
    assert wait_for(lambda: (pub.publish(msgs.UserCommand(), 0), probe.peek() is not None)[1])


def test_zenoh_config_keys():
    dep = load_deployment().insecure().with_endpoints(loopback_endpoints(["x", "y", "z"], 20000))
    cfg = zenoh_config(dep, "y")
    s = str(cfg)
    assert '"mode":"peer"' in s.replace(" ", "")
    assert "tcp/127.0.0.1:20001" in s and "tcp/127.0.0.1:20000" in s and "tcp/127.0.0.1:20002" in s
    assert dep.listen_of("y") == ["tcp/127.0.0.1:20001"]
    assert dep.connect_of("y") == ["tcp/127.0.0.1:20000", "tcp/127.0.0.1:20002"]
    assert dep.listen_of("tool") == [] and len(dep.connect_of("tool")) == 3


def test_typed_round_trip_and_stamping(pair):
    a, b = pair
    q = b.subscribe(K.JOINT_COMMAND, depth=100)
    _connected(a, b)
    pub = a.publisher(K.JOINT_COMMAND)
    sent = []
    for k in range(1, 6):
        m = msgs.JointCommand(tick=k)
        m.q_des.extend([0.1 * k, -0.2, 0.3])
        m.tau_ff.extend([1.0, 2.0, 3.0])
        pub.publish(m, k * 666_667)
        sent.append(m)
    assert wait_for(lambda: len(q) == 5)
    got = list(q.drain())
    assert [g.tick for g in got] == [1, 2, 3, 4, 5]
    assert [g.header.seq for g in got] == [1, 2, 3, 4, 5]
    assert all(g.header.source == "a" for g in got)
    assert got == sent
    assert b.rejects.total == 0
    with pytest.raises(TypeError):
        pub.publish(msgs.RobotInfo(), 0)


def _bad_inputs(a, b):
    """Publish one of each kind of bad message to joint/command; return the receiver queue."""
    q = b.subscribe(K.JOINT_COMMAND, depth=100)
    _connected(a, b)
    good = a.publisher(K.JOINT_COMMAND)
    good.publish(msgs.JointCommand(tick=1), 10_000_000)  # accepted; sets receiver clock
    assert wait_for(lambda: len(q) == 1)
    # wrong schema: a RobotInfo under the joint-command key (type tag says RobotInfo)
    info = msgs.RobotInfo()
    info.header.seq = 1
    tag = "application/protobuf;wblc_hil.RobotInfo"
    a.put_raw_encoded(K.JOINT_COMMAND, info.SerializeToString(), tag)
    # no type tag at all
    a.put_raw_encoded(K.JOINT_COMMAND, b"\x08\x01", "application/octet-stream")
    # right tag, garbage bytes
    a.put_raw(K.JOINT_COMMAND, b"\xff\xff\xff\xff\xff")
    # right tag, decodes, but no header
    a.put_raw(K.JOINT_COMMAND, msgs.JointCommand(tick=3).SerializeToString())
    # NaN and inf
    nan = msgs.JointCommand(tick=4)
    nan.q_des.extend([0.0, math.nan])
    good.publish(nan, 11_000_000)
    inf = msgs.JointCommand(tick=5)
    inf.tau_ff.append(math.inf)
    good.publish(inf, 11_500_000)
    # stale: 20 ms older than the receiver's clock (max_age 10 ms in one-host.yaml)
    fresh = msgs.JointCommand(tick=6)
    good.publish(fresh, 30_000_000)  # accepted: clock -> 30 ms
    good.publish(msgs.JointCommand(tick=7), 10_000_000)
    # replay: same seq and stamp as an accepted message
    replay = msgs.JointCommand(tick=6)
    replay.header.stamp_ns, replay.header.seq, replay.header.source = 30_000_000, good.seq - 1, "a"
    a.put_raw(K.JOINT_COMMAND, replay.SerializeToString())
    last = msgs.JointCommand(tick=8)
    good.publish(last, 31_000_000)  # accepted: proves the channel still works after rejects
    return q


def test_bad_messages_rejected_and_counted(pair):
    a, b = pair
    q = _bad_inputs(a, b)
    assert wait_for(lambda: q.received >= 11)  # every sample in; checked as they are taken
    ticks = [m.tick for m in q.drain()]
    assert ticks == [1, 6, 8]
    assert b.rejects.by_reason() == {
        "schema": 3,
        "decode": 1,
        "nonfinite": 2,
        "stale": 1,
        "sequence": 1,
    }
    # schema: wrong type tag, no type tag, missing header


def test_a_restarted_publisher_is_accepted_a_replay_is_not(pair):
    """A source restarted under the same name counts seq from 1 again with a new session: its
    messages are new (robot time moved on) and accepted; an old-session message with an old
    seq is still a replay."""
    a, b = pair
    q = b.subscribe(K.JOINT_COMMAND, depth=100)
    _connected(a, b)
    first = a.publisher(K.JOINT_COMMAND)
    for k in range(1, 4):
        first.publish(msgs.JointCommand(tick=k), k * 1_000_000)
    assert wait_for(lambda: len(q) == 3)
    again = a.publisher(K.JOINT_COMMAND)  # the restarted process: seq 1, a new session
    assert again.session != first.session
    again.publish(msgs.JointCommand(tick=4), 4_000_000)
    again.publish(msgs.JointCommand(tick=5), 5_000_000)
    assert wait_for(lambda: len(q) == 5)
    replay = msgs.JointCommand(tick=9)
    h = replay.header
    h.stamp_ns, h.seq, h.source, h.session = 6_000_000, 1, "a", again.session
    a.put_raw(K.JOINT_COMMAND, replay.SerializeToString())
    assert wait_for(lambda: q.received == 6)
    assert [m.tick for m in q.drain()] == [1, 2, 3, 4, 5]
    assert b.rejects.by_reason() == {"sequence": 1}


def test_one_future_stamp_does_not_blind_the_receiver():
    """A message stamped far ahead (a wall-clock stamp, a leftover process) is refused as
    'future' and does not move the clock, so the correctly stamped stream goes on; a jump
    that a second source confirms (the whole stack moved on) is taken. On the local bus: the
    check is the receiver's (Validator, RobotClock), and across Zenoh sessions two sources'
    messages have no order to script the confirmation with."""
    dep, hub = load_deployment(), LocalHub()
    a, b, c = (LocalBus(hub, dep, KEYS, n) for n in ("a", "b", "c"))
    q = b.subscribe(K.JOINT_COMMAND, depth=100)
    pub = a.publisher(K.JOINT_COMMAND)
    pub.publish(msgs.JointCommand(tick=1), 1_000_000)
    pub.publish(msgs.JointCommand(tick=99), 1_700_000_000_000_000_000)  # time.time_ns()
    for k in range(2, 5):
        pub.publish(msgs.JointCommand(tick=k), k * 1_000_000)
    assert [m.tick for m in q.drain()] == [1, 2, 3, 4]
    assert b.clock.now_ns() == 4_000_000 and b.rejects.by_reason() == {"future": 1}
    # the whole stack jumps 5 s ahead: refused from one source, confirmed by a second
    other = c.publisher(K.JOINT_COMMAND)
    pub.publish(msgs.JointCommand(tick=5000), 5_004_000_000)  # refused: one source
    other.publish(msgs.JointCommand(tick=5001), 5_004_500_000)  # confirmed: taken
    pub.publish(msgs.JointCommand(tick=5002), 5_005_000_000)
    assert [m.tick for m in q.drain()] == [5001, 5002]
    assert b.clock.now_ns() == 5_005_000_000 and b.rejects.by_reason() == {"future": 2}
    for bus in (a, b, c):
        bus.close()


def test_events_never_stale(pair):
    a, b = pair
    slot = b.subscribe(K.PLAN, latest=True)
    js = b.subscribe(K.JOINT_STATE, depth=4)
    _connected(a, b)
    a.publisher(K.JOINT_STATE).publish(msgs.JointState(tick=1), 5_000_000_000)  # clock -> 5 s
    assert wait_for(lambda: len(js) == 1)
    assert [m.tick for m in js.drain()] == [1]  # taken: the receiver's clock is now 5 s
    a.publisher(K.PLAN).publish(msgs.Plan(plan_id=1), 1_000_000_000)  # 4 s old plan: still valid
    assert wait_for(lambda: slot.peek() is not None)
    assert slot.take().plan_id == 1 and slot.take() is None
    assert b.rejects.total == 0


def test_liveliness_tokens(pair):
    a, b = pair
    seen: list[tuple[str, bool]] = []
    b.watch_liveliness(lambda n, up: seen.append((n, up)))
    a.declare_token("svc-a")
    assert wait_for(lambda: ("svc-a", True) in seen)
    a.close()
    assert wait_for(lambda: ("svc-a", False) in seen)


def test_subscriptions_are_bounded_and_latest(pair):
    """A full FIFO drops its oldest sample (counted); a latest-only one keeps the newest
    (the others superseded, not errors); a payload over the size limit is refused before it
    is decoded; every accepted sample wakes the service."""
    a, b = pair
    woke: list[int] = []
    fifo = b.subscribe(K.DISTURBANCE, depth=3, wake=lambda: woke.append(1))
    newest = b.subscribe(K.PLAN, latest=True)
    _connected(a, b)
    dist, plan = a.publisher(K.DISTURBANCE), a.publisher(K.PLAN)
    for i in range(5):
        dist.publish(msgs.Disturbance(id=i), 0)
        plan.publish(msgs.Plan(plan_id=i), 0)
    assert wait_for(lambda: fifo.received == 5 and newest.received == 5)
    assert [m.id for m in fifo.drain()] == [2, 3, 4] and fifo.dropped == 2
    assert newest.take().plan_id == 4 and newest.take() is None and newest.superseded == 4
    assert newest.peek().plan_id == 4 and len(woke) == 5
    limit = b.deployment.validation.max_message_bytes
    a.put_raw(K.DISTURBANCE, b"\x00" * (limit + 1))
    assert wait_for(lambda: b.rejects.by_reason().get("size") == 1)
    assert fifo.received == 5  # refused on arrival, never queued nor decoded


def test_a_pulled_subscription_never_wakes_and_loses_nothing_it_can_hold(pair):
    """`pull`: the samples wait (in Zenoh's ring, or in place in one process) and nothing
    wakes the service; a drain yields every one in order, checked as any other (a NaN one is
    refused and counted); a latest-only pull keeps the newest."""
    a, b = pair
    woke: list[int] = []
    fifo = b.subscribe(K.DISTURBANCE, depth=8, wake=lambda: woke.append(1), pull=True)
    newest = b.subscribe(K.PLAN, latest=True, wake=lambda: woke.append(1), pull=True)
    _connected(a, b)
    dist, plan = a.publisher(K.DISTURBANCE), a.publisher(K.PLAN)
    for i in range(5):
        dist.publish(msgs.Disturbance(id=i, mass=math.nan if i == 3 else 1.0), 0)
        plan.publish(msgs.Plan(plan_id=i), 0)
    assert wait_for(lambda: len(fifo) == 5)  # __len__ pulls what has arrived
    assert [m.id for m in fifo.drain()] == [0, 1, 2, 4]
    assert b.rejects.by_reason().get("nonfinite") == 1
    assert wait_for(lambda: newest.peek() is not None and newest.peek().plan_id == 4)
    assert newest.take().plan_id == 4 and newest.take() is None
    assert woke == [] and fifo.dropped == 0


def test_a_reserved_sender_is_never_evicted_by_a_burst(pair):
    """A burst from another sender (a leaked credential replaying commands) fills the shared
    FIFO and evicts only its own samples; the reserved sender's all come out, in arrival
    order with the rest; a FIFO with nothing reserved drops whoever is oldest."""
    a, b = pair
    fifo = b.subscribe(K.JOINT_COMMAND, depth=4, max_age_s=None)
    _connected(a, b)
    ctl, rogue = a.publisher(K.JOINT_COMMAND), a.publisher(K.JOINT_COMMAND)
    rogue.source = "rogue"  # its own seq: the sequence check must not refuse either one
    fifo.reserve(ctl.session)
    for t in range(6):
        ctl.publish(msgs.JointCommand(tick=t), 0)
        for _ in range(5):
            rogue.publish(msgs.JointCommand(tick=100 + t), 0)
    assert wait_for(lambda: fifo.received == 36)
    got = [(m.header.source, m.tick) for m in fifo.drain()]
    assert [t for s, t in got if s == "a"] == [2, 3, 4, 5]  # its own depth, none evicted
    assert [t for s, t in got if s == "rogue"] == [105] * 4
    assert got == [("a", 2), ("a", 3), ("a", 4), ("a", 5)] + [("rogue", 105)] * 4
    assert fifo.dropped == 36 - 8
    fifo.reserve(None)
    for t in range(3):
        rogue.publish(msgs.JointCommand(tick=200 + t), 0)
        ctl.publish(msgs.JointCommand(tick=10 + t), 0)
    assert wait_for(lambda: fifo.received == 42)
    assert [m.tick for m in fifo.drain()] == [201, 11, 202, 12]


def test_bounded_queue_drops_the_oldest():
    q: BoundedQueue = BoundedQueue(3)
    for i in range(5):
        q.put(i)
    assert list(q.drain()) == [2, 3, 4] and q.dropped == 2


def test_first_nonfinite_paths():
    gt = msgs.GroundTruth()
    assert first_nonfinite(gt) is None
    gt.foot_positions.add(x=1.0)
    gt.foot_positions.add(z=-math.inf)
    assert first_nonfinite(gt) == "foot_positions[1].z"
    gt2 = msgs.GroundTruth()
    gt2.base_orientation.w = math.nan
    assert first_nonfinite(gt2) == "base_orientation.w"


@pytest.mark.parametrize(
    "pattern, key, ok",
    [
        ("a/**", "a/b/c", True),
        ("a/**", "a", True),
        ("a/*", "a/b", True),
        ("a/*", "a/b/c", False),
        ("a/*/c", "a/b/c", True),
        ("a/b", "a/c", False),
    ],
)
def test_local_key_matching_agrees_with_zenoh(pattern, key, ok):
    import zenoh

    assert _key_matches(pattern, key) == ok == zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))
