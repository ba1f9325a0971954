"""Sensor model parameters (paper section 6.3). All noise is seeded by the plant's seed."""

from __future__ import annotations

from pydantic import Field, model_validator

from wblc_hil.services.config.base import Strict


class Encoders(Strict):
    joint_bits: int = Field(ge=8, le=24, description="absolute joint encoder resolution, bits/turn")
    motor_counts_per_rev: int = Field(
        gt=0, description="motor quadrature counts per motor revolution (4x decoded)"
    )


class Imu(Strict):
    """Tactical-grade IMU (STIM-300 class). Densities are per sqrt(Hz); biases are constant
    turn-on offsets drawn once plus a random walk."""

    rate_hz: float = Field(gt=0)
    gyro_noise_density: float = Field(ge=0, description="rad/s/sqrt(Hz)")
    gyro_bias_instability: float = Field(ge=0, description="rad/s (1-sigma turn-on bias)")
    gyro_bias_walk: float = Field(ge=0, description="rad/s^2/sqrt(Hz)")
    accel_noise_density: float = Field(ge=0, description="m/s^2/sqrt(Hz)")
    accel_bias_instability: float = Field(ge=0, description="m/s^2 (1-sigma turn-on bias)")
    accel_bias_walk: float = Field(ge=0, description="m/s^3/sqrt(Hz)")


class Mocap(Strict):
    """MoCap LEDs on the body; an occluded sample is flagged, never a zero or a stale value."""

    rate_hz: float = Field(gt=0)
    position_noise: float = Field(ge=0, description="1-sigma per axis, m")
    occlusion_rate: float = Field(ge=0, lt=1, description="fraction of samples occluded")
    occlusion_mean_duration_s: float = Field(gt=0, description="mean length of an occlusion")


class ContactSwitch(Strict):
    debounce_s: float = Field(ge=0, description="switch must read closed this long")


class Sensors(Strict):
    encoders: Encoders
    imu: Imu
    mocap: Mocap
    contact_switch: ContactSwitch

    @model_validator(mode="after")
    def _occlusion_feasible(self) -> Sensors:
        # A two-state Markov chain with the given mean run length must reach the occluded
        # fraction: P(visible -> occluded) = rate / (1 - rate) * P(occluded -> visible) <= 1.
        leave = 1.0 / max(1.0, self.mocap.occlusion_mean_duration_s * self.mocap.rate_hz)
        enter = self.mocap.occlusion_rate / (1.0 - self.mocap.occlusion_rate) * leave
        if enter > 1.0:
            raise ValueError(
                "mocap: occlusion_rate is unreachable with occlusion_mean_duration_s "
                "this short; lengthen the occlusions or lower the rate"
            )
        return self
