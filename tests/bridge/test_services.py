"""The plant and bridge services in lockstep: in one process and across processes (boards and
bridge on udp_multicast CAN, Zenoh between services), the same trajectory; nothing lost over
10 s of sim time at 1.5 kHz; the boards' watchdog takes over when the commander dies."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from tests.bridge.commander import Commander
from tests.bridge.procs import free_udp_port_block, spawn, stop
from tests.services.runtime.test_transport import free_ports
from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.config import can_config_for
from wblc_hil.bridge.service import BridgeService
from wblc_hil.firmware_sim.service import PlantService
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Keys
from wblc_hil.services.runtime.service import robot_info, run_in_process
from wblc_hil.services.runtime.transport import ZenohBus

HELD = {"support_s": 1e6}  # the base held by the bring-up support: the legs swing in the air
NAMES = ("launcher", "plant", "bridge", "commander")
SPECS = {
    "plant": "wblc_hil.firmware_sim.service:PlantService",
    "bridge": "wblc_hil.bridge.service:BridgeService",
    "commander": "tests.bridge.commander:Commander",
}


def run_single(duration: float, lockstep_wait_s: float | None = None, **commander):
    dep = load_deployment()
    if lockstep_wait_s is not None:
        rt = dep.runtime.model_copy(update={"lockstep_wait_s": lockstep_wait_s})
        dep = dep.model_copy(update={"runtime": rt})
    return run_in_process(
        [PlantService, BridgeService, Commander],
        robot_name="mercury",
        deployment=dep,
        options={"duration": duration, **HELD, **commander},
    )


def run_multi(tmp_path, mercury, duration, lockstep_wait_s=0.5, commander=None, mode="lockstep"):
    """Plant, bridge and commander as three processes; this test is the launcher."""
    dep = (
        load_deployment()
        .insecure()
        .with_processes(
            {n: [n] for n in SPECS},
            {n: f"tcp/127.0.0.1:{p}" for n, p in zip(NAMES, free_ports(len(NAMES)), strict=True)},
        )
    )
    rt = dep.runtime.model_copy(update={"lockstep_wait_s": lockstep_wait_s})
    dep = dep.model_copy(update={"runtime": rt})
    can = can_config_for(mercury).model_dump()
    can["cross_process"] = {"group": "239.74.0.9", "base_port": free_udp_port_block(6)}
    common = {"duration": duration, "can": can}
    opts = {
        "plant": {**common, **HELD, "peers": ["bridge", "commander"]},
        "bridge": {**common, "peers": ["commander"]},
        "commander": {**common, "record": str(tmp_path / "record.npz"), **(commander or {})},
    }
    procs = {
        n: spawn(
            {
                "service": SPECS[n],
                "instance": n,
                "robot": "mercury",
                "mode": mode,
                "deployment": dep.model_dump(mode="json"),
                "options": opts[n],
            },
            tmp_path / f"{n}.log",
        )
        for n in SPECS
    }
    alive: set[str] = set()
    bus = ZenohBus(dep, Keys("mercury", dep.prefix), "launcher")
    ticks, states = [], []
    try:
        bus.watch_liveliness(lambda n, up: (alive.add if up else alive.discard)(n))
        tick_q = bus.subscribe(K.SENSORS, depth=1_000_000, max_age_s=None)
        state_q = bus.subscribe(K.JOINT_STATE, depth=1_000_000, max_age_s=None)
        go = bus.publisher(K.ROBOT_INFO)
        end = time.monotonic() + 30
        while not set(SPECS) <= alive:
            assert time.monotonic() < end, f"not alive: {set(SPECS) - alive}"
            for n, p in procs.items():
                assert p.poll() is None, (n, (tmp_path / f"{n}.log").read_text()[-3000:])
            time.sleep(0.02)
        t0 = time.monotonic()
        end = t0 + 240
        next_go = 0.0
        while procs["plant"].poll() is None and time.monotonic() < end:
            if time.monotonic() >= next_go:
                go.publish(robot_info("mercury", mode, mercury), 0)
                next_go = time.monotonic() + 0.5
            ticks.extend(t.tick for t in tick_q.drain())
            states.extend(state_q.drain())
            time.sleep(0.01)
        wall = time.monotonic() - t0
        assert procs["plant"].poll() == 0, (tmp_path / "plant.log").read_text()[-3000:]
        time.sleep(0.3)
        ticks.extend(t.tick for t in tick_q.drain())
        states.extend(state_q.drain())
    finally:
        stop(list(procs.values()))
        bus.close()
    logs = {n: (tmp_path / f"{n}.log").read_text() for n in SPECS}
    return wall, ticks, states, logs, tmp_path / "record.npz"


def _plant_summary(log: str) -> tuple[int, int, list[int]]:
    """(ticks, misses, watchdog trips per board) from the plant's last log line."""
    m = re.search(r"plant: (\d+) ticks, (\d+) misses, watchdog trips \[([\d, ]*)\]", log)
    assert m, log[-2000:]
    return int(m[1]), int(m[2]), [int(x) for x in m[3].split(",")]


def _record_of(c: Commander) -> dict[str, np.ndarray]:
    return c.arrays()


def _check_complete(rec, n_ticks: int) -> None:
    """JOINT_STATE of every tick 0..n_ticks reached the commander, every joint fresh."""
    assert rec["ticks"].tolist() == list(range(n_ticks + 1))
    assert rec["fresh"].all()


def test_single_process_lockstep_and_rejects(mercury):
    plant, bridge, cmd = run_single(0.2)
    n = round(0.2 * mercury.wbc.rate_hz)
    assert plant.k == n and plant.misses == 0 and plant.done
    _check_complete(cmd.arrays(), n)
    assert bridge.gw.counters.late == 0 and bridge.gw.counters.stale == 0
    assert bridge.rejected == 0 and cmd.rejected == 0
    # every board took exactly one command per tick, answered after the plant stepped
    assert all(b.counters.commands == n for b in plant.rack.boards)
    assert all(b.counters.trips == 0 for b in plant.rack.boards)


def test_bad_commands_never_reach_a_board(mercury):
    """Wrong length, out of range, NaN, stale or repeated tick: rejected and counted by the
    bridge (NaN already by the transport's Validator), never sent to a board."""
    bad = {10: "length", 20: "range", 30: "nan", 40: "stale", 50: "repeat"}
    plant, bridge, cmd = run_single(0.1, bad=bad)
    n = round(0.1 * mercury.wbc.rate_hz)
    assert plant.misses == 0
    _check_complete(cmd.arrays(), n)
    assert all(b.counters.commands == n for b in plant.rack.boards)
    assert bridge.bus.rejects.by_reason() == {
        "length": 1, "range": 1, "nonfinite": 1, "stale_tick": 2,
    }  # fmt: skip


def test_watchdog_engages_when_the_commander_goes_silent(mercury, mercury_can):
    """Commands stop at tick 300: the plant steps on after each bounded wait (a miss per
    tick), every board trips within watchdog_s + one board period of its last command (sim
    time) and drives its safe state; the joint state is stale meanwhile, and the first answer
    after a standby resumes commanding carries the WATCHDOG fault (a tripped board ignores
    commands until ENTER)."""
    silent_from, silent_until = 300, 400
    plant, _, cmd = run_single(0.3, silent_from=silent_from, silent_until=silent_until)
    n = round(0.3 * mercury.wbc.rate_hz)
    assert plant.misses == silent_until - silent_from
    fw, dt = mercury_can.firmware, mercury.plant.timestep_s
    t_last = (silent_from - 1) / mercury.wbc.rate_hz  # the last command, taken at t_299
    for b in plant.rack.boards:
        assert b.counters.trips == 1 and b.tripped
        assert fw.watchdog_s - 1e-9 <= b.t_trip - t_last <= fw.watchdog_s + dt + 1e-9
    # the plant's motors: the damped safe state, whatever the commands say
    qd, tau = plant.plant.motor_velocity(), plant.rack.control()
    for i, b in enumerate(plant.rack.boards):
        assert tau[i] == pytest.approx(np.clip(-fw.watchdog_kd * qd[i], b.tau_lo, b.tau_hi))
    rec = cmd.arrays()
    assert rec["ticks"].tolist() == list(range(n + 1))  # a JOINT_STATE every tick
    fresh = rec["fresh"].all(axis=1)
    assert fresh[: silent_from + 1].all() and not fresh[silent_from + 1 : silent_until + 1].any()
    assert fresh[silent_until + 1 :].all()
    faults = rec["fault"][silent_until + 1 :]
    assert np.all(faults & P.Fault.WATCHDOG)
    assert not np.any(rec["fault"][: silent_from + 1] & P.Fault.WATCHDOG)


@pytest.mark.slow
def test_process_lockstep_10s_nothing_lost(tmp_path, mercury):
    """Plant + boards, bridge and a command source in three processes, CAN over
    udp_multicast, Zenoh between services: 15000 ticks (10 s at 1.5 kHz) in lockstep, every
    command taken by every board and every answer back (no miss, no stale joint)."""
    duration = 10.0
    n = round(duration * mercury.wbc.rate_hz)
    wall, ticks, states, logs, path = run_multi(
        tmp_path, mercury, duration, commander={"truth": False}
    )
    print(f"\n{n} lockstep ticks across processes in {wall:.1f} s wall: {n / wall:.0f} ticks/s")
    ticks_done, misses, trips = _plant_summary(logs["plant"])
    assert (ticks_done, misses, trips) == (n, 0, [0] * 6)
    assert ticks == list(range(n + 1))
    rec = dict(np.load(path))
    _check_complete(rec, n)
    assert [s.tick for s in states] == list(range(n + 1)) and all(all(s.fresh) for s in states)


def test_single_and_multi_process_give_the_same_trajectory(tmp_path, mercury):
    duration = 0.3
    n = round(duration * mercury.wbc.rate_hz)
    *_, cmd = run_single(duration)
    single = cmd.arrays()
    _, _, _, logs, path = run_multi(tmp_path, mercury, duration)
    multi = dict(np.load(path))
    assert _plant_summary(logs["plant"])[:2] == (n, 0)
    _check_complete(multi, n)
    for key in ("ticks", "q", "motor_q", "tau", "fault", "truth_stamps"):
        assert np.array_equal(single[key], multi[key]), key
    assert np.abs(single["truth_q"] - multi["truth_q"]).max() <= 1e-9
    assert np.abs(single["truth_q"][-1] - single["truth_q"][0]).max() > 1e-3  # it moved


def test_watchdog_engages_when_the_commander_is_killed(tmp_path, mercury):
    """The commander process dies (SIGKILL) on tick 150, before commanding it: the plant keeps
    stepping in lockstep after each bounded wait (10 ms here), the boards' watchdog trips, the
    bridge reports every joint stale from then on."""
    duration, kill_at = 0.3, 150
    n = round(duration * mercury.wbc.rate_hz)
    _, ticks, states, logs, _ = run_multi(
        tmp_path, mercury, duration, lockstep_wait_s=0.01, commander={"die_at": kill_at}
    )
    ticks_done, misses, trips = _plant_summary(logs["plant"])
    assert ticks_done == n and trips == [1] * 6
    assert ticks == list(range(n + 1))
    fresh = [all(s.fresh) for s in states]
    assert [s.tick for s in states] == list(range(n + 1))
    last = max(k for k, f in enumerate(fresh) if f)
    # tick 150's state is the last fresh one unless the commander lagged the 10 ms waits then
    assert kill_at - 30 < last <= kill_at and not any(fresh[last + 1 :])
    # every tick after the kill is a miss (a plant step without a command) and a stale joint
    # state; before it, a 10 ms wait on a loaded machine may add a few of either, so the
    # exact counts are timing, and only these bounds are behaviour
    assert misses >= n - last - 1
    assert fresh.count(False) >= misses - 1


def test_bus_watcher_is_not_woken_by_its_own_frames():
    import can

    from wblc_hil.bridge.buses import BusWatcher, LoopbackMulticastBus

    port = free_udp_port_block(1)
    a, b = (LoopbackMulticastBus("239.74.163.2", port) for _ in range(2))
    woke: list[int] = []
    w = BusWatcher([a], lambda: woke.append(1))
    try:
        for i in range(5):
            a.send(can.Message(arbitration_id=1, data=[i], is_extended_id=False))
        time.sleep(0.2)
        assert not woke and a.recv(timeout=0) is None  # own frames: dropped, nobody woken
        b.send(can.Message(arbitration_id=2, data=[7], is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while not woke and time.monotonic() < deadline:
            time.sleep(0.01)
        assert woke
        msg = a.recv(timeout=0.5)
        assert msg is not None and msg.arbitration_id == 2 and bytes(msg.data) == b"\x07"
    finally:
        w.close()
        a.shutdown()
        b.shutdown()


def test_bridge_reads_the_sensor_frames_header_only():
    """The bridge's tick source: a SensorFrame read as its Header (tick = stamp / period_ns),
    with the type tag, header and sequence still checked; another type is refused."""
    from wblc_hil.bridge.service import SENSOR_TICKS
    from wblc_hil.services import msgs
    from wblc_hil.services.runtime.validation import Rejects, Validator, encoding_of

    period = round(1e9 / 1500.0)
    v = Validator(SENSOR_TICKS, Rejects())
    f = msgs.SensorFrame(tick=7, period_ns=period)
    f.header.seq, f.header.stamp_ns, f.header.source, f.header.session = 3, 7 * period, "plant", 1
    f.imu.gyro.x = 0.25
    got = v.accept("k", encoding_of(msgs.SensorFrame), f.SerializeToString())
    assert got is not None and got.header.stamp_ns // period == 7
    assert v.accept("k", encoding_of(msgs.SensorFrame), f.SerializeToString()) is None  # replay
    assert v.accept("k", encoding_of(msgs.JointState), f.SerializeToString()) is None
    assert {r for _, r, _ in v.rejects.items()} == {"sequence", "schema"}
