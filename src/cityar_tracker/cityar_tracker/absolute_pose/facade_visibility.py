"""Which facade edges a camera outside the buildings sees: those of polygons turned towards it,
not hidden in plan behind a building's footprint. Inside a room every line of the room is in
view; outside, a building hides its back, and its neighbours hide parts of it.

The test is in plan (map xy): a sight line from the camera to an edge's point that crosses a
footprint hides it, whatever the heights — a low building in front of a tall one hides the tall
one's upper lines too, and a roof's ridge counts as hidden. It loses lines, never keeps a hidden
one, which is what the tracking needs: a hidden line's samples would find some other edge.
"""

from __future__ import annotations

import numpy as np
import shapely

from cityar_store.facade_edges import FacadeEdges, segment_keys

# A polygon seen this close to edge-on (m of the camera's distance from its plane) shows no line.
MIN_FACING_M = 0.05
# A sight line ends this far (m) before the edge's point, so that the edge's own building, whose
# footprint it touches, does not hide it.
SIGHT_CLEARANCE_M = 0.3


def visible_facade_edges(edges: FacadeEdges, position_map_m: np.ndarray) -> np.ndarray:
    """The distinct edges (S×2×3, map, m) a camera at ``position_map_m`` (map, m) sees on the
    facades: an edge whose polygon faces the camera and whose ends and middle are in sight."""
    camera = np.asarray(position_map_m, np.float64)
    facing = np.einsum("ij,ij->i", camera - edges.points_map_m, edges.normals_map) > MIN_FACING_M
    segments = edges.segments_map_m[facing]
    if not len(segments) or not edges.footprints_map:
        return distinct_segments(segments)
    probes = np.concatenate([segments[:, 0], segments.mean(axis=1), segments[:, 1]])[:, :2]
    away = probes - camera[:2]
    distance = np.linalg.norm(away, axis=1)
    ends = (
        probes
        - away * (np.minimum(SIGHT_CLEARANCE_M, distance) / np.maximum(distance, 1e-9))[:, None]
    )
    lines = shapely.linestrings(np.stack([np.broadcast_to(camera[:2], ends.shape), ends], axis=1))
    plan = shapely.union_all(edges.footprints_map)
    shapely.prepare(plan)
    hidden = shapely.intersects(plan, lines).reshape(3, -1).any(axis=0)
    return distinct_segments(segments[~hidden])


def distinct_segments(segments: np.ndarray) -> np.ndarray:
    """Segments (S×2×3) without repeats (either direction, to the millimetre), in their first
    order."""
    if not len(segments):
        return segments.reshape(0, 2, 3)
    _, first = np.unique(segment_keys(segments), axis=0, return_index=True)
    return segments[np.sort(first)]
