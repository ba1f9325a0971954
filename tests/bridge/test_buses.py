"""Opening configured buses: a real interface that is not there is a clear error naming the
bus, and `--can FILE` swaps the buses of the bridge (and of `up`'s children) for a real one."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.services.runtime.test_transport import free_port_deployment
from wblc_hil.bridge.buses import BusOpenError, open_bus
from wblc_hil.services.config import CONFIG_DIR
from wblc_hil.services.config.can import CanBus
from wblc_hil.services.launch.children import child_command
from wblc_hil.services.launch.up import add_arguments

MISSING = "wblc_absent0"  # no machine has this device: opening it fails everywhere


def test_a_missing_socketcan_device_is_a_clear_error():
    cfg = CanBus(name="can0", interface="socketcan", channel=MISSING, bitrate=1_000_000)
    with pytest.raises(BusOpenError) as e:
        open_bus(cfg)
    msg = str(e.value)
    assert f"CAN bus 'can0' (socketcan, channel '{MISSING}'): cannot open" in msg
    assert f"ip link set {MISSING} up type can bitrate 1000000" in msg


def _socketcan_section(tmp_path) -> str:
    """configs/protocol/mercury_can.yaml with every bus on socketcan (the documented swap)."""
    data = yaml.safe_load((CONFIG_DIR / "protocol" / "mercury_can.yaml").read_text())
    for b in data.get("can", data)["buses"]:
        b["interface"], b["channel"] = "socketcan", MISSING
    path = tmp_path / "socketcan.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_can_option_reaches_the_bridge(tmp_path):
    """`wblc-hil run bridge --can FILE` opens FILE's buses: here absent socketcan devices, so
    setup fails (exit 3) and the log names the bus; nothing runs on the emulated buses."""
    dep_path = free_port_deployment(tmp_path, security=False)
    cmd = [sys.executable, "-m", "wblc_hil.services.cli", "run", "bridge", "--robot", "mercury"]
    cmd += ["--deployment", str(dep_path), "--can", _socketcan_section(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr[-3000:]
    assert f"bridge: setup failed: CAN bus 'can0' (socketcan, channel '{MISSING}')" in p.stderr


def test_up_forwards_can_to_every_service():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--robot", "mercury", "--can", "real.yaml"])
    cmd = child_command("robot", args, Path("run/deployment.yaml"))
    assert cmd[cmd.index("--can") + 1] == "real.yaml"
    assert cmd[cmd.index("--deployment") + 1] == "run/deployment.yaml"  # this run's ports
    plain = parser.parse_args(["--robot", "mercury"])
    assert "--can" not in child_command("robot", plain, Path("d.yaml"))
