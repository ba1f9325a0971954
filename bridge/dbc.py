"""Generate the DBC description of a CAN deployment (configs/protocol/mit_sea.dbc).

The DBC is derived from `CanConfig`, never edited by hand: a test checks that the file in
configs/protocol equals `generate_dbc(<mercury can section>)`. Signals are Motorola
(big-endian, `@0`); a DBC start bit is the MSB's position, counted byte * 8 + bit with bit 7
the MSB of a byte. Scale and offset give the firmware's linear map (bridge.protocol):
x = raw (hi - lo) / (2^bits - 1) + lo.

    python -m wblc_hil.bridge.dbc CAN_YAML OUT.dbc   # CAN_YAML: a robot YAML with a `can:` section,
                                            # or a YAML file holding the section alone
"""

from __future__ import annotations

import sys
from pathlib import Path

from wblc_hil.services.config.can import CanConfig, FieldRanges

# (name, start bit, bits, range field, unit) for each frame, as laid out in bridge.protocol.
COMMAND_SIGNALS = (
    ("P_des", 7, 16, "p", "rad"),
    ("V_des", 23, 12, "v", "rad/s"),
    ("Kp", 27, 12, "kp", "Nm/rad"),
    ("Kd", 47, 12, "kd", "Nm.s/rad"),
    ("T_ff", 51, 12, "t", "Nm"),
)
REPLY_SIGNALS = (("P", 15, 16, "p", "rad"), ("V", 31, 12, "v", "rad/s"), ("T", 35, 12, "t", "Nm"))
SEA_SIGNALS = (("Q_joint", 7, 16, "p", "rad"), ("Tau_spring", 23, 12, "t", "Nm"))


def _num(x: float) -> str:
    return repr(float(x)) if x != int(x) else str(int(x))


def _scaled(name: str, mux: str, start: int, bits: int, rng: tuple[float, float], unit: str) -> str:
    lo, hi = rng
    factor = (hi - lo) / ((1 << bits) - 1)
    m = f" {mux}" if mux else ""
    return (
        f" SG_ {name}{m} : {start}|{bits}@0+ ({factor!r},{_num(lo)}) [{_num(lo)}|{_num(hi)}] "
        f'"{unit}" Vector__XXX'
    )


def _raw(name: str, mux: str, start: int, bits: int) -> str:
    m = f" {mux}" if mux else ""
    return f' SG_ {name}{m} : {start}|{bits}@0+ (1,0) [0|{(1 << bits) - 1}] "" Vector__XXX'


def _ranges(r: FieldRanges, key: str) -> tuple[float, float]:
    return getattr(r, key)


def generate_dbc(can: CanConfig) -> str:
    """The DBC text for every frame of a deployment."""
    nodes = ["HOST"] + [b.joint for b in can.boards]
    out = ['VERSION ""', "", "", "NS_ :", "", "BS_:", "", "BU_: " + " ".join(nodes), "", ""]
    comments = []
    for b in can.boards:
        r = can.profiles[b.profile]
        out.append(f"BO_ {b.can_id} CMD_{b.joint}: 8 HOST")
        out += [_scaled(n, "", s, k, _ranges(r, f), u) for n, s, k, f, u in COMMAND_SIGNALS]
        out.append("")
        comments.append(
            f'CM_ BO_ {b.can_id} "MIT command to {b.joint} (bus {b.bus}). The payloads '
            "FF FF FF FF FF FF FF FC / FD / FE on this id are the enter-motor-mode / "
            'exit-motor-mode / set-zero frames, not commands.";'
        )
    reply_len = max(b.reply_len for b in can.boards)
    out.append(f"BO_ {can.master_id} REPLY: {reply_len} Vector__XXX")
    out.append(_raw("BoardId", "M", 7, 8))
    for b in can.boards:
        r = can.profiles[b.profile]
        mux = f"m{b.can_id}"
        out += [
            _scaled(f"{n}_{b.joint}", mux, s, k, _ranges(r, f), u)
            for n, s, k, f, u in REPLY_SIGNALS
        ]
        if b.reply_len == 8:
            out.append(f' SG_ Temp_{b.joint} {mux} : 55|8@0+ (1,-40) [-40|215] "degC" Vector__XXX')
            out.append(_raw(f"Error_{b.joint}", mux, 63, 8))
    out.append("")
    comments.append(
        f'CM_ BO_ {can.master_id} "MIT reply of every board, multiplexed by BoardId (byte 0). '
        'P and V are motor side (joint-referred), T is the applied motor torque.";'
    )
    for b in can.boards:
        if b.sea_id is None:
            continue
        r = can.profiles[b.profile]
        out.append(f"BO_ {b.sea_id} SEA_{b.joint}: 6 {b.joint}")
        out += [_scaled(n, "", s, k, _ranges(r, f), u) for n, s, k, f, u in SEA_SIGNALS]
        out += [_raw("Status", "", 27, 4), _raw("Faults", "", 39, 8), _raw("Counter", "", 47, 8)]
        out.append("")
        comments.append(
            f'CM_ BO_ {b.sea_id} "SEA extension of {b.joint}, sent after every reply: joint-side '
            "absolute encoder, spring torque k_s (q_m - q_j), status (bit 0 motor mode, bit 1 "
            "zeroed), faults (bit 0 watchdog, 1 torque saturated, 2 bad frame, 3 encoder), "
            'counter = frames answered mod 256.";'
        )
    return "\n".join(out + comments) + "\n"


def main(argv: list[str] | None = None) -> int:
    from wblc_hil.services.config import read_yaml

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    data = read_yaml(Path(argv[0]))
    can = CanConfig.model_validate(data.get("can", data))
    Path(argv[1]).write_text(generate_dbc(can))
    return 0


if __name__ == "__main__":
    sys.exit(main())
