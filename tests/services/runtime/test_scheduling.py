"""Deployment `scheduling:`: validated up front, applied per thread, refusals said plainly."""

from __future__ import annotations

import logging
import os
import threading

import pytest

from wblc_hil.services.config import ConfigError
from wblc_hil.services.config.deployment import Deployment, Scheduling, load_deployment
from wblc_hil.services.runtime.scheduling import SchedulingRefused, apply_scheduling, describe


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
    import yaml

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
