"""Message schemas: every message round-trips, the committed wblc_pb2.py matches wblc.proto."""

from __future__ import annotations

import importlib.util

import pytest
from google.protobuf.descriptor import FieldDescriptor

from wblc_hil.services import msgs
from wblc_hil.services.msgs import generate


def _fill(m, depth: int = 0) -> None:
    """Populate every field with a distinct non-default value (descriptor-driven)."""
    for i, f in enumerate(m.DESCRIPTOR.fields, start=1):
        rep = (
            f.is_repeated
            if hasattr(f, "is_repeated")
            else f.label == FieldDescriptor.LABEL_REPEATED
        )
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if depth > 3:
                continue
            subs = [getattr(m, f.name).add() for _ in range(2)] if rep else [getattr(m, f.name)]
            for s in subs:
                _fill(s, depth + 1)
            continue
        if f.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
            v = [0.1 * i + 1e-9, -3.25 * i] if rep else 1.5 * i + 1e-7
        elif f.type == FieldDescriptor.TYPE_BOOL:
            v = [True, False] if rep else True
        elif f.type == FieldDescriptor.TYPE_STRING:
            v = ["a", f"b{i}"] if rep else f"s{i}"
        elif f.type == FieldDescriptor.TYPE_ENUM:
            n = max(x.number for x in f.enum_type.values)
            v = [n, 1] if rep else n
        elif f.type == FieldDescriptor.TYPE_INT64:
            v = [-(2**40) - i, 7] if rep else -(2**40) - i
        elif f.type == FieldDescriptor.TYPE_UINT32:
            v = [4_000_000_000 - i, 3] if rep else 4_000_000_000 - i
        else:  # uint64
            v = [2**63 + i, 3] if rep else 2**63 + i
        if rep:
            getattr(m, f.name).extend(v)
        else:
            setattr(m, f.name, v)


@pytest.mark.parametrize("cls", msgs.STAMPED, ids=lambda c: c.__name__)
def test_round_trip_every_field(cls):
    m = cls()
    _fill(m)
    back = cls.FromString(m.SerializeToString())
    assert back == m
    assert back.header.seq == m.header.seq and back.header.stamp_ns == m.header.stamp_ns
    # every field was set: nothing silently dropped by the schema
    assert {f.name for f, _ in back.ListFields()} == {f.name for f in cls.DESCRIPTOR.fields}


def test_every_stamped_message_has_a_header_first():
    for cls in msgs.STAMPED:
        f = cls.DESCRIPTOR.fields_by_number[1]
        assert f.name == "header" and f.message_type.full_name == "wblc_hil.Header", cls


def test_full_names_resolve_and_are_in_package():
    for cls in msgs.STAMPED:
        assert cls.DESCRIPTOR.full_name.startswith("wblc_hil.")
        assert msgs.by_full_name(cls.DESCRIPTOR.full_name) is cls
    assert msgs.by_full_name("foxglove.SceneUpdate") is msgs.SceneUpdate
    with pytest.raises(KeyError):
        msgs.by_full_name("wblc_hil.Nope")


def test_robot_time_ns_is_exact_for_ticks():
    period = 1 / 1500
    # int ns keeps tick arithmetic exact: tick k at round(k * period * 1e9), no drift
    assert msgs.to_ns(90000 * period) == 60_000_000_000
    assert msgs.seconds(msgs.to_ns(1.25)) == 1.25


@pytest.mark.skipif(importlib.util.find_spec("grpc_tools") is None, reason="needs grpcio-tools")
def test_generated_module_is_up_to_date(tmp_path):
    fresh = generate.generate(tmp_path).read_bytes()
    committed = (generate.MSGS_DIR / "wblc_pb2.py").read_bytes()
    assert fresh == committed, (
        "wblc_pb2.py is stale: run `python -m wblc_hil.services.msgs.generate`"
    )


def test_generated_module_matches_proto_descriptor():
    # Independent of grpcio-tools: every message named in the .proto exists in the module.
    import re

    text = generate.PROTO.read_text()
    declared = set(re.findall(r"^message (\w+) \{", text, flags=re.M))
    from wblc_hil.services.msgs import wblc_pb2

    assert declared == set(wblc_pb2.DESCRIPTOR.message_types_by_name)
