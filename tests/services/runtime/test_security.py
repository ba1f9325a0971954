"""Zenoh security (services.runtime.security), on real sessions over loopback: mutual TLS keeps
out a session without a certificate of the deployment's CA, and the access-control list, the
same in every process, accepts a topic only from the processes that run its publisher."""

from __future__ import annotations

import json
import time

import pytest

from tests.services.runtime.test_transport import free_ports, wait_for
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.security import (
    PUBLISHERS,
    SecurityError,
    acl_config,
    identities_of,
    identity_files,
    make_keys,
)
from wblc_hil.services.runtime.transport import ZenohBus, zenoh_config

KEYS = K.Keys("mercury", "wblc")
PROCESSES = {
    "recorder": ["recorder"],
    "robot": ["plant", "bridge"],
    "estimator": ["estimator"],
    "planner": ["planner"],
    "wblc": ["wblc"],
}


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    return make_keys(tmp_path_factory.mktemp("keys"), [*identities_of(PROCESSES), "stranger"])


def _deployment(procs=("robot", "wblc", "recorder", "launcher")):
    ports = free_ports(len(procs))
    endpoints = {p: f"tls/127.0.0.1:{port}" for p, port in zip(procs, ports, strict=True)}
    return load_deployment().with_processes(PROCESSES, endpoints)


def test_every_topic_has_a_publisher_of_the_deployment():
    """The ACL is made from PUBLISHERS: every topic of the stack is in it, from a known service."""
    services = {s for names in PROCESSES.values() for s in names} | {"launcher", "user"}
    services.add("wblc-standby")  # the hot standby (up --standby) puts commands too
    assert set(PUBLISHERS) == set(K.TOPICS)
    assert all(set(v) <= services for v in PUBLISHERS.values())


def test_acl_grants_each_topic_to_its_publishers_process_only():
    acl = acl_config("wblc", PROCESSES)
    assert acl["default_permission"] == "deny"
    rules = [r for r in acl["rules"] if r["id"].startswith("put ")]
    put = {r["id"][len("put ") :]: set(r["key_exprs"]) for r in rules}
    cmd, state = "wblc/*/joint/command", "wblc/*/joint/state"
    assert [who for who, keys in put.items() if cmd in keys] == ["wblc"]
    assert [who for who, keys in put.items() if state in keys] == ["robot"]
    assert {"wblc/*/sensors/frame", "wblc/*/truth/ground", state} <= put["robot"]
    assert put["recorder"] == {"wblc/*/health/recorder", "wblc/*/log/recorder"}
    deliver = next(r for r in acl["rules"] if r["id"] == "deliver joint/command")
    subject = next(s for s in acl["subjects"] if s["id"] == "deliver joint/command")
    assert deliver["flows"] == ["egress"] and subject["cert_common_names"] == ["recorder", "robot"]


def test_a_process_without_its_identity_is_refused_with_one_line(tmp_path):
    dep = _deployment()
    with pytest.raises(SecurityError, match="needs this process's identity"):
        zenoh_config(dep, "robot", None)
    with pytest.raises(SecurityError, match="missing"):
        identity_files(tmp_path / "nobody")


def test_only_the_right_certificate_gets_through(keys):
    """robot <- wblc's commands; the recorder's certificate cannot command nor spoof another
    service's Health; a certificate of the deployment's CA for an unknown name gets nothing
    accepted; a session without a certificate joins nobody."""
    dep = _deployment()
    robot = ZenohBus(dep, KEYS, "bridge", process="robot", identity=keys / "robot")
    wblc = ZenohBus(dep, KEYS, "wblc", process="wblc", identity=keys / "wblc")
    recorder = ZenohBus(dep, KEYS, "recorder", process="recorder", identity=keys / "recorder")
    stranger = ZenohBus(dep, KEYS, "stranger", process="stranger", identity=keys / "stranger")
    try:
        import zenoh

        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("connect/endpoints", json.dumps(list(dep.endpoints.values())))
        c.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(keys / "ca" / "ca.pem"))
        )
        nocert = zenoh.open(c)
        cmds = robot.subscribe(K.JOINT_COMMAND, depth=100, max_age_s=None)
        health = robot.subscribe(K.HEALTH_ANY, depth=100)
        probe = recorder.subscribe(K.JOINT_COMMAND, latest=True, max_age_s=None)
        pubs = {b.source: b.publisher(K.JOINT_COMMAND) for b in (wblc, recorder, stranger)}
        assert wait_for(lambda: (pubs["wblc"].publish(_cmd(1), 0), probe.peek())[1], 10)
        for name in ("recorder", "stranger"):
            pubs[name].publish(_cmd(2), 0)
        for bus, svc in ((recorder, "recorder"), (recorder, "plant"), (wblc, "plant")):
            bus.publisher(K.health(svc)).publish(_health(svc), 0)
        nocert.put(KEYS.key(K.JOINT_COMMAND), _cmd(3).SerializeToString())
        pubs["wblc"].publish(_cmd(4), 0)
        assert wait_for(lambda: len(cmds) >= 2 and len(health) >= 1, 10)
        time.sleep(0.5)  # what else was going to arrive has arrived
        got = [(m.header.source, m.tick) for m in cmds.drain()]
        assert set(got) <= {("wblc", 1), ("wblc", 4)} and ("wblc", 4) in got, got
        assert [(m.header.source, m.service) for m in health.drain()] == [("recorder", "recorder")]
        nocert.close()
    finally:
        for b in (robot, wblc, recorder, stranger):
            b.close()


def _cmd(tick: int):
    from wblc_hil.services import msgs

    return msgs.JointCommand(tick=tick)


def _health(service: str):
    from wblc_hil.services import msgs

    return msgs.Health(service=service, state="stopping")


def test_deploy_keys_makes_one_identity_per_process(tmp_path):
    from wblc_hil.services import cli

    out = tmp_path / "keys"
    assert cli.main(["deploy", "keys", str(out)]) == 0
    dep = load_deployment()
    for name in identities_of(dep.processes):
        *_, key = identity_files(out / name)
        assert key.stat().st_mode & 0o777 == 0o600
    assert (out / "ca" / "ca.key").is_file()
    assert cli.main(["deploy", "keys", str(out)]) == 2  # never overwrites
