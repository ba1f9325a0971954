"""Small synthetic run logs with known answers, written as the recorder writes them (McapSink:
one channel per key, the messages' protobuf schemas embedded), for the scoring tests.

A biped steps in place from t = 0: step j ends with a touchdown of foot j % 2 at
(j + 1) * STEP_S after a swing of SWING_S, and every landing bounces (the contact opens twice
for BOUNCE_OFF_S within 40 ms, as Mercury's line foot does). The CoM's horizontal speed is one
hump per step, |sin|, zero at each touchdown, with the peak `peaks[j]` (default CALM_PEAK).
Plans announce each swing with its footstep target (and, optionally, a walking reference);
GroundTruth comes every DT; a fall drops the base below any fall height from `fall_at` on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from wblc_hil.services import msgs
from wblc_hil.services.recorder.service import McapSink

DT = 1e-3  # ground-truth period, s
STEP_S = 0.4  # touchdown to touchdown
SWING_S = 0.3  # each swing: the foot in the air this long before its touchdown
BOUNCE_OFF_S = 0.008  # a landing's contact re-opens twice for this long (bounces)
CALM_PEAK = 0.2  # peak CoM speed of an undisturbed step, m/s
STANDING_Z = 0.9  # base height while standing
FALLEN_Z = 0.2  # base height after a fall


@dataclass
class SynthRun:
    duration_s: float
    peaks: dict[int, float] = field(default_factory=dict)  # step index -> peak CoM speed
    fall_at: float | None = None  # from here the base lies at FALLEN_Z and no step is taken
    walk_from: float | None = None  # a reference segment walking at `walk_velocity` from here
    walk_velocity: tuple[float, float] = (0.05, 0.0)
    stop_stepping_at: float | None = None  # no swing starts after this (the feet stay down)
    disturbances: list[msgs.Disturbance] = field(default_factory=list)  # stamped at start_ns

    def touchdown_times(self) -> list[tuple[float, int]]:
        """(time, side) of every real touchdown (one per swing)."""
        out, j = [], 0
        while (j + 1) * STEP_S <= self.duration_s + 1e-9:
            t_td = (j + 1) * STEP_S
            t_lift = t_td - SWING_S
            if self.fall_at is not None and t_td >= self.fall_at:
                break
            if self.stop_stepping_at is not None and t_lift > self.stop_stepping_at:
                break
            out.append((round(t_td, 9), j % 2))
            j += 1
        return out

    def _contact(self, t: float, side: int, tds: list[tuple[float, int]]) -> bool:
        for t_td, s in tds:
            if s != side:
                continue
            if t_td - SWING_S <= t < t_td:
                return False  # in the air
            u = t - t_td  # the landing bounces: open over [5, 13) and [25, 33) ms after it
            for b in (0.005, 0.025):
                if b <= u < b + BOUNCE_OFF_S:
                    return False
        if self.fall_at is not None and t >= self.fall_at:
            # on the ground: the feet chatter (open 20 ms every 100 ms), which is no step
            return (t - self.fall_at) % 0.1 >= 0.02
        return True

    def _speed(self, t: float) -> float:
        if self.fall_at is not None and t >= self.fall_at:
            return 0.0
        j = int(t // STEP_S)
        return self.peaks.get(j, CALM_PEAK) * abs(math.sin(math.pi * (t - j * STEP_S) / STEP_S))

    def write(self, path: Path) -> Path:
        sink = McapSink(path, chunk_size=1 << 16, compression="zstd")
        tds = self.touchdown_times()
        seq = 0

        def put(topic: str, m, t: float) -> None:
            nonlocal seq
            seq += 1
            m.header.stamp_ns, m.header.seq = round(t * 1e9), seq
            sink.write(topic, type(m), m.SerializeToString(), m.header.stamp_ns)

        plans = []
        for k, (t_td, side) in enumerate(tds):
            p = msgs.Plan(plan_id=k + 1, phase=msgs.Phase.PHASE_SWING, swing_side=side + 1)
            p.start_time_s = t_td - SWING_S
            p.footstep_target.x, p.footstep_target.y = 0.0, (0.1 if side else -0.1)
            p.has_footstep = True
            if self.walk_from is None or t_td - SWING_S < self.walk_from:
                self._reference(p, (0.0, 0.0), 0.0)
            else:
                self._reference(p, self.walk_velocity, self.walk_from)
            plans.append((t_td - SWING_S + 1e-4, p))
        pending = sorted(
            plans + [(d.header.stamp_ns / 1e9, d) for d in self.disturbances],
            key=lambda x: x[0],
        )
        x = y = 0.0
        n = round(self.duration_s / DT)
        for k in range(n + 1):
            t = k * DT
            while pending and pending[0][0] <= t + 1e-12:
                tm, m = pending.pop(0)
                topic = "synth/plan" if isinstance(m, msgs.Plan) else "synth/disturbance"
                put(topic, m, tm if isinstance(m, msgs.Plan) else m.header.stamp_ns / 1e9)
            v = self._speed(t)
            vx = self.walk_velocity[0] if self.walk_from is not None and t >= self.walk_from else 0
            x += vx * DT
            y += v * DT * (1 if int(t // STEP_S) % 2 else -1)
            z = FALLEN_Z if self.fall_at is not None and t >= self.fall_at else STANDING_Z
            g = msgs.GroundTruth(
                base_position=msgs.vec3((x, y, z)),
                base_orientation=msgs.Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                com_position=msgs.vec3((x, y, z)),
                com_velocity=msgs.vec3((vx, v, 0.0)),
            )
            for side in (0, 1):
                g.foot_positions.append(msgs.vec3((0.0, 0.1 if side else -0.1, 0.0)))
                fz = 100.0 if self._contact(t, side, tds) else 0.0
                g.contact_forces.append(msgs.vec3((0.0, 0.0, fz)))
            put("synth/ground_truth", g, t)
        sink.finish()
        return path

    @staticmethod
    def _reference(p: msgs.Plan, v: tuple[float, float], t0: float) -> None:
        p.has_reference = True
        p.reference_t0_s = t0
        p.reference_position.x, p.reference_position.y = 0.0, 0.0
        p.com_target_velocity.x, p.com_target_velocity.y = v


def impulse_msg(
    i: int, t: float, impulse: tuple[float, float, float], body: str = "body", closed: bool = True
) -> msgs.Disturbance:
    """The plant's announcement of an impulse applied at t that delivered `impulse`."""
    m = msgs.Disturbance(id=i, body=body, start_ns=round(t * 1e9), closed=closed)
    m.kind = msgs.DisturbanceKind.DISTURBANCE_IMPULSE
    m.header.stamp_ns = round(t * 1e9)
    msgs.set_vec3(m.delivered_impulse, impulse)
    return m
