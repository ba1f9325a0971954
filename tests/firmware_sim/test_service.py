"""The plant service's streams in real time: the GroundTruth (simulation only, logged) goes
out at deployment.runtime.realtime_truth_rate_hz and on the last tick, the SensorFrame every
tick."""

from __future__ import annotations

from wblc_hil.firmware_sim.service import PlantService
from wblc_hil.services.config.deployment import load_deployment
from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Keys
from wblc_hil.services.runtime.service import ServiceContext
from wblc_hil.services.runtime.transport import LocalBus, LocalHub


def test_realtime_ground_truth_is_decimated_sensors_are_not():
    dep, hub = load_deployment(None), LocalHub()
    keys = Keys("mercury", dep.prefix)
    bus = LocalBus(hub, dep, keys, "plant")
    opts = {"scenario": "stand", "duration": 0.02}
    ctx = ServiceContext(
        "plant", "mercury", dep, bus, "realtime", False, options=opts, colocated=("bridge",)
    )
    svc = PlantService(ctx)
    svc.setup()
    try:
        other = LocalBus(hub, dep, keys, "recorder")
        truth = other.subscribe(K.GROUND_TRUTH, depth=100, max_age_s=None)
        sensors = other.subscribe(K.SENSORS, depth=100, max_age_s=None)
        svc._go = True  # as if the launcher had announced the stack
        for _ in range(100):
            if svc._done:
                break
            svc.step()
        every = round(ctx.robot.wbc.rate_hz / dep.runtime.realtime_truth_rate_hz)
        assert every == 6
        period = round(1e9 / ctx.robot.wbc.rate_hz)
        assert [m.header.stamp_ns // period for m in truth.drain()] == list(range(0, 31, every))
        frames = [m.tick for m in sensors.drain()]
        assert frames == list(range(31))  # 0.02 s at 1.5 kHz, the last one `done`
    finally:
        svc.teardown()


def test_sensor_frame_reused_keeps_the_mocap_frame_it_holds():
    """fill_sensor_frame writes the LEDs only for a new MoCap frame: the reused message is
    the message a fresh one gets, tick after tick (MoCap at 500 Hz, ticks at 1.5 kHz)."""
    from wblc_hil.firmware_sim.plant import Plant
    from wblc_hil.firmware_sim.sensors import SensorSuite
    from wblc_hil.firmware_sim.service import fill_sensor_frame
    from wblc_hil.services import msgs
    from wblc_hil.services.config import load_robot

    robot = load_robot("mercury")
    plant = Plant(robot)
    suite = SensorSuite(plant, robot.sensors, robot.seed, 1.0 / robot.wbc.rate_hz)
    reused, frame, news = msgs.SensorFrame(), 0, 0
    for k in range(40):
        plant.step(robot.substeps)
        f = suite.sample(encoders=False)
        frame += f.mocap.new
        news += f.mocap.new
        fill_sensor_frame(reused, f, k, frame, frame * 1000, False)
        fresh = fill_sensor_frame(msgs.SensorFrame(), f, k, frame, frame * 1000, False)
        assert reused.SerializeToString() == fresh.SerializeToString(), k
    assert 10 <= news <= 20  # some ticks took a frame, most did not
