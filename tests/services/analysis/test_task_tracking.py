"""The `task_tracking` check (services.analysis.checks) on a real Talos log: a short
truth-state run whose left hand tracks its moving target (the humanoid-locomanipulation
tasks), recorded as the plant publishes its ground truth (firmware_sim.service
.ground_truth_msg). The check's forward kinematics on the logged joints (pinocchio) must give
the error that MuJoCo's own hand site shows in the plant at the same ticks."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.robot.urdf import ERD, urdf_available

pytestmark = pytest.mark.skipif(
    not urdf_available(), reason=f"{ERD} not installed (pip install -e '.[humanoid]')"
)


def test_task_tracking_matches_the_plant_hand_site(tmp_path) -> None:
    from wblc_hil.firmware_sim.service import ground_truth_msg
    from wblc_hil.services.analysis.checks import evaluate
    from wblc_hil.services.analysis.closed_loop import ClosedLoop
    from wblc_hil.services.analysis.runlog import load
    from wblc_hil.services.config import load_robot
    from wblc_hil.services.config.scenario import load_scenario
    from wblc_hil.services.recorder.service import McapSink
    from wblc_hil.services.wbc.wblc import frame_target

    duration = 2.5
    sc = load_scenario("humanoid-locomanipulation", duration)
    sc = sc.model_copy(update={"support_release_s": 1.2})
    cfg = load_robot("talos", sc.robot_overrides())
    loop = ClosedLoop(cfg, sc, "truth")
    m, d = loop.plant.model, loop.plant.data
    kin = mujoco.MjData(m)  # MuJoCo's kinematics of the plant's current qpos (after mj_step,
    # d's site positions are those of the step's start)
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "left_hand")
    task, spec = next((t, c) for t, c in loop.controller.wblc.frame_tasks if c.name == "left_hand")
    path = tmp_path / "run.mcap"
    sink = McapSink(path, chunk_size=1 << 16, compression="zstd")
    errs = []
    release = sc.support_release_time(cfg)
    for k in range(round(duration / loop.period)):
        loop.step()
        g = loop.plant.ground_truth()
        msg = ground_truth_msg(g)
        msg.header.stamp_ns, msg.header.seq = round(g.t * 1e9), k + 1
        sink.write("truth", type(msg), msg.SerializeToString(), msg.header.stamp_ns)
        if msg.header.stamp_ns / 1e9 >= release:  # the check's samples: after the release
            kin.qpos[:] = d.qpos
            mujoco.mj_kinematics(m, kin)
            base = loop.plant.base_body
            R = kin.xmat[base].reshape(3, 3)
            frame_target(task, spec, g.t, float(pin.rpy.matrixToRpy(R)[2]))
            errs.append(np.linalg.norm(kin.site_xpos[hand] - kin.xpos[base] - task.target))
    sink.finish()
    errs = errs[::10]  # as the check: every 10th sample (10 ms)
    assert loop.fell is None
    run = load(path, cfg.body.leg.foot.switch_threshold_n, n_sides=2)
    c = evaluate(sc, run, release, cfg)["task_tracking"]
    assert c.ok, c
    # the same ticks (every 10th after the release), so the same percentiles to float rounding
    assert c.value["max_m"] == pytest.approx(max(errs), abs=1e-6)
    assert c.value["p50_m"] == pytest.approx(
        float(np.percentile(errs, 50, method="nearest")), abs=1e-6
    )
    assert 1e-4 < c.value["max_m"] < 0.02  # a real, small error (the hand moves at 12 cm/s)
    # without the robot config the check cannot be measured, and says so
    assert not evaluate(sc, run, release)["task_tracking"].ok

    # review's tasks.png: the same forward kinematics over the whole run, a figure and numbers
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wblc_hil.services.analysis.figures import _tasks_figure

    name, numbers = _tasks_figure(plt, cfg, tmp_path, run, [])
    png = (tmp_path / name).read_bytes()
    assert name == "tasks.png" and png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert set(numbers) == {"left_hand"} and 0 < numbers["left_hand"]["p50"] < 0.05
    assert _tasks_figure(plt, load_robot("mercury"), tmp_path, run, []) is None  # no such task

    # review's cop.png: the logged soles' CoP (GroundTruth.sole_cop), standing after the
    # release: both feet loaded, inside the controller's rectangle
    from wblc_hil.services.analysis.figures import _cop_figure

    name, numbers = _cop_figure(plt, cfg, tmp_path, run, [])
    png = (tmp_path / name).read_bytes()
    assert name == "cop.png" and png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    for side in cfg.sides:
        assert numbers[side]["loaded_samples"] > 1000
        assert 0.5 < numbers[side]["inside_fraction"] <= 1.0
        assert numbers[side]["edge_ratio"]["p50"] < 1.0
    assert _cop_figure(plt, load_robot("mercury"), tmp_path, run, []) is None  # point feet
