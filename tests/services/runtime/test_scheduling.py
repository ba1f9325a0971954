"""Deployment `scheduling:`: validated up front, applied per thread, refusals said plainly."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

from tests.services.runtime.test_transport import free_ports
from wblc_hil.services.config import ConfigError
from wblc_hil.services.config.deployment import Deployment, Scheduling, load_deployment
from wblc_hil.services.runtime.scheduling import SchedulingRefused, apply_scheduling, describe
from wblc_hil.services.runtime.service import Service

ROOT = Path(__file__).resolve().parents[3]


def in_thread(fn):
    """fn() on a fresh thread (scheduling is per thread: the test's own is left alone)."""
    out: list = []
    th = threading.Thread(target=lambda: out.append(fn()))
    th.start()
    th.join()
    return out[0]


@pytest.mark.parametrize(
    "bad, words",
    [
        ({"policy": "other", "priority": 10}, "needs policy fifo or rr"),
        ({"policy": "fifo"}, "needs a priority in 1..99"),
        ({"policy": "fifo", "priority": 100}, "less than or equal to 99"),
        ({"policy": "deadline", "priority": 1}, "pattern"),
        ({"nice": -21}, "greater than or equal to -20"),
        ({"cpus": []}, "non-empty"),
    ],
)
def test_bad_scheduling_is_refused_with_its_reason(bad, words):
    with pytest.raises(ValueError, match=words):
        Scheduling.model_validate(bad)


def test_scheduling_must_name_a_process(tmp_path):
    data = load_deployment().model_dump(mode="json")
    data["scheduling"] = {"robott": {"policy": "fifo", "priority": 80}}
    with pytest.raises(ValueError, match=r"scheduling: \['robott'\] name no process"):
        Deployment.model_validate(data)
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="robott"):
        load_deployment(path)


def test_describe():
    assert describe(Scheduling(policy="fifo", priority=80, cpus=[1])) == "SCHED_FIFO 80 on CPUs [1]"
    assert describe(Scheduling(nice=5)) == "SCHED_OTHER nice 5"


def test_granted_scheduling_is_what_the_os_then_reports():
    cpu = min(os.sched_getaffinity(0))

    def go():
        refused = apply_scheduling(Scheduling(cpus=[cpu], nice=3), "t")
        return refused, os.sched_getaffinity(0), os.getpriority(os.PRIO_PROCESS, 0)

    refused, cpus, nice = in_thread(go)
    assert refused == [] and cpus == {cpu} and nice == 3

    def fifo():  # granted as root or with CAP_SYS_NICE; else refused, and said so
        refused = apply_scheduling(Scheduling(policy="fifo", priority=1), "t")
        return refused, os.sched_getscheduler(0)

    refused, policy = in_thread(fifo)
    assert (policy == os.SCHED_FIFO) == (refused == [])


def test_a_refusal_is_one_clear_line_or_fatal_when_required(monkeypatch, caplog):
    def no(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", no)
    monkeypatch.setattr(os, "sched_setaffinity", no)
    s = Scheduling(policy="fifo", priority=80, cpus=[0])
    with caplog.at_level(logging.WARNING, "wblc.scheduling"):
        refused = in_thread(lambda: apply_scheduling(s, "robot"))
    assert [r.split(" ")[0] for r in refused] == ["cpus", "policy"]
    assert "Operation not permitted" in refused[1] and "CAP_SYS_NICE" in refused[1]
    assert len(caplog.records) == 2 and "process robot: SCHED_FIFO 80" in caplog.text
    required = s.model_copy(update={"required": True})
    with pytest.raises(SchedulingRefused, match=r"process robot: .*\(required\): cpus refused"):
        apply_scheduling(required, "robot")


class Brief(Service):
    """A process's whole life in a few ms: up, one bounded wait, done."""

    name = "brief"
    idle_timeout_s = 0.01

    def on_idle(self) -> None:
        self.finish()


def _run_brief(tmp_path, mode: str) -> subprocess.CompletedProcess:
    port = free_ports(1)[0]
    dep = load_deployment().insecure()
    data = dep.with_processes(
        {"ping": [f"{__name__}:Brief"]}, {"ping": f"tcp/127.0.0.1:{port}"}
    ).model_dump(mode="json")
    data["scheduling"] = {"ping": {"nice": 3}}
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", "ping", "--mode", mode]
    cmd += ["--deployment", str(path)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_process_takes_its_scheduling_in_real_time_only(tmp_path, mode):
    p = _run_brief(tmp_path, mode)
    assert p.returncode == 0, p.stderr[-2000:]
    said = "process ping: scheduling SCHED_OTHER nice 3" in p.stderr
    assert said == (mode == "realtime"), p.stderr[-2000:]


def test_rt_throttling_is_named_with_its_stop_time_and_the_fix(tmp_path):
    from wblc_hil.services.runtime.scheduling import rt_throttling

    runtime, period = tmp_path / "runtime", tmp_path / "period"
    period.write_text("1000000\n")
    runtime.write_text("950000\n")
    why = rt_throttling(str(runtime), str(period))
    assert why is not None and "50 ms" in why and "sched_rt_runtime_us=-1" in why
    runtime.write_text("-1\n")
    assert rt_throttling(str(runtime), str(period)) is None
    assert rt_throttling(str(tmp_path / "absent"), str(period)) is None  # not Linux: unknown


def test_the_fair_server_is_named_on_kernels_that_have_it():
    from wblc_hil.services.runtime.scheduling import fair_server

    assert "50 ms" in fair_server("6.18.44-fc-v3296") and "fair_server" in fair_server("6.12.0")
    assert fair_server("6.11.9") is None and fair_server("5.15.0-91-generic") is None
    assert fair_server("weird") is None
