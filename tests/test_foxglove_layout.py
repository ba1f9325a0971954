"""docs/foxglove-layout.json opens a run: every panel is placed, and every channel, message
path and frame it names is in a real recorded MCAP (a short stack run), so a renamed topic or
field fails here rather than as an empty panel in Foxglove."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.mcap_io import read_messages

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
PATH_RE = re.compile(r"^(?P<topic>[A-Za-z0-9_/-]+)\.(?P<fields>[A-Za-z0-9_.\[\]]+)$")


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, list]:
    """topic -> its decoded messages, from a 0.5 s single-process run of the stack."""
    log = tmp_path_factory.mktemp("layout") / "run.mcap"
    up = subprocess.run(
        [sys.executable, "-m", "wblc_hil.services.cli", "up", "--single-process", "--robot",
         "mercury", "--scenario", "stand", "--duration", "0.5", "--log", str(log), "--quiet"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert up.returncode == 0, up.stderr[-2000:]
    out: dict[str, list] = {}
    for rec in read_messages(log):
        out.setdefault(rec.topic, []).append(rec.message)
    return out


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _paths(layout: dict) -> list[str]:
    return [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]


def test_every_panel_is_placed_once(layout):
    placed = _leaves(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])
    kinds = {pid.split("!")[0] for pid in placed}
    assert {"3D", "Plot", "StateTransitions"} <= kinds


def test_channels_are_the_recorders(layout):
    keys = K.Keys("mercury", "wblc")
    three_d = next(c for pid, c in layout["configById"].items() if pid.startswith("3D!"))
    assert set(three_d["topics"]) == {keys.mcap_topic(K.VIZ_TF), keys.mcap_topic(K.VIZ_SCENE)}
    topics = {PATH_RE.match(p)["topic"] for p in _paths(layout)}
    assert topics == {keys.mcap_topic(t) for t in (K.JOINT_COMMAND, K.JOINT_STATE, K.PLAN)}


def _resolve(msg, fields: str):
    value = msg
    for part in fields.split("."):
        name, *index = re.split(r"[\[\]]", part)
        value = getattr(value, name)  # AttributeError: no such field
        if index and index[0]:
            value = value[int(index[0])]
    return value


def test_every_path_and_frame_is_in_a_recorded_run(layout, recorded):
    three_d = next(c for pid, c in layout["configById"].items() if pid.startswith("3D!"))
    for topic in three_d["topics"]:
        assert recorded.get(topic), f"{topic}: not in the recorded MCAP ({sorted(recorded)})"
    frames = {
        tf.child_frame_id for m in recorded[next(t for t in three_d["topics"] if "tf" in t)]
        for tf in m.transforms
    }  # fmt: skip
    assert three_d["followTf"] in frames, frames
    for value in _paths(layout):
        m = PATH_RE.match(value)
        assert m, f"not a message path: {value}"
        msgs = recorded.get(m["topic"])
        assert msgs, f"{value}: topic not in the recorded MCAP"
        v = _resolve(msgs[-1], m["fields"])
        assert isinstance(v, int | float), (value, v)
