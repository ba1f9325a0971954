"""`wblc-hil can LOG`: bus load, round trips, faults and unknown ids from a CAN log."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from tests.bridge.test_gateway import Rig
from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.busload import frame_bits
from wblc_hil.bridge.config import can_config_for
from wblc_hil.services.analysis.canlog import summarize
from wblc_hil.services.cli import main

T0, PERIOD, TICKS = 100.0, 1e-3, 100


@pytest.fixture(scope="module")
def mercury_can(mercury):
    return can_config_for(mercury)


def _generated_log(mercury_can, path):
    """A candump log of TICKS ticks with known timing: board i answers tick k after
    (100 + 10 i + k % 7) us; right_abduct's reply to tick 20 is lost; right_hip's last command
    is never answered; left_knee's SEA frame of tick 50 reports SATURATED; one frame with an
    unknown id on can2. Returns the round trips (s) per board."""
    rng = np.random.default_rng(0)
    w = can.Logger(str(path))
    rtts: dict[str, list[float]] = {b.joint: [] for b in mercury_can.boards}
    frames = []
    for k in range(TICKS):
        for i, b in enumerate(mercury_can.boards):
            r = mercury_can.profiles[b.profile]
            t = T0 + k * PERIOD + i * 1e-5
            cmd = P.encode_command(P.Command(0.1, 0.0, 100.0, 1.0, float(rng.uniform(-5, 5))), r)
            frames.append((t, b.bus, b.can_id, cmd, False))
            if (b.joint, k) in (("right_abduct", 20), ("right_hip", TICKS - 1)):
                continue
            rtt = (100 + 10 * i + k % 7) * 1e-6
            rtts[b.joint].append(rtt)
            faults = P.Fault.SATURATED if (b.joint, k) == ("left_knee", 50) else 0
            reply = P.encode_reply(b.can_id, 0.1, 0.0, 1.0, r)
            sea = P.encode_sea(0.1, 1.0, P.Status.MOTOR_MODE, int(faults), k & 0xFF, r)
            frames.append((t + rtt, b.bus, mercury_can.master_id, reply, True))
            frames.append((t + rtt + 2e-6, b.bus, b.sea_id, sea, True))
    frames.append((T0 + 0.05, "can2", 0x7AB, bytes(2), True))
    for t, bus, arb, data, rx in sorted(frames):
        w(can.Message(timestamp=t, arbitration_id=arb, data=data, is_extended_id=False,
                      channel=bus, is_rx=rx))  # fmt: skip
    w.stop()
    return rtts, frames


def test_summary_of_a_generated_log(mercury_can, tmp_path):
    path = tmp_path / "gen.log"
    rtts, frames = _generated_log(mercury_can, path)
    s = summarize(can.LogReader(str(path)), mercury_can)
    assert s["frames"] == len(frames)
    span = max(f[0] for f in frames) - T0
    assert s["span_s"] == pytest.approx(span, abs=2e-6)
    bits = {b.name: 0 for b in mercury_can.buses}
    for _, bus, _, data, _ in frames:
        bits[bus] += frame_bits(len(data))
    assert bits["can0"] == 100 * 135 + 99 * (115 + 115)  # one reply lost
    for name, b in s["buses"].items():
        assert b["bits"] == bits[name]
        assert b["bits_per_s"] == pytest.approx(bits[name] / span, rel=1e-5)
        assert b["load_pct"] == pytest.approx(100 * bits[name] / span / 1e6, rel=1e-5)
        assert b["tx"] == TICKS and b["rx"] == b["frames"] - TICKS
    assert s["buses"]["can2"]["unknown_ids"] == {"0x7ab": 1} and s["unknown_ids"] == 1
    for joint, b in s["boards"].items():
        want = 1e6 * np.array(rtts[joint])
        got = b["rtt_us"]
        assert got["p50"] == pytest.approx(np.percentile(want, 50), abs=0.01)
        assert got["p99"] == pytest.approx(np.percentile(want, 99), abs=0.01)
        assert got["max"] == pytest.approx(want.max(), abs=0.01)
        assert b["commands"] == TICKS and b["misplaced"] == 0 and b["unsolicited"] == 0
    assert s["boards"]["right_abduct"]["unanswered"] == 1
    assert s["boards"]["right_hip"]["awaiting_at_end"] and s["boards"]["right_hip"]["replies"] == 99
    assert s["boards"]["left_knee"]["faults"] == {"SATURATED": 1}
    assert s["faults_seen"] == ["SATURATED"] and not s["malformed"]


def test_cli_on_a_bridge_log(mercury, mercury_can, tmp_path, capsys):
    path = tmp_path / "run.log"
    rig = Rig(mercury, mercury_can, log_path=path)
    rig.start()
    for _ in range(20):
        rig.tick(q=0.01)  # 15 N m: no joint saturates
    rig.close()
    assert main(["can", str(path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 6 * 21 * 3 and s["unknown_ids"] == 0 and s["faults_seen"] == []
    for b in s["boards"].values():
        assert b["commands"] == 21 and b["unanswered"] == 0 and b["rtt_us"]["p50"] > 0
    assert main(["can", str(path)]) == 0
    text = capsys.readouterr().out
    assert "right_knee" in text and "faults: none" in text and "unknown ids: none" in text


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main(["can", str(tmp_path / "missing.log")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.log"
    bad.write_text("this is not a candump line\n")
    assert main(["can", str(bad)]) == 2
    assert "cannot read" in capsys.readouterr().err
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["can", str(empty)]) == 2
    assert "no frames" in capsys.readouterr().err
