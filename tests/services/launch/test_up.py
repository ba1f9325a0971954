"""The launcher's summary `loop` comes from the plant's loop meter (Health.loop)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from wblc_hil.bridge.service import LoopMeter
from wblc_hil.services import msgs
from wblc_hil.services.launch.children import Progress
from wblc_hil.services.launch.summary import loop_of
from wblc_hil.services.util.cli import positive_seconds


def test_loop_meter_and_summary():
    m = LoopMeter()
    for k in range(100):
        m.state_out(k)
        if k == 99:
            time.sleep(1e-3)  # one slow command
        m.held(k)
        m.cycles += 1
    m.held(500)  # never sent: not measured
    m.misses = 2
    bridge = msgs.Health(service="bridge")
    bridge.loop.CopyFrom(m.stats())
    plant = msgs.Health(service="plant")
    plant.loop.ticks, plant.loop.overruns, plant.loop.period_us = 100, 1, 666.7
    loop = loop_of({"bridge": bridge, "plant": plant}, "realtime")
    # 101 periods (100 ticks, 1 overrun), 98 cycles with a new command
    assert loop["misses"] == 3 and loop["commands"] == 100 and loop["cycles"] == 100
    assert loop["overruns"] == 1 and loop["plant_ticks"] == 100 and loop["periods"] == 101
    plant.loop.ticks = 150  # 50 ticks the bridge never cycled for: misses too, and said so
    skipped = loop_of({"bridge": bridge, "plant": plant}, "realtime")
    assert skipped["misses"] == 53 and skipped["cycles_skipped"] == 50
    plant.loop.ticks = 100
    lat = loop["latency_us"]
    assert 0 <= lat["p50"] < 1e3 <= lat["max"] and lat["p50"] <= lat["p99"] <= lat["max"]
    empty = loop_of({"bridge": msgs.Health(service="bridge")}, "realtime")
    assert empty["latency_us"]["p50"] is None  # no commands
    plant.loop.misses = 7  # lockstep: the plant's bounded waits that expired
    assert loop_of({"bridge": bridge, "plant": plant}, "lockstep")["misses"] == 7


def test_progress_line_has_total_rate_and_eta():
    import io

    out = io.StringIO()
    p = Progress(total_ticks=3000, rate_hz=1500.0, quiet=False, out=out)
    p.show(0, 0, 0, [])
    time.sleep(0.01)
    p.show(1500, 3, 0, [])
    text = out.getvalue().splitlines()
    assert text[0].startswith("[up] progress:")  # the legend, once
    assert "1.00 / 2.00 s" in text[-1] and "50.0 %" in text[-1] and "ETA" in text[-1]
    assert "rejected 3" in text[-1] and sum("progress:" in t for t in text) == 1


def test_duration_must_be_a_finite_positive_number():
    """`--duration 0` used to run forever (0 read as 'none'), -1 to do nothing and exit 0,
    nan and inf to raise; each is now a clear usage error (exit 2) before anything starts."""
    assert positive_seconds("2.5") == 2.5
    for bad in ("0", "-1", "nan", "inf", "abc"):
        with pytest.raises(Exception, match="seconds"):
            positive_seconds(bad)
    cmd = [
        sys.executable,
        "-m",
        "wblc_hil.services.cli",
        "up",
        "--single-process",
        "--duration",
        "0",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "finite number of seconds > 0, got 0" in p.stderr


def _robot_with_nan_gain(tmp_path):
    import yaml

    from wblc_hil.services.config import ROBOTS_DIR

    data = yaml.safe_load((ROBOTS_DIR / "mercury.yaml").read_text())
    act = next(iter(data["body"]["actuators"].values()))
    act["kp"] = float("nan")
    path = tmp_path / "nan-gain.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _can_with(tmp_path, **bus) -> str:
    import yaml

    from wblc_hil.services.config import CONFIG_DIR

    data = yaml.safe_load((CONFIG_DIR / "protocol" / "mercury_can.yaml").read_text())
    for b in data["can"]["buses"]:
        b.update(bus)
    path = tmp_path / "can.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize(
    "case",
    ["nan gain", "missing --can file", "absent CAN device", "unknown CAN interface"],
)
def test_a_bad_config_is_one_line_and_exit_2_before_any_process(tmp_path, case):
    import subprocess
    import sys

    args = ["--robot", "mercury", "--scenario", "stand", "--duration", "1"]
    if case == "nan gain":
        args[1] = _robot_with_nan_gain(tmp_path)
    elif case == "missing --can file":
        args += ["--can", str(tmp_path / "nowhere.yaml")]
    elif case == "absent CAN device":
        args += ["--can", _can_with(tmp_path, interface="socketcan", channel="nocan7")]
    else:
        args += ["--can", _can_with(tmp_path, interface="no_such_interface", channel="x")]
    log = tmp_path / "run.mcap"
    p = subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "up", *args, "--log", str(log)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, p.stderr
    assert lines[0] == "wblc-hil: config error:" and len(lines) >= 2, lines
    assert "Traceback" not in p.stderr and "started" not in p.stderr
    assert not (tmp_path / "run.mcap.d").exists() and not log.exists()  # nothing started


def test_a_log_that_stops_early_is_a_tail_gap_and_fails_the_checks():
    """The plant stepped 10 s but the log ends at 6.5 s (a starved recorder): a `tail` gap,
    `log_complete` false, `checks_ok` false; a whole log with sequence gaps is not complete
    either, with the losses by key."""
    from wblc_hil.services.launch.summary import _log_coverage

    short = {"services": {}, "stepped_s": 10.0, "segments": [["run.mcap", 0.0, 6.484]],
             "recorder_gaps": [], "checks_ok": True}  # fmt: skip
    _log_coverage(short)
    assert short["log_complete"] is False and short["checks_ok"] is False
    gap = short["recorder_gaps"][-1]
    assert gap["segment"] == "tail" and abs(gap["gap_s"] - 3.516) < 1e-9
    whole = {"services": {}, "stepped_s": 10.0, "segments": [["run.mcap", 0.0, 10.0]],
             "recorder_gaps": [], "checks_ok": True}  # fmt: skip
    _log_coverage(whole)
    assert whole["log_complete"] is True and whole["checks_ok"] is True
    whole["services"] = {"recorder": {"rejects": {"wblc/mercury/sensors/frame lost": 7}}}
    _log_coverage(whole)
    assert whole["log_complete"] is False and whole["checks_ok"] is True
    assert whole["recorder_lost"] == {"wblc/mercury/sensors/frame": 7}
