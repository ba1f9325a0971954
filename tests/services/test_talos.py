"""Talos (configs/robots/talos.yaml, from its URDF) in the plain closed loop
(services.analysis.closed_loop): the paper's section 7 humanoid case, surface contacts and the
Atlas task set with the Mercury/DRACO controller and planner, nothing but configuration.

Short runs: standing unsupported, the measured CoP of each sole inside the controller's
contact rectangle; stepping in place on TVR footsteps.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wblc_hil.services.robot.urdf import ERD, urdf_available

pytestmark = pytest.mark.skipif(
    not urdf_available(), reason=f"{ERD} not installed (pip install -e '.[humanoid]')"
)


def _scenario(duration: float, release: float | None, velocity=(0.0, 0.0), mode="velocity"):
    from wblc_hil.services.config.scenario import Scenario

    target = {"t": 0.0, "mode": mode} | ({"velocity": list(velocity)} if mode == "velocity" else {})
    return Scenario.model_validate(
        {
            "name": "talos-test",
            "duration_s": duration,
            "targets": [target],
            "fall": {"min_base_height_m": 0.7, "max_tilt_rad": 0.5},
            "support_release_s": release,
        }
    )


def _sole_cops(loop) -> list[np.ndarray | None]:
    """Per foot (cfg.sides order), the measured CoP (from MuJoCo's contact forces on that
    foot's geoms) in the foot's sole frame, or None if the foot carries nothing."""
    p = loop.plant
    m, d = p.model, p.data
    out = []
    for k, body in enumerate(p.foot_bodies):
        f_sum, m_sum = 0.0, np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            if body not in (m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]):
                continue
            f6 = np.zeros(6)
            mujoco.mj_contactForce(m, d, i, f6)
            fz = abs((c.frame.reshape(3, 3).T @ f6[:3])[2])  # world vertical (flat floor)
            f_sum += fz
            m_sum += fz * c.pos
        if f_sum < 1.0:
            out.append(None)
            continue
        site = loop.robot.cfg.sides[k]
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{site}_sole")
        R, o = d.site_xmat[sid].reshape(3, 3), d.site_xpos[sid]
        out.append(R.T @ (m_sum / f_sum - o))
    return out


def test_talos_stands_unsupported_with_the_cop_inside_the_soles() -> None:
    from wblc_hil.services.analysis.closed_loop import ClosedLoop
    from wblc_hil.services.config import load_robot

    cfg = load_robot("talos")
    sole = cfg.body.leg.foot.surface
    loop = ClosedLoop(cfg, _scenario(2.5, release=1.2, mode="stop"), "truth")
    worst = 0.0
    for _ in range(round(2.5 / loop.period)):
        loop.step()
        if not loop.plant.support_enabled:
            logged = loop.plant.sole_centres_of_pressure()  # what GroundTruth carries
            for k, cop in enumerate(_sole_cops(loop)):
                assert cop is not None  # both feet carry weight standing
                # the plant's own (normal-force weights) is this one (world-vertical weights)
                np.testing.assert_allclose(logged[k], cop, atol=1e-9)
                # inside the controller's rectangle (the cone's CoP bounds, eq. 12)
                assert abs(cop[0]) <= sole.half_length and abs(cop[1]) <= sole.half_width, cop
                worst = max(worst, abs(cop[0]) / sole.half_length, abs(cop[1]) / sole.half_width)
    assert loop.fell is None
    assert not loop.plant.support_enabled
    # a real CoP, not a degenerate zero (measured: 0.125 of the bounds, ~1 cm off centre)
    assert 0.0 < worst < 1.0


def test_talos_steps_in_place_on_tvr_footsteps() -> None:
    from wblc_hil.services.analysis import closed_loop
    from wblc_hil.services.config import load_robot

    cfg = load_robot("talos")
    res = closed_loop.run(cfg, 4.0, _scenario(4.0, release=None), "truth")
    assert not res.fell, res.fall_reason
    # released at the first TVR decision (~1.65 s), a step every ~0.36 s
    assert res.steps >= 6
    errs = [td.error_m for td in res.touchdowns if td.error_m is not None]
    # measured: p50 9.4 mm, max 13 mm (the swing foot lands ~1 cm inside its TVR point
    # laterally), drift 0.02 m; humanoid-walk's bar is p50 < 2 cm
    assert np.median(errs) < 0.015 and max(errs) < 0.03, errs
    assert res.base_drift_max_m < 0.1
    assert res.qp_failures == 0
