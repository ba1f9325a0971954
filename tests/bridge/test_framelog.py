"""The bridge's CAN log: every frame in and out, with direction and bus, in candump, ASC and
BLF; read back by python-can's reader and player and decoded by cantools with our DBC."""

from __future__ import annotations

import subprocess
import sys

import can
import cantools
import numpy as np
import pytest

from tests.bridge.test_gateway import Rig
from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.framelog import CanLogError, bus_of_channel
from wblc_hil.bridge.gateway import Bridge
from wblc_hil.services.config import CONFIG_DIR

TICKS = 10


def _run(mercury, mercury_can, path):
    rig = Rig(mercury, mercury_can, log_path=path)
    rig.start()
    for k in range(TICKS):
        rig.tick(q=0.05 * k, tau=2.0 * k)
    counters = rig.bridge.counters
    rig.close()
    return counters


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_every_frame_is_logged_with_direction_and_bus(mercury, mercury_can, tmp_path, suffix):
    path = tmp_path / f"traffic{suffix}"
    c = _run(mercury, mercury_can, path)
    frames = list(can.LogReader(str(path)))
    assert len(frames) == c.sent + c.received == 6 * (TICKS + 1) * 3
    names = [b.name for b in mercury_can.buses]
    board_of_id = {b.can_id: b for b in mercury_can.boards}
    sea_of_id = {b.sea_id: b for b in mercury_can.boards}
    seen = set()
    for f in frames:
        bus = bus_of_channel(f.channel, names)
        if f.arbitration_id == mercury_can.master_id:  # reply: received, on its board's bus
            board, rx = board_of_id[f.data[0]], True
        elif f.arbitration_id in sea_of_id:
            board, rx = sea_of_id[f.arbitration_id], True
        else:  # command or mode frame: sent
            board, rx = board_of_id[f.arbitration_id], False
        assert f.is_rx == rx, f
        assert bus == board.bus, (f, bus, board.bus)
        seen.add((board.joint, rx))
    assert len(seen) == 12  # every board, both directions
    stamps = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(stamps) >= 0)


def test_candump_log_replays_and_decodes_with_the_dbc(mercury, mercury_can, tmp_path):
    path = tmp_path / "traffic.log"
    _run(mercury, mercury_can, path)
    text = path.read_text().splitlines()
    # candump lines: (time) <bus name> <id>#<data> T|R
    assert text[0].split()[1:] == ["can0", "001#FFFFFFFFFFFFFFFC", "T"]
    frames = list(can.LogReader(str(path)))
    # the last command to right_hip: tick TICKS - 1, q 0.05 (TICKS - 1) and tau 2 (TICKS - 1)
    hip = mercury_can.board_of("right_hip")
    cmd = [f for f in frames if f.arbitration_id == hip.can_id and not f.is_rx][-1]
    db = cantools.database.load_file(str(CONFIG_DIR / "protocol" / "mit_sea.dbc"))
    sig = db.decode_message(cmd.arbitration_id, bytes(cmd.data))
    r = mercury_can.ranges_of("right_hip")
    k_s = mercury.actuator_of("right_hip").spring_stiffness
    tau = 2.0 * (TICKS - 1)
    assert sig["T_ff"] == pytest.approx(tau, abs=P.lsb(*r.t, 12))
    q_m = 0.05 * (TICKS - 1) + tau / k_s  # eq. 20 on the wire
    assert sig["P_des"] == pytest.approx(q_m, abs=P.lsb(*r.p, 16))
    assert sig["Kp"] == pytest.approx(mercury.actuator_of("right_hip").kp, abs=P.lsb(*r.kp, 12))
    # python-can's player reads and replays the whole file (onto a virtual bus)
    out = subprocess.run(
        [sys.executable, "-m", "can.player", "-i", "virtual", "-c", "replay", "-g", "0",
         "--ignore-timestamps", "-v", str(path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert sum("ID:" in line for line in out.stdout.splitlines()) == len(frames)


def test_a_bad_log_path_is_refused_before_any_bus_opens(mercury, mercury_can, tmp_path):
    for path, why in (
        (tmp_path / "traffic.txt", "unknown format '.txt'"),
        (tmp_path / "missing" / "traffic.log", "does not exist"),
        (tmp_path, "unknown format"),
    ):
        with pytest.raises(CanLogError, match=why):
            Bridge(mercury, mercury_can, log_path=path)
