"""Base state estimator parameters (paper section 6.3): the filter's tuning, not the sensors.

The sensors' true figures live in `sensors:`; these are the noise levels the Kalman filter
assumes (they include model errors the sensor figures do not: lever arms, calibration,
orientation error), the occlusion policy and the contact detectors.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from wblc_hil.services.config.base import Strict


class MocapFusion(Strict):
    """How body-LED positions enter the filter."""

    position_noise: float | None = Field(
        default=None,
        gt=0,
        description="1-sigma per axis of one LED position, m; None: sensors.mocap.position_noise",
    )
    occlusion: Literal["skip", "inflate"] = Field(
        default="skip",
        description="occluded LED: 'skip' it, or 'inflate' = feed its last valid position with "
        "the variance times occluded_variance_scale (the authors' 1e5-instead-of-1)",
    )
    occluded_variance_scale: float = Field(default=1.0e5, ge=1.0)
    max_age_s: float = Field(
        default=0.01, gt=0, description="a frame older than this at the tick is stale: rejected"
    )
    orientation_time_constant_s: float = Field(
        default=2.0,
        ge=0,
        description="complementary correction of the gyro-integrated orientation toward the LED "
        "triad's orientation; 0 = gyro only after initialisation",
    )
    orientation_rate_hz: float = Field(
        default=50.0, gt=0, description="rate of that correction once past its running mean"
    )


class LegKinematicsFusion(Strict):
    """Stance-foot leg kinematics: base = foot (held in world since touchdown) - R p_foot^base."""

    position_noise: float = Field(
        default=0.002, gt=0, description="1-sigma per axis of R p_foot^base (encoders + model), m"
    )
    foot_slip_noise: float = Field(
        default=0.002, ge=0, description="random walk of a stance foot in the world, m/sqrt(s)"
    )


class ContactDetection(Strict):
    """Contact states from switches (Mercury) or ankle joint velocity (DRACO)."""

    method: Literal["switch", "ankle_velocity"] = "switch"
    release_debounce_s: float = Field(
        default=0.0, ge=0, description="switch must read open this long to report lift-off"
    )
    ankle_velocity_threshold: float = Field(
        default=1.0, gt=0, description="|ankle rate| at impact that signals touchdown, rad/s"
    )
    ankle_blind_s: float = Field(
        default=0.05, ge=0, description="ignore ankle rate this long after a swing starts"
    )
    ankle_debounce_s: float = Field(default=0.0, ge=0)
    force_threshold_n: float | None = Field(
        default=None,
        gt=0,
        description="method 'switch': a foot whose leg torques imply a normal force above this "
        "is in contact too, switch open or not (services.estimator.contact); None: switches only",
    )
    force_hold_s: float = Field(
        default=0.02,
        ge=0,
        description="...for this long without a break (a swing leg's own oscillation reads as "
        "load for a few ms)",
    )

    @model_validator(mode="after")
    def _force_with_switches(self) -> ContactDetection:
        if self.force_threshold_n is not None and self.method != "switch":
            raise ValueError(
                "force_threshold_n backs up the contact switches: it needs method 'switch', "
                f"got {self.method!r}"
            )
        return self


# chi-square quantiles, 3 degrees of freedom (one 3-axis innovation): 99% and 1 - 1e-6
CHI2_3DOF_99 = 11.34
CHI2_3DOF_1E6 = 30.66


class InnovationGate(Strict):
    """Mahalanobis (chi-square) gate on the MoCap and leg-kinematics updates, and the recovery
    that keeps it from locking a drifted filter out (services.estimator.gate has the design).

    Thresholds are on d^2 = |y|^2 / s of one 3-axis innovation y with per-axis variance s
    (the filter's own prediction, HPH^T + r): chi-square with 3 degrees of freedom if the
    filter's model holds. At 30.66 a good measurement is refused with probability 1e-6."""

    enabled: bool = Field(
        default=True, description="False: every finite measurement is fused (no gate, no recovery)"
    )
    mocap_chi2: float = Field(
        default=CHI2_3DOF_1E6,
        ge=CHI2_3DOF_99,
        description="per LED: a fresh LED with a larger d^2 is refused ('mocap_gate'); below "
        "the chi-square 99% quantile (11.34) the gate would refuse > 1% of good LEDs",
    )
    leg_chi2: float = Field(
        default=CHI2_3DOF_1E6,
        ge=CHI2_3DOF_99,
        description="per stance foot: kinematics with a larger d^2 is refused ('leg_gate')",
    )
    rigid_chi2: float = Field(
        default=CHI2_3DOF_1E6,
        ge=CHI2_3DOF_99,
        description="a frame's LEDs are a consistent triad if the rigid-body (Kabsch) fit of "
        "the body LEDs to them leaves sum |residual|^2 / sigma_LED^2 at most this; for 3 LEDs "
        "(3 dof: 9 coordinates, 6 pose); with more LEDs, the quantile of the same tail "
        "probability at 3n - 6 dof. Only a consistent frame starts the filter or resets it",
    )
    arm_frames: int = Field(
        default=100,
        ge=0,
        description="the gate acts once the orientation is worth this many MoCap frames since "
        "a start from one triad (before that the position filter, which takes the orientation "
        "as exact, is overconfident: services.estimator.gate); a trusted start is armed at once",
    )
    mocap_recovery_frames: int = Field(
        default=25,
        ge=1,
        description="after this many consecutive frames in which every LED was refused, the "
        "next consistent frame (>= 3 LEDs) resets the base position (and the orientation if "
        "the LEDs contradict it) with the initial covariance ('mocap' in `recovered`)",
    )
    leg_recovery_ticks: int = Field(
        default=15,
        ge=1,
        description="after this many consecutive refused ticks a stance foot is re-anchored "
        "from the base estimate and its kinematics, as at touchdown ('leg' in `recovered`)",
    )


class StreamBounds(Strict):
    """The estimator service (services.estimator.service): how long it waits for a tick's
    inputs and how long it rides through a missing stream before it stops publishing (the
    wblc then holds a safe posture). Gaps are robot time since the stream's last fresh sample."""

    input_wait_s: float = Field(
        default=0.1,
        gt=0,
        description="wall time without input after which an incomplete tick is processed with "
        "what it has (multi-process only; in one process: when the system is quiescent)",
    )
    max_pending_ticks: int = Field(
        default=4, ge=1, description="incomplete ticks held; beyond this the oldest is processed"
    )
    max_imu_gap_s: float = Field(
        default=0.01, gt=0, description="IMU missing this long: the held sample is no longer safe"
    )
    max_contacts_gap_s: float = Field(default=0.01, gt=0, description="contact switches")
    max_joint_gap_s: float = Field(
        default=0.01, gt=0, description="any joint without a fresh encoder reading this long"
    )
    max_mocap_gap_s: float = Field(
        default=1.0, gt=0, description="no MoCap LED seen this long (leg odometry drifts)"
    )
    max_position_std: float = Field(default=0.02, gt=0, description="1-sigma per axis, m")
    max_velocity_std: float = Field(default=0.1, gt=0, description="1-sigma per axis, m/s")


class Estimator(Strict):
    """Kalman filter on base position/velocity with stance-foot states (paper 6.3)."""

    accel_noise_density: float = Field(
        default=0.05,
        gt=0,
        description="process noise of the accelerometer input incl. lever-arm and tilt "
        "errors, m/s^2/sqrt(Hz)",
    )
    gyro_range_rad_s: float = Field(
        default=35.0,
        gt=0,
        description="largest plausible |gyro| per axis (2000 deg/s): a larger sample is a "
        "corrupt packet, refused ('imu_range') and the last valid one held",
    )
    accel_range_m_s2: float = Field(
        default=300.0,
        gt=0,
        description="largest plausible |accel| per axis (~30 g; Mercury peaks near 4 g at "
        "touchdown): beyond it, refused ('imu_range') and the last valid sample held",
    )
    initial_position_std: float = Field(default=0.01, gt=0, description="m")
    initial_velocity_std: float = Field(default=0.05, gt=0, description="m/s")
    max_gap_s: float = Field(
        default=0.02, gt=0, description="a tick gap longer than this is counted as a time gap"
    )
    mocap: MocapFusion = MocapFusion()
    leg: LegKinematicsFusion = LegKinematicsFusion()
    gate: InnovationGate = InnovationGate()
    contact: ContactDetection = ContactDetection()
    streams: StreamBounds = StreamBounds()
