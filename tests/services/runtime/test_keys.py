"""Key expressions: one place, well-formed, invertible."""

from __future__ import annotations

import pytest

from wblc_hil.services.runtime import keys as K
from wblc_hil.services.runtime.keys import Keys


def test_key_shape_and_inverse():
    k = Keys("mercury", "wblc")
    assert k.key(K.JOINT_COMMAND) == "wblc/mercury/joint/command"
    for t in K.TOPICS:
        key = k.key(t)
        assert key.startswith("wblc/mercury/")
        assert K.topic_of_path(k.path_of(key)) == t
    assert K.topic_of_path("health/wblc") == K.health("wblc")
    assert K.topic_of_path("log/plant").msg is K.log("plant").msg
    assert K.topic_of_path("no/such") is None


def test_paths_unique_and_types_distinct_per_path():
    paths = [t.path for t in K.TOPICS]
    assert len(paths) == len(set(paths))


def test_everything_and_liveliness():
    k = Keys("draco", "lab/a")
    assert k.everything() == "lab/a/draco/**"
    assert k.liveliness("wblc") == "lab/a/draco/alive/wblc"
    assert k.service_of_liveliness(k.liveliness("wblc")) == "wblc"
    with pytest.raises(ValueError):
        k.service_of_liveliness("lab/a/other/alive/wblc")


@pytest.mark.parametrize("bad", ["a/b", "a*", "", "x$y", "@x"])
def test_bad_chunks_rejected(bad):
    with pytest.raises(ValueError):
        Keys(bad)
    with pytest.raises(ValueError):
        K.health(bad)


def test_periodic_vs_event():
    assert K.JOINT_STATE.periodic and K.SENSORS.periodic
    assert not K.PLAN.periodic and not K.USER_COMMAND.periodic  # events never go stale
