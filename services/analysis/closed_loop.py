"""Plain-Python closed loop: the MuJoCo plant walked by the paper's controller, no middleware.

Per control tick t_k (1 / cfg.wbc.rate_hz):
  state at t_k (ground truth; the planner sees the base point, paper 6.3, never the true CoM
  unless asked) -> WalkingStateMachine (TVR, section 6.1) -> WalkingController (WBLC) ->
  eq. (20) (bridge.gateway.motor_setpoint) -> the board law eq. (19) with the actuator gains
  (Plant.set_motor_command), held over [t_k, t_k+1] (plant substeps).

Bring-up: the plant starts with the base held (Plant.set_support) in the standing pose at
walking height (the feet just above the floor); the planner's LIFT phase extends the legs to
the floor and loads them; the base is released at the scenario's support release time, by
default the first mid-swing TVR decision (services.config.scenario.first_decision_time, the
same default the distributed stack's plant uses). Contacts come from the feet's contact
switches (the plant's touch sensors through firmware_sim.sensors.ContactSwitches, as on the
robot).

Variants (services.analysis.experiments): `contact_model` "hard" runs DynWBC with xdd_c = 0 for the
feet in contact instead of the paper's soft contacts; `spring_compensation=False` sends the
link-side q_des itself as the motor position command instead of eq. (20)'s q_des + tau/k_s.

Measured: per touchdown the commanded TVR landing point vs the actual touchdown point
(horizontal), base drift, falls (base height or tilt out of bounds), controller time, and the
base yaw against the walking target's planned heading (a turn's yaw rate).

    python -m wblc_hil.services.analysis.closed_loop --robot mercury --duration 20 \
        [--scenario FILE.yaml]

prints one JSON object (the Result) on stdout, progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Literal

import mujoco
import numpy as np

from wblc_hil.bridge.gateway import motor_setpoint
from wblc_hil.firmware_sim.plant import ForceWindow, Plant, quat_xyzw_to_matrix
from wblc_hil.firmware_sim.sensors import ContactSwitches
from wblc_hil.services.config import RobotConfig, load_robot
from wblc_hil.services.config.scenario import (
    FallCriterion,
    Impulse,
    Scenario,
    first_decision_time,
    load_scenario,
)
from wblc_hil.services.estimator.contact import LegLoadContact
from wblc_hil.services.planner.plan import Phase
from wblc_hil.services.planner.service import planned_heading, walking_target
from wblc_hil.services.planner.state_machine import PlannerInput, WalkingStateMachine
from wblc_hil.services.robot.model import RobotModel
from wblc_hil.services.util.cli import positive_seconds
from wblc_hil.services.wbc.dynwbc import ContactModel
from wblc_hil.services.wbc.walking import WalkingController

StateSource = Literal["truth", "com"]
BRING_UP = (Phase.LIFT, Phase.HOLD)

DEFAULT_FALL = FallCriterion(min_base_height_m=0.5, max_tilt_rad=0.6)  # configs/scenarios


@dataclass
class Touchdown:
    side: str
    time: float
    commanded: tuple[float, float] | None  # TVR landing point (x, y)
    actual: tuple[float, float]  # contact point at the touchdown tick (x, y)
    error_m: float | None
    early: bool  # before the planned end of the swing
    clipped: tuple[bool, bool]  # the TVR step hit the step limits (x, y)
    supported: bool  # the base was still held (bring-up); not counted in the metrics


@dataclass
class Result:
    fell: bool
    fall_time: float | None
    fall_reason: str | None
    sim_time_s: float
    steps: int
    landing_error_m: dict[str, float | None]
    base_drift_m: float  # final horizontal distance of the base point from its start
    base_drift_max_m: float  # largest such distance during the walk
    heading_drift_max_rad: float  # largest |base yaw - yaw at release| during the walk
    # base yaw - planned heading (the walking target's psi(t)): at the end, largest in the walk
    heading_error_final_rad: float
    heading_error_max_rad: float
    clipped_steps: int
    qp_failures: int
    controller_us: dict[str, float]
    wall_time_s: float
    touchdowns: list[Touchdown] = field(default_factory=list)
    trace: dict[str, list] | None = None

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("trace")
        d["touchdowns"] = len(self.touchdowns)
        return d


def _rpy(quat_xyzw: np.ndarray) -> np.ndarray:
    R = quat_xyzw_to_matrix(quat_xyzw)
    return np.array(
        [
            np.arctan2(R[2, 1], R[2, 2]),
            -np.arcsin(np.clip(R[2, 0], -1, 1)),
            np.arctan2(R[1, 0], R[0, 0]),
        ]
    )


def _percentiles(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(x)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


class ClosedLoop:
    """The plant, the planner and the controller, advanced one control tick at a time."""

    def __init__(
        self,
        cfg: RobotConfig,
        scenario: Scenario | None = None,
        state: StateSource = "truth",
        *,
        model_error: bool = True,
        contact_model: ContactModel | None = None,
        spring_compensation: bool = True,
    ):
        """`contact_model`: DynWBC's contacts, default cfg.wbc.contact_model ("soft", the
        paper); `spring_compensation`: apply eq. (20) to the motor command (the paper) or send
        q_des as the motor position (the uncompensated baseline of Fig. 9d)."""
        if state not in ("truth", "com"):
            raise ValueError(f"state must be 'truth' or 'com', got {state!r}")
        self.cfg = cfg
        self.scenario = scenario
        self.state = state
        seed = cfg.seed if scenario is None else scenario.seed
        self.fall = DEFAULT_FALL if scenario is None else scenario.fall
        self.release_time = (
            first_decision_time(cfg) if scenario is None else scenario.support_release_time(cfg)
        )
        self._targets = [] if scenario is None else list(scenario.targets)
        self.plant = Plant(cfg, seed=seed)
        self.robot = RobotModel(cfg, model_error=model_error)
        self.planner = WalkingStateMachine(cfg)
        self.controller = WalkingController(cfg, self.robot, contact_model=contact_model)
        self.spring_compensation = spring_compensation
        self.motor_cmd: np.ndarray | None = None  # last motor position command (joint-referred)
        self.period = 1.0 / cfg.wbc.rate_hz
        self.substeps = max(1, round(self.period / self.plant.dt))
        names = cfg.joint_names
        self.k_s = np.array([cfg.actuator_of(n).spring_stiffness for n in names])
        self.kp = np.array([cfg.actuator_of(n).kp for n in names])
        self.kd = np.array([cfg.actuator_of(n).kd for n in names])
        m = self.plant.model
        self._touch = np.array(
            [
                m.sensor_adr[
                    mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"{s}_contact_switch")
                ]
                for s in cfg.sides
            ]
        )
        foot = cfg.body.leg.foot
        self.switches = ContactSwitches(
            foot.switch_threshold_n, cfg.sensors.contact_switch.debounce_s
        )
        # The estimator's force test behind the switches (estimator.contact.force_threshold_n),
        # here on the true orientation and the plant's spring torques.
        self.leg_load = LegLoadContact.from_config(cfg, self.robot)
        self._base_point = np.asarray(cfg.body.base.base_point, dtype=float)
        self._pending = [] if scenario is None else sorted(scenario.disturbances, key=lambda d: d.t)
        self._start_plant()
        self.tick = 0
        self.fell: str | None = None
        self.fall_time: float | None = None
        self.touchdowns: list[Touchdown] = []
        self.controller_us: list[float] = []
        self.qp_failures = 0
        self.walk_origin: np.ndarray | None = None
        self.drift_max = 0.0
        self.heading_origin: float | None = None
        self.heading_drift_max = 0.0
        self.heading_error = 0.0
        self.heading_error_max = 0.0
        self._plan = None
        self.trace: dict[str, list] | None = None

    def _start_plant(self) -> None:
        """Reset with the base where it will stand at walking height; hold it there."""
        p = self.plant
        g = p.ground_truth()
        height = g.base_pos[2] - g.contact_points[:, 2].mean()
        lift = self.cfg.wbc.body_height - height
        p.reset(clearance=self.cfg.plant.initial_clearance + max(lift, 0.0))
        p.set_support(True)

    # --- per tick -----------------------------------------------------------------------
    def planner_state(self, g) -> tuple[np.ndarray, np.ndarray]:
        """CoM stand-in seen by the planner: the base point (paper 6.3) or the true CoM."""
        if self.state == "com":
            return g.com.copy(), g.com_vel.copy()
        if self.cfg.planner.com_estimate == "model":  # the control model's CoM, true state
            return self.robot.com_state(g.q_pin(), g.v_pin())
        R = quat_xyzw_to_matrix(g.base_quat)
        r = R @ self._base_point
        vel = g.base_lin_vel + np.cross(R @ g.base_ang_vel, r)
        return g.base_point.copy(), vel

    def _apply_scenario(self, t: float, com: np.ndarray) -> None:
        """Walking targets and disturbances whose time has come (services.config.scenario)."""
        while self._targets and self._targets[0].t <= t + 1e-12:
            psi = planned_heading(self.planner.target, t)
            target = walking_target(self._targets.pop(0), t, com[:2], psi)
            self.planner.walking = target is not None
            if target is not None:
                self.planner.set_target(target)
        while self._pending and self._pending[0].t <= t + 1e-12:
            d = self._pending.pop(0)
            if isinstance(d, Impulse):
                imp = d.mass * d.speed * np.asarray(d.direction) / np.linalg.norm(d.direction)
                self.plant.apply_impulse(d.body, imp, np.asarray(d.point))
            else:
                w = ForceWindow(d.body, np.asarray(d.force, float), d.t, d.duration_s)
                w.point = np.asarray(d.point, float)
                self.plant.add_force(w)

    def _check_fall(self, g) -> None:
        z = float(g.base_pos[2])
        tilt = float(np.arccos(np.clip(quat_xyzw_to_matrix(g.base_quat)[2, 2], -1.0, 1.0)))
        if z < self.fall.min_base_height_m:
            self.fell = f"base height {z:.3f} m"
        elif tilt > self.fall.max_tilt_rad:
            self.fell = f"tilt {tilt:.3f} rad"
        if self.fell:
            self.fall_time = g.t

    def step(self) -> None:
        """One control tick: state at t_k -> command held over [t_k, t_k+1]."""
        p = self.plant
        g = p.ground_truth()
        t = g.t
        contact = self.switches.sample(t, p.data.sensordata[self._touch])
        if self.leg_load is not None:  # the estimator's backup of the switches, on truth
            R = quat_xyzw_to_matrix(g.base_quat)
            loaded = self.leg_load.update(t, R, g.q_joint, p.spring_torque())
            contact = np.asarray(contact, dtype=bool) | loaded
        com, com_vel = self.planner_state(g)
        self._apply_scenario(t, com)
        c0 = time.perf_counter()
        prev = self._plan
        heading = float(_rpy(g.base_quat)[2])  # the IMU's yaw: step limits follow it
        plan = self.planner.update(
            PlannerInput.make(t, tuple(contact), com, com_vel, g.contact_points, heading)
        )
        cmd = self.controller.step(t, g.q_pin(), g.v_pin(), plan)
        self.controller_us.append((time.perf_counter() - c0) * 1e6)
        if not cmd.ok:
            self.qp_failures += 1
        # eq. (20): the spring deflects by tau_ff / k_s, so the motor leads the link by that
        q_m = (
            motor_setpoint(cmd.q_des, cmd.tau_ff, self.k_s)
            if self.spring_compensation
            else cmd.q_des
        )
        self.motor_cmd = q_m
        p.set_motor_command(q_m, cmd.qd_des, self.kp, self.kd, cmd.tau_ff)
        if prev is not None and prev.phase == Phase.SWING and plan.phase == Phase.TOUCHDOWN:
            self._record_touchdown(plan, g)
        if p.support_enabled and t >= self.release_time:
            # By default at the first mid-swing TVR decision (first_decision_time): the
            # authors' simulator, too, walked from 3.3 s and released the base at 4.5 s.
            p.set_support(False)
            self.walk_origin = com[:2].copy()
            self.heading_origin = heading
        if self.walk_origin is not None:
            self.drift_max = max(self.drift_max, float(np.linalg.norm(com[:2] - self.walk_origin)))
            turn = abs(np.angle(np.exp(1j * (heading - self.heading_origin))))
            self.heading_drift_max = max(self.heading_drift_max, float(turn))
            psi = planned_heading(self.planner.target, t)
            self.heading_error = float(np.angle(np.exp(1j * (heading - psi))))
            self.heading_error_max = max(self.heading_error_max, abs(self.heading_error))
        self._plan = plan
        if self.trace is not None:
            self._record_trace(g, plan, contact, com, com_vel, cmd, q_m)
        p.step(self.substeps)
        self.tick += 1
        if not p.support_enabled:
            self._check_fall(p.ground_truth())

    def _record_trace(self, g, plan, contact, com, com_vel, cmd, q_m) -> None:
        row = {
            "t": g.t,
            "phase": plan.phase.value,
            "swing_side": plan.swing_side,
            "base": g.base_pos.tolist(),
            "rpy": _rpy(g.base_quat).tolist(),
            "com": g.com.tolist(),
            "com_vel": g.com_vel.tolist(),
            "planner_com": com.tolist(),
            "planner_vel": com_vel.tolist(),
            "feet": g.contact_points.tolist(),
            "forces": g.contact_forces.tolist(),
            "contact": [bool(c) for c in contact],
            "q": g.q_joint.tolist(),
            "q_des": cmd.q_des.tolist(),
            "tau_ff": cmd.tau_ff.tolist(),
            "q_motor": g.q_motor.tolist(),  # plant motor-side positions (joint-referred)
            "q_motor_cmd": q_m.tolist(),  # the motor position command sent to eq. (19)
            "ok": bool(cmd.ok),
            "supported": bool(self.plant.support_enabled),
            "swing_des": None if plan.swing is None else plan.swing.sample(g.t)[0].tolist(),
        }
        for k, val in row.items():
            self.trace.setdefault(k, []).append(val)

    def _record_touchdown(self, plan, g) -> None:
        i = self.cfg.sides.index(plan.swing_side)
        actual = tuple(float(v) for v in g.contact_points[i, :2])
        side, _, early = self.planner.touchdowns[-1]
        fs = self.planner.footsteps[-1] if self.planner.footsteps else None
        cmd = None if plan.footstep is None else (float(plan.footstep[0]), float(plan.footstep[1]))
        err = None if cmd is None else float(np.hypot(actual[0] - cmd[0], actual[1] - cmd[1]))
        clipped = tuple(bool(c) for c in fs.clipped) if fs is not None else (False, False)
        self.touchdowns.append(
            Touchdown(side, g.t, cmd, actual, err, early, clipped, self.plant.support_enabled)
        )

    def drift(self) -> float:
        if self.walk_origin is None:
            return 0.0
        com, _ = self.planner_state(self.plant.ground_truth())
        return float(np.linalg.norm(com[:2] - self.walk_origin))

    def result(self, wall: float) -> Result:
        free = [td for td in self.touchdowns if not td.supported]
        le = _percentiles([td.error_m for td in free if td.error_m is not None])
        return Result(
            fell=self.fell is not None,
            fall_time=self.fall_time,
            fall_reason=self.fell,
            sim_time_s=self.plant.time,
            steps=len(free),
            landing_error_m={"p50": le["p50"], "max": le["max"]},
            base_drift_m=self.drift(),
            base_drift_max_m=self.drift_max,
            heading_drift_max_rad=self.heading_drift_max,
            heading_error_final_rad=self.heading_error,
            heading_error_max_rad=self.heading_error_max,
            clipped_steps=sum(any(td.clipped) for td in free),
            qp_failures=self.qp_failures,
            controller_us=_percentiles(self.controller_us),
            wall_time_s=wall,
            touchdowns=list(self.touchdowns),
        )


def run(
    cfg: RobotConfig,
    duration_s: float,
    scenario: Scenario | None = None,
    state: StateSource = "truth",
    *,
    model_error: bool = True,
    progress: Callable[[ClosedLoop], None] | None = None,
    stop_on_fall: bool = True,
    trace: bool = False,
    contact_model: ContactModel | None = None,
    spring_compensation: bool = True,
) -> Result:
    """Walk the plant for duration_s of sim time; returns the metrics (deterministic).

    `contact_model`, `spring_compensation`: see ClosedLoop."""
    loop = ClosedLoop(
        cfg,
        scenario,
        state,
        model_error=model_error,
        contact_model=contact_model,
        spring_compensation=spring_compensation,
    )
    if trace:
        loop.trace = {}
    n = round(duration_s / loop.period)
    every = max(1, round(1.0 / loop.period))
    w0 = time.perf_counter()
    for k in range(n):
        loop.step()
        if progress is not None and (k + 1) % every == 0:
            progress(loop)
        if loop.fell and stop_on_fall:
            break
    res = loop.result(time.perf_counter() - w0)
    res.trace = loop.trace
    return res


def progress_line(
    t: float,
    phase: str,
    steps: int,
    z: float,
    drift: float,
    landing_errors_m: list[float],
    controller_us: list[float],
) -> str:
    """One progress line. Before the first scored landing it says so, never 'nan'."""
    if landing_errors_m:
        land = f"land_p50={np.median(landing_errors_m) * 1e3:.1f}mm (n={len(landing_errors_m)})"
    else:
        land = "land_p50=- (no landing yet)"
    ctrl = f"{np.median(controller_us[-1500:]):.0f}us" if controller_us else "-"
    return (
        f"t={t:5.1f}s phase={phase:<22} steps={steps:3d} z={z:.3f} drift={drift:.3f}m "
        f"{land} ctrl={ctrl}"
    )


def _progress(loop: ClosedLoop) -> None:
    g = loop.plant.ground_truth()
    errs = [td.error_m for td in loop.touchdowns if td.error_m is not None]
    line = progress_line(
        g.t, loop._plan.phase.value, len(loop.touchdowns), g.base_pos[2], loop.drift(), errs,
        loop.controller_us,
    )  # fmt: skip
    print(line, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m wblc_hil.services.analysis.closed_loop", description=__doc__
    )
    ap.add_argument("--robot", default="mercury")
    ap.add_argument("--duration", type=positive_seconds, default=20.0, help="sim time, s")
    ap.add_argument("--scenario", help="name in configs/scenarios/ or a YAML file")
    ap.add_argument("--state", choices=("truth", "com"), default="truth")
    ap.add_argument("--model-error", type=float, default=1.0, help="0: exact model")
    ap.add_argument("--touchdowns", action="store_true", help="list every touchdown")
    ap.add_argument("--contact-model", choices=("soft", "hard"), help="DynWBC contacts")
    ap.add_argument(
        "--no-spring-compensation", action="store_true", help="motor command = q_des (no eq. 20)"
    )
    args = ap.parse_args(argv)
    scenario = load_scenario(args.scenario, args.duration) if args.scenario else None
    if scenario is not None:
        scenario.check_robot(args.robot)
    overrides = scenario.robot_overrides() if scenario else None
    cfg = load_robot(args.robot, overrides)
    res = run(
        cfg,
        args.duration,
        scenario,
        args.state,
        model_error=args.model_error != 0,
        progress=_progress,
        contact_model=args.contact_model,
        spring_compensation=not args.no_spring_compensation,
    )
    out = res.summary()
    if args.touchdowns:
        out["touchdown_list"] = [asdict(td) for td in res.touchdowns]
    print(json.dumps(out, indent=2))
    return 1 if res.fell else 0


if __name__ == "__main__":
    sys.exit(main())
