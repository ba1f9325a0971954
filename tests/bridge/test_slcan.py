"""slcan over a pty: the adapter's ASCII protocol, python-can's slcan driver against it, and
Mercury standing for 3 s with the bridge on slcan buses (only the CAN config changed)."""

from __future__ import annotations

import os
import select
import threading
import time

import can
import numpy as np
import pytest

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.buses import wait_readable
from wblc_hil.bridge.gateway import Bridge, JointCommand
from wblc_hil.bridge.slcan import HOST_OPTIONS, PtyPair, SlcanDevice, slcan_deployment
from wblc_hil.firmware_sim.board import BoardRack
from wblc_hil.firmware_sim.plant import Plant


class RawHost:
    """The host end of a pty written and read byte for byte (no driver)."""

    def __init__(self, device: SlcanDevice):
        self.device = device
        self.fd = os.open(device.pty.path, os.O_RDWR | os.O_NOCTTY)

    def ask(self, line: bytes) -> bytes:
        """Send one command, let the adapter handle it, return everything it answered."""
        os.write(self.fd, line + b"\r")
        select.select([self.device.fd], [], [], 1.0)
        self.device.poll_host()
        return self.read()

    def read(self) -> bytes:
        out = b""
        while select.select([self.fd], [], [], 0.05)[0]:
            out += os.read(self.fd, 4096)
        return out

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def adapter():
    dev = SlcanDevice(PtyPair(), 1_000_000, "can0")
    host = RawHost(dev)
    yield dev, host
    host.close()
    dev.shutdown()


def test_adapter_protocol(adapter):
    dev, host = adapter
    assert host.ask(b"t1232AABB") == b"\a"  # closed: refused
    assert host.ask(b"O") == b"\a" and dev.counters.errors == {"closed": 1, "no_bitrate": 1}
    assert host.ask(b"S6") == b"\r"  # 500 kbit/s on a 1 Mbit/s bus
    assert host.ask(b"O") == b"\a" and dev.counters.errors["bitrate"] == 1 and not dev.is_open
    assert host.ask(b"S8") == b"\r" and host.ask(b"O") == b"\r" and dev.is_open
    assert host.ask(b"S8") == b"\a"  # no bitrate change while open
    assert host.ask(b"") == b"\r"
    assert host.ask(b"V") == b"V1013\r" and host.ask(b"N") == b"NWBLC\r"
    assert host.ask(b"X") == b"\a" and dev.counters.errors["unknown"] == 1
    # host frames: standard, extended, remote; acked z / Z, out of recv() in order
    assert host.ask(b"t1232AABB") == b"z\r"
    assert host.ask(b"T01ABCDEF3010203") == b"Z\r"
    assert host.ask(b"r7FF4") == b"z\r"
    for bad in (b"t12", b"t8000", b"t12310102", b"t123G", b"T2000000000"):
        assert host.ask(bad) == b"\a", bad
    got = [dev.recv(0) for _ in range(3)]
    assert dev.recv(0) is None
    assert (got[0].arbitration_id, bytes(got[0].data), got[0].is_extended_id) == (
        0x123, b"\xaa\xbb", False)  # fmt: skip
    assert (got[1].arbitration_id, bytes(got[1].data), got[1].is_extended_id) == (
        0x1ABCDEF, b"\x01\x02\x03", True)  # fmt: skip
    assert got[2].is_remote_frame and got[2].dlc == 4 and got[2].arbitration_id == 0x7FF
    # bus frames up to the host, with a ms timestamp when asked for
    dev.send(
        can.Message(arbitration_id=0x101, data=bytes([1, 2, 3, 4, 5, 6]), is_extended_id=False)
    )
    assert host.read() == b"t1016010203040506\r"
    assert host.ask(b"Z1") == b"\r"
    dev.send(can.Message(arbitration_id=0x1, data=b"\x07", is_extended_id=False))
    line = host.read()
    assert line.startswith(b"t001107") and len(line) == len(b"t001107") + 4 + 1
    # listen only: frames from the host refused; closed: bus frames not passed up
    assert host.ask(b"C") == b"\r" and host.ask(b"L") == b"\r"
    assert host.ask(b"t0010") == b"\a" and dev.counters.errors["listen_only"] == 1
    assert host.ask(b"C") == b"\r"
    dev.send(can.Message(arbitration_id=0x1, data=b"\x07", is_extended_id=False))
    assert host.read() == b"" and dev.counters.dropped_closed == 1
    assert dev.counters.from_host == 3


def test_a_host_that_stops_reading_is_an_overrun(adapter):
    """Frames that do not fit in the pty are lost and counted, never block the boards; the
    status flags (`F`) report the overrun once."""
    dev, host = adapter
    host.ask(b"S8")
    host.ask(b"O")
    frame = can.Message(arbitration_id=0x0, data=bytes(8), is_extended_id=False)
    t0 = time.perf_counter()
    for _ in range(20_000):  # 22 bytes each: far more than a pty buffers
        dev.send(frame)
    assert time.perf_counter() - t0 < 5.0
    assert dev.counters.overruns > 0 and dev.counters.to_host + dev.counters.overruns == 20_000
    got = host.read()
    got += host.ask(b"F")  # the rest of the FIFO, then the flags
    assert got.endswith(b"\rF08\r") and host.ask(b"F") == b"F00\r"
    lines = got[: -len(b"F08\r")].split(b"\r")
    assert lines[-1] == b"" and set(lines[:-1]) == {b"t0008" + b"00" * 8}  # none cut
    assert len(lines) - 1 == dev.counters.to_host


def test_python_can_slcan_driver_against_the_adapter():
    """python-can's own slcan interface (pyserial on the pty): bitrate and open at start,
    frames both ways, version and serial number (the adapter served from a thread)."""
    dev = SlcanDevice(PtyPair(), 500_000, "can0")
    stop = threading.Event()
    up: list[can.Message] = []

    def serve():
        while not stop.is_set():
            m = dev.recv(0.01)
            if m is not None:
                up.append(m)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    host = can.Bus(interface="slcan", channel=dev.pty.path, bitrate=500_000, **HOST_OPTIONS)
    try:
        assert host.get_version(1.0) == (10, 13)
        assert host.get_serial_number(1.0) == "WBLC"
        sent = [
            can.Message(
                arbitration_id=0x001, data=P.mode_frame(P.Mode.ENTER), is_extended_id=False
            ),
            can.Message(arbitration_id=0x1FFFFFFF, data=b"\x01", is_extended_id=True),
        ]
        for m in sent:
            host.send(m, timeout=0)
        end = time.monotonic() + 2.0
        while len(up) < 2 and time.monotonic() < end:
            time.sleep(0.005)
        assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in up] == [
            (m.arbitration_id, bytes(m.data), m.is_extended_id) for m in sent
        ]
        assert dev.is_open and dev.host_bitrate == 500_000 and not dev.counters.errors
        dev.send(can.Message(arbitration_id=0x0, data=bytes(range(6)), is_extended_id=False))
        end = time.monotonic() + 2.0
        got = None
        while got is None and time.monotonic() < end:  # acks come first, then the frame
            wait_readable([host], 0.05)
            got = host.recv(0)
        assert got is not None and bytes(got.data) == bytes(range(6))
    finally:
        stop.set()
        th.join(1.0)
        host.shutdown()
        dev.shutdown()


def test_the_deployment_changes_only_interface_and_channel(mercury_can):
    with slcan_deployment(mercury_can) as dep:
        a, b = mercury_can.model_dump(), dep.can.model_dump()
        for bus_a, bus_b in zip(a.pop("buses"), b.pop("buses"), strict=True):
            assert bus_b["interface"] == "slcan" and bus_b["channel"].startswith("/dev/pts/")
            assert bus_b["options"] == HOST_OPTIONS
            for k in ("name", "bitrate"):
                assert bus_a[k] == bus_b[k]
        assert a == b
        assert len({bus.channel for bus in dep.can.buses}) == len(dep.devices) == 6


def _take_commands(rack: BoardRack, devices, timeout_s: float = 1.0) -> None:
    """The boards read their buses until each took this tick's command (bounded)."""
    end = time.perf_counter() + timeout_s
    rack.poll()
    while not rack.commanded.all() and (left := end - time.perf_counter()) > 0:
        wait_readable(devices, left)
        rack.poll()


def test_mercury_stands_3s_through_slcan(mercury, mercury_can):
    """The bridge opens python-can slcan buses (pyserial on a pty per bus) from the CAN
    config alone; the emulated boards sit behind the emulated adapters and drive the MuJoCo
    plant (base supported, joints held by a PD at the initial posture). Every tick of 3 s
    of robot time: every joint fresh, and no watchdog trips."""
    with slcan_deployment(mercury_can) as dep:
        bridge = Bridge(mercury, dep.can)  # opens the slcan buses itself
        try:
            assert all(type(b).__name__ == "slcanBus" for b in bridge.buses.values())
            plant = Plant(mercury)
            plant.set_support(True)
            rack = BoardRack(mercury, dep.can, plant, dep.devices)
            devices = list(dep.devices.values())
            bridge.start()
            end = time.perf_counter() + 2.0
            while not all(b.motor_mode for b in rack.boards) and time.perf_counter() < end:
                wait_readable(devices, 0.01)
                rack.poll()
            assert bridge.collect(1.0).fresh.all()
            acts = [mercury.actuator_of(j) for j in mercury.joint_names]
            kp = np.array([a.kp for a in acts])
            kd = np.array([a.kd for a in acts])
            q0, zero = plant.joint_position(), np.zeros(len(acts))
            ticks = round(3.0 * mercury.wbc.rate_hz)
            for k in range(ticks):
                rack.new_tick()
                assert bridge.send(JointCommand(q0, zero, kp, kd, zero)).all()
                _take_commands(rack, devices)
                s = bridge.collect(1.0)
                assert s.fresh.all() and (s.age == 0).all(), (k, s.fresh)
                assert not np.any(s.faults & P.Fault.WATCHDOG), (k, s.faults)
                rack.step(mercury.substeps)
            assert plant.time == pytest.approx(3.0, abs=1e-9)
            assert not any(b.tripped or b.counters.trips for b in rack.boards)
            assert all(b.counters.commands == ticks for b in rack.boards)
            c = bridge.counters
            assert c.accepted == 6 * (ticks + 1) and c.late == c.resyncs == c.tx_dropped == 0
            assert not c.rejected_frame
            gt = plant.ground_truth()
            assert np.abs(gt.q_joint - q0).max() < 0.05  # held
            for d in devices:
                assert d.counters.from_host == ticks + 1 and d.counters.overruns == 0
                assert not d.counters.errors
        finally:
            bridge.close()
