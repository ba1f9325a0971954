"""CAN deployment of the joint boards: buses, board ids, MIT-mode field ranges, firmware settings.

The wire format is the "MIT mode" PD+feedforward frame (bridge.protocol, paper eq. 19) plus a
series-elastic extension frame. Every number a frame's linear float<->uint map needs lives
here, per actuator profile, so a real CubeMars/T-Motor-style board is described by config alone.
configs/protocol/mit_sea.dbc is generated from this section (bridge.dbc) and must match it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from wblc_hil.services.config.base import Strict, check_range

Range = tuple[float, float]


class FieldRanges(Strict):
    """Linear-map ranges of the MIT frame fields, joint-referred (rad, rad/s, N m)."""

    p: Range = Field(description="position (motor side, joint-referred), rad; 16 bit")
    v: Range = Field(description="velocity, rad/s; 12 bit")
    kp: Range = Field(description="position gain, N m/rad; 12 bit")
    kd: Range = Field(description="velocity gain, N m s/rad; 12 bit")
    t: Range = Field(description="torque (feedforward and reply), N m; 12 bit")

    _ranges = field_validator("p", "v", "kp", "kd", "t")(check_range)

    @field_validator("kp", "kd")
    @classmethod
    def _gains_nonnegative(cls, v: Range) -> Range:
        if v[0] < 0:
            raise ValueError(f"gain range must start at >= 0 (a negative gain is unsafe), got {v}")
        return v


class CanBus(Strict):
    """One CAN bus, opened with python-can: `can.Bus(interface=..., channel=..., bitrate=...)`.

    `interface` is any python-can interface name (virtual, udp_multicast, socketcan, pcan,
    kvaser, slcan, ...): swapping the emulator for a real bus changes only this entry.
    `udp_multicast` is pinned to the loopback interface unless `loopback` is false.
    """

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$")
    interface: str = Field(min_length=1)
    channel: str = Field(min_length=1)
    bitrate: int = Field(gt=0, le=1_000_000, description="classic CAN nominal bitrate, bit/s")
    port: int | None = Field(default=None, ge=1024, le=65535, description="udp_multicast only")
    loopback: bool = Field(default=True, description="udp_multicast only: stay on 127.0.0.1")
    options: dict[str, Any] = Field(
        default_factory=dict, description="extra keyword arguments for can.Bus"
    )


class Board(Strict):
    """One joint board: which joint, which bus, which CAN ids, which field ranges."""

    joint: str
    bus: str
    can_id: int = Field(ge=1, le=0x7FF, description="command id; also byte 0 of its reply")
    sea_id: int | None = Field(
        default=None, ge=1, le=0x7FF, description="SEA extension frame id; None: plain MIT board"
    )
    profile: str = Field(description="key into can.profiles")
    reply_len: Literal[6, 8] = Field(
        default=6, description="6: classic MIT reply; 8: adds temperature and error bytes"
    )


class Firmware(Strict):
    """Board firmware behaviour where the MIT protocol is silent (firmware_sim.board)."""

    watchdog_s: float = Field(default=0.025, gt=0, description="no valid command this long: trip")
    watchdog_mode: Literal["damp", "zero"] = Field(
        default="damp", description="safe state: damp (tau = -kd_safe qd_m) or zero torque"
    )
    watchdog_kd: float = Field(default=5.0, ge=0, description="damping of the safe state")


class CrossProcess(Strict):
    """What a `virtual` bus becomes when boards and bridge run in separate processes
    (python-can's virtual bus is in-process only): loopback udp_multicast, bus i on
    `group`:`base_port` + i. Real interfaces (socketcan, pcan, ...) are never remapped."""

    group: str = Field(default="239.74.0.1", pattern=r"^2(2[4-9]|3[0-9])\.\d+\.\d+\.\d+$")
    base_port: int = Field(default=47400, ge=1024, le=65000)


class CanConfig(Strict):
    """The CAN side of a deployment: buses, boards, ranges, firmware, bridge limits."""

    master_id: int = Field(default=0, ge=0, le=0x7FF, description="id of every MIT reply")
    buses: list[CanBus] = Field(min_length=1)
    profiles: dict[str, FieldRanges] = Field(min_length=1)
    boards: list[Board] = Field(min_length=1)
    firmware: Firmware = Firmware()
    load_limit: float = Field(default=0.8, gt=0, le=1.0, description="max bus utilisation")
    reply_timeout_s: float = Field(
        default=0.0005, gt=0, description="real-time mode: wait this long for a tick's replies"
    )
    cross_process: CrossProcess = CrossProcess()

    @model_validator(mode="after")
    def _consistent(self) -> CanConfig:
        names = [b.name for b in self.buses]
        if len(set(names)) != len(names):
            raise ValueError(f"buses: names must be unique, got {names}")
        joints = [b.joint for b in self.boards]
        if len(set(joints)) != len(joints):
            raise ValueError(f"boards: one board per joint, got {joints}")
        # Board ids are unique across buses: one DBC describes every bus, and the reply
        # carries only the board id.
        ids: dict[int, str] = {self.master_id: "master_id"}
        for b in self.boards:
            if b.bus not in names:
                raise ValueError(f"boards[{b.joint}].bus: unknown bus '{b.bus}' ({names})")
            if b.profile not in self.profiles:
                raise ValueError(
                    f"boards[{b.joint}].profile: unknown profile '{b.profile}' "
                    f"({sorted(self.profiles)})"
                )
            if b.can_id > 0xFF:
                raise ValueError(
                    f"boards[{b.joint}].can_id {b.can_id:#x}: the MIT reply carries the id in "
                    "one byte, so it must be <= 0xff"
                )
            for key, cid in (("can_id", b.can_id), ("sea_id", b.sea_id)):
                if cid is None:
                    continue
                if cid in ids:
                    raise ValueError(
                        f"boards[{b.joint}].{key} {cid:#x} is already used by {ids[cid]}"
                    )
                ids[cid] = f"{b.joint}.{key}"
        return self

    def across_processes(self, base_port: int | None = None) -> CanConfig:
        """This deployment with every `virtual` bus on loopback udp_multicast instead, bus i
        on port `base_port` + i (default cross_process.base_port)."""
        cp = self.cross_process
        if base_port is not None:
            cp = cp.model_copy(update={"base_port": base_port})
        buses = [
            b.model_copy(
                update={
                    "interface": "udp_multicast",
                    "channel": cp.group,
                    "port": cp.base_port + i,
                    "loopback": True,
                    "options": {},
                }
            )
            if b.interface == "virtual"
            else b
            for i, b in enumerate(self.buses)
        ]
        return self.model_copy(update={"buses": buses})

    def board_of(self, joint: str) -> Board:
        for b in self.boards:
            if b.joint == joint:
                return b
        raise KeyError(joint)

    def bus_of(self, name: str) -> CanBus:
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(name)

    def ranges_of(self, joint: str) -> FieldRanges:
        return self.profiles[self.board_of(joint).profile]

    def check_robot(self, joint_names: list[str], torque_limits: dict[str, Range]) -> None:
        """Every actuated joint has exactly one board, and its torque range covers the
        actuator's limits (else a legal command could not be expressed). Raises ValueError."""
        boards = {b.joint for b in self.boards}
        missing = [j for j in joint_names if j not in boards]
        extra = sorted(boards - set(joint_names))
        if missing or extra:
            raise ValueError(
                f"can.boards: joints without a board {missing}, unknown joints {extra}"
            )
        for j in joint_names:
            lo, hi = self.ranges_of(j).t
            tlo, thi = torque_limits[j]
            if tlo < lo or thi > hi:
                raise ValueError(
                    f"can.profiles[{self.board_of(j).profile}].t = ({lo}, {hi}) does not cover "
                    f"the torque limits ({tlo}, {thi}) of joint {j}"
                )
