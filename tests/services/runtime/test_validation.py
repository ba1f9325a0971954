"""The generated finiteness check (services.runtime.validation): for every message type on
the buses, a NaN or inf in any float, at any depth (scalar, repeated, in a singular or a
repeated submessage), is found and named; a message of finite floats passes."""

from __future__ import annotations

import math

import pytest
from google.protobuf.descriptor import FieldDescriptor

from wblc_hil.services import msgs
from wblc_hil.services.runtime.validation import _all_finite, _is_repeated, first_nonfinite

FLOATS = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)


def _fill(m, depth: int = 0) -> None:
    """Every float field of m (and below) set finite; repeated ones with two entries."""
    for f in m.DESCRIPTOR.fields:
        if f.type in FLOATS:
            if _is_repeated(f):
                getattr(m, f.name).extend([1.5, -2.5])
            else:
                setattr(m, f.name, 0.25)
        elif f.type == FieldDescriptor.TYPE_MESSAGE and depth < 6:
            if _is_repeated(f):
                for _ in range(2):
                    _fill(getattr(m, f.name).add(), depth + 1)
            else:
                _fill(getattr(m, f.name), depth + 1)


def _float_paths(m, path: str = "", depth: int = 0):
    """(path, setter) of every float in a filled message."""
    for f in m.DESCRIPTOR.fields:
        if f.type in FLOATS:
            if _is_repeated(f):
                values = getattr(m, f.name)
                for i in range(len(values)):
                    yield f"{path}{f.name}[{i}]", (lambda v, c=values, i=i: c.__setitem__(i, v))
            else:
                yield f"{path}{f.name}", (lambda v, m=m, n=f.name: setattr(m, n, v))
        elif f.type == FieldDescriptor.TYPE_MESSAGE and depth < 6:
            if _is_repeated(f):
                for i, sub in enumerate(getattr(m, f.name)):
                    yield from _float_paths(sub, f"{path}{f.name}[{i}].", depth + 1)
            else:
                yield from _float_paths(getattr(m, f.name), f"{path}{f.name}.", depth + 1)


@pytest.mark.parametrize("msg_type", msgs.STAMPED + msgs.FOXGLOVE, ids=lambda t: t.__name__)
def test_every_nonfinite_float_is_found(msg_type):
    m = msg_type()
    assert _all_finite(m) and first_nonfinite(m) is None  # unset: all-zero defaults
    _fill(m)
    assert _all_finite(m) and first_nonfinite(m) is None
    paths = [p for p, _ in _float_paths(m)]
    for bad in (math.nan, math.inf, -math.inf):
        for i, (path, set_to) in enumerate(_float_paths(m)):
            set_to(bad)
            assert not _all_finite(m), (path, bad)
            assert first_nonfinite(m) == path, (path, bad)
            set_to(0.5)
            assert paths[i] == path
    assert _all_finite(m)


def test_a_finite_sum_that_overflows_is_rescanned_not_rejected():
    js = msgs.JointState(q=[1e308, 1e308], qd=[-1e308])
    assert first_nonfinite(js) is None
