"""Innovation gate on the base filter's MoCap and leg-kinematics updates, and its recovery
(the filter of paper 6.3, services.estimator.base).

Why: the filter trusts every finite measurement at its nominal weight. One LED read 0.3 m off
(a swapped or reflected marker, inside every sanity bound) for 20 frames moved the estimate
5.1-5.9 cm (Mercury stepping in place on the plant; 7.4 cm in a review's 20-frame case); a false
contact or a slipping foot drags the base the same way through the legs. With the gate: 1.3 mm,
the error it had before the outlier.

Gate. Each measurement is tested on its own against the filter's prediction before any of
the tick's updates (so the verdicts do not depend on their order): d^2 = |y|^2 / s, with y
the 3-axis innovation and s = H P H^T + r its per-axis variance (isotropic, shared by the
axes), chi-square with 3 dof when the filter's model holds. The position filter takes the
orientation as exact, so s also carries the orientation's error (TriadCorrection.variance:
large after a start from one triad, when a single frame's orientation is ~2 deg off) times
the lever arm (|b_led|^2; for a foot |R p_foot^base|^2, now and at its touchdown). On the
plant LED d^2 is then chi-square as the model says (mean 2.99, p99 11.4).
- MoCap: per LED (y = p_led - R b_led - p), so one bad LED is refused and the others still
  enter; a refused LED is counted 'mocap_gate', is not held for the 'inflate' occlusion
  policy, and its frame is not used for the orientation correction (only frames whose every
  LED passed are).
- Legs: per stance foot (y = R p_foot^base - (f - p)); counted 'leg_gate'.

Arming. Right after a start from one MoCap triad the filter is not consistent: the position
filter takes the orientation as exact while the triad's running mean is still converging, and
its position error reaches 30 times its sigma within the first 0.15 s (seeded walks; under 10
after 0.2 s). A gate would refuse good LEDs there, so it acts only once the orientation is
worth `arm_frames` frames (100: 0.2 s at 500 Hz); a trusted start (`initialize`) is armed at
once, a reset that replaced the orientation waits again.

Recovery. A gate alone can lock a filter out for good: once the estimate has drifted (leg
odometry through a long occlusion, a bad start) or the world moved (the robot was carried,
MoCap recalibrated), every good measurement looks like an outlier. So:
- MoCap: after `mocap_recovery_frames` consecutive frames in which every fresh LED was
  refused, the next frame whose LEDs are a consistent triad (a rigid-body fit of the body's
  LED positions to them leaves a residual within `rigid_chi2`: a swapped, reflected or
  displaced LED fails this, a drifted filter does not change it) resets the base position
  from that frame with the initial position variance, uncorrelated with the rest, and raises
  the velocity variance to the initial one. The orientation is kept if it explains the
  frame's LEDs as well as the fit does (same test), else it is reset to the fit's and its
  running mean restarts, as at start-up. A frame that is not consistent never resets: counted
  'mocap_rigid'. The filter starts only from a consistent frame, too.
- Legs: after `leg_recovery_ticks` consecutive refused ticks, a stance foot is re-anchored
  from the base estimate and its kinematics, exactly as at touchdown. A clone carries no
  information into the base (services.estimator.kalman.clone), so this can never pull the
  base estimate: it only gives up the leg odometry's memory of where that foot was, which is
  what a slipped foot (or a base that was reset under it) needs.
Recoveries are counted in BaseEstimator.recovered ('mocap', 'leg').

The time to recover from a position error beyond the gate is therefore bounded by
`mocap_recovery_frames` MoCap periods plus the next consistent frame (50 ms + 2 ms with
Mercury's 25 frames at 500 Hz), plus `leg_recovery_ticks` control ticks for the feet.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from wblc_hil.services.config.estimator import InnovationGate
from wblc_hil.services.estimator.orientation import triad_rotation


class Gate:
    """The gate's thresholds and its consecutive-refusal counters (module docstring)."""

    def __init__(self, params: InnovationGate, n_feet: int, leds: np.ndarray, mocap_var: float):
        self.params = params
        self.mocap_chi2 = params.mocap_chi2
        self.leg_chi2 = params.leg_chi2
        self.leds = leds
        self.mocap_var = mocap_var
        # the rigid test's threshold per LED count: the tail probability of rigid_chi2 at
        # 3 dof, at 3n - 6 dof (n = 3: rigid_chi2 itself)
        tail = chi2.sf(params.rigid_chi2, 3)
        self._rigid = {
            n: params.rigid_chi2 if n == 3 else float(chi2.isf(tail, 3 * n - 6))
            for n in range(3, len(leds) + 1)
        }
        self.leg_out = [0] * n_feet
        self.mocap_out = 0
        self.frames = 0

    def reset(self, orientation_frames: int) -> None:
        """A (re)start whose orientation is worth `orientation_frames` MoCap frames (1: one
        triad; a trusted pose: many)."""
        self.leg_out = [0] * len(self.leg_out)
        self.mocap_out = 0
        self.frames = orientation_frames

    @property
    def armed(self) -> bool:
        """The gate acts once the orientation is worth `arm_frames` frames (module docstring)."""
        return self.frames >= self.params.arm_frames

    def rigid_fit(self, ok: np.ndarray, world: np.ndarray):
        """(R, p, consistent) of the rigid-body fit of the body LEDs `ok` to their world
        positions; raises ValueError if they are collinear (triad_rotation)."""
        body = self.leds[ok]
        R = triad_rotation(body, world)
        p = np.mean(world - body @ R.T, axis=0)
        return R, p, self.consistent(body, world, R)

    def consistent(self, body: np.ndarray, world: np.ndarray, R: np.ndarray) -> bool:
        """Do the LEDs fit the body with orientation R (best position) within rigid_chi2?"""
        r = world - body @ R.T
        r = r - r.mean(axis=0)
        return float(np.sum(r * r)) / self.mocap_var <= self._rigid[len(body)]
