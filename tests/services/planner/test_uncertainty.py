"""Section 5.2 uncertainty analysis: the ball of eq. (40) and the two-step Lyapunov decrease."""

import argparse
import io
import json
from contextlib import redirect_stdout

import numpy as np
import pytest

from wblc_hil.services.analysis import uncertainty_cli
from wblc_hil.services.config import load_robot
from wblc_hil.services.planner.lip import lip_omega
from wblc_hil.services.planner.uncertainty import analyze, two_step_state

PC = load_robot("mercury").planner
W = lip_omega(PC.gravity, PC.height)
T = PC.phases.swing_s


def _disk(rng, n, r):
    """n points uniform in a disk of radius r."""
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = r * np.sqrt(rng.uniform(0, 1, n))
    return np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


@pytest.mark.parametrize("eta,delta", [(0.01, 0.007), (0.045, 0.03)])
def test_lyapunov_decreases_outside_ball_monte_carlo(eta, delta):
    r = analyze(W, T, 0.2, 0.16, 0.5, eta, delta)
    rng = np.random.default_rng(2020)
    n = 10_000
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = r.radius * (1.0 + rng.exponential(0.5, n))  # strictly outside the ball
    xs = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    d1, d2 = _disk(rng, n, delta), _disk(rng, n, delta)
    e1, e2 = rng.uniform(-eta, eta, n), rng.uniform(-eta, eta, n)
    a_cc = r.closed_loop @ r.closed_loop
    bk, ab = r.b_matrix @ r.k, r.closed_loop @ r.b_matrix
    worst = -np.inf
    for i in range(n):
        x2 = two_step_state(r.a_matrix, r.b_matrix, r.k, xs[i], d1[i], d2[i], e1[i], e2[i])
        # eq. (31) == A_cc x + zeta of eq. (36)
        zeta = ab @ r.k @ d1[i] + bk @ d2[i] + ab[:, 0] * e1[i] + r.b_matrix[:, 0] * e2[i]
        np.testing.assert_allclose(x2, a_cc @ xs[i] + zeta, atol=1e-12)
        dv = x2 @ r.p @ x2 - xs[i] @ r.p @ xs[i]
        nx = np.linalg.norm(xs[i])
        bound = -r.bound.a * nx**2 + 2 * r.bound.b * nx + r.bound.c  # eq. (33)
        assert dv <= bound + 1e-12
        worst = max(worst, dv)
    assert worst < 0.0


def test_no_errors_no_ball_and_p_solves_lyapunov():
    r = analyze(W, T, 0.2, 0.16, 0.5, 0.0, 0.0)
    assert r.radius == 0.0
    a_cc = r.closed_loop @ r.closed_loop
    np.testing.assert_allclose(a_cc.T @ r.p @ a_cc - r.p, -np.eye(2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(r.p) > 0)
    assert r.bound.a == pytest.approx(1.0)
    # radius grows with the errors, and is linear in a common scale factor (b ~ s, c ~ s^2)
    r1 = analyze(W, T, 0.2, 0.16, 0.5, 0.01, 0.007).radius
    r2 = analyze(W, T, 0.2, 0.16, 0.5, 0.02, 0.014).radius
    assert r2 == pytest.approx(2 * r1, rel=1e-12)


def test_paper_fig5_containment():
    """Fig. 5(b): the pre-upgrade errors' ball leaves the strip, the upgraded one is inside."""
    before = analyze(W, T, 0.2, 0.16, 0.5, 0.045, 0.03)
    after = analyze(W, T, 0.2, 0.16, 0.5, 0.01, 0.007)
    assert not before.contained and after.contained
    # strip geometry: the strip edge point nearest the origin is exactly at |K x| = L
    n = after.k[0] / np.linalg.norm(after.k[0])
    edge = n * after.strip_half_width
    assert after.feasible(edge * (1 - 1e-9)) and not after.feasible(edge * (1 + 1e-9))


def test_unstable_parameters_rejected():
    with pytest.raises(ValueError, match="Schur"):
        analyze(W, T, 0.2, -0.16, 0.5, 0.01, 0.007)
    with pytest.raises(ValueError, match="error bounds"):
        analyze(W, T, 0.2, 0.16, 0.5, -0.01, 0.007)


def test_cli_json(tmp_path):
    p = argparse.ArgumentParser()
    uncertainty_cli.add_arguments(p)
    png = tmp_path / "fig5.png"
    args = p.parse_args(
        ["--robot", "mercury", "--eta", "0.01", "--delta", "0.007", "--json", "--plot", str(png)]
    )
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert uncertainty_cli.run(args) == 0
    out = json.loads(buf.getvalue())
    assert set(out["params"]) >= {"h", "T", "t_prime", "kappa", "step_limit"}
    assert out["params"]["h"] == PC.height and out["params"]["T"] == T
    m = np.array(out["closed_loop"])
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(m)))[::-1], out["eigenvalues"])
    assert np.array(out["P"]).shape == (2, 2)
    assert out["contained"] is True and out["radius"] > 0
    assert png.stat().st_size > 10_000
