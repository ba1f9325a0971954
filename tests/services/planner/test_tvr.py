"""TVR planner (eq. 21-28): velocity reversal on the exact LIP, Table 1 stability, limits."""

import numpy as np
import pytest

from wblc_hil.services.config import load_robot
from wblc_hil.services.planner.lip import lip_matrices, lip_omega, lip_state
from wblc_hil.services.planner.tvr import (
    StepLimits,
    TVRPlanner,
    WalkingTarget,
    closed_loop_eigenvalues,
    closed_loop_matrix,
)

CFG = load_robot("mercury")
PC = CFG.planner
W = lip_omega(PC.gravity, PC.height)


def rk4_lip(x, v, p, omega, duration, n=1000):
    """Independent reference: RK4 of xdd = w^2 (x - p)."""
    h = duration / n
    y = np.array([x, v], dtype=float)

    def f(y):
        return np.array([y[1], omega**2 * (y[0] - p)])

    for _ in range(n):
        k1 = f(y)
        k2 = f(y + h / 2 * k1)
        k3 = f(y + h / 2 * k2)
        k4 = f(y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


def test_closed_form_matches_integrator_and_matrices():
    x, v = lip_state(0.03, 0.4, -0.05, W, 0.27)
    ref = rk4_lip(0.03, 0.4, -0.05, W, 0.27)
    np.testing.assert_allclose([x, v], ref, atol=1e-10)
    a, b = lip_matrices(W, 0.27)
    np.testing.assert_allclose(a @ [0.03, 0.4] + b[:, 0] * -0.05, ref, atol=1e-10)


def test_velocity_reverses_at_t_prime_after_the_step():
    """Plan at mid-swing, predict to landing, step, then the CoM velocity is 0 at t' (kappa=0)."""
    rng = np.random.default_rng(1)
    tvr = TVRPlanner(PC.height, PC.gravity, PC.t_prime, (0.0, 0.0), StepLimits((-9, 9), (0, 9)))
    for _ in range(20):
        stance = rng.uniform(-0.2, 0.2, 2)
        com = stance + rng.uniform(-0.1, 0.1, 2)
        vel = rng.uniform(-0.5, 0.5, 2)
        horizon = rng.uniform(0.1, 0.2)
        step = tvr.plan(0.0, com, vel, stance, "left", horizon, WalkingTarget((0.0, 0.0)))
        for ax in range(2):
            # the real LIP from now to landing on the stance foot, then on the new foot
            land = rk4_lip(com[ax], vel[ax], stance[ax], W, horizon)
            np.testing.assert_allclose(land, [step.predicted_com[ax], step.predicted_vel[ax]])
            tp = PC.t_prime[ax]
            at_tp = rk4_lip(land[0], land[1], step.unclipped[ax], W, tp)
            assert abs(at_tp[1]) < 1e-8
            # and it does reverse: sign before vs after t'
            before = rk4_lip(land[0], land[1], step.unclipped[ax], W, 0.5 * tp)
            after = rk4_lip(land[0], land[1], step.unclipped[ax], W, 1.5 * tp)
            if abs(land[1]) > 1e-3:
                assert np.sign(before[1]) == np.sign(land[1]) == -np.sign(after[1])


def test_raw_footstep_hand_computed():
    tvr = TVRPlanner.from_config(PC)
    p = tvr.raw_footstep([0.1, -0.02], [0.3, 0.2], [0.05, 0.0])
    (tx, ty), (kx, ky) = PC.t_prime, PC.kappa
    kdx, kdy = (1 / (W * np.tanh(W * tp)) for tp in (tx, ty))
    np.testing.assert_allclose(
        p, [0.1 + kdx * 0.3 + kx * 0.05, -0.02 + kdy * 0.2 + ky * -0.02], rtol=1e-12
    )


def test_table1_eigenvalues_below_one_and_states_converge():
    T = PC.phases.swing_s  # the paper's T of eq. (22)
    ev = closed_loop_eigenvalues(W, T, 0.2, 0.16)  # Table 1
    assert np.all(ev < 1.0) and ev[0] > 0.5
    # the configured t' (0.25 s) against the whole step period (swing + 2 transitions +
    # double stance = 0.40 s): both eigenvalues inside the unit circle with a margin
    ph = PC.phases
    step = ph.swing_s + 2 * ph.transition_s + ph.double_stance_s
    tvr = TVRPlanner.from_config(PC)
    for axis in (0, 1):
        ev_step = tvr.eigenvalues(step, axis=axis)
        assert ev_step[0] < 0.9, ev_step
        tp, k = PC.t_prime[axis], PC.kappa[axis]
        np.testing.assert_allclose(ev_step, closed_loop_eigenvalues(W, step, tp, k))
    # iterate the real LIP (integrator), placing the foot with eq. (26) each step
    target = 0.3
    x = np.array([-0.1, 0.5])
    norms = []
    for _ in range(60):
        p = x[0] + x[1] / (W * np.tanh(W * 0.2)) + 0.16 * (x[0] - target)
        x = rk4_lip(x[0], x[1], p, W, T, n=400)
        norms.append(np.hypot(x[0] - target, x[1]))
    assert norms[-1] < 1e-3 * norms[0]
    # the map is the matrix A + B K
    m = closed_loop_matrix(W, T, 0.2, 0.16)
    y = np.array([0.05, -0.2])
    p = (1.16) * y[0] + y[1] / (W * np.tanh(W * 0.2))
    np.testing.assert_allclose(m @ y, rk4_lip(y[0], y[1], p, W, T), atol=1e-10)


def test_sign_conventions():
    """kappa > 0 (ours) stabilises, the opposite sign does not; eq. (34)'s A - BK is unstable."""
    T = PC.phases.swing_s
    assert closed_loop_eigenvalues(W, T, 0.2, -0.16)[0] > 1.0
    a, b = lip_matrices(W, T)
    k = np.array([[1.16, 1 / (W * np.tanh(W * 0.2))]])
    assert np.max(np.abs(np.linalg.eigvals(a - b @ k))) > 1.0
    # T = 2 t': the period-2 sway mode is exactly neutral (|eig| = 1)
    assert closed_loop_eigenvalues(W, 0.4, 0.2, 0.16)[0] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("side", ["right", "left"])
def test_step_limits_never_violated(side):
    rng = np.random.default_rng(7 if side == "right" else 8)
    tvr = TVRPlanner.from_config(PC)
    lim = tvr.limits
    for _ in range(2000):
        stance = rng.uniform(-1, 1, 2)
        com = stance + rng.uniform(-0.4, 0.4, 2)
        vel = rng.uniform(-2, 2, 2)
        heading = rng.uniform(-np.pi, np.pi) if rng.random() < 0.3 else 0.0
        target = WalkingTarget(tuple(rng.uniform(-1, 1, 2)), tuple(rng.uniform(-0.5, 0.5, 2)))
        step = tvr.plan(0.0, com, vel, stance, side, rng.uniform(0, 0.2), target, heading)
        assert lim.contains(step.position, stance, side, heading, tol=1e-9)
        c, s = np.cos(heading), np.sin(heading)
        d = np.array([[c, s], [-s, c]]) @ (step.position - stance)
        lat = d[1] if side == "left" else -d[1]
        assert lat >= PC.step_limits.y[0] - 1e-9  # never closer than the minimum
        if lim.contains(step.unclipped, stance, side, heading):
            np.testing.assert_allclose(step.position, step.unclipped)


def test_inward_recovery_step_lands_at_minimum_lateral_distance():
    """Fig. 10: a right step that would cross under the left stance foot lands 10 cm away."""
    tvr = TVRPlanner.from_config(PC)
    stance = np.array([0.0, 0.1])
    step = tvr.plan(0.0, [0.0, 0.08], [0.0, 0.6], stance, "right", 0.0, WalkingTarget((0, 0.0)))
    assert step.unclipped[1] > stance[1]  # TVR wants the foot on the wrong side
    assert step.position[1] == pytest.approx(stance[1] - PC.step_limits.y[0])
    assert step.clipped == (False, True)


def test_bad_input_rejected():
    tvr = TVRPlanner.from_config(PC)
    with pytest.raises(ValueError, match="not finite"):
        tvr.plan(0.0, [np.nan, 0], [0, 0], [0, 0], "left", 0.1, WalkingTarget((0, 0)))
    with pytest.raises(ValueError, match="swing side"):
        tvr.plan(0.0, [0, 0], [0, 0], [0, 0], "middle", 0.1, WalkingTarget((0, 0)))
    with pytest.raises(ValueError):
        StepLimits((0.3, -0.3), (0.1, 0.5))


def test_step_width_gives_a_period_two_orbit_of_that_width():
    """Stepping in place on the exact LIP with a nominal width: the feet converge to +/- w / 2
    about the target, unclipped; the offset leaves A + B K (eq. 27) as it is."""
    width = 0.2
    pc = load_robot("mercury", {"planner": {"step_width": width}}).planner
    tvr = TVRPlanner.from_config(pc)
    assert TVRPlanner.from_config(PC.model_copy(update={"step_width": 0.0})).lateral_offset == 0
    target = WalkingTarget((0.0, 0.0))
    # off the orbit: 3 cm to the side, sway speed 0.15 m/s at a landing on the right foot
    com, vel, stance, side = (
        np.array([0.0, 0.03]),
        np.array([0.0, 0.15]),
        np.array([0.0, -0.1]),
        "left",
    )
    feet = []
    for _ in range(60):
        step = tvr.plan(0.0, com, vel, stance, side, 0.0, target)
        assert not any(step.clipped)
        stance = step.position
        feet.append(stance)
        com, vel = (np.array(a) for a in lip_state(com, vel, stance, W, pc.step_time_s))
        side = "left" if side == "right" else "right"
    np.testing.assert_allclose(np.abs(np.array(feet[-4:])[:, 1]), 0.5 * width, atol=1e-6)
    np.testing.assert_allclose(np.array(feet[-4:])[:, 0], 0.0, atol=1e-6)
    assert feet[-1][1] * feet[-2][1] < 0  # alternating sides
