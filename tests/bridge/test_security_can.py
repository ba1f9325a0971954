"""The CAN side notices what it did not send: MIT EXIT frames injected on a board's bus (by
another node) make that joint's state say MODE_LOST within 2 ticks, the wblc holds, and the
bridge counts the frames it did not ask for as foreign. Single-process lockstep: exact ticks."""

from __future__ import annotations

import can

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.config import can_tag, service_can_config
from wblc_hil.bridge.gateway import MODE_LOST
from wblc_hil.services import msgs
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.launch.run import STACK, resolve
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.service import Service, run_in_process

AT_TICK = 900  # standing on its feet, before the first step
JOINT = 2  # right_knee: board 3, alone on bus can2
EXITS = 5


class Injector(Service):
    """Another node on the robot's CAN buses: at AT_TICK, EXIT frames to one board."""

    name = "injector"

    def setup(self) -> None:
        cfg = self.ctx.robot
        can_cfg = service_can_config(cfg, None, True, can_tag(self))
        board = can_cfg.board_of(cfg.joint_names[JOINT])
        self.can_bus = can.Bus(interface="virtual", channel=can_cfg.bus_of(board.bus).channel)
        self.board_id = board.can_id
        self.ticks = self.queue(K.SENSORS, 100_000)
        self.sent = False

    def step(self) -> bool:
        for f in self.ticks.drain():
            if f.tick == AT_TICK and not self.sent:
                for _ in range(EXITS):
                    frame = P.mode_frame(P.Mode.EXIT)
                    self.can_bus.send(can.Message(arbitration_id=self.board_id, data=frame,
                                              is_extended_id=False))  # fmt: skip
                self.sent = True
        return False

    def teardown(self) -> None:
        self.can_bus.shutdown()


class Watcher(Service):
    """Every JointState and JointCommand, by tick."""

    name = "watcher"

    def setup(self) -> None:
        self.states = self.queue(K.JOINT_STATE, 100_000)
        self.cmds = self.queue(K.JOINT_COMMAND, 100_000)
        self.fault: dict[int, int] = {}
        self.mode: dict[int, int] = {}

    def step(self) -> bool:
        for m in self.states.drain():
            self.fault[m.tick] = m.fault[JOINT]
        for m in self.cmds.drain():
            self.mode[m.tick] = m.mode
        return False


def test_an_injected_exit_is_a_fault_within_2_ticks_and_the_wblc_holds():
    services = run_in_process(
        [Injector, *(resolve(n) for n in STACK), Watcher],
        robot_name="mercury",
        deployment=load_deployment(),
        options={"scenario": "step-in-place", "duration": 0.7, "robot_path": "mercury"},
    )
    by = {s.ctx.name: s for s in services}
    w, bridge = by["watcher"], by["bridge"]
    lost = [k for k, f in sorted(w.fault.items()) if f & MODE_LOST]
    assert lost and AT_TICK < lost[0] <= AT_TICK + 2, lost[:3]
    assert all(w.fault[k] & MODE_LOST for k in range(lost[0], max(w.fault) + 1))  # latched
    assert not any(w.fault[k] & MODE_LOST for k in range(AT_TICK))
    held = [k for k, m in sorted(w.mode.items()) if m == msgs.CommandMode.COMMAND_SAFE_HOLD]
    assert (
        held
        and held[0] <= AT_TICK + 2
        and all(
            w.mode[k] == msgs.CommandMode.COMMAND_SAFE_HOLD for k in range(held[0], max(w.mode) + 1)
        )
    )
    c = bridge.gw.counters
    assert c.foreign >= EXITS and c.mode_lost == 1
    got = {r.reason: r.count for r in bridge.health().rejects if r.key == "can"}
    assert got["foreign"] >= EXITS and got["mode_lost"] == 1
    assert by["wblc"].holds["unmeasured joints"] > 0
