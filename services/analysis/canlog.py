"""`wblc-hil can LOG [--json]`: what a CAN log says about the buses and the boards.

Reads any log python-can reads (candump `.log`, `.asc`, `.blf`, ...): the bridge's
`can_log`, or a candump taken on a real robot. Frames are told apart by the robot's CAN
section (`--robot`, `--can FILE`): board ids are unique across buses, so a frame's id (and a
reply's first byte) names its board whatever channel it was logged on.

- Per bus: frames sent and received, bits on the wire (bridge.busload.frame_bits: the
  worst-case stuffed length, so load is an upper bound), bit/s over the log's span and % of
  the bus's bitrate, and the busiest `--window` (default 100 ms). A frame's bus is its
  channel: the bus's name (candump) or its index in the CAN config (ASC, BLF;
  bridge.framelog); another channel is listed as it is, without a bitrate.
- Per board: command -> reply round trip (a frame on the board's command id to the next
  reply naming the board), p50 / p99 / max in us; commands that got no reply before the
  next one (`unanswered`) and replies with no command (`unsolicited`).
- Fault bits seen in the SEA frames and 8-byte replies, frames per board and bit.
- Frames that no board explains (unknown ids, by bus), malformed frames by reason.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from wblc_hil.bridge.busload import frame_bits
from wblc_hil.bridge.framelog import bus_of_channel
from wblc_hil.bridge.protocol import Fault, FrameError, decode_reply, decode_sea
from wblc_hil.services.config.can import CanConfig

WINDOW_S = 0.1
PROGRESS_FRAMES = 500_000  # a progress line on stderr every this many frames


@dataclass
class _Bus:
    bitrate: int | None
    frames: int = 0
    tx: int = 0
    rx: int = 0
    bits: int = 0
    error_frames: int = 0
    windows: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    unknown: dict[str, int] = field(default_factory=lambda: defaultdict(int))


@dataclass
class _Board:
    bus: str
    commands: int = 0
    replies: int = 0
    sea: int = 0
    unanswered: int = 0
    unsolicited: int = 0
    misplaced: int = 0  # frames of this board logged on another configured bus
    pending: float | None = None
    rtt: list[float] = field(default_factory=list)
    faults: dict[str, int] = field(default_factory=lambda: defaultdict(int))


def _pct(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"p50": None, "p99": None, "max": None}
    a = 1e6 * np.asarray(x)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def _fault_names(bits: int) -> list[str]:
    return [f.name for f in Fault if bits & f and f.name]


def summarize(
    frames: Iterable[can.Message],
    can_cfg: CanConfig,
    window_s: float = WINDOW_S,
    progress=None,
) -> dict[str, Any]:
    """The summary (see the module doc) of `frames` in log order."""
    if not window_s > 0:
        raise ValueError(f"window must be > 0 s, got {window_s}")
    names = [b.name for b in can_cfg.buses]
    buses: dict[str, _Bus] = {b.name: _Bus(b.bitrate) for b in can_cfg.buses}
    boards = {b.joint: _Board(b.bus) for b in can_cfg.boards}
    by_cmd = {b.can_id: b for b in can_cfg.boards}
    by_sea = {b.sea_id: b for b in can_cfg.boards if b.sea_id is not None}
    malformed: dict[str, int] = defaultdict(int)
    t_first = t_last = None
    n = 0
    for msg in frames:
        n += 1
        if progress is not None and n % PROGRESS_FRAMES == 0:
            progress(n)
        t = float(msg.timestamp)
        t_first = t if t_first is None else t_first
        t_last = t
        bus_name = bus_of_channel(msg.channel, names)
        key = bus_name if bus_name is not None else f"channel {msg.channel}"
        bus = buses.get(key)
        if bus is None:
            bus = buses[key] = _Bus(None)
        bus.frames += 1
        if msg.is_rx:
            bus.rx += 1
        else:
            bus.tx += 1
        if msg.is_error_frame:
            bus.error_frames += 1
            continue
        data = bytes(msg.data) if not msg.is_remote_frame else b""
        bits = frame_bits(min(len(data), 8), msg.is_extended_id)
        bus.bits += bits
        bus.windows[math.floor((t - t_first) / window_s)] += bits
        arb = msg.arbitration_id
        idname = f"{arb:#010x}" if msg.is_extended_id else f"{arb:#05x}"
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
            bus.unknown[idname] += 1
            continue
        cfg_board = None
        try:
            if arb == can_cfg.master_id:
                if len(data) not in (6, 8):
                    raise FrameError("length", "reply length")
                cfg_board = by_cmd.get(data[0])
                if cfg_board is None:
                    bus.unknown[f"reply from board {data[0]}"] += 1
                    continue
                st = boards[cfg_board.joint]
                st.replies += 1
                rep = decode_reply(data, can_cfg.profiles[cfg_board.profile], len(data))
                if st.pending is not None:
                    st.rtt.append(t - st.pending)
                    st.pending = None
                else:
                    st.unsolicited += 1
                for name in _fault_names(rep.error or 0):
                    st.faults[name] += 1
            elif arb in by_cmd:
                cfg_board = by_cmd[arb]
                st = boards[cfg_board.joint]
                st.commands += 1
                if st.pending is not None:
                    st.unanswered += 1
                st.pending = t
            elif arb in by_sea:
                cfg_board = by_sea[arb]
                st = boards[cfg_board.joint]
                st.sea += 1
                sea = decode_sea(data, can_cfg.profiles[cfg_board.profile])
                for name in _fault_names(sea.faults):
                    st.faults[name] += 1
            else:
                bus.unknown[idname] += 1
        except FrameError as e:
            malformed[e.reason] += 1
        if cfg_board is not None and bus_name is not None and bus_name != cfg_board.bus:
            boards[cfg_board.joint].misplaced += 1
    span = (t_last - t_first) if n else 0.0
    out_buses = {}
    for name, b in buses.items():
        bps = b.bits / span if span > 0 else None
        peak = max(b.windows.values()) / window_s if b.windows and span > window_s else bps
        out_buses[name] = {
            "bitrate": b.bitrate,
            "frames": b.frames,
            "tx": b.tx,
            "rx": b.rx,
            "error_frames": b.error_frames,
            "bits": b.bits,
            "bits_per_s": bps,
            "load_pct": 100 * bps / b.bitrate if bps is not None and b.bitrate else None,
            "peak_bits_per_s": peak,
            "peak_load_pct": 100 * peak / b.bitrate if peak is not None and b.bitrate else None,
            "unknown_ids": dict(sorted(b.unknown.items())),
        }
    out_boards = {}
    for joint, st in boards.items():
        out_boards[joint] = {
            "bus": st.bus,
            "commands": st.commands,
            "replies": st.replies,
            "sea_frames": st.sea,
            "rtt_us": _pct(st.rtt),
            "unanswered": st.unanswered,
            "unsolicited": st.unsolicited,
            "awaiting_at_end": st.pending is not None,
            "misplaced": st.misplaced,
            "faults": dict(sorted(st.faults.items())),
        }
    return {
        "frames": n,
        "t_first": t_first,
        "span_s": span,
        "window_s": window_s,
        "buses": out_buses,
        "boards": out_boards,
        "faults_seen": sorted({f for b in out_boards.values() for f in b["faults"]}),
        "unknown_ids": sum(sum(b["unknown_ids"].values()) for b in out_buses.values()),
        "malformed": dict(malformed),
    }


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def format_summary(s: dict[str, Any], log: str) -> str:
    """The summary as text tables."""
    lines = [f"{log}: {s['frames']} frames over {s['span_s']:.3f} s"]
    lines.append(
        f"{'bus':<10} {'frames':>8} {'tx':>8} {'rx':>8} {'kbit/s':>9} {'load %':>7} "
        f"{'peak %':>7}  (worst-case stuffing; peak over {1e3 * s['window_s']:g} ms)"
    )
    for name, b in s["buses"].items():
        kbps = None if b["bits_per_s"] is None else b["bits_per_s"] / 1e3
        lines.append(
            f"{name:<10} {b['frames']:>8} {b['tx']:>8} {b['rx']:>8} {_num(kbps, '9.1f'):>9} "
            f"{_num(b['load_pct'], '7.2f'):>7} {_num(b['peak_load_pct'], '7.2f'):>7}"
        )
    lines.append(
        f"{'board':<14} {'bus':<6} {'commands':>8} {'rtt p50':>8} {'p99':>8} {'max us':>8} "
        f"{'unanswered':>10}"
    )
    for joint, b in s["boards"].items():
        r = b["rtt_us"]
        lines.append(
            f"{joint:<14} {b['bus']:<6} {b['commands']:>8} {_num(r['p50'], '8.0f'):>8} "
            f"{_num(r['p99'], '8.0f'):>8} {_num(r['max'], '8.0f'):>8} {b['unanswered']:>10}"
        )
    faults = [
        f"{j}: " + ", ".join(f"{k} x{v}" for k, v in b["faults"].items())
        for j, b in s["boards"].items()
        if b["faults"]
    ]
    lines.append("faults: " + ("; ".join(faults) if faults else "none"))
    unknown = [
        f"{n}: " + ", ".join(f"{k} x{v}" for k, v in b["unknown_ids"].items())
        for n, b in s["buses"].items()
        if b["unknown_ids"]
    ]
    lines.append("unknown ids: " + ("; ".join(unknown) if unknown else "none"))
    if s["malformed"]:
        lines.append("malformed: " + ", ".join(f"{k} x{v}" for k, v in s["malformed"].items()))
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="CAN log (.log candump, .asc, .blf, ...)")
    p.add_argument("--robot", default="mercury", help="robot name or YAML (its CAN section)")
    p.add_argument("--can", default=None, help="CAN section file (default: the robot's)")
    p.add_argument("--window", type=float, default=WINDOW_S, help="peak-load window, s")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def run(args: argparse.Namespace) -> int:
    from wblc_hil.bridge.config import can_config_for
    from wblc_hil.services.config import load_robot

    log = Path(args.log)
    if not log.is_file():
        print(f"wblc-hil can: no such file: {log}", file=sys.stderr)
        return 2
    if not args.window > 0:
        print(f"wblc-hil can: --window must be > 0 s, got {args.window}", file=sys.stderr)
        return 2
    robot = load_robot(args.robot)
    can_cfg = can_config_for(robot, args.can)

    def progress(n: int) -> None:
        if not args.quiet:
            print(f"can: {n / 1e6:.1f} M frames read", file=sys.stderr, flush=True)

    try:
        s = summarize(can.LogReader(str(log)), can_cfg, args.window, progress)
    except (ValueError, OSError, IndexError) as e:
        print(f"wblc-hil can: cannot read {log} as a CAN log: {e}", file=sys.stderr)
        return 2
    if s["frames"] == 0:
        print(f"wblc-hil can: no frames in {log}", file=sys.stderr)
        return 2
    print(json.dumps(s, indent=2) if args.json else format_summary(s, str(log)))
    return 0
