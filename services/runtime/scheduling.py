"""OS scheduling of one process of the stack in real-time mode (deployment `scheduling:`).

Linux scheduling is per thread and a new thread inherits its creator's policy, priority, nice
value and CPU set. So `apply_scheduling` runs on the main thread before the process opens its
Zenoh session: Zenoh's receive threads get the same treatment as the loop they feed.
"""

from __future__ import annotations

import logging
import os

from wblc_hil.services.config.deployment import Scheduling

log = logging.getLogger("wblc.scheduling")
RT_RUNTIME = "/proc/sys/kernel/sched_rt_runtime_us"
RT_PERIOD = "/proc/sys/kernel/sched_rt_period_us"

_POLICIES = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR", "other": "SCHED_OTHER"}
_HINT = {
    "policy": "run as root, grant CAP_SYS_NICE (setcap cap_sys_nice+ep on the interpreter) or "
    "raise the rtprio limit (limits.conf); in a container, --cap-add SYS_NICE",
    "nice": "a negative nice value needs CAP_SYS_NICE or a nice limit (limits.conf)",
    "cpus": "the CPUs must exist and be allowed to this process (taskset, cgroup cpuset)",
}


class SchedulingRefused(RuntimeError):
    """The OS refused a scheduling the deployment marks `required`."""


def describe(s: Scheduling) -> str:
    """One line: what `s` asks for."""
    what = f"{_POLICIES[s.policy]} {s.priority}" if s.policy != "other" else "SCHED_OTHER"
    if s.nice:
        what += f" nice {s.nice}"
    return what + (f" on CPUs {s.cpus}" if s.cpus is not None else "")


def apply_scheduling(s: Scheduling, process: str) -> list[str]:
    """Set the calling thread's CPU set, policy, priority and nice value as `s` asks.

    Returns what the OS refused, one line each with the reason and what to do (empty: all
    granted). Raises SchedulingRefused on a refusal when `s.required`."""
    refused: list[str] = []

    def attempt(part: str, call) -> None:
        try:
            call()
        except (OSError, AttributeError) as e:  # AttributeError: not Linux (no sched_* calls)
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            refused.append(f"{part} refused ({why}): {_HINT[part]}")

    if s.cpus is not None:
        attempt("cpus", lambda: os.sched_setaffinity(0, set(s.cpus)))
    if s.policy != "other":
        policy = getattr(os, _POLICIES[s.policy], None)
        attempt("policy", lambda: os.sched_setscheduler(0, policy, os.sched_param(s.priority)))
    if s.nice:
        attempt("nice", lambda: os.setpriority(os.PRIO_PROCESS, 0, s.nice))
    if refused and s.required:
        raise SchedulingRefused(
            f"process {process}: {describe(s)} (required): " + "; ".join(refused)
        )
    for line in refused:
        log.warning("process %s: %s: %s; running on without it", process, describe(s), line)
    if not refused:
        log.info("process %s: scheduling %s", process, describe(s))
        if s.policy != "other":
            for why in filter(None, (rt_throttling(), fair_server())):
                log.warning("process %s: %s", process, why)
    return refused


def fair_server(release: str | None = None) -> str | None:
    """Linux 6.12 and later: the fair deadline server runs SCHED_OTHER tasks that real-time
    threads have starved for 50 ms of every second (per CPU, by default), above every
    SCHED_FIFO thread. Measured here (kernel 6.18, the stack saturating both CPUs, 10 s at
    1.5 kHz): 9-14 steps of 50 ms wall with under 1 ms of CPU, in every process of the stack,
    about one a second, with throttling off. None on older kernels."""
    if release is None:
        release = os.uname().release
    try:
        major, minor = (int(x) for x in release.split(".")[:2])
    except ValueError:
        return None
    if (major, minor) < (6, 12):
        return None
    return (
        f"kernel {release}: a SCHED_OTHER task that the SCHED_FIFO threads starve gets 50 ms of "
        "each second above them (the fair server, /sys/kernel/debug/sched/fair_server/cpu*/"
        "runtime): leave each CPU idle time, or that 50 ms lands on the loop"
    )


def rt_throttling(runtime_path: str = RT_RUNTIME, period_path: str = RT_PERIOD) -> str | None:
    """Why the kernel's real-time throttling can stop this process, or None if it is off
    (sched_rt_runtime_us = -1) or unknown. With it on, SCHED_FIFO/RR threads that use more than
    runtime of each period on a CPU are stopped for the rest of the period: 50 ms at Linux's
    default 950 000 of 1 000 000 us, twice the boards' 25 ms watchdog."""
    try:
        with open(runtime_path) as f:
            runtime = int(f.read())
        with open(period_path) as f:
            period = int(f.read())
    except (OSError, ValueError):
        return None
    if runtime < 0:
        return None
    stop_ms = (period - runtime) / 1e3
    return (
        f"real-time throttling is on ({runtime} of every {period} us): past that share of a "
        f"CPU the kernel stops its SCHED_FIFO/RR threads for {stop_ms:.0f} ms, longer than the "
        f"boards' watchdog; `sysctl kernel.sched_rt_runtime_us=-1` turns it off"
    )
