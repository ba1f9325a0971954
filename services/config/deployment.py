"""Deployment: where the services run and how they reach each other over Zenoh.

`configs/deployments/<name>.yaml`. Peer mode, no router: every service listens on its own
explicit endpoint and connects to every other service's endpoint (a full mesh, so no
discovery is needed and multicast scouting stays off, as ARCHITECTURE.md advises). A process
whose name has no endpoint (a tool, a test client) listens nowhere and connects to all.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, ValidationError, field_validator

from wblc_hil.services.config.base import Strict
from wblc_hil.services.config.files import (
    ConfigError,
    find_config,
    format_validation_error,
    read_yaml,
    shipped,
)

DEPLOYMENTS_DIR = shipped("deployments")
DEFAULT_DEPLOYMENT = "one-host"


class ZenohSection(Strict):
    mode: str = Field(default="peer", pattern=r"^(peer|client)$")
    multicast_scouting: bool = False
    gossip_scouting: bool = Field(
        default=False, description="gossip over established links; off: the mesh is explicit"
    )
    connect_timeout_ms: int = Field(
        default=-1, ge=-1, description="-1: keep retrying in the background, as peers start"
    )


class Validation(Strict):
    """Receive-side checks of every subscription (issue 5 item 7)."""

    max_age_s: float = Field(
        gt=0,
        description="a periodic message older than this vs the receiver's robot clock is stale",
    )
    max_future_s: float = Field(
        default=1.0,
        gt=0,
        description="a periodic message this far ahead of the receiver's robot clock is "
        "refused ('future') unless a second source confirms the jump: one bad stamp must not "
        "advance the clock and make every later message stale",
    )
    check_sequence: bool = True
    max_joint_age_s: float = Field(
        default=0.01,
        gt=0,
        description="the wblc holds a safe posture when a joint's last fresh board reply is "
        "older than this (robot time)",
    )


class Runtime(Strict):
    """Service loop parameters (wall clock)."""

    health_period_s: float = Field(gt=0, description="Health message and progress period")
    queue_depth: int = Field(ge=1, description="default bounded queue per subscription")
    lockstep_wait_s: float = Field(gt=0, description="bounded wait for one tick's command")
    dead_peer_misses: int = Field(
        default=20,
        ge=1,
        description="lockstep: this many misses in a row mean the controller is gone, not slow",
    )
    dead_peer_wait_s: float = Field(
        default=0.002,
        gt=0,
        description="lockstep: the bounded wait once the controller is presumed dead (the "
        "boards' watchdog then acts within seconds of wall time)",
    )
    startup_timeout_s: float = Field(gt=0, description="launcher: every token must appear by then")
    stop_timeouts_s: tuple[float, float] = Field(
        description="launcher: SIGINT->SIGTERM and SIGTERM->SIGKILL grace periods"
    )


class Recorder(Strict):
    """MCAP recorder. Small chunks: a crash loses only the open chunk (ARCHITECTURE.md)."""

    chunk_size: int = Field(ge=1024, description="bytes per MCAP chunk before it is flushed")
    compression: str = Field(pattern=r"^(zstd|lz4|none)$")
    queue_depth: int = Field(ge=1, description="messages buffered between callback and writer")
    viz_rate_hz: float = Field(
        gt=0, description="robot-time rate of derived FrameTransforms/SceneUpdate"
    )


class Deployment(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    prefix: str = Field(default="wblc", pattern=r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
    zenoh: ZenohSection = ZenohSection()
    endpoints: dict[str, str] = Field(
        description="service name -> its listen locator, e.g. tcp/127.0.0.1:17401"
    )
    validation: Validation
    runtime: Runtime
    recorder: Recorder

    @field_validator("endpoints")
    @classmethod
    def _locators(cls, v: dict[str, str]) -> dict[str, str]:
        seen: dict[str, str] = {}
        for name, loc in v.items():
            proto, _, addr = loc.partition("/")
            if proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream") or not addr:
                raise ValueError(
                    f"endpoint of '{name}': {loc!r} is not a '<proto>/<address>' locator"
                )
            if loc in seen:
                raise ValueError(f"endpoint {loc!r} used by both '{seen[loc]}' and '{name}'")
            seen[loc] = name
        return v

    def listen_of(self, service: str) -> list[str]:
        return [self.endpoints[service]] if service in self.endpoints else []

    def connect_of(self, service: str) -> list[str]:
        return [loc for name, loc in self.endpoints.items() if name != service]

    def with_endpoints(self, endpoints: dict[str, str]) -> Deployment:
        """A copy with other endpoints (tests: unique ports per test)."""
        return self.model_copy(update={"endpoints": dict(endpoints)})


def loopback_endpoints(names: list[str], base_port: int) -> dict[str, str]:
    """`name -> tcp/127.0.0.1:(base_port + i)`: a one-host mesh for tests and tools."""
    return {n: f"tcp/127.0.0.1:{base_port + i}" for i, n in enumerate(names)}


def load_deployment(name_or_path: str | Path | None = None) -> Deployment:
    """Load `configs/deployments/<name>.yaml` or a YAML path; `ConfigError` on any bad key."""
    p = find_config("deployments", name_or_path or DEFAULT_DEPLOYMENT)
    data = read_yaml(p)
    try:
        return Deployment.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(p, e)) from None
