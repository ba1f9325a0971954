"""The launcher's summary `loop` comes from the plant's loop meter (Health.loop)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from wblc_hil.firmware_sim.service import LoopMeter
from wblc_hil.services import msgs
from wblc_hil.services.launch.up import Watch, _HealthSink, loop_of
from wblc_hil.services.util.cli import positive_seconds


def test_loop_meter_and_summary():
    m = LoopMeter(period_s=None)
    for k in range(100):
        m.sent(k)
        m.applied(k, time.monotonic() + 1e-3 * (k == 99))  # one slow command
    m.applied(500)  # never sent: not measured
    h = msgs.Health(service="plant")
    h.loop.CopyFrom(m.stats(ticks=100, misses=2, overruns=0))
    loop = loop_of(h)
    assert loop["misses"] == 2 and loop["commands"] == 100
    lat = loop["latency_us"]
    assert 0 <= lat["p50"] < 1e3 <= lat["max"] and lat["p50"] <= lat["p99"] <= lat["max"]
    assert loop_of(msgs.Health(service="plant"))["latency_us"]["p50"] is None  # no commands


def test_the_plants_last_health_ends_the_run():
    w = Watch()
    sink = _HealthSink(w)
    sink.put(msgs.Health(service="wblc", state="stopping"))
    sink.put(msgs.Health(service="plant", state="running"))
    assert not w.done.is_set()
    sink.put(msgs.Health(service="plant", state="stopping"))
    assert w.done.is_set() and set(w.health) == {"wblc", "plant"}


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
