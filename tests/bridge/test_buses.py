"""Opening configured buses: a real interface that is not there is a clear error naming the
bus, and `--can FILE` swaps the buses of the bridge (and of `up`'s children) for a real one;
the in-process bus's burst send is its plain send."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import can
import pytest
import yaml
from can.interfaces.virtual import VirtualBus

from tests.services.runtime.test_transport import free_port_deployment
from wblc_hil.bridge.buses import BusOpenError, WakingVirtualBus, drain_buses, open_bus
from wblc_hil.services.config import CONFIG_DIR
from wblc_hil.services.config.can import CanBus
from wblc_hil.services.launch.children import child_command
from wblc_hil.services.launch.up import add_arguments

MISSING = "wblc_absent0"  # no machine has this device: opening it fails everywhere


def test_a_missing_socketcan_device_is_a_clear_error():
    cfg = CanBus(name="can0", interface="socketcan", channel=MISSING, bitrate=1_000_000)
    with pytest.raises(BusOpenError) as e:
        open_bus(cfg)
    msg = str(e.value)
    assert f"CAN bus 'can0' (socketcan, channel '{MISSING}'): cannot open" in msg
    assert f"ip link set {MISSING} up type can bitrate 1000000" in msg


def _socketcan_section(tmp_path) -> str:
    """configs/protocol/mercury_can.yaml with every bus on socketcan (the documented swap)."""
    data = yaml.safe_load((CONFIG_DIR / "protocol" / "mercury_can.yaml").read_text())
    for b in data.get("can", data)["buses"]:
        b["interface"], b["channel"] = "socketcan", MISSING
    path = tmp_path / "socketcan.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_can_option_reaches_the_bridge(tmp_path):
    """`wblc-hil run bridge --can FILE` opens FILE's buses: here absent socketcan devices, so
    setup fails (exit 3) and the log names the bus; nothing runs on the emulated buses."""
    dep_path = free_port_deployment(tmp_path, security=False)
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", "bridge", "--robot", "mercury"]
    cmd += ["--deployment", str(dep_path), "--can", _socketcan_section(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr[-3000:]
    assert f"bridge: setup failed: CAN bus 'can0' (socketcan, channel '{MISSING}')" in p.stderr


def test_up_forwards_can_to_every_service():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--robot", "mercury", "--can", "real.yaml"])
    cmd = child_command("robot", args, Path("run/deployment.yaml"))
    assert cmd[cmd.index("--can") + 1] == "real.yaml"
    assert cmd[cmd.index("--deployment") + 1] == "run/deployment.yaml"  # this run's ports
    plain = parser.parse_args(["--robot", "mercury"])
    assert "--can" not in child_command("robot", plain, Path("d.yaml"))


def _fields(m: can.Message) -> tuple:
    return (
        m.arbitration_id, bytes(m.data), m.dlc, m.channel, m.is_rx, m.is_extended_id,
        m.is_remote_frame, m.is_error_frame, m.is_fd, m.bitrate_switch, m.error_state_indicator,
    )  # fmt: skip


def test_send_frames_is_send_to_every_peer():
    """An in-process burst (`send_frames`, queued without a Message for a WakingVirtualBus
    peer) reads as `send` of the same frame: by recv on a waking and on a stock virtual peer,
    by drain_buses as a Message or, to a handler that takes them, as id and bytes; the bytes
    are a copy, peers that join or leave are seen, a full queue refuses the frame, a closed
    bus every frame."""
    ch = "test_send_frames"
    tx, rx = WakingVirtualBus(channel=ch), WakingVirtualBus(channel=ch, rx_queue_size=2)
    stock = VirtualBus(channel=ch)
    try:
        data = bytearray(b"\x01\x02\x03\x04\x05\x06\x07\x08")
        tx.send(can.Message(arbitration_id=0x101, data=data, is_extended_id=False))
        assert tx.send_frames([(0x101, data)]) == []
        data[0] = 0xFF  # after the send: no peer sees it
        for peer in (rx, stock):
            a, b = peer.recv(0), peer.recv(0)
            assert _fields(a) == _fields(b) and bytes(b.data) == b"\x01\x02\x03\x04\x05\x06\x07\x08"
        got: list = []
        tx.send(can.Message(arbitration_id=0x5, data=b"\x00" * 6, is_extended_id=False))
        tx.send_frames([(0x5, b"\x00" * 6)])
        msg = lambda name, bus, m: got.append(_fields(m))  # noqa: E731
        raw = lambda name, bus, arb, d: got.append((arb, d))  # noqa: E731
        assert drain_buses({"c": rx}, msg, lambda: None, 10, raw) == 2
        assert got[1] == (0x5, b"\x00" * 6) and got[0][:2] == got[1]
        tx.send(can.Message(arbitration_id=0x6, data=b"\x01", is_extended_id=False))
        tx.send_frames([(0x6, b"\x01")])
        assert drain_buses({"c": rx}, msg, lambda: None, 10) == 2  # no raw handler: Messages
        assert got[2] == got[3] and got[2][:2] == (0x6, b"\x01")
        while stock.recv(0) is not None:  # (what the stock peer got meanwhile)
            pass
        stock.shutdown()  # a peer that leaves gets nothing more, one that joins gets the next
        late = WakingVirtualBus(channel=ch)
        tx.send_frames([(7, b"\x07")])
        assert late.recv(0).arbitration_id == 7 and late.recv(0) is None
        late.shutdown()
        assert rx.recv(0).arbitration_id == 7
        assert tx.send_frames([(1, b"\x00")] * 3) == [2]  # rx holds 2: the third is refused
        tx.shutdown()
        assert tx.send_frames([(1, b"\x00")] * 2) == [0, 1]
    finally:
        for b in (tx, rx, stock):
            b.shutdown()
