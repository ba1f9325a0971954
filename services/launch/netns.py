"""Hosts on one machine: Linux network namespaces on a bridge, and network partitions.

`NetLab.create(["robot", "ctl", "aux"])` makes one namespace per host, each with a veth link
to a bridge in the caller's namespace (which gets the subnet's .254 address, so a launcher
here reaches them all), on a fresh 10.213.K.0/24. `deployment(base, placement)` returns the
deployment with each process on its host: its endpoint on the host's address and its launch
prefix `ip netns exec NS`. `partition(host)` / `rejoin(host)` cut a host off and back (its
link down at the bridge). Needs root (or CAP_NET_ADMIN) and iproute2; `unavailable()` says
why not. (Delay and loss would be `tc netem` on a link: the kernels here have no sch_netem.)
"""

from __future__ import annotations

import ipaddress
import os
import random
import secrets
import shutil
import subprocess
from dataclasses import dataclass, field

from wblc_hil.services.config.deployment import Deployment

LAUNCHER = "launcher"  # the endpoint of the process that runs `up`: in the caller's namespace


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (or CAP_NET_ADMIN)"
    missing = [t for t in ("ip",) if shutil.which(t) is None]
    if missing:
        return f"iproute2 tools missing: {missing}"
    return None


def _sh(*cmd: str) -> None:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {p.stderr.strip() or p.returncode}")


@dataclass
class NetLab:
    tag: str
    subnet: ipaddress.IPv4Network
    hosts: dict[str, str] = field(default_factory=dict)  # host -> namespace
    links: dict[str, str] = field(default_factory=dict)  # host -> its interface (in its ns)
    addrs: dict[str, str] = field(default_factory=dict)  # host -> address

    @property
    def bridge(self) -> str:
        return f"wbr{self.tag}"

    @property
    def gateway(self) -> str:
        return str(self.subnet.network_address + 254)

    @classmethod
    def create(cls, hosts: list[str]) -> NetLab:
        """Namespaces for `hosts` on a new bridge; `close()` removes everything."""
        why = unavailable()
        if why:
            raise RuntimeError(why)
        lab = cls(
            secrets.token_hex(2), ipaddress.ip_network(f"10.213.{random.randrange(256)}.0/24")
        )
        try:
            _sh("ip", "link", "add", lab.bridge, "type", "bridge")
            _sh("ip", "addr", "add", f"{lab.gateway}/24", "dev", lab.bridge)
            _sh("ip", "link", "set", lab.bridge, "up")
            for i, h in enumerate(hosts):
                ns, outer, inner = f"wblc-{lab.tag}-{h}", f"wv{lab.tag}{i}", f"wp{lab.tag}{i}"
                addr = str(lab.subnet.network_address + 1 + i)
                _sh("ip", "netns", "add", ns)
                lab.hosts[h], lab.links[h], lab.addrs[h] = ns, inner, addr
                _sh("ip", "link", "add", outer, "type", "veth", "peer", "name", inner)
                _sh("ip", "link", "set", inner, "netns", ns)
                _sh("ip", "link", "set", outer, "master", lab.bridge, "up")
                _sh("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", inner)
                _sh("ip", "-n", ns, "link", "set", inner, "up")
                _sh("ip", "-n", ns, "link", "set", "lo", "up")
        except Exception:
            lab.close()
            raise
        return lab

    def close(self) -> None:
        for ns in self.hosts.values():  # its veth end goes with it, and the peer with that
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", self.bridge], capture_output=True)
        self.hosts.clear()

    def __enter__(self) -> NetLab:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.hosts[host]]

    def outer_link(self, host: str) -> str:
        """The bridge-side end of `host`'s veth (in the caller's namespace)."""
        return "wv" + self.tag + str(list(self.hosts).index(host))

    def partition(self, host: str) -> None:
        """Cut `host` off (its link's bridge end down: its packets are dropped silently, as
        with a pulled cable or a dead switch port; its own address and routes stay)."""
        _sh("ip", "link", "set", self.outer_link(host), "down")

    def rejoin(self, host: str) -> None:
        _sh("ip", "link", "set", self.outer_link(host), "master", self.bridge, "up")

    def deployment(self, base: Deployment, placement: dict[str, str], port: int = 17400):
        """`base` with each process on its host (placement: process -> host): its endpoint on
        the host's address (pinned ports: each namespace has its own), its launch prefix; the
        launcher here on the bridge's address (a free port picked per run)."""
        missing = sorted(set(base.processes) - set(placement))
        if missing:
            raise ValueError(f"placement: no host for {missing}")
        proto = next(iter(base.endpoints.values())).partition("/")[0]
        endpoints = {LAUNCHER: f"{proto}/{self.gateway}:0"}
        for i, (proc, host) in enumerate(placement.items()):
            endpoints[proc] = f"{proto}/{self.addrs[host]}:{port + i}"
        data = base.model_dump(mode="json") | {
            "endpoints": endpoints,
            "launch": {p: self.exec_prefix(h) for p, h in placement.items()},
            "can_udp_base_port": None,
        }
        return Deployment.model_validate(data)
