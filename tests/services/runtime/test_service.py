"""What a service reports in Health: inputs a full queue dropped, and (the bridge) the CAN
side's refused frames and late or missing answers; nothing lost goes unreported."""

from __future__ import annotations

import can

from wblc_hil.bridge.service import BridgeService
from wblc_hil.services import msgs
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Keys
from wblc_hil.services.runtime.service import Service, ServiceContext
from wblc_hil.services.runtime.transport import LocalBus, LocalHub


def _context(name: str, hub: LocalHub) -> ServiceContext:
    dep = load_deployment(None)
    bus = LocalBus(hub, dep, Keys("mercury", dep.prefix), name)
    return ServiceContext(name, "mercury", dep, bus, "lockstep", True, {})


class _Slow(Service):
    name = "slow"

    def setup(self) -> None:
        self.q = self.queue(K.USER_COMMAND, 4)


def test_queue_overflow_is_in_health():
    hub = LocalHub()
    svc = _Slow(_context("slow", hub))
    svc.setup()
    pub = _context("other", hub).bus.publisher(K.USER_COMMAND)
    for _ in range(10):
        pub.publish(msgs.UserCommand(), 0)
    assert len(svc.q) == 4
    h = svc.health()
    key = svc.ctx.keys.key(K.USER_COMMAND)
    assert [(r.key, r.reason, r.count) for r in h.rejects] == [(key, "overflow", 6)]
    assert h.rejected == 6 == svc.rejected


def test_bridge_health_reports_the_can_side():
    hub = LocalHub()
    svc = BridgeService(_context("bridge", hub))
    svc.setup()
    try:
        bus = svc.can.buses[0]
        with can.Bus(interface="virtual", channel=bus.channel) as peer:
            peer.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
            peer.send(can.Message(arbitration_id=0x1, data=b"\x01", is_extended_id=True))
            svc.gw.poll()
        got = {r.reason: r.count for r in svc.health().rejects if r.key == "can"}
        assert got == {"flags": 1, "foreign": 1}, got
    finally:
        svc.teardown()
