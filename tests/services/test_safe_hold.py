"""Issue 5 item 7: with no estimator (or no planner) the wblc holds a safe posture, never
crashes, and every command it sends says so."""

from __future__ import annotations

import pytest

from services import msgs
from services.config.deployment import load_deployment
from services.launcher import resolve
from services.runtime import run_in_process

STACK = ("plant", "bridge", "estimator", "planner", "wblc")


@pytest.mark.parametrize("missing", ["estimator", "planner"])
def test_wblc_holds_when_a_peer_is_missing(missing: str) -> None:
    names = [n for n in STACK if n != missing]
    services = run_in_process(
        [resolve(n) for n in names],
        robot_name="mercury",
        deployment=load_deployment(None),
        options={"scenario": "step-in-place", "duration": 0.1, "robot_path": "mercury"},
    )
    by = {s.ctx.name: s for s in services}
    wblc, plant = by["wblc"], by["plant"]
    assert plant.k == 150  # the plant ran the whole 0.1 s
    assert wblc.errors == 0
    reason = "no estimate" if missing == "estimator" else "no plan"
    # it kept commanding, every command a hold (in one process the bounded waits of the plant
    # and of the wblc expire in the same quiescent round, so about every other tick is held
    # and the other one is a plant miss)
    assert sum(wblc.holds.values()) >= 50 and wblc.holds[reason] > 0, dict(wblc.holds)
    assert wblc.last_tick >= 140
    assert set(wblc.sent) == {msgs.CommandMode.COMMAND_SAFE_HOLD}, dict(wblc.sent)
