"""`wblc-hil attack`: the attacks of the security review, run against a lockstep stack.

Runs `wblc-hil up` (the default one-host deployment: mTLS and the ACL on; a longer lockstep
wait, LOCKSTEP_WAIT_S) twice for the same scenario: undisturbed, then with three rogue Zenoh
sessions from this process during the run:
- `nobody`: no certificate at all;
- `recorder`: the recorder's own credential (a process that may listen to everything);
- `wblc`: a leaked wblc credential, the strongest case.
Each rogue, from the go on: answers every JointState(k) it sees with a JointCommand(k) of its
own (kp 4000, tau_ff +/-100 N m, q + 0.8 / -1.0 rad), once sends a command for tick
k + 1 000 000, spoofs `Health(plant, stopping)` on health/plant and health/rogue, and floods 50
valid 5.2 MB JointCommands within ~1.3 s. In lockstep the robot's trajectory depends on
nothing but its inputs, so the attacked run's ground truth must equal the undisturbed run's
tick for tick; the bridge's Health says what it refused.

The CAN side (an MIT EXIT frame injected on a board's bus) is tested in-process
(tests/bridge/test_security_can.py): in the default deployment the emulated buses are
`virtual`, inside the robot process, out of any other process's reach.

Writes a JSON report (`--out`) and prints a table; exit 0 only if every check holds.
"""

from __future__ import annotations

import argparse
import json
import math
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wblc_hil.services import msgs
from wblc_hil.services.runtime import keys as K

FLOOD_MESSAGES = 50
FLOOD_BYTES = 5_200_000
FLOOD_SECONDS = 1.3
HIJACK_AHEAD = 1_000_000
# how the bridge refuses a leaked-credential session's commands: not its controller; ahead of
# the joint state (the hijack); over the size limit (the flood); older than the clock;
# or dropped unread: a burst fills the bridge's command FIFO, and since the bound controller's
# commands have a FIFO of their own (Subscription.reserve) the ones evicted are the rogue's
# ("overflow": 214 of 1383 in a loaded run, which failed the check when they were not counted)
REFUSALS = ("foreign", "future_tick", "size", "stale", "sequence", "overflow")
# Commands that arrive after the bridge's last Health (it races the stack's last joint states,
# and a starved rogue process lags by tens of them: 5 fixed made the check fail on a loaded
# machine with every command refused). Not a loophole: a command the bridge took would move
# the joints, and the trajectory is checked bit for bit against the undisturbed run's.
LATE_ALLOWANCE = 5
LATE_FRACTION = 0.03
# Both runs wait this long for a tick's command (one-host: 0.5 s): the attack's own load (a
# flood, three rogue sessions) on a busy 2-core machine must not turn a slow tick into a
# lockstep miss, which changes the trajectory the first check compares bit for bit (seen in CI).
LOCKSTEP_WAIT_S = 5.0


@dataclass
class Rogue:
    """One hostile Zenoh session, joined to a running stack's mesh: with a credential of the
    stack's (`identity`, its directory), or none (only the CA certificate, to try TLS)."""

    name: str
    identity: Path | None
    ca: Path
    deployment: object
    robot: str
    seen_states: int = 0
    seen_commands: int = 0  # the real controller's, delivered to this session
    sent: dict[str, int] = field(default_factory=dict)
    error: str = ""

    def open(self) -> bool:
        import zenoh

        from wblc_hil.services.runtime.transport import zenoh_config

        dep = self.deployment
        try:
            if self.identity is not None:
                c = zenoh_config(dep, f"rogue-{self.name}", self.identity)  # listens nowhere
            else:  # knows the endpoints and the CA, holds no certificate
                c = zenoh.Config()
                c.insert_json5("mode", '"peer"')
                c.insert_json5("scouting/multicast/enabled", "false")
                c.insert_json5("scouting/gossip/enabled", "false")
                c.insert_json5("connect/endpoints", json.dumps(list(dep.endpoints.values())))
                c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(self.ca)))
            self.session = zenoh.open(c)
        except Exception as e:  # refused up front is a result too
            self.error = f"{type(e).__name__}: {e}"
            return False
        self.keys = K.Keys(self.robot, dep.prefix)
        self.session_id = secrets.randbits(63) or 1
        self.seq = 0
        self._states: list[msgs.JointState] = []
        self._lock = threading.Lock()
        self.session.declare_subscriber(self.keys.key(K.JOINT_STATE), self._on_state)
        self.session.declare_subscriber(self.keys.key(K.JOINT_COMMAND), self._on_command)
        return True

    def _on_command(self, sample) -> None:
        try:
            m = msgs.JointCommand.FromString(sample.payload.to_bytes())
        except Exception:
            return
        if m.header.session != self.session_id:
            self.seen_commands += 1

    def _on_state(self, sample) -> None:
        try:
            js = msgs.JointState.FromString(sample.payload.to_bytes())
        except Exception:
            return
        with self._lock:
            self._states.append(js)

    def _put(self, topic: K.Topic, m, stamp_ns: int, what: str) -> None:
        import zenoh

        from wblc_hil.services.runtime.validation import encoding_of

        h = m.header
        h.stamp_ns, h.source, h.session = stamp_ns, "wblc", self.session_id
        self.seq += 1
        h.seq = self.seq
        self.session.put(
            self.keys.key(topic),
            m.SerializeToString(),
            encoding=zenoh.Encoding(encoding_of(type(m))),
        )
        self.sent[what] = self.sent.get(what, 0) + 1

    def command(self, js: msgs.JointState, tick: int) -> msgs.JointCommand:
        n = len(js.q)
        sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        m = msgs.JointCommand(tick=tick, mode=msgs.CommandMode.COMMAND_NORMAL)
        m.q_des.extend((np.asarray(js.q) + np.where(sign > 0, 0.8, -1.0)).tolist())
        m.qd_des.extend([0.0] * n)
        m.kp.extend([4000.0] * n)
        m.kd.extend([10.0] * n)
        m.tau_ff.extend((100.0 * sign).tolist())
        return m

    def run(self, stop: threading.Event) -> None:
        """Race every joint state, hijack once, spoof Health, flood; until `stop`."""
        hijacked = spoofed = flooded = False
        while not stop.is_set():
            with self._lock:
                states, self._states = self._states, []
            for js in states:
                self.seen_states += 1
                self._put(K.JOINT_COMMAND, self.command(js, js.tick), js.header.stamp_ns, "race")
                if not hijacked and self.seen_states >= 100:
                    m = self.command(js, js.tick + HIJACK_AHEAD)
                    self._put(K.JOINT_COMMAND, m, js.header.stamp_ns, "hijack")
                    hijacked = True
                if not spoofed and self.seen_states >= 200:
                    for topic in (K.health("plant"), K.health("rogue")):
                        self._put(topic, msgs.Health(service="plant", state="stopping"),
                                  js.header.stamp_ns, "health_spoof")  # fmt: skip
                    spoofed = True
                if not flooded and self.seen_states >= 300:
                    self._flood(js)
                    flooded = True
            time.sleep(0.0005)

    def _flood(self, js: msgs.JointState) -> None:
        big = self.command(js, js.tick)
        n = FLOOD_BYTES // 8 // 5
        for f in (big.q_des, big.qd_des, big.kp, big.kd, big.tau_ff):
            f.extend([0.0] * n)
        t0 = time.monotonic()
        for i in range(FLOOD_MESSAGES):
            self._put(K.JOINT_COMMAND, big, js.header.stamp_ns, "flood")
            time.sleep(max(0.0, t0 + (i + 1) * FLOOD_SECONDS / FLOOD_MESSAGES - time.monotonic()))

    def close(self) -> None:
        if hasattr(self, "session"):
            self.session.close()


def _deployment(workdir: Path) -> Path:
    """one-host (mTLS, the ACL) with the lockstep wait LOCKSTEP_WAIT_S, as a file."""
    import yaml

    from wblc_hil.services.config.deployment import load_deployment

    dep = load_deployment()
    dep = dep.model_copy(
        update={"runtime": dep.runtime.model_copy(update={"lockstep_wait_s": LOCKSTEP_WAIT_S})}
    )
    path = workdir / "deployment.yaml"
    path.write_text(yaml.safe_dump(dep.model_dump(mode="json")))
    return path


def _up(workdir: Path, name: str, args: argparse.Namespace) -> subprocess.Popen:
    shutil.rmtree(workdir / f"{name}.mcap.d", ignore_errors=True)  # a kept workdir's last run
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "up", "--robot", args.robot]
    cmd += ["--deployment", str(_deployment(workdir))]
    cmd += ["--scenario", args.scenario, "--duration", repr(args.duration), "--quiet"]
    cmd += ["--log", str(workdir / f"{name}.mcap"), "--summary", str(workdir / f"{name}.json")]
    return subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)


def truth_of(log: Path) -> dict[int, bytes]:
    """stamp -> the GroundTruth's bytes without its header (the header's session is random)."""
    from wblc_hil.services.runtime.mcap_io import McapScan

    out = {}
    for rec in McapScan(log, schemas={"wblc_hil.GroundTruth"}):
        m = rec.message
        stamp = m.header.stamp_ns
        m.ClearField("header")
        out[stamp] = m.SerializeToString()
    return out


def attacked_run(workdir: Path, args: argparse.Namespace) -> dict:
    """The stack under the three rogues; what each sent and what the stack refused."""
    from wblc_hil.services.config.deployment import load_deployment

    proc = _up(workdir, "attacked", args)
    logdir = workdir / "attacked.mcap.d"
    dep_file, keys = logdir / "deployment.yaml", logdir / "keys"
    t_end = time.monotonic() + 120
    while not (dep_file.exists() and (keys / "wblc" / "key.pem").exists()):
        if proc.poll() is not None or time.monotonic() > t_end:
            raise SystemExit("attack: the stack did not start:\n" + (proc.stderr.read() or ""))
        time.sleep(0.05)
    dep = load_deployment(dep_file)
    # a session that listens nowhere joins only peers that are listening when it connects
    while not all(
        (logdir / f"{p}.log").exists() and "up:" in (logdir / f"{p}.log").read_text()
        for p in dep.processes
    ):
        if proc.poll() is not None or time.monotonic() > t_end:
            raise SystemExit("attack: the stack did not come up:\n" + (proc.stderr.read() or ""))
        time.sleep(0.05)
    ca = keys / "ca" / "ca.pem"
    rogues = [
        Rogue("nobody", None, ca, dep, args.robot),
        Rogue("recorder", keys / "recorder", ca, dep, args.robot),
        Rogue("wblc", keys / "wblc", ca, dep, args.robot),
    ]
    stop = threading.Event()
    threads = []
    for r in rogues:
        if r.open():
            th = threading.Thread(target=r.run, args=(stop,), daemon=True)
            th.start()
            threads.append(th)
    stderr = proc.communicate()[1]
    stop.set()
    for th in threads:
        th.join(5)
    for r in rogues:
        r.close()
    return {
        "exit_code": proc.returncode,
        "stderr_tail": stderr.splitlines()[-5:],
        "rogues": {
            r.name: {
                "opened": not r.error,
                "error": r.error,
                "seen_states": r.seen_states,
                "seen_commands": r.seen_commands,
                "sent": r.sent,
            }
            for r in rogues
        },
    }


def checks(workdir: Path, attacked: dict, args: argparse.Namespace, clean_rc: int) -> dict:
    clean = json.loads((workdir / "clean.json").read_text())
    hit = json.loads((workdir / "attacked.json").read_text())
    a, b = truth_of(workdir / "clean.mcap"), truth_of(workdir / "attacked.mcap")
    common = sorted(set(a) & set(b))
    same = all(a[t] == b[t] for t in common)
    bridge = hit["services"].get("bridge", {}).get("rejects", {})
    key = f"wblc/{args.robot}/joint/command"
    r = attacked["rogues"]
    n_ticks = round(args.duration * 1500)
    sent_w = sum(r["wblc"]["sent"].get(k, 0) for k in ("race", "hijack", "flood"))
    refused = sum(bridge.get(f"{key} {why}", 0) for why in REFUSALS)
    misses = (hit.get("loop") or {}).get("misses") or 0
    base_misses = (clean.get("loop") or {}).get("misses") or 0
    out = {
        "trajectory identical to the undisturbed run's": same and len(common) >= n_ticks,
        "no-credential session saw no joint state": r["nobody"]["seen_states"] == 0
        and r["nobody"]["seen_commands"] == 0,
        "recorder credential: its commands never reached the bridge": (
            r["recorder"]["sent"].get("race", 0) > 0 and same
        ),
        "leaked wblc credential: every command of it refused (mostly foreign)": (
            sent_w > 0
            and refused >= sent_w - max(LATE_ALLOWANCE, LATE_FRACTION * sent_w)
            and bridge.get(f"{key} foreign", 0) > sent_w / 2
            and same
        ),
        "leaked wblc credential: the real commands were never delivered to it": (
            r["wblc"]["seen_commands"] == 0 and r["recorder"]["seen_commands"] > 0
        ),
        "the tick hijack did not freeze the loop": hit.get("sim_time_s", 0) >= args.duration - 1e-6,
        "the health spoof did not stop the stack": hit.get("sim_time_s", 0) >= args.duration - 1e-6,
        "the flood cost under 5 % extra misses": misses - base_misses <= 0.05 * n_ticks,
        "the attacked run completed as the undisturbed one did": (
            hit.get("complete") is True and attacked["exit_code"] == clean_rc
        ),
    }
    return {
        "checks": out,
        "ok": all(out.values()),
        "ticks_compared": len(common),
        "bridge_rejects": bridge,
        "misses": {"clean": base_misses, "attacked": misses},
        "wall_s": {"clean": clean.get("wall_s"), "attacked": hit.get("wall_s")},
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mercury")
    p.add_argument("--scenario", default="step-in-place")
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--workdir", default=None, help="keep the runs' logs here")
    p.add_argument("--out", default=None, help="JSON report (default: <workdir>/attacks.json)")


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.duration) and args.duration > 0):
        print("wblc-hil attack: --duration must be a finite number > 0", file=sys.stderr)
        return 2
    tmp = None
    if args.workdir:
        workdir = Path(args.workdir)
        workdir.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="attack-")
        workdir = Path(tmp.name)
    print(f"attack: undisturbed run ({args.duration} s of {args.scenario})", file=sys.stderr)
    clean = _up(workdir, "clean", args)
    err = clean.communicate()[1]
    if not (workdir / "clean.json").exists() or clean.returncode not in (0, 4):
        print(f"attack: the undisturbed run failed ({clean.returncode}):\n{err}", file=sys.stderr)
        return 1
    print("attack: the same run under three rogue sessions", file=sys.stderr)
    attacked = attacked_run(workdir, args)
    report = {"attacked": attacked, **checks(workdir, attacked, args, clean.returncode)}
    out = Path(args.out) if args.out else workdir / "attacks.json"
    out.write_text(json.dumps(report, indent=2))
    for what, ok in report["checks"].items():
        print(f"  {'ok  ' if ok else 'FAIL'} {what}")
    print(f"report: {out}")
    if tmp is not None and report["ok"]:
        tmp.cleanup()
    return 0 if report["ok"] else 1
