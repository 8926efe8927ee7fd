"""Triangles → markers on plain arrays: a DELETEALL first, one TRIANGLE_LIST per material with its
vertices in order and its colour, empty materials left out, bad input refused by name."""

from __future__ import annotations

import numpy as np
import pytest
from visualization_msgs.msg import Marker

from cityar_ros.errors import RosError
from cityar_ros.model_markers import triangle_list_markers


def _points(marker: Marker) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in marker.points])


def test_one_triangle_list_per_material_after_a_delete_all() -> None:
    wall = np.arange(18, dtype=np.float32).reshape(6, 3)  # two triangles
    roof = np.array([[0, 0, 3], [1, 0, 3], [0, 1, 3.5]], dtype=np.float32)
    empty = np.zeros((0, 3), dtype=np.float32)
    msg = triangle_list_markers(
        [(wall, (0.8, 0.8, 0.7, 1.0)), (empty, (1, 0, 0, 1)), (roof, (0.6, 0.2, 0.1, 0.5))],
        "map",
        1_700_000_000_500_000_000,
    )
    clear, *lists = msg.markers
    assert clear.action == Marker.DELETEALL and clear.header.frame_id == "map"
    assert [m.type for m in lists] == [Marker.TRIANGLE_LIST] * 2
    assert [m.id for m in lists] == [0, 1]
    assert all(m.header.frame_id == "map" and m.action == Marker.ADD for m in lists)
    assert (lists[0].header.stamp.sec, lists[0].header.stamp.nanosec) == (1_700_000_000, 5 * 10**8)
    np.testing.assert_array_equal(_points(lists[0]), wall)
    np.testing.assert_array_equal(_points(lists[1]), roof)
    c = lists[1].color
    np.testing.assert_allclose([c.r, c.g, c.b, c.a], [0.6, 0.2, 0.1, 0.5], atol=1e-7)
    for m in lists:
        assert (m.scale.x, m.scale.y, m.scale.z, m.pose.orientation.w) == (1.0, 1.0, 1.0, 1.0)


def test_no_batches_only_clears() -> None:
    (clear,) = triangle_list_markers([], "map", 0).markers
    assert clear.action == Marker.DELETEALL


@pytest.mark.parametrize(
    ("vertices", "rgba", "match"),
    [
        (np.zeros((4, 3)), (1, 1, 1, 1), "no triangle list"),
        (np.zeros((3, 2)), (1, 1, 1, 1), "no triangle list"),
        (np.full((3, 3), np.nan), (1, 1, 1, 1), "not finite"),
        (np.zeros((3, 3)), (1, 1, 1), "not rgba"),
        (np.zeros((3, 3)), (1, 1, 2, 1), "not rgba"),
    ],
)
def test_bad_batches_are_refused_by_name(vertices, rgba, match: str) -> None:
    with pytest.raises(RosError, match=f"material 0: .*{match}"):
        triangle_list_markers([(vertices, rgba)], "map", 0)
