"""The Foxglove server's schemas on plain data: ros2msg text as MCAP and Foxglove read it (the
definition, then each used type after its MSG: separator), for every topic it opens up front and
for the project's own types; an unknown type is refused by name."""

from __future__ import annotations

import pytest

from cityar_tracker.errors import TrackerError
from cityar_tracker.graph.foxglove_server import DEFAULT_TOPICS, KNOWN_TYPES, ros2msg_schema

SEPARATOR = "=" * 80


def test_a_schema_holds_the_definition_then_every_type_it_uses() -> None:
    text = ros2msg_schema("tf2_msgs/msg/TFMessage").decode()
    first, *used = text.split(SEPARATOR)
    assert first.strip() == "geometry_msgs/TransformStamped[] transforms"
    names = [block.strip().splitlines()[0] for block in used]
    assert names[0] == "MSG: geometry_msgs/TransformStamped"
    assert {"MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"} <= set(names)


def test_every_default_topic_has_a_known_type_with_a_schema() -> None:
    assert set(DEFAULT_TOPICS) <= set(KNOWN_TYPES)
    for type_name in set(KNOWN_TYPES.values()):
        assert ros2msg_schema(type_name)


def test_the_projects_own_types_have_schemas() -> None:
    text = ros2msg_schema("cityar_msgs/msg/DoorDetections").decode()
    assert "MSG: cityar_msgs/DoorDetection" in text


def test_an_unknown_type_is_refused_by_name() -> None:
    with pytest.raises(TrackerError, match="no_pkg/msg/Nothing"):
        ros2msg_schema("no_pkg/msg/Nothing")
