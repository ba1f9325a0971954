"""Controller (WBLC, paper Tables 3-4) and planner (TVR, Tables 1-2, section 6.1) parameters."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from wblc_hil.services.config.base import Strict, Vec3, check_range

Vec2 = tuple[float, float]


class ContactWeights(Strict):
    """Diagonal weights of one foot's block in eq. (11): W_r (reaction) and W_c (acceleration)."""

    w_r: tuple[float, float, float] = Field(description="x, y, z reaction-force weights")
    w_c: float = Field(gt=0, description="contact-acceleration weight")
    fz_max: float = Field(ge=0, description="normal force upper bound, eq. (13), N")

    @field_validator("w_r")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError(f"weights must be > 0, got {v}")
        return v


class Sinusoid(Strict):
    """x(t) = amplitude sin(2 pi t / period): a task target's motion (e.g. the hand's)."""

    amplitude: Vec3 = Field(description="per axis, m (or rad)")
    period_s: float = Field(gt=0)


class FrameTaskConfig(Strict):
    """One configured task on a frame of the control model (services.wbc.tasks.FrameTask),
    after the swing foot in priority (paper section 7: torso and head orientation, hand)."""

    name: str
    frame: str = Field(description="a body or site of the control model (a limb's task frame)")
    kind: Literal["orientation", "position", "relative_position"]
    target: Vec3 = Field(
        description="orientation: world roll, pitch, yaw (yaw added to the body task's); "
        "position: world, m; relative_position: frame less base origin in the body task's "
        "yaw frame, m"
    )
    motion: Sinusoid | None = Field(
        default=None, description="added to the target (not orientation)"
    )

    @model_validator(mode="after")
    def _motion(self) -> FrameTaskConfig:
        if self.motion is not None and self.kind == "orientation":
            raise ValueError(f"tasks.{self.name}: an orientation target takes no motion")
        return self


class Wbc(Strict):
    """WBLC: KinWBC (eq. 1-10) and DynWBC (eq. 11-18)."""

    rate_hz: float = Field(gt=0, description="control loop rate")
    svd_threshold: float = Field(gt=0, lt=1, description="singular values below are zeroed")
    body_height: float = Field(gt=0, description="base height above the stance foot, m")
    body_pitch: float = Field(description="nominal body pitch, rad")
    kp_body: float = Field(ge=0, description="eq. (17) gain on the floating-base DoF, 1/s^2")
    kd_body: float = Field(ge=0, description="eq. (17) gain on the floating-base DoF, 1/s")
    kp_joint: float = Field(ge=0, description="eq. (17) joint-space position gain, 1/s^2")
    kd_joint: float = Field(ge=0, description="eq. (17) joint-space velocity gain, 1/s")
    w_qdd: float = Field(gt=0, description="W_qdd, eq. (11)")
    w_qdd_base: float | None = Field(
        default=None,
        gt=0,
        description="W_qdd of eq. (11) on the 6 floating-base rows (None: w_qdd, the paper's "
        "uniform weight)",
    )
    stance: ContactWeights
    swing: ContactWeights
    mu: float = Field(gt=0, description="friction pyramid coefficient, eq. (12)")
    qp_torque_limit: float = Field(gt=0, description="|tau| bound in eq. (18), N m")
    solver: Literal["piqp", "daqp", "quadprog", "proxsuite"] = Field(
        default="daqp",
        description="DynWBC's QP backend: daqp (dual active set, exact, fastest here), piqp, "
        "quadprog or proxsuite (services.wbc.qp)",
    )
    qp_tolerance: float = Field(default=1e-8, gt=0, lt=1e-2)
    qp_max_iter: int = Field(default=200, ge=1, description="QP iteration limit")
    formulation: Literal["full", "reduced"] = Field(
        default="reduced",
        description="full: eq. (11)-(18) as written; reduced: same QP, (14)-(15) eliminated",
    )
    contact_model: Literal["soft", "hard"] = Field(
        default="soft", description="soft: paper (weights); hard: xdd_c = 0 for stance feet"
    )
    body_yaw: bool = Field(default=False, description="add R_z to the body task (DRACO)")
    held_joints: dict[str, float] = Field(
        default_factory=dict,
        description="joint -> position (rad) held by a lowest-priority joint task (paper 7.3: "
        "DRACO's hip yaw)",
    )
    heading_joints: dict[str, str] = Field(
        default_factory=dict,
        description="side -> the joint that turns that foot about the vertical (DRACO's hip "
        "yaw): a lowest-priority joint task turns the body to the planned heading through the "
        "stance feet and the swing foot to the heading planned for its landing "
        "(services.wbc.walking); a joint also in held_joints is held instead",
    )
    contact_null_space: bool = Field(
        default=True, description="KinWBC starts in the stance contact's null space (N_0)"
    )
    swing_tilt_velocity: float = Field(
        default=0.0,
        ge=0,
        le=1,
        description="swing foot task: desired velocity less this fraction of what the body's "
        "roll and pitch rates move the foot by (services.wbc.tasks.SwingFootTask); 0: the paper",
    )
    tasks: list[FrameTaskConfig] = Field(
        default_factory=list,
        description="frame tasks after the swing foot, highest priority first (Valkyrie's "
        "torso, hand, head); the joint task (held_joints) stays last",
    )
    swing_foot_orientation: bool = Field(
        default=False,
        description="the swing foot task also holds the foot's orientation (flat, at the body "
        "task's yaw): the Atlas/Valkyrie task set of paper section 7, for actuated ankles",
    )

    @model_validator(mode="after")
    def _weights_order(self) -> Wbc:
        if self.swing.w_c >= self.stance.w_c:
            raise ValueError("swing.w_c must be below stance.w_c (Table 4)")
        if self.swing.fz_max >= self.stance.fz_max:
            raise ValueError("swing.fz_max must be below stance.fz_max (Table 4, eq. 13)")
        return self


class StepLimits(Strict):
    """Kinematic limits on the landing point relative to the stance foot (Fig. 10 caption)."""

    x: Vec2 = Field(description="forward/back range, m")
    y: Vec2 = Field(description="lateral distance from the stance foot: (min, max), m")

    _x = field_validator("x")(check_range)
    _y = field_validator("y")(check_range)

    @field_validator("y")
    @classmethod
    def _y_positive(cls, v: Vec2) -> Vec2:
        if v[0] < 0:
            raise ValueError(f"minimum lateral distance must be >= 0, got {v[0]}")
        return v


class Phases(Strict):
    """Temporal parameters of walking, paper Table 2."""

    double_stance_s: float = Field(gt=0)
    transition_s: float = Field(gt=0)
    swing_s: float = Field(gt=0)
    lift_s: float = Field(gt=0, description="bring-up: body lift to the standing height")
    initial_hold_s: float = Field(ge=0, description="bring-up: standing before the first step")


class Swing(Strict):
    height: float = Field(gt=0, description="swing apex, m")
    default_lateral: float = Field(gt=0, description="default target |y| from the base, m")
    landing_depth: float = Field(ge=0, description="target below the ground, m")
    end_velocity_z: float = Field(le=0, description="vertical velocity at planned touchdown")
    end_acceleration_z: float = Field(description="vertical acceleration at planned touchdown")
    descend_speed: float = Field(gt=0, description="after the planned time, m/s")
    min_fraction_before_contact: float = Field(
        ge=0, le=1, description="contact ends the swing only after this fraction of it"
    )
    default_target: Literal["base", "tvr"] = Field(
        default="base",
        description="what the first half of a swing aims at: 'base', the paper's predefined "
        "default location (below the base, +/- default_lateral); 'tvr', the TVR footstep "
        "(eq. 26) evaluated at lift-off, so that the mid-swing decision re-plans the swing only "
        "by what the CoM state did in the first half (services.planner.state_machine)",
    )


class Redecide(Strict):
    """Late TVR re-decisions (not in the paper, which decides once at mid-swing): between the
    mid-swing decision and `until_fraction` of the swing, eq. (26) is evaluated again every
    tick, and when its landing point has moved outward (away from the stance foot, in the
    heading frame) by more than `lateral_m`, the swing is re-planned to land that much wider,
    e.g. after a ball hits the body just past mid-swing (services.planner.state_machine)."""

    until_fraction: float = Field(
        gt=0.5, lt=1, description="last re-decision, as a fraction of the swing time"
    )
    lateral_m: float = Field(gt=0, description="outward move that re-plans the swing, m")


class Uncertainty(Strict):
    """Section 5.2 analysis settings (Fig. 5). Defaults are the paper's values."""

    step_limit: float = Field(
        default=0.5, gt=0, description="|p| bound of the analysis (5.2 assumption 1), m"
    )
    step_time_s: float | None = Field(
        default=None, gt=0, description="T of eq. (22-24); None: phases.swing_s (the paper's T)"
    )
    lyapunov_q: tuple[float, float] = Field(
        default=(1.0, 1.0), description="diag Q of A_cc^T P A_cc - P = -Q (P of eq. 32)"
    )
    error_sets: tuple[tuple[float, float], ...] = Field(
        default=((0.045, 0.03), (0.01, 0.007)),
        description="(eta_M, delta_M) pairs drawn in the figure (paper: before/after upgrade)",
    )

    @field_validator("lyapunov_q")
    @classmethod
    def _q_positive(cls, v: tuple[float, float]) -> tuple[float, float]:
        if min(v) <= 0:
            raise ValueError(f"Q must be positive definite, got diag {v}")
        return v

    @field_validator("error_sets")
    @classmethod
    def _errors_nonnegative(
        cls, v: tuple[tuple[float, float], ...]
    ) -> tuple[tuple[float, float], ...]:
        for eta, delta in v:
            if eta < 0 or delta < 0:
                raise ValueError(f"error bounds must be >= 0, got eta {eta}, delta {delta}")
        return v


class Planner(Strict):
    """TVR (eq. 21-28, Table 1) and the walking state machine (section 6.1)."""

    height: float = Field(gt=0, description="LIP height h, m")
    gravity: float = Field(default=9.81, gt=0, description="g of eq. (21), m/s^2")
    t_prime: Vec2 = Field(description="velocity reversal time t' (x, y), s")
    kappa: Vec2 = Field(description="bias toward the target (x, y), eq. (26)")
    step_limits: StepLimits
    phases: Phases
    swing: Swing
    first_swing: Literal["right", "left"] = "right"
    step_width: float = Field(
        default=0.0,
        ge=0,
        description="nominal lateral foot distance stepping in place, m (services.planner.tvr); "
        "0: eq. (26) as written",
    )
    com_estimate: Literal["base_point", "model"] = Field(
        default="base_point",
        description="the CoM TVR plans on: 'base_point', the paper's (6.3) fixed torso point, "
        "or 'model', the control model's CoM at the estimated state (legs heavy against the "
        "body: a swinging leg moves the CoM against the base point)",
    )
    prediction_transition_fraction: float = Field(
        ge=0, le=1, description="horizon = remaining swing + this fraction of the transition"
    )
    fz_max_blend: Literal["linear", "cosine"] = Field(
        default="cosine",
        description="Fz_max ramp in a transition: linear (paper) or (1-cos)/2 (authors' code)",
    )
    uncertainty: Uncertainty = Field(default_factory=Uncertainty)
    redecide: Redecide | None = Field(
        default=None, description="late TVR re-decisions; None: one decision (the paper)"
    )

    @property
    def step_time_s(self) -> float:
        """One step, landing to landing: swing + two transitions + double stance (Table 2)."""
        ph = self.phases
        return ph.swing_s + ph.transition_s * 2 + ph.double_stance_s

    @model_validator(mode="after")
    def _t_prime_in_step(self) -> Planner:
        step = self.step_time_s
        for t in self.t_prime:
            if not 0 < t < step:
                raise ValueError(f"t_prime {t} must lie in (0, step period {step:.3f} s)")
        from wblc_hil.services.planner.lip import lip_omega
        from wblc_hil.services.planner.tvr import closed_loop_eigenvalues, step_width_offset

        omega = lip_omega(self.gravity, self.height)
        if self.step_width > 0:  # the offset must exist (services.planner.tvr)
            step_width_offset(omega, step, self.t_prime[1], self.kappa[1], self.step_width)
        for axis, t, k in zip("xy", self.t_prime, self.kappa, strict=True):
            eig = float(closed_loop_eigenvalues(omega, step, t, k).max())
            if eig >= 1.0:  # eq. 27: the footstep loop x_{k+1} = (A + B K) x_k must contract
                raise ValueError(
                    f"t_prime {t} and kappa {k} ({axis}): the TVR loop is not stable, "
                    f"max |eig(A + BK)| = {eig:.3f} >= 1 (step period {step:.3f} s, "
                    f"LIP height {self.height} m)"
                )
        return self
