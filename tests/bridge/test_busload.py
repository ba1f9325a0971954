"""Bus load against hand arithmetic.

Worst-case classic CAN frame, 11-bit id, n data bytes: 47 + 8n bits plus
floor((34 + 8n - 1) / 4) stuff bits.
    8 bytes: 47 + 64 = 111, stuff floor(97 / 4) = 24 -> 135 bit
    6 bytes: 47 + 48 = 95,  stuff floor(81 / 4) = 20 -> 115 bit
    0 bytes: 47,            stuff floor(33 / 4) = 8  -> 55 bit
Per Mercury joint and tick: command 135 + reply 115 + SEA frame 115 = 365 bit.
    one 1 Mbit/s bus, 6 joints, 1.5 kHz: 6 * 365 * 1500 = 3 285 000 bit/s -> 328.5 %  refused
    one bus per leg, 3 joints, 1.5 kHz:  3 * 365 * 1500 = 1 642 500 bit/s -> 164.25 % refused
    one bus per leg fits up to 0.8e6 / 1095 = 730.6 Hz:
        730 Hz: 3 * 365 * 730 = 799 350 -> 79.94 % accepted; 731 Hz: 800 445 -> 80.04 % refused
    two joints per bus, 1.5 kHz:         2 * 365 * 1500 = 1 095 000 bit/s -> 109.5 %  refused
    one bus per joint, 1.5 kHz:              365 * 1500 =   547 500 bit/s -> 54.75 %  accepted
Plain MIT boards (no SEA frame), 250 bit per joint and tick:
    one bus, 6 joints, 1.5 kHz: 6 * 250 * 1500 = 2 250 000 -> 225 %  refused
    one bus per leg, 1.5 kHz:   3 * 250 * 1500 = 1 125 000 -> 112.5 % refused
    one bus per leg, 1 kHz:     3 * 250 * 1000 =   750 000 -> 75 %   accepted
"""

from __future__ import annotations

import pytest

from tests.bridge.conftest import with_buses
from wblc_hil.bridge.busload import BusLoadError, bus_loads, check_bus_load, frame_bits

RIGHT = ["right_abduct", "right_hip", "right_knee"]
LEFT = ["left_abduct", "left_hip", "left_knee"]


def _bus(name):
    return {"name": name, "interface": "virtual", "channel": name, "bitrate": 1_000_000}


def _one_bus(can):
    return with_buses(can, [_bus("can0")], {j: "can0" for j in RIGHT + LEFT})


def _per_leg(can):
    assign = {**{j: "right" for j in RIGHT}, **{j: "left" for j in LEFT}}
    return with_buses(can, [_bus("right"), _bus("left")], assign)


def _plain_mit(can):
    data = can.model_dump()
    for b in data["boards"]:
        b["sea_id"] = None
    return type(can).model_validate(data)


def test_frame_bits_by_hand():
    assert frame_bits(8) == 135 and frame_bits(6) == 115 and frame_bits(0) == 55
    # 29-bit id, 8 bytes: 67 + 64 = 131, stuff floor((54 + 64 - 1) / 4) = 29 -> 160
    assert frame_bits(8, extended_id=True) == 160


def test_mercury_on_one_bus_is_refused(mercury_can):
    can = _one_bus(mercury_can)
    (load,) = bus_loads(can, 1500.0)
    assert load.bits_per_tick == 6 * 365
    assert load.load == pytest.approx(3.285)
    with pytest.raises(BusLoadError) as e:
        check_bus_load(can, 1500.0)
    msg = str(e.value)
    assert "can0" in msg and "328.50 %" in msg and "limit 80 %" in msg
    # 0.8 * 1e6 / 1500 = 533 bit per tick fits one 365-bit joint; 0.8e6 / 2190 = 365 Hz
    assert "at most 1 of its 6 boards" in msg and "<= 365 Hz" in msg
    with pytest.raises(BusLoadError, match=r"225\.00 %"):
        check_bus_load(_plain_mit(can), 1500.0)


def test_one_bus_per_leg(mercury_can):
    can = _per_leg(mercury_can)
    loads = {b.bus: b.load for b in bus_loads(can, 1500.0)}
    assert loads == pytest.approx({"right": 1.6425, "left": 1.6425})
    with pytest.raises(BusLoadError) as e:
        check_bus_load(can, 1500.0)
    assert "'right'" in str(e.value) and "'left'" in str(e.value)
    assert "at most 1 of its 3 boards" in str(e.value) and "<= 730 Hz" in str(e.value)
    ok = check_bus_load(can, 730.0)  # SEA boards, one bus per leg, at the rate the message names
    assert [b.load for b in ok] == pytest.approx([0.79935, 0.79935])
    with pytest.raises(BusLoadError, match=r"80\.04 %"):
        check_bus_load(can, 731.0)
    plain = _plain_mit(can)
    with pytest.raises(BusLoadError, match=r"112\.50 %"):
        check_bus_load(plain, 1500.0)
    ok = check_bus_load(plain, 1000.0)  # DRACO's rate: 75 % per leg bus
    assert [b.load for b in ok] == pytest.approx([0.75, 0.75])


def test_mercury_deployment_is_accepted(mercury_can, mercury):
    loads = check_bus_load(mercury_can, mercury.wbc.rate_hz)
    assert len(loads) == 6
    assert [b.load for b in loads] == pytest.approx([0.5475] * 6)
    with pytest.raises(BusLoadError):  # a stricter limit refuses it
        check_bus_load(mercury_can, mercury.wbc.rate_hz, limit=0.5)


def test_draco_shares_buses_two_joints_each_at_1khz():
    """configs/protocol/draco_can.yaml: 10 boards, 2 per bus, 73 % at DRACO's 1 kHz."""
    from wblc_hil.bridge.config import can_config_for
    from wblc_hil.services.config import load_robot

    cfg = load_robot("draco")
    can = can_config_for(cfg)
    assert sorted(b.joint for b in can.boards) == sorted(cfg.joint_names)
    loads = check_bus_load(can, cfg.wbc.rate_hz)
    assert len(loads) == 5
    assert all(abs(b.load - 0.73) < 1e-9 for b in loads)
