"""Replay a run's ground truth into the robot's MuJoCo model and render it as an MP4.

`render_video(log, out, cfg)` reads the GroundTruth (base pose, joint q) and Plan messages
of an MCAP, poses the plant model (services.robot.description.build_mjcf, as the plant
builds it) at one instant of robot time per frame, renders it offscreen with
`mujoco.Renderer` (Mesa's EGL where there is no display: `offscreen_renderer`) from a
camera that follows the base, writes the robot time and the walking phase on each frame,
and encodes H.264 with PyAV (a wheel that ships its own FFmpeg: the `[video]` extra).

- Frames: one every 1/fps of robot time, from the first GroundTruth to the last:
  floor(span * fps) + 1 frames, each the latest sample at or before its time.
- What the log does not hold is drawn plausibly: motor rotors at their link's angle, and
  passive ankles (not in GroundTruth) with the sole level, as the plant starts.
- Terrain: the robot config's (`cfg.plant.terrain`, so a scenario's terrain when its
  overrides were applied); the floor is a checkerboard of 0.25 m squares.
"""

from __future__ import annotations

import os
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import mujoco
import numpy as np

from wblc_hil.services import msgs
from wblc_hil.services.config import RobotConfig
from wblc_hil.services.robot.description import FLOOR, ROOT_JOINT, Names, build_mjcf
from wblc_hil.services.runtime.mcap_io import McapScan, ScanStatus

SCHEMAS = {"wblc_hil.GroundTruth", "wblc_hil.Plan", "wblc_hil.RobotInfo"}
MAX_FPS = 240.0
SIDE_COLORS = {"right": (0.85, 0.33, 0.10, 1.0), "left": (0.00, 0.45, 0.74, 1.0)}
BASE_COLOR = (0.55, 0.55, 0.60, 1.0)


class VideoError(ValueError):
    """The video cannot be made (no ground truth, bad size or fps, no encoder): one line."""


@dataclass
class TruthTrack:
    """The ground truth of a run as arrays (robot time, s) and its plans' phases."""

    t: np.ndarray  # (n,)
    base: np.ndarray  # (n, 3) world
    quat: np.ndarray  # (n, 4) (x, y, z, w)
    q: np.ndarray  # (n, joints) link side
    plan_t: np.ndarray  # (m,) stamps of the plans
    plan_text: list[str]  # phase of each plan, for the overlay
    robot: str | None
    status: ScanStatus

    def phase_at(self, t: float) -> str:
        i = int(np.searchsorted(self.plan_t, t + 1e-9, side="right")) - 1
        return self.plan_text[i] if i >= 0 else "no plan yet"


def phase_text(m) -> str:
    """'swing (right leg)', 'double stance', ... of a Plan message."""
    phase = msgs.Phase.Name(m.phase).removeprefix("PHASE_").lower().replace("_", " ")
    if m.phase == msgs.Phase.PHASE_SWING:
        side = msgs.Side.Name(m.swing_side).removeprefix("SIDE_").lower()
        phase += f" ({side} leg)"
    return phase


def load_track(log: str | Path, progress: Callable[[ScanStatus], None] | None = None):
    """The GroundTruth and Plan series of `log`; VideoError if it has no GroundTruth."""
    t, base, quat, q = [], [], [], []
    plan_t, plan_text = [], []
    robot = None
    scan = McapScan(log, progress=progress, schemas=SCHEMAS)
    for rec in scan:
        m = rec.message
        if rec.schema == "wblc_hil.GroundTruth":
            p, o = m.base_position, m.base_orientation
            t.append(m.header.stamp_ns / 1e9)
            base.append((p.x, p.y, p.z))
            quat.append((o.x, o.y, o.z, o.w))
            q.append(tuple(m.q))
        elif rec.schema == "wblc_hil.Plan":
            plan_t.append(m.header.stamp_ns / 1e9)
            plan_text.append(phase_text(m))
        elif robot is None:
            robot = m.robot or None
    if not t:
        raise VideoError(f"{log}: no GroundTruth messages, nothing to show (a real robot's log?)")
    widths = {len(x) for x in q}
    if len(widths) != 1:
        raise VideoError(f"{log}: GroundTruth joint counts differ between messages {widths}")
    order = np.argsort(plan_t, kind="stable")
    return TruthTrack(
        np.asarray(t),
        np.asarray(base),
        np.asarray(quat),
        np.asarray(q, dtype=float).reshape(len(t), -1),
        np.asarray(plan_t)[order],
        [plan_text[i] for i in order],
        robot,
        scan.status,
    )


def frame_times(t0: float, t1: float, fps: float) -> np.ndarray:
    """Robot times of the frames: every 1/fps from t0 while <= t1 (at least one)."""
    n = int(np.floor((t1 - t0) * fps + 1e-9)) + 1
    return t0 + np.arange(max(n, 1)) / fps


def scene_xml(cfg: RobotConfig, width: int, height: int) -> str:
    """The plant MJCF with what a picture needs: a sky, a checker floor, a light, and an
    offscreen buffer of the frame's size."""
    root = ET.fromstring(build_mjcf(cfg, "plant"))
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(width), offheight=str(height))
    ET.SubElement(visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")
    # no multisampling: Mesa's software rasteriser renders 4x MSAA at 1/5 of the speed
    ET.SubElement(visual, "quality", offsamples="0")
    asset = ET.SubElement(root, "asset")
    tex = {"width": "256", "height": "256"}
    ET.SubElement(asset, "texture", name="wblc_sky", type="skybox", builtin="gradient",
                  rgb1="0.55 0.7 0.9", rgb2="0.95 0.97 1.0", **tex)  # fmt: skip
    ET.SubElement(asset, "texture", name="wblc_grid", type="2d", builtin="checker",
                  rgb1="0.82 0.82 0.80", rgb2="0.62 0.64 0.62", **tex)  # fmt: skip
    ET.SubElement(asset, "material", name="wblc_grid", texture="wblc_grid", texrepeat="2 2",
                  texuniform="true")  # fmt: skip
    world = root.find("worldbody")
    assert world is not None
    for g in world.iter("geom"):
        if g.get("name") == FLOOR:
            g.set("material", "wblc_grid")
    ET.SubElement(world, "light", name="wblc_sun", directional="true", pos="0 0 5",
                  dir="-0.3 0.2 -1", diffuse="0.6 0.6 0.6", castshadow="false")  # fmt: skip
    return ET.tostring(root, encoding="unicode")


class Poser:
    """Sets a plant model's qpos from one ground-truth sample (see the module doc)."""

    def __init__(self, cfg: RobotConfig, model: mujoco.MjModel):
        m = self.model = model

        def jid(name: str) -> int:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise KeyError(f"model has no joint '{name}'")
            return i

        self.n = len(cfg.joint_names)
        self._root = m.jnt_qposadr[jid(ROOT_JOINT)]
        self._link = m.jnt_qposadr[[jid(n) for n in cfg.joint_names]]
        self._motor = m.jnt_qposadr[[jid(Names.motor_joint(n)) for n in cfg.joint_names]]
        # a passive pitch ankle levels the sole: minus the sum of its leg's pitch angles
        self._level: list[tuple[int, np.ndarray]] = []
        for side, name in zip(cfg.sides, cfg.passive_joint_names, strict=False):
            j = jid(name)
            if abs(m.jnt_axis[j][1]) < 0.99:
                continue
            w = np.array(
                [
                    m.jnt_axis[jid(n)][1] * m.jnt_axis[j][1]
                    if n.startswith(side) and abs(m.jnt_axis[jid(n)][1]) > 0.99
                    else 0.0
                    for n in cfg.joint_names
                ]
            )
            self._level.append((int(m.jnt_qposadr[j]), w))

    def set(self, data: mujoco.MjData, base, quat_xyzw, q) -> None:
        if len(q) != self.n:
            raise VideoError(f"ground truth has {len(q)} joints, the robot has {self.n}")
        x, y, z, w = quat_xyzw
        data.qpos[self._root : self._root + 7] = [*base, w, x, y, z]
        data.qpos[self._link] = q
        data.qpos[self._motor] = q
        for adr, wts in self._level:
            data.qpos[adr] = -float(wts @ q)
        mujoco.mj_forward(self.model, data)


def color_robot(cfg: RobotConfig, model: mujoco.MjModel) -> None:
    """Right leg orange, left leg blue, the rest grey."""
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        if b == 0:
            continue
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        side = next((s for s in cfg.sides if name.startswith(f"{s}_")), None)
        model.geom_rgba[g] = SIDE_COLORS.get(side, BASE_COLOR) if side else BASE_COLOR


class Overlay:
    """Text in the top-left corner of a frame (Pillow's bundled font)."""

    def __init__(self, height: int):
        from PIL import ImageFont

        self.size = max(12, height // 28)
        try:
            self.font = ImageFont.load_default(size=self.size)
        except TypeError:  # Pillow < 10.1: the fixed bitmap font
            self.font = ImageFont.load_default()

    def draw(self, img: np.ndarray, lines: list[str]) -> np.ndarray:
        from PIL import Image, ImageDraw

        im = Image.fromarray(img)
        d = ImageDraw.Draw(im, "RGBA")
        pad, gap = self.size // 2, self.size + self.size // 3
        w = max(d.textlength(s, font=self.font) for s in lines)
        d.rectangle((0, 0, w + 2 * pad, pad + gap * len(lines)), fill=(0, 0, 0, 140))
        for k, s in enumerate(lines):
            d.text((pad, pad // 2 + k * gap), s, font=self.font, fill=(255, 255, 255, 255))
        return np.asarray(im)


@dataclass
class VideoResult:
    path: str
    frames: int
    fps: float
    width: int
    height: int
    t_start: float
    t_end: float
    render_s: float  # wall time rendering and encoding

    @property
    def render_fps(self) -> float:
        return self.frames / self.render_s if self.render_s > 0 else float("inf")


def check_output(out: str | Path) -> Path:
    """The MP4 path, or VideoError if it cannot be written there."""
    p = Path(out)
    if p.suffix.lower() != ".mp4":
        raise VideoError(f"video {p}: the file must end in .mp4")
    if not p.parent.is_dir():
        raise VideoError(f"video {p}: directory {p.parent} does not exist")
    if p.is_dir():
        raise VideoError(f"video {p} is a directory")
    return p


def offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A `mujoco.Renderer`, or VideoError saying why offscreen GL is not available.

    MuJoCo picks its GL backend when it is first imported (MUJOCO_GL). If that happened
    before this module set MUJOCO_GL=egl (mujoco imported first in the process) and there is
    no display, the backend is GLFW, which cannot start without one: then the Renderer is
    given Mesa's EGL context instead, which needs none."""
    from mujoco.rendering.classic import gl_context  # where mujoco.Renderer takes its context

    ctx = getattr(gl_context, "GLContext", None)
    if not os.environ.get("DISPLAY") and getattr(ctx, "__module__", "").endswith("glfw"):
        try:
            from mujoco.egl import GLContext

            gl_context.GLContext = GLContext
        except ImportError as e:
            raise VideoError(f"no display and no EGL for offscreen rendering: {e}") from None
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:
        gl = os.environ.get("MUJOCO_GL")
        raise VideoError(
            f"offscreen rendering failed ({type(e).__name__}: {e}); MUJOCO_GL={gl!r}"
        ) from None


def _open_encoder(path: Path, fps: float, width: int, height: int):
    try:
        import av
    except ImportError:
        raise VideoError(
            "video needs PyAV: pip install 'wblc-hil[video]' (or pip install av)"
        ) from None
    container = av.open(str(path), mode="w")
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    stream = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
    stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
    if codec == "libx264":
        stream.options = {"crf": "23", "preset": "veryfast"}
    return av, container, stream


def render_video(
    log: str | Path,
    out: str | Path,
    cfg: RobotConfig,
    fps: float = 30.0,
    size: tuple[int, int] = (640, 480),
    track: TruthTrack | None = None,
    progress: Callable[[int, int, float], None] | None = None,
) -> VideoResult:
    """Render `log`'s ground truth into `out` (MP4). progress(done, total, wall_s) is called
    after each frame. Raises VideoError on bad input (see check_output, load_track)."""
    out = check_output(out)
    if not (np.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise VideoError(f"video fps must be in (0, {MAX_FPS:g}], got {fps}")
    width, height = size
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise VideoError(f"video size must be even and >= 16 pixels, got {width}x{height}")
    track = load_track(log) if track is None else track
    times = frame_times(float(track.t[0]), float(track.t[-1]), fps)
    idx = np.clip(np.searchsorted(track.t, times + 1e-9, side="right") - 1, 0, len(track.t) - 1)
    model = mujoco.MjModel.from_xml_string(scene_xml(cfg, width, height))
    color_robot(cfg, model)
    data = mujoco.MjData(model)
    poser = Poser(cfg, model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    height0 = float(track.base[0, 2])
    cam.distance, cam.azimuth, cam.elevation = 3.2 * max(height0, 0.3), 135.0, -14.0
    overlay = Overlay(height)
    av, container, stream = _open_encoder(out, fps, width, height)
    try:
        renderer = offscreen_renderer(model, height, width)
    except VideoError:
        container.close()
        raise
    w0 = time.perf_counter()
    try:
        for k, (tf, i) in enumerate(zip(times, idx, strict=True)):
            poser.set(data, track.base[i], track.quat[i], track.q[i])
            b = track.base[i]
            cam.lookat[:] = (b[0], b[1], 0.6 * height0)
            renderer.update_scene(data, cam)
            img = renderer.render()
            img = overlay.draw(
                img,
                [
                    f"{cfg.name}   t = {tf:7.3f} s",
                    f"phase: {track.phase_at(float(tf))}",
                    f"base z {b[2]:.3f} m",
                ],
            )
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
            if progress is not None:
                progress(k + 1, len(times), time.perf_counter() - w0)
        for packet in stream.encode():
            container.mux(packet)
    finally:
        renderer.close()
        container.close()
    return VideoResult(
        str(out), len(times), fps, width, height, float(times[0]), float(times[-1]),
        time.perf_counter() - w0,
    )  # fmt: skip


def progress_printer(every_s: float = 2.0, out=None) -> Callable[[int, int, float], None]:
    """A progress callback printing one line every `every_s` of wall time (and at the end)."""
    import sys

    stream = sys.stderr if out is None else out
    last = [-np.inf]

    def show(done: int, total: int, wall: float) -> None:
        if done < total and wall - last[0] < every_s:
            return
        last[0] = wall
        rate = done / wall if wall > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        print(
            f"video: {done}/{total} frames ({100 * done / total:3.0f} %), {rate:.1f} fps"
            + (f", ~{left:.0f} s left" if done < total else f", {wall:.1f} s"),
            file=stream,
            flush=True,
        )

    return show


def parse_size(text: str) -> tuple[int, int]:
    """'640x480' -> (640, 480)."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size must be WIDTHxHEIGHT, e.g. 640x480, got {text!r}") from None
    return w, h


def main(argv: list[str] | None = None) -> int:
    """`python -m wblc_hil.services.analysis.video RUN.mcap OUT.mp4`: the video alone."""
    import argparse
    import sys

    from wblc_hil.services.config import load_robot
    from wblc_hil.services.runtime.mcap_io import NotMcapError

    ap = argparse.ArgumentParser(prog="python -m wblc_hil.services.analysis.video")
    ap.add_argument("log", help="MCAP file of a run (with GroundTruth)")
    ap.add_argument("out", help="MP4 to write")
    ap.add_argument("--fps", type=float, default=30.0, help="frames per second of robot time")
    ap.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (even)")
    ap.add_argument("--robot", default=None, help="robot (default: the log's RobotInfo)")
    ap.add_argument("--scenario", default=None, help="the run's scenario (its terrain is drawn)")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = ap.parse_args(argv)
    try:
        if not Path(args.log).is_file():
            raise VideoError(f"no such file: {args.log}")
        check_output(args.out)
        size = parse_size(args.size)
        track = load_track(args.log)
        cfg = load_robot(args.robot or track.robot or "mercury", scenario_overrides(args.scenario))
        res = render_video(
            args.log, args.out, cfg, args.fps, size, track,
            None if args.quiet else progress_printer(),
        )  # fmt: skip
    except (VideoError, NotMcapError, ValueError) as e:
        print(f"video: {e}", file=sys.stderr)
        return 2
    print(
        f"{res.path}: {res.frames} frames at {res.fps:g} fps ({res.width}x{res.height}), "
        f"robot time {res.t_start:.3f}-{res.t_end:.3f} s, rendered at {res.render_fps:.1f} fps"
    )
    return 0


def scenario_overrides(scenario: str | None) -> dict | None:
    """The robot overrides of a scenario (its terrain), None without one."""
    if scenario is None:
        return None
    from wblc_hil.services.config.scenario import load_scenario

    return load_scenario(scenario).robot_overrides()


if __name__ == "__main__":
    import sys

    sys.exit(main())
