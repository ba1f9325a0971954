"""Section 5.2 with the error bounds observed in a run: the uncertainty ball (eq. 40) the
observed estimation errors imply, and the feasible strip (eq. 41)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from wblc_hil.services.analysis.metrics import align_previous, reference_path
from wblc_hil.services.analysis.runlog import RunData
from wblc_hil.services.planner.lip import lip_matrices, lip_omega
from wblc_hil.services.planner.tvr import WalkingTarget, step_width_offset, tvr_gain
from wblc_hil.services.util.stats import pct


def nominal_orbit_y(cfg, side: int) -> tuple[float, float]:
    """(y - y_des, ydot) at the touchdown of a foot of `side` on the period-2 orbit the step
    width offset b sets up (services/planner/tvr.py): x_k = -(I + A_c)^-1 B s b, s = +1 for a
    left foot. Deviations from it obey the error dynamics of section 5 (A_c unchanged)."""
    pc = cfg.planner
    if not pc.step_width:
        return 0.0, 0.0
    omega = lip_omega(pc.gravity, pc.height)
    T = pc.step_time_s
    b_off = step_width_offset(omega, T, pc.t_prime[1], pc.kappa[1], pc.step_width)
    a, b = lip_matrices(omega, T)
    a_c = a + b @ tvr_gain(omega, pc.t_prime[1], pc.kappa[1])
    s = 1.0 if side == 1 else -1.0
    x = -np.linalg.solve(np.eye(2) + a_c, b[:, 0] * s * b_off)
    return float(x[0]), float(x[1])


def uncertainty_report(
    cfg, d: RunData, est: dict[str, NDArray] | None, state_t: NDArray, state: NDArray,
    state_vel: NDArray, segments: list[WalkingTarget], robot: str,
) -> dict[str, Any]:  # fmt: skip
    """Section 5.2 with the error bounds observed in this run.

    eta_M (landing error, per axis) = max |actual - commanded| of the landings; delta_M (state
    error fed to the TVR, eq. 29's delta) = max over every footstep decision of |[dx, dxdot]|
    of the estimated base point against the true one. The ball of eq. (40) for those bounds,
    computed by services.planner.uncertainty.analyze with the inputs `wblc-hil uncertainty`
    uses (cfg.planner: T = uncertainty.step_time_s or phases.swing_s, t', kappa, step limit,
    Q), is compared with the strip of eq. (41), with the paper's error sets, and with the
    state actually reached at each landing (deviation from the nominal orbit)."""
    from wblc_hil.services.planner.uncertainty import analyze

    pc = cfg.planner
    omega = lip_omega(pc.gravity, pc.height)
    T = pc.uncertainty.step_time_s or pc.phases.swing_s
    limit = pc.uncertainty.step_limit
    lands = d.steps.landings
    out: dict[str, Any] = {
        "params": {
            "T": T,
            "omega": omega,
            "t_prime": list(pc.t_prime),
            "kappa": list(pc.kappa),
            "step_limit": limit,
            "lyapunov_q": list(pc.uncertainty.lyapunov_q),
        },
        "landing_error_m": {},
        "estimation_error": None,
        "observed": {},
        "paper_error_sets": [],
        "landing_states": {},
    }
    eta = {}
    for k, ax in enumerate("xy"):
        e = np.array([abs(x.actual[k] - x.commanded[k]) for x in lands])
        out["landing_error_m"][ax] = pct(e)
        eta[ax] = float(e.max()) if e.size else None
    delta: dict[str, float | None] = {"x": None, "y": None}
    if est is not None:
        ee: dict[str, Any] = {
            "position_m": pct(np.linalg.norm(est["pos"], axis=1)),
            "velocity_mps": pct(np.linalg.norm(est["vel"], axis=1)),
            "samples": len(est["t"]),
        }
        dec_t = np.array([t for t, *_ in d.steps.decisions])  # every TVR footstep (eq. 26)
        at = np.searchsorted(est["t"], dec_t - 1e-7) if dec_t.size else np.zeros(0, int)
        at = at[at < len(est["t"])]
        for k, ax in enumerate("xy"):
            state_err = np.hypot(est["pos"][:, k], est["vel"][:, k])
            ee[ax] = {
                "position_m": pct(np.abs(est["pos"][:, k])),
                "velocity_mps": pct(np.abs(est["vel"][:, k])),
                "state": pct(state_err),
                "at_decisions_max": float(state_err[at].max()) if at.size else None,
            }
            delta[ax] = ee[ax]["at_decisions_max"]
        out["estimation_error"] = ee
    for k, ax in enumerate("xy"):
        o: dict[str, Any] = {"eta_M": eta[ax], "delta_M": delta[ax]}
        if eta[ax] is not None and delta[ax] is not None:
            r = analyze(
                omega, T, pc.t_prime[k], pc.kappa[k], limit, eta[ax], delta[ax],
                pc.uncertainty.lyapunov_q,
            )  # fmt: skip
            o.update(
                radius=r.radius,
                strip_half_width=r.strip_half_width,
                contained=r.contained,
                eigenvalues=r.eigenvalues.tolist(),
                cli=f"wblc-hil uncertainty --robot {robot} --eta {eta[ax]!r} "
                f"--delta {delta[ax]!r} --axis {ax} --json",
            )
        out["observed"][ax] = o
    for e_m, d_m in pc.uncertainty.error_sets:
        row: dict[str, Any] = {"eta_M": e_m, "delta_M": d_m}
        for k, ax in enumerate("xy"):
            r = analyze(
                omega, T, pc.t_prime[k], pc.kappa[k], limit, e_m, d_m, pc.uncertainty.lyapunov_q
            )
            row[f"radius_{ax}"] = r.radius
            row[f"observed_within_{ax}"] = (
                None
                if eta[ax] is None or delta[ax] is None
                else bool(eta[ax] <= e_m and delta[ax] <= d_m)
            )
        out["paper_error_sets"].append(row)
    # the state at each landing relative to x_des (eq. 29's x_k), minus the nominal orbit
    if lands and len(state_t) and segments:
        idx = np.clip(align_previous(state_t, np.array([x.t for x in lands])), 0, None)
        xd = reference_path(segments, state_t[idx])
        for k, ax in enumerate("xy"):
            dev = np.column_stack([state[idx, k] - xd[:, k], state_vel[idx, k]])
            if ax == "y":
                dev -= np.array([nominal_orbit_y(cfg, x.side) for x in lands])
            norm = np.linalg.norm(dev, axis=1)
            radius = out["observed"][ax].get("radius")
            out["landing_states"][ax] = {
                "deviation": dev.tolist(),
                "norm": pct(norm),
                "inside_observed_ball": (
                    float(np.mean(norm[np.isfinite(norm)] <= radius)) if radius else None
                ),
            }
    return out
