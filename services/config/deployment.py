"""Deployment: which services share an OS process, and how the processes reach each other.

`configs/deployments/<name>.yaml`.
- `processes`: process name -> the services it runs, in order (e.g. the "robot" process:
  the plant, its emulated boards and the bridge, talking CAN over in-process `virtual`
  buses). Which services share a process is deployment, never code.
- Zenoh peer mode, no router: every process listens on its own explicit endpoint and
  connects to every other process's endpoint (a full mesh, so no discovery is needed and
  multicast scouting stays off, as ARCHITECTURE.md advises). A process without an endpoint (a
  tool, a test client) listens nowhere and connects to all.
- Port 0 in an endpoint means "a free port, picked for each run" (`resolve_ports`, done by
  `wblc-hil up`): two runs on one host never collide and never hear each other. A deployment
  for several hosts pins its ports.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

from pydantic import Field, ValidationError, field_validator, model_validator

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
    """Receive-side checks of every subscription (services.runtime.validation)."""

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
    max_message_bytes: int = Field(
        default=65536,
        ge=1024,
        description="a sample larger than this is refused ('size') before it is decoded: a "
        "flood of huge messages costs the receiver a length test each",
    )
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
    failover_ticks: int = Field(
        default=8,
        ge=1,
        description="the bridge takes commands from a new controller (a higher epoch) only "
        "once the one it is bound to has been silent this many ticks: a credential that leaks "
        "cannot take the joints from a live controller (8 ticks: 5.3 ms at 1.5 kHz, well "
        "inside the boards' 25 ms watchdog)",
    )
    realtime_truth_rate_hz: float = Field(
        default=250.0,
        gt=0,
        description="real time: the plant publishes GroundTruth at most this often (a "
        "simulation-only stream that nothing in the loop reads: only the log, the summary's "
        "fall and landing checks and the live view; lockstep publishes it every tick). Each "
        "message received costs a Zenoh hop of CPU (tens of us on these machines)",
    )
    realtime_planner_rate_hz: float = Field(
        default=500.0,
        gt=0,
        description="real time: the estimator sends the planner every Nth estimate "
        "(estimate/planner), at most this often. The planner acts on phase switches and "
        "TVR decisions (section 6.1), which then come up to one planner period late (2 ms "
        "at 500 Hz); lockstep plans on every tick",
    )
    startup_timeout_s: float = Field(gt=0, description="launcher: every token must appear by then")
    stop_timeouts_s: tuple[float, float] = Field(
        description="launcher: SIGINT->SIGTERM and SIGTERM->SIGKILL grace periods"
    )
    recorder_stop_timeout_s: float = Field(
        default=30.0,
        gt=0,
        description="launcher: the recorder's SIGINT->SIGTERM grace, stopped last: it drains "
        "what is queued and finishes the MCAP (summary and index), which a starved machine "
        "can take seconds to do, and a killed recorder's log loses its end",
    )


class Security(Strict):
    """Zenoh security (services.runtime.security): mutual TLS, one certificate per process,
    and the access-control list. `off` is for debugging only, and every process says so."""

    mode: str = Field(default="mtls", pattern=r"^(mtls|off)$")
    keys: str = Field(
        default="auto",
        description="'auto': `up` makes fresh keys for each run, in <logdir>/keys; else a "
        "directory made by `wblc-hil deploy keys` (one subdirectory per process)",
    )

    @property
    def on(self) -> bool:
        return self.mode != "off"


class Recorder(Strict):
    """MCAP recorder. Small chunks: a crash loses only the open chunk (ARCHITECTURE.md)."""

    chunk_size: int = Field(ge=1024, description="bytes per MCAP chunk before it is flushed")
    compression: str = Field(pattern=r"^(zstd|lz4|none)$")
    queue_depth: int = Field(ge=1, description="messages buffered between callback and writer")
    viz_rate_hz: float = Field(
        gt=0, description="robot-time rate of derived FrameTransforms/SceneUpdate"
    )


class Scheduling(Strict):
    """How the OS schedules one process in real-time mode (services.runtime.scheduling; set
    before its Zenoh session opens, so Zenoh's threads inherit it). Lockstep ignores it: its
    results must not depend on the machine."""

    policy: str = Field(
        default="other",
        pattern=r"^(other|fifo|rr)$",
        description="other: the time-sharing default; fifo/rr: Linux real-time (SCHED_FIFO, "
        "SCHED_RR), which needs root, CAP_SYS_NICE or an rtprio limit",
    )
    priority: int = Field(default=0, ge=0, le=99, description="fifo/rr: 1 (low) .. 99 (high)")
    nice: int = Field(default=0, ge=-20, le=19, description="policy other: -20 (first) .. 19")
    cpus: list[int] | None = Field(
        default=None, description="CPUs the process may run on (None: any)"
    )
    required: bool = Field(
        default=False,
        description="true: a refusal by the OS stops the process (exit 2); false: it runs on "
        "with what was granted and says what was refused",
    )

    @model_validator(mode="after")
    def _priority_fits_policy(self) -> Scheduling:
        if self.policy == "other" and self.priority:
            raise ValueError(f"priority {self.priority} needs policy fifo or rr (policy other)")
        if self.policy != "other" and not self.priority:
            raise ValueError(f"policy {self.policy} needs a priority in 1..99")
        if self.cpus is not None and (not self.cpus or min(self.cpus) < 0):
            raise ValueError(f"cpus {self.cpus}: a non-empty list of CPU numbers >= 0")
        return self


SERVICE_NAME = r"^[A-Za-z0-9_.-]+$"


class Deployment(Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    prefix: str = Field(default="wblc", pattern=r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")
    zenoh: ZenohSection = ZenohSection()
    processes: dict[str, list[str]] = Field(
        description="process name -> the services it runs, in order; `up` starts the processes "
        "in this order (the recorder first, so it misses nothing)"
    )
    endpoints: dict[str, str] = Field(
        description="process name -> its listen locator, e.g. tcp/127.0.0.1:17401 "
        "(port 0: a free port picked per run)"
    )
    can_udp_base_port: int | None = Field(
        default=None,
        ge=0,
        le=65000,
        description="processes that do not share their emulated CAN buses (plant and bridge "
        "apart) talk loopback udp_multicast, bus i on this port + i; 0: a free block picked "
        "per run; None: the CAN config's cross_process.base_port",
    )
    security: Security = Security()
    launch: dict[str, list[str]] = Field(
        default_factory=dict,
        description="process name -> the command prefix `up` starts it with on its host, e.g. "
        "[ip, netns, exec, NS] or [ssh, HOST] (absent: here, directly); such a process's "
        "pinned port is checked where it binds, not by `up`",
    )
    scheduling: dict[str, Scheduling] = Field(
        default_factory=dict,
        description="process name -> its OS scheduling in real-time mode (absent: the default)",
    )
    validation: Validation
    runtime: Runtime
    recorder: Recorder

    @field_validator("processes")
    @classmethod
    def _processes(cls, v: dict[str, list[str]]) -> dict[str, list[str]]:
        import re

        seen: dict[str, str] = {}
        for proc, names in v.items():
            if not re.match(SERVICE_NAME, proc):
                raise ValueError(f"process name {proc!r}: letters, digits, '_', '.', '-' only")
            if not names:
                raise ValueError(f"process '{proc}' runs no service")
            for n in names:
                if n in seen:
                    raise ValueError(f"service '{n}' is in both '{seen[n]}' and '{proc}'")
                seen[n] = proc
        return v

    @model_validator(mode="after")
    def _endpoints_of_processes(self) -> Deployment:
        unknown = sorted(set(self.endpoints) - set(self.processes) - {"launcher"})
        if unknown:
            raise ValueError(
                f"endpoints: {unknown} name no process (processes: {sorted(self.processes)})"
            )
        for section in ("scheduling", "launch"):
            unknown = sorted(set(getattr(self, section)) - set(self.processes))
            if unknown:
                raise ValueError(
                    f"{section}: {unknown} name no process (processes: {sorted(self.processes)})"
                )
        empty = sorted(p for p, prefix in self.launch.items() if not prefix)
        if empty:
            raise ValueError(f"launch: the prefix of {empty} is empty (leave the process out)")
        want = "tls" if self.security.on else "tcp"
        wrong = sorted(n for n, loc in self.endpoints.items() if not loc.startswith(want + "/"))
        if wrong:
            raise ValueError(
                f"security.mode {self.security.mode}: the endpoints of {wrong} must be "
                f"'{want}/...' locators"
            )
        return self

    def process_of(self, service: str) -> str | None:
        """The process that runs `service`, None if no process does."""
        return next((p for p, names in self.processes.items() if service in names), None)

    @property
    def services(self) -> list[str]:
        """Every service, in process order."""
        return [n for names in self.processes.values() for n in names]

    @property
    def auto_ports(self) -> bool:
        """Some endpoint (or the CAN UDP block) is picked per run."""
        return self.can_udp_base_port == 0 or any(
            port_of(loc) == 0 for loc in self.endpoints.values()
        )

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
            if loc in seen and port_of(loc) != 0:  # port 0: each gets its own free port
                raise ValueError(f"endpoint {loc!r} used by both '{seen[loc]}' and '{name}'")
            seen[loc] = name
        return v

    def listen_of(self, process: str) -> list[str]:
        return [self.endpoints[process]] if process in self.endpoints else []

    def connect_of(self, process: str) -> list[str]:
        return [loc for name, loc in self.endpoints.items() if name != process]

    def with_endpoints(self, endpoints: dict[str, str]) -> Deployment:
        """A copy with other endpoints (tests: unique ports per test)."""
        return self.model_copy(update={"endpoints": dict(endpoints)})

    def insecure(self) -> Deployment:
        """A copy with security off and tcp/ endpoints (tests of other things, debugging)."""
        endpoints = {n: "tcp/" + loc.partition("/")[2] for n, loc in self.endpoints.items()}
        return self.model_copy(update={"security": Security(mode="off"), "endpoints": endpoints})

    def with_processes(
        self, processes: dict[str, list[str]], endpoints: dict[str, str]
    ) -> Deployment:
        """A copy with another process layout and its endpoints, validated (the scheduling
        and launch prefixes of the processes that are still there are kept)."""
        data = self.model_dump(mode="json")
        kept = {k: {p: v for p, v in data[k].items() if p in processes}
                for k in ("scheduling", "launch")}  # fmt: skip
        data |= {"processes": processes, "endpoints": endpoints, **kept}
        return Deployment.model_validate(data)


def port_of(locator: str) -> int | None:
    """The port of a 'tcp/host:port' locator (None if it has none)."""
    _, _, addr = locator.partition("/")
    head, sep, port = addr.rpartition(":")
    return int(port) if sep and port.isdigit() and head else None


def _with_port(locator: str, port: int) -> str:
    head, _, _ = locator.rpartition(":")
    return f"{head}:{port}"


class PortInUse(RuntimeError):
    """A pinned port of the deployment is taken (another run, another program)."""


def ephemeral_range() -> tuple[int, int]:
    """The ports the kernel hands out to outgoing connections (Linux; IANA's elsewhere)."""
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 49152, 65535


def _candidates(n: int = 1) -> list[int]:
    """Ports outside the ephemeral range, in random order. A port the kernel may give to any
    outgoing connection (this run's own peers connecting to each other) could be taken in the
    moment between picking it and the process binding it; one outside that range can only be
    taken by another listener."""
    lo, hi = ephemeral_range()
    ports = [p for p in range(20000, 65000 - n) if not (lo <= p <= hi + n)]
    _RNG.shuffle(ports)
    return ports


_RNG = random.Random()  # not a secret: it only spreads runs over the range


def _free_port(kind: int, host: str = "127.0.0.1") -> tuple[socket.socket, int]:
    for port in _candidates():
        s = socket.socket(socket.AF_INET, kind)
        try:
            s.bind((host, port))
            return s, port
        except OSError:
            s.close()
    raise PortInUse("no free port outside the ephemeral range")


def free_udp_block(n: int) -> int:
    """A base port with n free consecutive UDP ports (bound and released together)."""
    for base in _candidates(n)[:200]:
        socks = []
        try:
            for i in range(n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("", base + i))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise PortInUse(f"no block of {n} free UDP ports found")


def resolve_ports(dep: Deployment, n_can_buses: int = 0) -> Deployment:
    """A copy with every port-0 endpoint (and a port-0 CAN UDP block) replaced by a free port
    of this host, and every pinned TCP port checked: `PortInUse` names a taken one and what to
    do. The ports are released when this returns; the processes bind them a moment later."""
    held: list[socket.socket] = []
    endpoints = dict(dep.endpoints)
    try:
        for name, loc in dep.endpoints.items():
            port = port_of(loc)
            proto, _, addr = loc.partition("/")
            if port is None or proto not in ("tcp", "tls") or name in dep.launch:
                continue  # a process started elsewhere binds (and checks) its port there
            host = addr.rpartition(":")[0] or "127.0.0.1"
            if port == 0:
                s, port = _free_port(socket.SOCK_STREAM, host)
                held.append(s)
                endpoints[name] = _with_port(loc, port)
                continue
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            try:
                s.bind((host, port))
            except OSError as e:
                s.close()
                raise PortInUse(
                    f"deployment '{dep.name}': port {port} of '{name}' ({loc}) is taken "
                    f"({e.strerror}): stop what holds it (another wblc-hil run?), or set the "
                    "port to 0 in the deployment so each run picks a free one"
                ) from None
            held.append(s)
        can_port = dep.can_udp_base_port
        if can_port == 0:
            can_port = free_udp_block(max(n_can_buses, 1))
    finally:
        for s in held:
            s.close()
    return dep.model_copy(update={"endpoints": endpoints, "can_udp_base_port": can_port})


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
