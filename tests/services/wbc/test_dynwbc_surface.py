"""DynWBC (eq. 11-18) with surface contacts: a 6-D wrench per foot in its sole frame, the
contact wrench cone (services.wbc.contacts.SurfaceContact) as eq. (12).

The model is DRACO (its ankle pitch makes the foot a body whose orientation moves with the
leg) with its feet declared as small rectangular soles (`body.leg.foot.surface`). Checked
independently of DynWBC: the sole frame's Jacobian and J-dot q-dot against finite
differences of pinocchio's placements, eq. (14)-(18) against a fresh pinocchio Data, the
wrenches against the corner-force generator form of the cone (an LP), and the KKT
conditions of the paper's QP.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tests.services.wbc.test_contacts import _generated
from tests.services.wbc.test_dynwbc import _fresh_dynamics, _inputs, _mixed_inputs
from wblc_hil.services.config import ConfigError, RobotConfig, load_robot
from wblc_hil.services.robot.description import Names
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.wbc.contacts import PointContact, SurfaceContact, contacts_from_config
from wblc_hil.services.wbc.dynwbc import DynWBC, FootWeights
from wblc_hil.services.wbc.qp import SOLVERS
from wblc_hil.services.wbc.wblc import WBLC, WblcInput

# DRACO's foot: capsules at x = +0.07 and -0.06 m, bottom 0.055 m below the ankle pin,
# +/-0.025 m wide at their surfaces. The sole: that rectangle, centred between them.
SOLE = {"center": [0.005, 0.0, -0.055], "half_length": 0.065, "half_width": 0.025}
LOCAL = pin.ReferenceFrame.LOCAL


@pytest.fixture(scope="module")
def surface_cfg() -> RobotConfig:
    # the paper's uniform W_qdd (draco.yaml's w_qdd_base lets the base take the relaxation,
    # and these states then leave every cone row inactive: nothing for the KKT check to see)
    surface = {"body": {"leg": {"foot": {"surface": SOLE}}}, "wbc": {"w_qdd_base": None}}
    return load_robot("draco", surface)


@pytest.fixture(scope="module")
def surface_robot(surface_cfg: RobotConfig) -> RobotModel:
    return RobotModel(surface_cfg)


def _surface_terms(w: WBLC, q: np.ndarray, v: np.ndarray):
    """A, b + g, J_c (sole frames, LOCAL, 6 rows per foot) and the sole frames' spatial
    accelerations at qdd = 0, from a fresh pinocchio Data (nothing shared with the WBLC)."""
    m, d, A, h = _fresh_dynamics(w, q, v)
    frames = w.robot.sole_frames
    Jc = np.vstack([pin.getFrameJacobian(m, d, f, LOCAL) for f in frames])
    jd = np.concatenate([pin.getFrameAcceleration(m, d, f, LOCAL).vector for f in frames])
    return A, h, Jc, jd


def _torque_bounds(cfg: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    lim = cfg.wbc.qp_torque_limit
    lo = np.array([max(cfg.actuator_of(j).torque_limit[0], -lim) for j in cfg.joint_names])
    hi = np.array([min(cfg.actuator_of(j).torque_limit[1], lim) for j in cfg.joint_names])
    return lo, hi


def _check_equations(w: WBLC, q, v, out, feet, tol: float = 1e-6) -> None:
    """Eq. (12)-(18) at the returned solution, from a fresh model and the config."""
    d, cfg = out.dyn, w.cfg
    A, h, Jc, jd = _surface_terms(w, q, v)
    F = d.F_r
    assert F.shape == (12,) and d.xdd_c.shape == (12,)
    lhs = A @ d.qdd + h - Jc.T @ F  # (15): the wrench's generalized force is J_c' F
    np.testing.assert_allclose(lhs[:6], 0, atol=tol * 100)
    np.testing.assert_allclose(lhs[6:], d.tau, atol=1e-7)
    np.testing.assert_allclose(d.xdd_c, Jc @ d.qdd + jd, atol=tol * 100)  # (14)
    for k, f in enumerate(feet):
        w6 = F[6 * k : 6 * k + 6]
        assert -tol <= w6[2] <= f.fz_max + tol  # (12) normal, (13)
        assert _generated(SurfaceContact(cfg.wbc.mu, SOLE["half_length"], SOLE["half_width"]), w6)
    lo, hi = _torque_bounds(cfg)
    assert np.all(d.tau >= lo - tol) and np.all(d.tau <= hi + tol)  # (18)


def test_surface_option_in_config(draco: RobotConfig, surface_cfg: RobotConfig) -> None:
    """No `surface`: point contacts, as before (every shipped YAML); with it: a surface
    contact of the sole's size per foot, and a sole frame on each foot."""
    assert draco.body.leg.foot.surface is None
    assert all(type(c) is PointContact for c in contacts_from_config(draco))
    assert RobotModel(draco).sole_frames is None
    cs = contacts_from_config(surface_cfg)
    assert len(cs) == 2 and all(type(c) is SurfaceContact for c in cs)
    assert {(c.mu, c.X, c.Y) for c in cs} == {(0.3, 0.065, 0.025)}
    with pytest.raises(ConfigError, match="half_width"):
        load_robot("draco", {"body": {"leg": {"foot": {"surface": {**SOLE, "half_width": 0}}}}})
    dyn = DynWBC(surface_cfg)
    assert dyn.nf == 12 and dyn.n_cone == 34 and dyn.f_rows == [slice(0, 6), slice(6, 12)]


def test_surface_weights_in_the_cost(surface_cfg, surface_robot) -> None:
    """Eq. (11)'s diagonal for a surface foot: W_r on (fx, fy, fz) as Table 4 gives it, the
    tangential weights on the moments (w_x, w_y, mean), W_c on all six acceleration rows."""
    w = WBLC(surface_cfg, surface_robot, formulation="full")
    q, v, inp = _inputs(w, np.random.default_rng(43), "swing")
    w.step(q, v, inp)
    P = np.diag(w.dyn.full_problem().P)
    nv, nf = w.dyn.nv, w.dyn.nf
    for k, f in enumerate(inp.feet):
        (wx, wy, wz), rows = f.w_r, w.dyn.f_rows[k]
        want = 2 * np.array([wx, wy, wz, wx, wy, (wx + wy) / 2])
        np.testing.assert_array_equal(P[nv + rows.start : nv + rows.stop], want)
        np.testing.assert_array_equal(P[nv + nf + rows.start : nv + nf + rows.stop], 2 * f.w_c)
    assert inp.feet[0].w_c != inp.feet[1].w_c  # stance and swing blocks differ


def test_sole_frame_in_the_standing_pose(surface_cfg: RobotConfig, surface_robot) -> None:
    """The sole frame is the foot frame moved to the sole's centre (mirrored for the right
    foot): standing, it lies on the floor with its z axis up, under the contact point."""
    w = WBLC(surface_cfg, surface_robot)
    q, v = w.standing_state()
    r = w.robot
    r.update(q, v)
    for k, side in enumerate(surface_cfg.sides):
        sole, foot = r.data.oMf[r.sole_frames[k]], r.data.oMf[r.foot_frames[k]]
        assert r.model.frames[r.sole_frames[k]].name == Names.sole(side)
        np.testing.assert_allclose(sole.rotation, foot.rotation, atol=1e-12)
        c = np.array(SOLE["center"]) * ([1, -1, 1] if side == "right" else [1, 1, 1])
        np.testing.assert_allclose(sole.translation, foot.act(c), atol=1e-12)
        assert abs(sole.translation[2]) < 2e-3  # on the floor (feet level within 1 mrad)
        assert sole.rotation[2, 2] > 1 - 1e-5


def test_sole_jacobian_and_jdot_qdot_by_finite_differences(surface_cfg, surface_robot) -> None:
    """The rows DynWBC gets (the WBLC's fill of J_c and Jc-dot q-dot) against finite
    differences of the sole frame's placement: J e_i = log6(M(q)^-1 M(q + eps e_i)) / eps,
    and Jc-dot q-dot = d/dt (J(q(t)) v) along q(t) = q + t v (pinocchio's v: constant in
    the base frame, the zero-acceleration motion). The classical acceleration, which adds
    w x v to the linear rows, must not pass."""
    w = WBLC(surface_cfg, surface_robot)
    m = w.robot.model
    d = m.createData()
    rng = np.random.default_rng(17)
    eps = 1e-6
    for _ in range(3):
        q, _ = w.standing_state()
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.normal(0, 0.3, 3))).coeffs()
        q[7:] += rng.normal(0, 0.2, w.robot.n_joints)
        v = rng.normal(0, 1.0, w.robot.nv)
        w.update_model(q, v)
        _, _, Jc, jd = w.dyn.model_buffers()

        def placement(qq: np.ndarray, f: int) -> pin.SE3:
            pin.framesForwardKinematics(m, d, qq)
            return d.oMf[f].copy()

        def jacobian(qq: np.ndarray, f: int) -> np.ndarray:
            return pin.computeFrameJacobian(m, d, qq, f, LOCAL).copy()

        for k, f in enumerate(w.robot.sole_frames):
            rows = w.dyn.f_rows[k]
            M0 = placement(q, f)
            J_fd = np.zeros((6, m.nv))
            for i in range(m.nv):
                e = np.zeros(m.nv)
                e[i] = eps
                plus = pin.log6(M0.actInv(placement(pin.integrate(m, q, e), f))).vector
                minus = pin.log6(M0.actInv(placement(pin.integrate(m, q, -e), f))).vector
                J_fd[:, i] = (plus - minus) / (2 * eps)
            np.testing.assert_allclose(Jc[rows], J_fd, atol=1e-7)
            qp, qm = pin.integrate(m, q, eps * v), pin.integrate(m, q, -eps * v)
            jd_fd = (jacobian(qp, f) @ v - jacobian(qm, f) @ v) / (2 * eps)
            np.testing.assert_allclose(jd[rows], jd_fd, atol=1e-5)
            twist = Jc[rows] @ v
            classical = jd[rows].copy()
            classical[:3] += np.cross(twist[3:], twist[:3])
            assert np.abs(classical - jd_fd).max() > 1e-2  # the test tells the two apart


@pytest.mark.parametrize("formulation", ["full", "reduced"])
@pytest.mark.parametrize("phase", ["double", "swing"])
@pytest.mark.parametrize("solver", ["piqp", "daqp"])
def test_surface_kkt_and_equations(surface_cfg, surface_robot, solver, formulation, phase):
    """KKT of the paper's QP with the wrench cone (stationarity, primal feasibility,
    complementarity with the solver's multipliers), and eq. (12)-(18) from a fresh model,
    in double and single support."""
    w = WBLC(surface_cfg, surface_robot, solver=solver, formulation=formulation)
    rng = np.random.default_rng(23)
    n_active = 0
    for _ in range(4):
        q, v, inp = _inputs(w, rng, phase)
        out = w.step(q, v, inp)
        assert out.ok, out.dyn.status
        _check_equations(w, q, v, out, inp.feet)
        kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
        assert kkt["equality"] < 1e-8 and kkt["inequality"] < 1e-8, kkt
        assert kkt["stationarity"] < 1e-6, kkt
        # daqp: exact active set; piqp: multiplier x gap ends near its barrier parameter
        assert kkt["complementarity"] < (1e-8 if solver == "daqp" else 1e-3), kkt
        z = w.dyn.last_result.z[: w.dyn.n_cone]  # the cone rows' multipliers
        n_active += int(np.sum(np.abs(z) > 1e-6))
    assert n_active > 0  # some cone row was active: its multiplier entered stationarity


def test_every_wrench_inside_the_cone(surface_cfg, surface_robot) -> None:
    """Over contact switches and Fz_max ramps (Table 4), with friction and the torque bound
    tight enough that the cone binds, every foot's wrench is one that four corner forces in
    friction pyramids generate (LP), with 0 <= fz <= Fz_max; all backends agree."""
    cfg = load_robot(
        "draco",
        {"body": {"leg": {"foot": {"surface": SOLE}}}, "wbc": {"mu": 0.1}},
    )
    robot = RobotModel(cfg)
    ws = {s: WBLC(cfg, robot, solver=s) for s in SOLVERS}
    sc = SurfaceContact(0.1, SOLE["half_length"], SOLE["half_width"])
    binding = 0
    for q, v, inp in _mixed_inputs(ws["daqp"], np.random.default_rng(29), 16):
        xs = {}
        for s, w in ws.items():
            out = w.step(q, v, inp)
            assert out.ok, (s, out.dyn.status)
            for k, f in enumerate(inp.feet):
                wr = out.dyn.F_r[6 * k : 6 * k + 6]
                assert -1e-6 <= wr[2] <= f.fz_max + 1e-6, (s, k, wr, f.fz_max)
                assert _generated(sc, wr), (s, k, wr)
                if s == "quadprog":  # exact: count rows at the cone's boundary besides fz
                    uw = np.delete(sc.U @ wr, sc.normal_row)
                    binding += int(wr[2] > 1.0 and uw.min() < 1e-6 * wr[2])
            xs[s] = out.dyn.x
        ref = xs["quadprog"]
        for s, x in xs.items():
            assert np.max(np.abs(x - ref) / (1 + np.abs(ref))) < 1e-5, s
    assert binding > 3  # the cone really constrained the solutions


@pytest.mark.parametrize("formulation", ["full", "reduced"])
def test_zero_fz_max_pins_the_wrench(surface_cfg, surface_robot, formulation) -> None:
    """Fz_max ramped to 0 (the swing foot, Table 4) pins its whole wrench to 0, forces and
    moments, on every backend (the pinned rows of contacts.py); on the way there the
    normal force is capped by the ramp and the moments shrink with it (CoP in the sole)."""
    ws = {s: WBLC(surface_cfg, surface_robot, solver=s, formulation=formulation) for s in SOLVERS}
    st = FootWeights.from_config(surface_cfg.wbc.stance)
    sw = FootWeights.from_config(surface_cfg.wbc.swing)
    for seed in range(4):
        for s, w in ws.items():
            q, v, inp = _inputs(w, np.random.default_rng(200 + seed), "swing")
            for ramp in (0.9, 1.0):  # Fz_max = 0.1 stance.fz_max, then 0
                foot = FootWeights.blend(st, sw, ramp)
                out = w.step(q, v, WblcInput(inp.body, (st, foot), inp.contact, inp.swing))
                assert out.ok, (s, out.dyn.status)
                wr = out.dyn.F_r[6:]
                if ramp == 1.0:
                    assert foot.fz_max == 0.0
                    np.testing.assert_allclose(wr, 0.0, atol=1e-7)
                else:
                    assert wr[2] <= foot.fz_max + 1e-6
                    assert abs(wr[3]) <= SOLE["half_width"] * wr[2] + 1e-6
                    assert abs(wr[4]) <= SOLE["half_length"] * wr[2] + 1e-6
            # the stance foot carries the robot
            assert out.dyn.F_r[2] > 0.5 * w.robot.total_mass * 9.81


def test_hard_surface_contact_pins_the_sole(surface_cfg, surface_robot) -> None:
    """The hard-contact variant: xdd_c = 0 on all 6 rows of a foot in contact (the sole's
    spatial acceleration), none on the swing foot."""
    rng = np.random.default_rng(37)
    for formulation in ("full", "reduced"):
        w = WBLC(surface_cfg, surface_robot, contact_model="hard", formulation=formulation)
        for phase in ("double", "swing", "double"):
            q, v, inp = _inputs(w, rng, phase)
            out = w.step(q, v, inp)
            assert out.ok
            _check_equations(w, q, v, out, inp.feet)
            for k, c in enumerate(inp.contact):
                xc = out.dyn.xdd_c[6 * k : 6 * k + 6]
                if c:
                    np.testing.assert_allclose(xc, 0, atol=1e-7)
                else:
                    assert np.abs(xc).max() > 1e-3
            kkt = w.dyn.kkt(w.dyn.last_x, w.dyn.last_result)
            assert kkt["stationarity"] < 1e-6 and kkt["complementarity"] < 1e-6, kkt


def test_mixed_point_and_surface_feet(surface_cfg, surface_robot) -> None:
    """Per-foot models: a surface right foot (6 rows) and a point left foot (3 rows), the
    rows laid out by `f_rows`; the QP's solution satisfies (12)-(15) and its KKT conditions,
    and the point foot's rows are the contact point's world-aligned ones."""
    cfg, r = surface_cfg, surface_robot
    contacts = [SurfaceContact(cfg.wbc.mu, 0.065, 0.025), PointContact(cfg.wbc.mu)]
    dyn = DynWBC(cfg, solver="daqp", formulation="full", contacts=contacts)
    assert dyn.nf == 9 and dyn.f_rows == [slice(0, 6), slice(6, 9)]
    w = WBLC(cfg, r)
    rng = np.random.default_rng(41)
    for phase in ("double", "swing"):
        q, v, inp = _inputs(w, rng, phase)
        out = w.step(q, v, inp)
        m, d = r.model, r.model.createData()
        pin.computeAllTerms(m, d, q, v)
        pin.updateFramePlacements(m, d)
        A = np.triu(d.M) + np.triu(d.M, 1).T
        WA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        Jc = np.vstack(
            [
                pin.getFrameJacobian(m, d, r.sole_frames[0], LOCAL),
                pin.getFrameJacobian(m, d, r.contact_frames[1], WA)[:3],
            ]
        )
        jd = np.r_[
            pin.getFrameAcceleration(m, d, r.sole_frames[0], LOCAL).vector,
            pin.getFrameClassicalAcceleration(m, d, r.contact_frames[1], WA).linear,
        ]
        k = out.kin
        qdd_cmd = k.qdd_des + w.kd * (k.qd_des - v) + w.kp * k.delta_q
        res = dyn.solve(qdd_cmd, A, d.nle.copy(), Jc, jd, inp.feet, inp.contact, kkt=True)
        assert res.ok and res.F_r.shape == (9,)
        assert res.residuals["stationarity"] < 1e-6, res.residuals
        assert res.residuals["complementarity"] < 1e-8, res.residuals
        lhs = A @ res.qdd + d.nle - Jc.T @ res.F_r
        np.testing.assert_allclose(lhs[:6], 0, atol=1e-6)
        np.testing.assert_allclose(lhs[6:], res.tau, atol=1e-7)
        assert _generated(contacts[0], res.F_r[:6])
        assert (contacts[1].U @ res.F_r[6:] >= -1e-9).all()
        if phase == "swing":  # the left (point) foot swings: Fz_max = 0
            np.testing.assert_allclose(res.F_r[6:], 0, atol=1e-7)
