"""Live view: the plant's GroundTruth mirrored into MuJoCo's passive viewer, where a display
exists.

    reason = viewer_unavailable()          # None, or one line: why no window can open here
    view = open_live_viewer(robot_cfg)     # LiveViewer; ViewerUnavailable(reason) otherwise
    truth = bus.subscribe(K.GROUND_TRUTH, latest=True)
    plans = bus.subscribe(K.PLAN, depth=64)  # optional: the walking phase in the corner
    while ...:                             # the loop that owns the subscriptions
        view.pull(truth, plans)            # = put() of what arrived: newest truth, every plan
    view.close()

`put()` / `pull()` never block and do no MuJoCo work: they keep the newest GroundTruth and
the latest Plan's phase. A thread of the viewer's own poses the model
(services.analysis.video.Poser: base pose and joint q; passive ankles drawn with the sole
level) at up to `rate_hz` of wall time, and the camera tracks the base. Closing the window
ends the mirroring, never the stack.

`python -m wblc_hil.services.analysis.viewer RUN.mcap [--speed 1]` replays a recorded run's
ground truth into the same window.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco

from wblc_hil.services.analysis.video import Poser, color_robot, phase_text, scene_xml
from wblc_hil.services.config import RobotConfig


class ViewerUnavailable(RuntimeError):
    """No window can open here; the message is the one-line reason."""


def viewer_unavailable(env: dict[str, str] | None = None) -> str | None:
    """Why MuJoCo's viewer cannot open a window here (one line), or None if it can."""
    env = os.environ if env is None else env
    hint = "; without a display use `wblc-hil review RUN.mcap --video out.mp4`"
    if not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
        return "no display (DISPLAY and WAYLAND_DISPLAY are not set)" + hint
    try:
        import glfw
    except Exception as e:  # the wheel ships glfw; a broken install says why
        return f"no GLFW: {type(e).__name__}: {e}"
    with _quiet_glfw(glfw):
        ok = glfw.init()
        if ok:
            glfw.terminate()
    if not ok:
        return f"cannot open the display {env.get('DISPLAY') or env.get('WAYLAND_DISPLAY')}" + hint
    return None


@contextlib.contextmanager
def _quiet_glfw(glfw):
    """GLFW reports a failed init as a warning; the caller turns it into a reason."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


class LiveViewer:
    """Mirrors the newest GroundTruth (and Plan phase) into a passive viewer window."""

    def __init__(
        self,
        cfg: RobotConfig,
        launch: Callable[..., Any] | None = None,
        rate_hz: float = 60.0,
    ):
        self.cfg = cfg
        self.model = mujoco.MjModel.from_xml_string(scene_xml(cfg, 640, 480))
        color_robot(cfg, self.model)
        self.data = mujoco.MjData(self.model)
        self.poser = Poser(cfg, self.model)
        self.period = 1.0 / rate_hz
        self.frames = 0  # poses shown
        self._lock = threading.Lock()
        self._truth: Any = None
        self._fresh = False
        self._phase = "no plan yet"
        self._plan_ns = -1
        self._stop = threading.Event()
        if launch is None:
            from mujoco import viewer

            launch = viewer.launch_passive
        self._base = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, cfg.body.base.name)
        self._camera_set = False
        self.handle = launch(self.model, self.data, show_left_ui=False, show_right_ui=False)
        self._thread = threading.Thread(target=self._run, name="live-viewer", daemon=True)
        self._thread.start()

    # --- input -----------------------------------------------------------------------
    def put(self, msg: Any) -> None:
        """A GroundTruth (kept if it is the newest) or a Plan (its phase shown)."""
        name = msg.DESCRIPTOR.full_name
        with self._lock:
            if name == "wblc_hil.GroundTruth":
                if self._truth is None or msg.header.stamp_ns >= self._truth.header.stamp_ns:
                    self._truth, self._fresh = msg, True
            elif name == "wblc_hil.Plan" and msg.header.stamp_ns >= self._plan_ns:
                self._phase, self._plan_ns = phase_text(msg), msg.header.stamp_ns

    def pull(self, truth: Any, plans: Any = None) -> None:
        """put() what arrived on transport subscriptions (`take()` / `drain()`): every Plan,
        then the newest GroundTruth. Call it from the thread that owns the subscriptions."""
        if plans is not None:
            for m in plans.drain():
                self.put(m)
        m = truth.take()
        if m is not None:
            self.put(m)

    # --- window ------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return not self._stop.is_set() and self.handle.is_running()

    def _run(self) -> None:
        while self.running:
            t0 = time.monotonic()
            with self._lock:
                gt, fresh, phase = self._truth, self._fresh, self._phase
                self._fresh = False
            if fresh:
                self._show(gt, phase)
            self._stop.wait(max(0.0, self.period - (time.monotonic() - t0)))

    def _show(self, gt: Any, phase: str) -> None:
        p, o = gt.base_position, gt.base_orientation
        with self.handle.lock():
            self.poser.set(self.data, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w), list(gt.q))
            if not self._camera_set:  # once the window is up (it sets its own at start)
                cam = self.handle.cam
                cam.type, cam.trackbodyid = mujoco.mjtCamera.mjCAMERA_TRACKING, self._base
                cam.distance, cam.azimuth, cam.elevation = 3.0, 135.0, -14.0
                self._camera_set = True
        # set_texts and sync take the viewer's lock themselves (not reentrant): outside it
        self.handle.set_texts(
            (None, None, f"t = {gt.header.stamp_ns / 1e9:.3f} s", f"phase: {phase}")
        )
        self.handle.sync()
        self.frames += 1

    def wait_closed(self, timeout_s: float | None = None) -> bool:
        """Block until the window is closed (True) or `timeout_s` passed (False)."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while self.handle.is_running():
            if end is not None and time.monotonic() >= end:
                return False
            time.sleep(0.05)
        return True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        with contextlib.suppress(Exception):
            self.handle.close()


def open_live_viewer(cfg: RobotConfig, rate_hz: float = 60.0) -> LiveViewer:
    """The launcher's hook: a LiveViewer, or ViewerUnavailable whose message is the reason
    (print it as one line and carry on without a window)."""
    reason = viewer_unavailable()
    if reason is not None:
        raise ViewerUnavailable(reason)
    try:
        return LiveViewer(cfg, rate_hz=rate_hz)
    except Exception as e:
        raise ViewerUnavailable(f"the viewer did not start: {type(e).__name__}: {e}") from None


def replay(log: str | Path, view: LiveViewer, speed: float = 1.0) -> int:
    """Feed a recorded run's GroundTruth and Plans to `view` at `speed` x robot time (wall
    clock); returns the messages fed. Stops early when the window is closed."""
    from wblc_hil.services.runtime.mcap_io import McapScan

    t_wall0, t_robot0, n = time.monotonic(), None, 0
    for rec in McapScan(log, schemas={"wblc_hil.GroundTruth", "wblc_hil.Plan"}):
        if not view.running:
            break
        t = rec.message.header.stamp_ns / 1e9
        t_robot0 = t if t_robot0 is None else t_robot0
        delay = (t - t_robot0) / speed - (time.monotonic() - t_wall0)
        if delay > 0:
            time.sleep(delay)
        view.put(rec.message)  # decoded by the log's schema: the same fields
        n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    from wblc_hil.services.config import load_robot

    ap = argparse.ArgumentParser(
        prog="python -m wblc_hil.services.analysis.viewer",
        description="replay a recorded run's ground truth in MuJoCo's viewer",
    )
    ap.add_argument("log", help="MCAP file of a run (with GroundTruth)")
    ap.add_argument("--robot", default="mercury")
    ap.add_argument("--speed", type=float, default=1.0, help="x robot time")
    args = ap.parse_args(argv)
    if not Path(args.log).is_file():
        print(f"viewer: no such file: {args.log}", file=sys.stderr)
        return 2
    if not args.speed > 0:
        print(f"viewer: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    try:
        view = open_live_viewer(load_robot(args.robot))
    except ViewerUnavailable as e:
        print(f"viewer: {e}", file=sys.stderr)
        return 2
    try:
        n = replay(args.log, view, args.speed)
        print(f"viewer: {n} messages replayed; close the window to exit", file=sys.stderr)
        view.wait_closed()
    finally:
        view.close()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
