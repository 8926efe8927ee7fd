"""The selected city model as rviz2 / Foxglove markers: one ``visualization_msgs/Marker``
TRIANGLE_LIST per material, in a ``MarkerArray`` that first clears what an earlier selection
showed (DELETEALL), so a viewer holds exactly the current selection."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from cityar_ros.errors import RosError
from cityar_ros.ros_conversions import ns_to_stamp

MARKER_NAMESPACE = "city_model"


def triangle_list_markers(
    batches: Iterable[tuple[np.ndarray, Sequence[float]]],
    frame_id: str,
    stamp_ns: int,
    namespace: str = MARKER_NAMESPACE,
) -> MarkerArray:
    """``batches``: (vertices, rgba) per material — vertices (3n, 3) in ``frame_id`` (metres,
    three per triangle, the order the renderer draws them), rgba in [0, 1]. Returns a DELETEALL
    marker, then one TRIANGLE_LIST marker per non-empty batch (ids 0, 1, … in ``namespace``,
    the identity pose, scale 1). RosError for vertices that are no whole triangles or not
    finite, or a colour that is not 4 values in [0, 1]."""
    clear = Marker(ns=namespace, action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    clear.header.stamp = ns_to_stamp(stamp_ns)
    markers = [clear]
    for index, (vertices, rgba) in enumerate(batches):
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) % 3:
            raise RosError(
                f"material {index}: vertices of shape {v.shape} are no triangle list (3n, 3)"
            )
        if not np.all(np.isfinite(v)):
            raise RosError(f"material {index}: vertices that are not finite")
        color = np.asarray(rgba, dtype=np.float64)
        if color.shape != (4,) or not np.all((color >= 0.0) & (color <= 1.0)):
            raise RosError(f"material {index}: colour {list(color)} is not rgba in [0, 1]")
        if not len(v):
            continue
        marker = Marker(ns=namespace, id=len(markers) - 1, type=Marker.TRIANGLE_LIST)
        marker.header = clear.header
        marker.action = Marker.ADD
        marker.pose.orientation.w = 1.0
        marker.scale.x = marker.scale.y = marker.scale.z = 1.0
        marker.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
        marker.points = [Point(x=x, y=y, z=z) for x, y, z in v.tolist()]
        markers.append(marker)
    return MarkerArray(markers=markers)
