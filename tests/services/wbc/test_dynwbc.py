"""DynWBC (eq. 11-18): outputs checked against the equations themselves, independently of the
solver's status; KKT residuals of the paper's QP; every backend and both formulations agree;
the hard-contact variant pins the stance feet's accelerations."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wblc_hil.services.config import RobotConfig, load_robot
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc.dynwbc import FootWeights
from wblc_hil.services.wbc.qp import SOLVERS, primal_residuals
from wblc_hil.services.wbc.wblc import WBLC, BodyTarget, SwingTarget, WblcInput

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
    p = w.robot.frame_position(w.robot.contact_frames[1]) + np.array([0.02, 0.0, 0.05])
    swing = SwingTarget("left", p, rng.normal(0, 0.3, 3), rng.normal(0, 2.0, 3))
    return q, v, WblcInput(body, w.default_feet(contact), contact, swing)


def _fresh_dynamics(w: WBLC, q: np.ndarray, v: np.ndarray):
    """(model, a fresh Data with kinematics, Jacobians and frames at q, v and qdd = 0, A by
    crba with the rotor inertia, b + g by rnea at zero acceleration): nothing shared with the
    controller's update."""
    m = w.robot.model
    d = m.createData()
    A = pin.crba(m, d, q)
    A = np.triu(A) + np.triu(A, 1).T
    h = pin.rnea(m, d, q, v, np.zeros(m.nv))
    pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    return m, d, A, h


def _model_terms(w: WBLC, q: np.ndarray, v: np.ndarray):
    """A, b + g, J_c and Jc-dot q-dot (`_fresh_dynamics`)."""
    m, d, A, h = _fresh_dynamics(w, q, v)
    W = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    Jc = np.vstack([pin.getFrameJacobian(m, d, f, W)[:3] for f in w.robot.contact_frames])
    jd = np.concatenate(
        [pin.getFrameClassicalAcceleration(m, d, f, W).linear for f in w.robot.contact_frames]
    )
    return A, h, Jc, jd


def check_equations(w: WBLC, q, v, out, feet, tol=TOL) -> None:
    """Eq. (12)-(18) at the returned solution, from the model and the config, not the QP."""
    d, cfg = out.dyn, w.cfg
    A, h, Jc, jd = _model_terms(w, q, v)
    F = d.F_r
    # (15): all rows, with the returned torque in the actuated rows
    lhs = A @ d.qdd + h - Jc.T @ F
    np.testing.assert_allclose(lhs[:6], 0, atol=tol * 100)
    np.testing.assert_allclose(lhs[6:], d.tau, atol=1e-8)
    # (17) from KinWBC's outputs and the gains, (16), (14)
    k = out.kin
    qdd_cmd = k.qdd_des + w.kd * (k.qd_des - v) + w.kp * k.delta_q
    np.testing.assert_allclose(d.qdd, qdd_cmd + d.delta_qdd, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(d.xdd_c, Jc @ d.qdd + jd, atol=tol * 100)
    mu = cfg.wbc.mu
    for k, f in enumerate(feet):
        fx, fy, fz = F[3 * k : 3 * k + 3]
        assert fz >= -tol and fz <= f.fz_max + tol  # (12) normal, (13)
        assert abs(fx) <= mu * fz + tol and abs(fy) <= mu * fz + tol  # (12) pyramid
    lim = cfg.wbc.qp_torque_limit
    lo = np.array([max(cfg.actuator_of(j).torque_limit[0], -lim) for j in cfg.joint_names])
    hi = np.array([min(cfg.actuator_of(j).torque_limit[1], lim) for j in cfg.joint_names])
    assert np.all(d.tau >= lo - tol) and np.all(d.tau <= hi + tol)  # (18)


def test_mass_matrix_carries_rotor_inertia(mercury: RobotConfig) -> None:
    """Eq. (15)'s A is the rigid-body mass matrix plus the rotor inertia on the joint diagonal."""
    w = WBLC(mercury)
    q, v, _ = _inputs(w, np.random.default_rng(4), "double")
    w.update_model(q, v)
    A, h, Jc, jd = _model_terms(w, q, v)
    np.testing.assert_allclose(w._A, A, atol=1e-12)
    np.testing.assert_allclose(w.robot.data.nle, h, atol=1e-10)
    np.testing.assert_allclose(w._Jc, Jc, atol=1e-12)
    np.testing.assert_allclose(w._Jc_dot_qdot, jd, atol=1e-10)
    bare = w.robot.model.copy()
    bare.armature[:] = 0.0
    A0 = pin.crba(bare, bare.createData(), q)
    A0 = np.triu(A0) + np.triu(A0, 1).T
    rotor = [mercury.actuator_of(j).rotor_inertia for j in mercury.joint_names]
    np.testing.assert_allclose(A - A0, np.diag(np.r_[np.zeros(6), rotor]), atol=1e-12)
    assert min(rotor) > 0


@pytest.mark.parametrize("formulation", ["full", "reduced"])
@pytest.mark.parametrize("phase", ["double", "swing"])
def test_outputs_satisfy_equations_and_kkt(mercury: RobotConfig, formulation, phase) -> None:
    w = WBLC(mercury, solver="piqp", formulation=formulation)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q, v, inp = _inputs(w, rng, phase)
        out = w.step(q, v, inp)
        check_equations(w, q, v, out, inp.feet)
        kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
        assert kkt["equality"] < 1e-8 and kkt["inequality"] < 1e-8, kkt
        # interior point: multiplier x gap ends near the barrier parameter, not at zero
        assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, kkt
        assert out.ok


def _tight(mercury: RobotConfig) -> RobotConfig:
    """Torque bound and friction tight enough that (12) and (18) become active."""
    return (
        load_robot("mercury", {"wbc": {"qp_torque_limit": 15.0, "mu": 0.05}})
        if mercury.name == "mercury"
        else mercury
    )


def test_active_torque_and_friction_limits(mercury: RobotConfig) -> None:
    cfg = _tight(mercury)
    rng = np.random.default_rng(5)
    w = WBLC(cfg, solver="piqp")
    n_tau = n_fric = 0
    for i in range(8):
        q, v, inp = _inputs(w, rng, "swing" if i % 2 else "double")
        out = w.step(q, v, inp)
        check_equations(w, q, v, out, inp.feet)
        kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
        assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, kkt
        n_tau += int(np.any(np.abs(out.dyn.tau) > 15.0 - 1e-4))
        F = out.dyn.F_r.reshape(2, 3)
        n_fric += int(np.any(np.abs(F[:, :2]) > 0.05 * F[:, 2:] - 1e-4))
    assert n_tau > 0 and n_fric > 0  # the limits were really exercised


@pytest.mark.parametrize("phase", ["double", "swing"])
def test_backends_and_formulations_agree(mercury: RobotConfig, phase) -> None:
    """Every backend and formulation, several states (seeds 12 and 35 once exposed piqp's
    relative duality-gap stop; swing ticks with Fz_max = 0 once made quadprog fail)."""
    cfg = _tight(mercury)
    robot = RobotModel(cfg)
    ws = {
        (solver, formulation): WBLC(cfg, robot, solver=solver, formulation=formulation)
        for solver in SOLVERS
        for formulation in ("full", "reduced")
    }
    for seed in (7, 12, 35):
        sols = {}
        for (solver, formulation), w in ws.items():
            q, v, inp = _inputs(w, np.random.default_rng(seed), phase)
            out = w.step(q, v, inp)
            assert out.ok, (solver, formulation, seed, out.dyn.status)
            try:
                check_equations(w, q, v, out, inp.feet, tol=1e-5)
            except AssertionError as e:
                raise AssertionError(f"{solver} {formulation} seed {seed}: {e}") from None
            kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
            assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-3, (solver, kkt)
            sols[solver, formulation] = out.dyn.x
        ref = sols["quadprog", "full"]  # exact active-set solution
        scale = 1 + np.abs(ref)
        for key, x in sols.items():
            assert np.max(np.abs(x - ref) / scale) < 1e-6, (key, seed)


@pytest.mark.parametrize("formulation", ["full", "reduced"])
def test_active_set_backends_survive_collapsed_swing_cone(mercury: RobotConfig, formulation):
    """Fz_max = 0 collapses the swing foot's pyramid to F = 0. Written as U F >= 0, fz <= 0
    it is degenerate and quadprog declared about a third of these feasible QPs inconsistent;
    the pinned-row form (contacts.row_bounds) must solve all of them, with F_swing = 0."""
    robot = RobotModel(mercury)
    ws = {s: WBLC(mercury, robot, solver=s, formulation=formulation) for s in SOLVERS}
    for seed in range(12):
        xs = {}
        for s, w in ws.items():
            q, v, inp = _inputs(w, np.random.default_rng(100 + seed), "swing")
            assert inp.feet[1].fz_max == 0.0
            out = w.step(q, v, inp)
            assert out.ok, (s, seed, out.dyn.status)
            np.testing.assert_allclose(out.dyn.F_r[3:], 0.0, atol=1e-7)
            xs[s] = out.dyn.x
        ref = xs["quadprog"]
        for s, x in xs.items():
            assert np.max(np.abs(x - ref) / (1 + np.abs(ref))) < 1e-6, (s, seed)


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
            check_equations(hard, q, v, out, inp.feet)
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


@pytest.mark.parametrize("phase", ["double", "swing"])
def test_draco_with_body_yaw(draco: RobotConfig, phase) -> None:
    """DRACO's body task holds yaw too (4 rows); every equation still holds, the body task
    is met exactly in KinWBC's output (stance contact + 4 + 3 rows on 16 DoF)."""
    assert draco.wbc.body_yaw
    w = WBLC(draco)
    assert w.body_task.dim == 4
    rng = np.random.default_rng(3)
    for _ in range(3):
        q, v, inp = _inputs(w, rng, phase)
        out = w.step(q, v, inp)
        assert out.ok
        check_equations(w, q, v, out, inp.feet)
        bt = w.body_task
        np.testing.assert_allclose(bt.jacobian @ out.kin.qd_des, bt.desired_velocity, atol=1e-9)
        np.testing.assert_allclose(bt.jacobian @ out.kin.delta_q, bt.error, atol=1e-9)


def _mixed_inputs(w: WBLC, rng: np.random.Generator, n: int):
    """Ticks switching double support, left swing, right swing, with the weights ramping
    between stance and swing values (Table 4) on some ticks."""
    st, sw = FootWeights.from_config(w.cfg.wbc.stance), FootWeights.from_config(w.cfg.wbc.swing)
    out = []
    for i in range(n):
        phase = ("double", "swing", "double", "right")[i % 4]
        q, v, inp = _inputs(w, rng, "double" if phase == "double" else "swing")
        s = float(rng.uniform(0.0, 1.0)) if rng.random() < 0.5 else 1.0
        if phase == "right":  # mirror: the right foot swings
            r = w.robot
            r.update(q, v)
            p = r.frame_position(r.contact_frames[0]) + np.array([0.02, 0.0, 0.05])
            swing = SwingTarget("right", p, rng.normal(0, 0.3, 3), rng.normal(0, 2.0, 3))
            inp = WblcInput(inp.body, (FootWeights.blend(st, sw, s), st), (False, True), swing)
        elif phase == "swing":
            inp = WblcInput(inp.body, (st, FootWeights.blend(st, sw, s)), inp.contact, inp.swing)
        out.append((q, v, inp))
    return out


@pytest.mark.parametrize("contact_model", ["soft", "hard"])
def test_cached_qp_structure_across_contact_switches(mercury: RobotConfig, contact_model) -> None:
    """One long-lived WBLC (its cached weights, cone bounds, KinWBC stacks, QP arrays and
    frame cache) against a fresh WBLC for every tick, over contact switches and weight
    ramps: the same commands (daqp keeps no state between solves)."""
    robot = RobotModel(mercury)
    live = WBLC(mercury, robot, solver="daqp", contact_model=contact_model)
    for q, v, inp in _mixed_inputs(live, np.random.default_rng(31), 24):
        a = live.step(q, v, inp)
        b = WBLC(mercury, robot, solver="daqp", contact_model=contact_model).step(q, v, inp)
        assert a.ok and b.ok
        for k in ("q_des", "qd_des", "tau_ff"):
            np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-9)


@pytest.mark.parametrize("contact_model", ["soft", "hard"])
def test_residuals_on_demand_are_the_reduced_qps(mercury: RobotConfig, contact_model) -> None:
    """The reduced form's residuals are computed from the result when asked for; they equal
    `primal_residuals` of the QP that was solved (read right after the solve), and do not
    change when later ticks refill the QP."""
    w = WBLC(mercury, solver="daqp", contact_model=contact_model)
    rng = np.random.default_rng(41)
    kept = []
    for q, v, inp in _mixed_inputs(w, rng, 12):
        out = w.step(q, v, inp)
        red = w.dyn._problems[w.dyn._last_key].reduced
        eager = primal_residuals(red, w.dyn.last_result.x)
        kept.append((out.dyn, eager))
    for dyn, eager in kept:  # read after all twelve solves
        assert dyn.residuals.keys() == eager.keys()
        for k in eager:
            assert dyn.residuals[k] == pytest.approx(eager[k], abs=1e-9), k
    assert max(e["inequality"] for _, e in kept) < 1e-7


def test_model_buffers_filled_in_place_or_copied(mercury: RobotConfig) -> None:
    """DynWBC.solve on arrays of the caller's (copied into its buffers) equals the WBLC's
    in-place fill of `model_buffers`."""
    w = WBLC(mercury, solver="daqp")
    q, v, inp = _inputs(w, np.random.default_rng(6), "swing")
    out = w.step(q, v, inp)
    A, h, Jc, jd = _model_terms(w, q, v)
    other = WBLC(mercury, solver="daqp")
    k = out.kin
    qdd_cmd = k.qdd_des + w.kd * (k.qd_des - v) + w.kp * k.delta_q
    d = other.dyn.solve(qdd_cmd, A, h, Jc, jd, inp.feet, inp.contact)
    np.testing.assert_allclose(d.tau, out.dyn.tau, atol=1e-8)
    np.testing.assert_allclose(d.x, out.dyn.x, atol=1e-8)


def test_daqp_reads_either_infinity(mercury: RobotConfig) -> None:
    """QP arrays written with daqp's own infinity (1e30, no conversion per tick) and with
    np.inf (converted on the way in) give the same solution."""
    from wblc_hil.services.wbc.qp import DaqpSolver, DenseQP

    w = WBLC(mercury, solver="daqp")
    q, v, inp = _inputs(w, np.random.default_rng(8), "swing")
    w.step(q, v, inp)
    red = w.dyn._problems[()].reduced
    assert red.inf == 1e30 and np.any(red.u == 1e30)
    plain = DenseQP(red.n, red.n_eq, red.n_in)  # np.inf, Fortran order
    for name in ("P", "c", "G", "l", "u"):
        getattr(plain, name)[:] = getattr(red, name)
    plain.u[plain.u >= 1e30] = np.inf
    a, b = DaqpSolver().solve(red), DaqpSolver().solve(plain)
    assert a.ok and b.ok
    # the same numbers reach daqp either way (the rows-only fast path takes red as it is)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.iterations == b.iterations and a.y.shape == (0,) and a.zb.shape == (red.n,)
    assert not a.zb.any() and not a.zb.flags.writeable


def test_step_on_an_updated_model(mercury: RobotConfig) -> None:
    """`step(model_updated=True)` reuses `update_model(q, v)` of the same arrays (the
    walking controller reads the stance feet in between) and refuses any other state."""
    w = WBLC(mercury, solver="daqp")
    q, v, inp = _inputs(w, np.random.default_rng(12), "swing")
    ref = w.step(q, v, inp)
    w.update_model(q, v)
    out = w.step(q, v, inp, model_updated=True)
    np.testing.assert_array_equal(out.tau_ff, ref.tau_ff)
    np.testing.assert_array_equal(out.q_des, ref.q_des)
    assert out.timing_us["model_us"] > 0
    with pytest.raises(ValueError, match="update_model"):
        w.step(q.copy(), v, inp, model_updated=True)  # another array
    w.update_model(q, v)
    w.robot.update(q, v)  # someone else moved the model on
    with pytest.raises(ValueError, match="update_model"):
        w.step(q, v, inp, model_updated=True)
