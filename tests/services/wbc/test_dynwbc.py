"""DynWBC (eq. 11-18): outputs checked against the equations themselves, independently of the
solver's status; KKT residuals of the paper's QP; every backend and both formulations agree;
the hard-contact variant pins the stance feet's accelerations."""

from __future__ import annotations

import numpy as np
import pytest

from services.config import RobotConfig, load_robot
from services.wbc.dynwbc import FootWeights
from services.wbc.qp import SOLVERS
from services.wbc.wblc import WBLC, BodyTarget, SwingTarget, WblcInput

TOL = 1e-6


def _inputs(w: WBLC, rng: np.random.Generator, phase: str):
    """A perturbed standing state and the targets of one phase (double support or swing)."""
    q, v = w.standing_state()
    q[7:] += rng.normal(0, 0.02, w.robot.n_joints)
    q[2] += rng.normal(0, 0.005)
    v += rng.normal(0, 0.1, w.robot.nv)
    body = BodyTarget(q[2] + 0.01, rng.normal(0, 0.02), rng.normal(0, 0.05))
    if phase == "double":
        contact = (True, True)
        return q, v, WblcInput(body, w.default_feet(contact), contact)
    contact = (True, False)
    w.robot.update(q, v)
    p = w.robot.frame_position(w.robot.contact_frames[1]) + [0.02, 0.0, 0.05]
    swing = SwingTarget("left", p, rng.normal(0, 0.3, 3), rng.normal(0, 2.0, 3))
    return q, v, WblcInput(body, w.default_feet(contact), contact, swing)


def check_equations(w: WBLC, out, feet, tol=TOL) -> None:
    """Eq. (12)-(18) at the returned solution, from the model, not from the QP."""
    d, r = out.dyn, w.robot
    A, h, Jc = w._A, r.data.nle, w._Jc
    F = d.F_r
    # (15): all rows, with the returned torque in the actuated rows
    lhs = A @ d.qdd + h - Jc.T @ F
    np.testing.assert_allclose(lhs[:6], 0, atol=tol * 100)
    np.testing.assert_allclose(lhs[6:], d.tau, atol=1e-9)
    # (14)
    np.testing.assert_allclose(d.xdd_c, Jc @ d.qdd + w._Jc_dot_qdot, atol=tol * 100)
    mu = w.cfg.wbc.mu
    for k, f in enumerate(feet):
        fx, fy, fz = F[3 * k : 3 * k + 3]
        assert fz >= -tol and fz <= f.fz_max + tol  # (12) normal, (13)
        assert abs(fx) <= mu * fz + tol and abs(fy) <= mu * fz + tol  # (12) pyramid
    assert np.all(d.tau >= w.dyn.tau_min - tol) and np.all(d.tau <= w.dyn.tau_max + tol)  # (18)


@pytest.mark.parametrize("formulation", ["full", "reduced"])
@pytest.mark.parametrize("phase", ["double", "swing"])
def test_outputs_satisfy_equations_and_kkt(mercury: RobotConfig, formulation, phase) -> None:
    w = WBLC(mercury, solver="piqp", formulation=formulation)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q, v, inp = _inputs(w, rng, phase)
        out = w.step(q, v, inp)
        check_equations(w, out, inp.feet)
        kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
        assert kkt["equality"] < 1e-8 and kkt["inequality"] < 1e-8, kkt
        # interior point: multiplier x gap ends near the barrier parameter, not at zero
        assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, kkt
        assert out.ok


def _tight(mercury: RobotConfig) -> RobotConfig:
    """Torque bound and friction tight enough that (12) and (18) become active."""
    return load_robot(
        "mercury", {"wbc": {"qp_torque_limit": 15.0, "mu": 0.05}}
    ) if mercury.name == "mercury" else mercury


def test_active_torque_and_friction_limits(mercury: RobotConfig) -> None:
    cfg = _tight(mercury)
    rng = np.random.default_rng(5)
    w = WBLC(cfg, solver="piqp")
    n_tau = n_fric = 0
    for i in range(8):
        q, v, inp = _inputs(w, rng, "swing" if i % 2 else "double")
        out = w.step(q, v, inp)
        check_equations(w, out, inp.feet)
        kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
        assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, kkt
        n_tau += int(np.any(np.abs(out.dyn.tau) > 15.0 - 1e-4))
        F = out.dyn.F_r.reshape(2, 3)
        n_fric += int(np.any(np.abs(F[:, :2]) > 0.05 * F[:, 2:] - 1e-4))
    assert n_tau > 0 and n_fric > 0  # the limits were really exercised


@pytest.mark.parametrize("phase", ["double", "swing"])
def test_backends_and_formulations_agree(mercury: RobotConfig, phase) -> None:
    cfg = _tight(mercury)
    sols = {}
    for solver in SOLVERS:
        for formulation in ("full", "reduced"):
            w = WBLC(cfg, solver=solver, formulation=formulation)
            q, v, inp = _inputs(w, np.random.default_rng(7), phase)
            out = w.step(q, v, inp)
            try:
                check_equations(w, out, inp.feet, tol=1e-5)
            except AssertionError as e:
                raise AssertionError(f"{solver} {formulation}: {e}") from None
            kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
            assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, (solver, kkt)
            sols[solver, formulation] = out.dyn.x
    ref = sols["quadprog", "full"]  # exact active-set solution
    scale = 1 + np.abs(ref)
    for key, x in sols.items():
        assert np.max(np.abs(x - ref) / scale) < 1e-4, key


def test_swing_foot_force_vanishes_with_zero_bound(mercury: RobotConfig) -> None:
    w = WBLC(mercury)
    q, v, inp = _inputs(w, np.random.default_rng(2), "swing")
    feet = (inp.feet[0], FootWeights(inp.feet[1].w_r, inp.feet[1].w_c, 0.0))
    out = w.step(q, v, WblcInput(inp.body, feet, inp.contact, inp.swing))
    np.testing.assert_allclose(out.dyn.F_r[3:], 0, atol=1e-6)
    assert out.dyn.F_r[2] > 0.5 * w.robot.total_mass * 9.81  # the stance foot carries the robot


def test_hard_contact_pins_stance_feet(mercury: RobotConfig) -> None:
    rng = np.random.default_rng(9)
    for formulation in ("full", "reduced"):
        hard = WBLC(mercury, contact_model="hard", formulation=formulation)
        soft = WBLC(mercury, contact_model="soft", formulation=formulation)
        for phase in ("double", "swing", "double"):  # contact state switches instantly
            q, v, inp = _inputs(hard, rng, phase)
            out = hard.step(q, v, inp)
            check_equations(hard, out, inp.feet)
            for k, c in enumerate(inp.contact):
                if c:
                    np.testing.assert_allclose(out.dyn.xdd_c[3 * k : 3 * k + 3], 0, atol=1e-7)
            kkt = hard.dyn.kkt(hard.dyn.last_x, hard.dyn.last_result)
            assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, kkt
            s = soft.step(q, v, inp)
            assert np.abs(s.dyn.xdd_c[:3]).max() > 1e-6  # soft contacts do accelerate a little


def test_bad_weights_rejected(mercury: RobotConfig) -> None:
    w = WBLC(mercury)
    q, v, inp = _inputs(w, np.random.default_rng(0), "double")
    bad = (FootWeights((1.0, np.nan, 0.01), 1000.0, 250.0), inp.feet[1])
    with pytest.raises(ValueError, match="weights"):
        w.step(q, v, WblcInput(inp.body, bad, inp.contact))
    bad = (FootWeights((1.0, 1.0, 0.01), 1000.0, -1.0), inp.feet[1])
    with pytest.raises(ValueError, match="fz_max"):
        w.step(q, v, WblcInput(inp.body, bad, inp.contact))
    with pytest.raises(ValueError, match="FootWeights"):
        w.step(q, v, WblcInput(inp.body, inp.feet[:1], inp.contact))


def test_blend_is_linear_and_clamped() -> None:
    a, b = FootWeights((1.0, 1.0, 0.01), 1000.0, 250.0), FootWeights((5.0, 5.0, 0.5), 1e-3, 0.0)
    m = FootWeights.blend(a, b, 0.25)
    np.testing.assert_allclose(m.w_r, [2.0, 2.0, 0.1325])
    assert m.w_c == pytest.approx(0.75 * 1000 + 0.25e-3) and m.fz_max == pytest.approx(187.5)
    assert FootWeights.blend(a, b, 2.0) == b and FootWeights.blend(a, b, -1.0) == a
