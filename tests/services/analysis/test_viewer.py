"""The live viewer: a clear one-line reason where no window can open, and GroundTruth (and
the Plan's phase) mirrored into the viewer's model by its own thread (a stand-in window)."""

from __future__ import annotations

import contextlib
import threading
import time

import mujoco
import numpy as np
import pytest

from wblc_hil.services import msgs
from wblc_hil.services.analysis.viewer import (
    LiveViewer,
    ViewerUnavailable,
    open_live_viewer,
    viewer_unavailable,
)
from wblc_hil.services.config import load_robot


class FakeHandle:
    """What LiveViewer uses of mujoco.viewer.Handle; records every sync. As the real one,
    `sync` and `set_texts` take the (non-reentrant) viewer lock themselves: called while
    holding `lock()` they would hang the real viewer, here they raise."""

    def __init__(self, model, data):
        self.model, self.data = model, data
        self.cam = mujoco.MjvCamera()
        self.synced: list[np.ndarray] = []
        self.texts = None
        self.open = True
        self._lock = threading.Lock()
        self.deadlocks = 0

    @contextlib.contextmanager
    def lock(self):
        with self._lock:
            yield

    @contextlib.contextmanager
    def _locked(self):
        if not self._lock.acquire(timeout=0.5):
            self.deadlocks += 1
            raise RuntimeError("viewer lock already held: the real viewer would hang")
        try:
            yield
        finally:
            self._lock.release()

    def is_running(self) -> bool:
        return self.open

    def sync(self) -> None:
        with self._locked():
            self.synced.append(self.data.qpos.copy())

    def set_texts(self, texts) -> None:
        with self._locked():
            self.texts = texts

    def close(self) -> None:
        self.open = False


class Sub:
    """A transport subscription's consumer side: take() the newest, drain() every one."""

    def __init__(self, msgs_: list):
        self.msgs = list(msgs_)

    def take(self):
        m, self.msgs = (self.msgs[-1] if self.msgs else None), []
        return m

    def drain(self):
        m, self.msgs = self.msgs, []
        yield from m


def test_no_display_is_a_one_line_reason(monkeypatch):
    reason = viewer_unavailable({})
    assert reason is not None and "no display" in reason and "--video" in reason
    assert "\n" not in reason
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerUnavailable, match="no display"):
        open_live_viewer(load_robot("mercury"))


def _truth(cfg, t: float, x: float) -> msgs.GroundTruth:
    gt = msgs.GroundTruth(q=[0.1 * (i + 1) for i in range(len(cfg.joint_names))])
    gt.header.stamp_ns = round(t * 1e9)
    gt.base_position.x, gt.base_position.z = x, 0.9
    gt.base_orientation.w = 1.0
    return gt


def test_ground_truth_is_mirrored_newest_first():
    cfg = load_robot("mercury")
    handles: list[FakeHandle] = []

    def launch(model, data, **kw):
        handles.append(FakeHandle(model, data))
        return handles[-1]

    view = LiveViewer(cfg, launch=launch, rate_hz=200.0)
    try:
        h = handles[0]
        plan = msgs.Plan(phase=msgs.Phase.PHASE_SWING, swing_side=msgs.Side.SIDE_LEFT)
        view.pull(Sub([_truth(cfg, 1.0, 0.3)]), Sub([plan]))  # as from the transport
        view.put(_truth(cfg, 0.5, 9.9))  # older: ignored
        end = time.monotonic() + 5.0
        while not h.synced and time.monotonic() < end:
            time.sleep(0.01)
        assert h.synced, f"nothing shown (lock held around sync: {h.deadlocks})"
        assert h.cam.type == mujoco.mjtCamera.mjCAMERA_TRACKING
        assert h.cam.trackbodyid == mujoco.mj_name2id(
            view.model, mujoco.mjtObj.mjOBJ_BODY, cfg.body.base.name
        )
        time.sleep(0.05)  # nothing new: nothing more is shown
        assert len(h.synced) == view.frames == 1
        qpos = h.synced[0]
        assert qpos[:3].tolist() == [0.3, 0.0, 0.9] and qpos[3:7].tolist() == [1, 0, 0, 0]
        adr = view.poser._link
        assert np.allclose(qpos[adr], [0.1 * (i + 1) for i in range(len(cfg.joint_names))])
        assert h.texts == (None, None, "t = 1.000 s", "phase: swing (left leg)")
        h.open = False  # the user closed the window: the mirroring ends
        view._thread.join(2.0)
        assert not view._thread.is_alive() and not view.running
    finally:
        view.close()


def test_pull_from_the_in_process_transport():
    """The launcher's side of the hook with the real transport: a GroundTruth and a Plan
    published on a LocalBus reach the viewer through pull() of its subscriptions."""
    from wblc_hil.services.config.deployment import load_deployment
    from wblc_hil.services.runtime import keys as K
    from wblc_hil.services.runtime.transport import LocalBus, LocalHub

    cfg = load_robot("mercury")
    dep = load_deployment(None)
    hub = LocalHub()
    keys = K.Keys("mercury", dep.prefix)
    plant, launcher = LocalBus(hub, dep, keys, "plant"), LocalBus(hub, dep, keys, "launcher")
    truth = launcher.subscribe(K.GROUND_TRUTH, latest=True)
    plans = launcher.subscribe(K.PLAN, depth=8)
    handles: list[FakeHandle] = []
    view = LiveViewer(
        cfg, launch=lambda m, d, **kw: handles.append(FakeHandle(m, d)) or handles[-1]
    )
    try:
        plant.publisher(K.PLAN).publish(msgs.Plan(phase=msgs.Phase.PHASE_DOUBLE_STANCE), 10**9)
        pub = plant.publisher(K.GROUND_TRUTH)
        for k in range(1, 4):
            pub.publish(_truth(cfg, 1.0, 0.1 * k), 10**9 + k * 666_667)
        view.pull(truth, plans)
        end = time.monotonic() + 5.0
        while not handles[0].synced and time.monotonic() < end:
            time.sleep(0.01)
        assert handles[0].synced and handles[0].synced[-1][0] == pytest.approx(0.3)
        assert handles[0].texts[3] == "phase: double stance"
    finally:
        view.close()
        plant.close()
        launcher.close()
