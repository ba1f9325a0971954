"""MIT-mode codec: round trip, one-LSB quantisation, and an independent decode of the DBC.

cantools reads configs/protocol/mit_sea.dbc and knows nothing of bridge.protocol, so it is an
independent reference for the bit layout (big-endian, 16/12/12/12/12) and the linear maps.
"""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from wblc_hil.bridge import protocol as P
from wblc_hil.bridge.dbc import generate_dbc
from wblc_hil.services.config import CONFIG_DIR

N = 10_000
DBC_PATH = CONFIG_DIR / "protocol" / "mit_sea.dbc"


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(DBC_PATH)


def test_dbc_file_is_generated_from_the_config(mercury_can):
    assert DBC_PATH.read_text() == generate_dbc(mercury_can), (
        "configs/protocol/mit_sea.dbc is out of date: "
        "python -m wblc_hil.bridge.dbc configs/protocol/mercury_can.yaml "
        "configs/protocol/mit_sea.dbc"
    )


def _uniform(rng, r, n):
    return rng.uniform(r[0], r[1], n)


def test_hand_packed_command():
    """Bits by hand: p raw 0x1234, v 0xABC, kp 0x123, kd 0x456, t 0x789 over [0, 2^bits-1]
    ranges (so raw == value) pack as 12 34 AB C1 23 45 67 89."""
    from wblc_hil.services.config.can import FieldRanges

    r = FieldRanges(p=(0, 65535), v=(0, 4095), kp=(0, 4095), kd=(0, 4095), t=(0, 4095))
    data = P.encode_command(P.Command(0x1234, 0xABC, 0x123, 0x456, 0x789), r)
    assert data == bytes.fromhex("1234abc123456789")
    assert P.decode_command(data, r) == P.Command(0x1234, 0xABC, 0x123, 0x456, 0x789)
    reply = P.encode_reply(7, 0x1234, 0xABC, 0x789, r)
    assert reply == bytes.fromhex("071234abc789")
    sea = P.encode_sea(0x1234, 0xABC, 0x3, 0x0F, 200, r)
    assert sea == bytes.fromhex("1234abc30fc8")


def test_command_round_trip_and_cantools(mercury_can, db):
    rng = np.random.default_rng(1)
    for b in mercury_can.boards:
        r = mercury_can.profiles[b.profile]
        msg = db.get_message_by_frame_id(b.can_id)
        cols = {k: _uniform(rng, getattr(r, k), N // 6 + 1) for k in ("p", "v", "kp", "kd", "t")}
        step = {k: P.lsb(*getattr(r, k), 16 if k == "p" else 12) for k in cols}
        names = {"p": "P_des", "v": "V_des", "kp": "Kp", "kd": "Kd", "t": "T_ff"}
        for i in range(N // 6 + 1):
            x = {k: float(cols[k][i]) for k in cols}
            data = P.encode_command(P.Command(**x), r)
            y = P.decode_command(data, r)
            ref = msg.decode(data)
            for k in cols:
                err = x[k] - getattr(y, k)
                # truncation: the decoded value is at most one LSB below the input, never above
                assert -1e-9 * step[k] <= err < step[k] * (1 + 1e-9), (k, x[k], getattr(y, k))
                assert ref[names[k]] == pytest.approx(getattr(y, k), abs=1e-9 * step[k])
            # cantools rounds where the firmware truncates: its raw value is ours or one higher
            raw_ours = P.command_raw(data)
            raw_ct = P.command_raw(msg.encode({names[k]: x[k] for k in cols}))
            assert all(0 <= c - o <= 1 for c, o in zip(raw_ct, raw_ours, strict=True))
            # and encoding our decoded (grid) values reproduces our frame exactly
            assert msg.encode({names[k]: getattr(y, k) for k in cols}) == data


def test_reply_and_sea_round_trip_and_cantools(mercury_can, db):
    rng = np.random.default_rng(2)
    reply_msg = db.get_message_by_frame_id(mercury_can.master_id)
    for b in mercury_can.boards:
        r = mercury_can.profiles[b.profile]
        sea_msg = db.get_message_by_frame_id(b.sea_id)
        lp, lv, lt = P.lsb(*r.p, 16), P.lsb(*r.v, 12), P.lsb(*r.t, 12)
        for _ in range(N // 6 + 1):
            p, v, t = (float(rng.uniform(*x)) for x in (r.p, r.v, r.t))
            data = P.encode_reply(b.can_id, p, v, t, r)
            y = P.decode_reply(data, r)
            assert y.board_id == b.can_id
            for a, bq, q in ((p, y.p, lp), (v, y.v, lv), (t, y.t, lt)):
                assert 0 <= a - bq + 1e-12 < q * (1 + 1e-9)
            ref = reply_msg.decode(data)
            assert ref["BoardId"] == b.can_id
            j = b.joint
            assert ref[f"P_{j}"] == pytest.approx(y.p, abs=1e-9)
            assert ref[f"V_{j}"] == pytest.approx(y.v, abs=1e-9)
            assert ref[f"T_{j}"] == pytest.approx(y.t, abs=1e-9)
            q, ts = float(rng.uniform(*r.p)), float(rng.uniform(*r.t))
            st, fl, cnt = (
                int(rng.integers(0, 4)),
                int(rng.integers(0, 16)),
                int(rng.integers(0, 256)),
            )
            sdata = P.encode_sea(q, ts, st, fl, cnt, r)
            s = P.decode_sea(sdata, r)
            assert (s.status, s.faults, s.counter) == (st, fl, cnt)
            assert 0 <= q - s.q_joint + 1e-12 < lp * (1 + 1e-9)
            assert 0 <= ts - s.tau_spring + 1e-12 < lt * (1 + 1e-9)
            sref = sea_msg.decode(sdata)
            assert sref["Q_joint"] == pytest.approx(s.q_joint, abs=1e-9)
            assert sref["Tau_spring"] == pytest.approx(s.tau_spring, abs=1e-9)
            assert (sref["Status"], sref["Faults"], sref["Counter"]) == (st, fl, cnt)


def test_range_ends_and_mode_frames(mercury_can):
    r = mercury_can.profiles["knee"]
    lo = P.encode_command(P.Command(r.p[0], r.v[0], r.kp[0], r.kd[0], r.t[0]), r)
    assert lo == bytes(8)
    top = P.encode_command(P.Command(r.p[1], r.v[1], r.kp[1], r.kd[1], r.t[1]), r)
    assert top == b"\xff" * 8  # all-max is a legal command (FF is no mode byte)
    for m in P.Mode:
        f = P.mode_frame(m)
        assert f == b"\xff" * 7 + bytes((int(m),)) and P.decode_mode(f) is m
        # a command whose fields would spell a mode frame is refused, never sent
        t = P.uint_to_float(int(m) | 0xF00, *r.t, 12) + 0.25 * P.lsb(*r.t, 12)
        with pytest.raises(P.FrameError) as e:
            P.encode_command(P.Command(r.p[1], r.v[1], r.kp[1], r.kd[1], t), r)
        assert e.value.reason == "range"
    assert P.decode_mode(bytes(8)) is None


def test_bad_values_are_refused(mercury_can):
    r = mercury_can.profiles["hip"]
    good = dict(p=0.0, v=0.0, kp=10.0, kd=1.0, t=0.0)
    for k, bad, reason in (
        ("p", float("nan"), "nan"),
        ("v", float("inf"), "nan"),
        ("kp", -1.0, "range"),
        ("kd", r.kd[1] * 1.01, "range"),
        ("t", r.t[0] - 1.0, "range"),
    ):
        with pytest.raises(P.FrameError) as e:
            P.encode_command(P.Command(**{**good, k: bad}), r)
        assert e.value.reason == reason
    with pytest.raises(P.FrameError) as e:
        P.decode_command(bytes(7), r)
    assert e.value.reason == "length"
    with pytest.raises(P.FrameError) as e:
        P.decode_sea(bytes.fromhex("0000000c0000"), r)  # status bit 2 is reserved
    assert e.value.reason == "reserved"
