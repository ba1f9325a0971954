"""The bridge's CAN log: every frame it sends and receives, in a standard format.

The format follows the file's suffix (python-can writers, readable by `can.LogReader`,
`python -m can.player`, `python -m can.logconvert` and the vendors' tools):

- `.log`: candump (`(time) can0 001#7FFF... T`): the channel is the bus's name from the CAN
  config, and each line ends in `T` (sent by the bridge) or `R` (received);
- `.asc`: Vector ASCII, `Tx` / `Rx`; `.blf`: Vector binary logging format, the TX flag.
  Both number channels: bus i of the CAN config (0-based, in config order) is written as
  channel i + 1, which python-can reads back as channel i.

`bus_of_channel` maps a frame read back to its bus, for either numbering.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import can

FORMATS = {".log": "candump", ".asc": "Vector ASC", ".blf": "Vector BLF"}


class CanLogError(ValueError):
    """The CAN log cannot be written there (suffix, directory); the message says why."""


def check_log_path(path: str | Path) -> Path:
    """The path, or CanLogError naming what is wrong with it."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        known = ", ".join(f"{s} ({n})" for s, n in FORMATS.items())
        raise CanLogError(f"CAN log {p}: unknown format '{p.suffix}'; use {known}")
    if not p.parent.is_dir():
        raise CanLogError(f"CAN log {p}: directory {p.parent} does not exist")
    if p.is_dir():
        raise CanLogError(f"CAN log {p} is a directory")
    return p


def log_channels(bus_names: Sequence[str], suffix: str) -> dict[str, str | int]:
    """The channel each bus is logged as: its name in candump, its index in ASC and BLF."""
    if suffix.lower() == ".log":
        return {n: n for n in bus_names}
    return {n: i for i, n in enumerate(bus_names)}


def bus_of_channel(channel: object, bus_names: Sequence[str]) -> str | None:
    """The bus a logged frame was on (None if the channel names none of `bus_names`)."""
    if isinstance(channel, str) and channel in bus_names:
        return channel
    if isinstance(channel, int) and 0 <= channel < len(bus_names):
        return bus_names[channel]
    return None


class FrameLog:
    """Writes every frame with its direction and its bus's channel (see the module doc)."""

    def __init__(self, path: str | Path, bus_names: Sequence[str]):
        self.path = check_log_path(path)
        self._channel = log_channels(bus_names, self.path.suffix)
        self._writer = can.Logger(str(self.path))
        self.frames = 0

    def write(self, bus: str, msg: can.Message, rx: bool) -> None:
        msg.channel = self._channel[bus]
        msg.is_rx = rx
        self._writer(msg)
        self.frames += 1

    def close(self) -> None:
        self._writer.stop()
