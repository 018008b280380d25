"""Topic names, QoS profiles and MCAP schemas, on their own (rclpy and the standard
interfaces only)."""

from __future__ import annotations

import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from lap_msgs_py import schema, topics


def test_topic_table_is_consistent():
    names = [t.name for t in topics.TOPICS]
    assert len(names) == len(set(names)) and all(n.startswith("/") for n in names)
    assert set(topics.BY_NAME) == set(names)
    assert [topics.temperature_topic(n) for n in topics.NODE_NAMES] == [
        n for n in names if n.startswith(topics.MOTOR_TEMPERATURE_PREFIX)]
    assert topics.BY_NAME[topics.PLAN].qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert all(t.qos.reliability == ReliabilityPolicy.RELIABLE for t in topics.TOPICS)
    for t in topics.TOPICS:
        assert ("transient local" in t.qos_doc) == (
            t.qos.durability == DurabilityPolicy.TRANSIENT_LOCAL), t.name


@pytest.mark.parametrize("t", topics.TOPICS, ids=lambda t: t.name)
def test_schema_names_every_field_and_nested_type(t):
    cls = schema.message_class(t.type)
    text = schema.definition(t.type)
    sections = text.split(schema.SEPARATOR + "\n")
    own = sections[0]
    for field in cls.get_fields_and_field_types():
        assert field in own, (t.type, field)
    for section in sections[1:]:
        header = section.splitlines()[0]
        assert header.startswith("MSG: ")
        nested = schema.message_class(header[5:])          # every nested type exists
        for field in nested.get_fields_and_field_types():
            assert field in section
    # a message of the type survives the wire (the class is the one the schema names)
    msg = cls()
    assert deserialize_message(serialize_message(msg), cls) == msg


def test_bad_interface_names_are_refused():
    with pytest.raises(ValueError):
        schema.message_class("not-a-type")
