"""Polygons of a batch of city objects -> triangulated rows of geometries, render_triangles, the
geometries R*Tree, geometry_members and terrain_triangles.

The database writer (database_writer.py) hands its polygons over as a :class:`PolygonBatch`:
plain arrays and tuples, which pickle in one piece. The importer runs :class:`PolygonWriter` on
them in its own process, so that with a worker process (row_stream.py) the triangulation and the
polygon rows — about a fifth of an import's CPU time — run beside the reading instead of after it,
on the core that would otherwise wait for the worker.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cityar_import import schema
from cityar_import.triangulation import triangulate_polygons

_WKB_POLYGON_HEADER = struct.Struct("<BII")
_WKB_COUNT = struct.Struct("<I")
# SpatiaLite BLOB geometry: start 0x00, little-endian 0x01, SRID, MBR, 0x7C, then the WKB body
# (class type, rings) and an end byte 0xFE.
_BLOB_HEADER = struct.Struct("<BBi4dB")

_GEOMETRY_SQL = "INSERT INTO geometries VALUES (" + ", ".join("?" * 25) + ")"
_RENDER_SQL = f"INSERT INTO render_triangles VALUES ({', '.join('?' * 12)})"
_TERRAIN_SQL = (
    "INSERT INTO terrain_triangles(relief_id, source_file_id, x0_map_m, y0_map_m, z0_map_m, "
    "x1_map_m, y1_map_m, z1_map_m, x2_map_m, y2_map_m, z2_map_m, geom) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, GeomFromWKB(?, ?))"
)


def polygon_wkb(rings: list[np.ndarray]) -> bytes | None:
    """ISO WKB POLYGON Z (type 1003) with each ring closed; None when a ring is unusable."""
    parts = [_WKB_POLYGON_HEADER.pack(1, 1003, len(rings))]
    for ring in rings:
        n = len(ring)
        if n < 3:
            return None
        if ring[0].tolist() != ring[-1].tolist():
            ring = np.vstack([ring, ring[:1]])
            n += 1
        parts.append(_WKB_COUNT.pack(n))
        parts.append(ring.tobytes())
    return b"".join(parts)


def polygon_blob(rings: list[np.ndarray], srid: int, mbr: tuple[float, ...]) -> bytes | None:
    """The SpatiaLite geometry BLOB ``GeomFromWKB(polygon_wkb(rings), srid)`` returns, byte for
    byte: ``mbr`` = (min_x, min_y, max_x, max_y) of the outer ring (SpatiaLite's MBR of a polygon).
    """
    wkb = polygon_wkb(rings)
    if wkb is None:
        return None
    return b"".join((_BLOB_HEADER.pack(0, 1, srid, *mbr, 0x7C), wkb[1:], b"\xfe"))


@dataclass
class PolygonBatch:
    """P polygons as concatenated rings, with what their rows say about their owners.

    ``points`` (N, 3) float64 in the model CRS, ``ring_sizes`` (R,), ``rings_per_polygon`` (P,)
    outer ring first, ``outer_mbr`` (P, 4) min_x, min_y, max_x, max_y of each outer ring's finite
    points; ``polygons`` one tuple a polygon: (object id, object gml_id, object class, city model
    id, building id, building part id, room id, gml_id, lod, property, geometry type, reversed,
    parse error, aggregate gml_ids).
    """

    points: np.ndarray
    ring_sizes: np.ndarray
    rings_per_polygon: np.ndarray
    outer_mbr: np.ndarray
    polygons: list[tuple]


@dataclass
class PolygonStats:
    """What the polygons came to (for the summary)."""

    polygons: int = 0
    invalid_polygons: int = 0
    triangles: int = 0
    terrain_triangles: int = 0
    invalid_reasons: Counter[str] = field(default_factory=Counter)
    invalid_example: dict[str, str] = field(default_factory=dict)


class PolygonWriter:
    """Triangulates PolygonBatches of one source file and hands their rows to ``sink``."""

    def __init__(
        self,
        sink: Callable[[str, list[tuple]], None],
        *,
        srid: int,
        origin: np.ndarray,
        source_file_id: int,
        first_geometry_id: int,
    ) -> None:
        self._sink = sink
        self.srid = srid
        self.origin = np.asarray(origin, dtype=np.float64)
        self.source_file_id = source_file_id
        self._next_geometry_id = first_geometry_id
        self.stats = PolygonStats()

    def write(self, polygons: PolygonBatch) -> None:
        """Triangulate ``polygons`` and pass on their rows."""
        points = polygons.points
        batch = triangulate_polygons(points, polygons.ring_sizes, polygons.rings_per_polygon)
        ring_ends = np.cumsum(polygons.ring_sizes).tolist()
        tris_map = (batch.triangles - self.origin).astype("<f4")
        mbrs = polygons.outer_mbr.tolist()
        offsets = batch.offsets.tolist()
        counts = batch.triangle_counts.tolist()
        areas = batch.area_m2.tolist()
        tri_areas = batch.triangulated_area_m2.tolist()
        valid = batch.valid.tolist()
        n_points = batch.n_points.tolist()
        finite = [r is None or "NaN" not in r for r in batch.reasons]
        geometry_rows = []
        render_rows = []
        member_rows = []
        terrain_rows = []
        rtree_rows = []
        stats = self.stats
        srid = self.srid
        source_file_id = self.source_file_id
        ring = 0
        start = 0
        for i, (n_rings, meta) in enumerate(
            zip(polygons.rings_per_polygon.tolist(), polygons.polygons, strict=True)
        ):
            obj_id, obj_gml_id, cls, model, building, part, room = meta[:7]
            gml_id, lod, prop, kind, reversed_, parse_error, aggregates = meta[7:]
            rings = []
            for end in ring_ends[ring : ring + n_rings]:
                rings.append(points[start:end])
                start = end
            ring += n_rings
            reason = parse_error or batch.reasons[i]
            is_valid = valid[i] and parse_error is None
            if cls == "TINRelief" and kind == "Triangle":
                if counts[i] == 1:
                    t = batch.triangles[offsets[i]]
                    tm = t - self.origin
                    wkb = polygon_wkb([t])
                    terrain_rows.append((obj_id, source_file_id, *tm.ravel().tolist(), wkb, srid))
                    stats.terrain_triangles += 1
                else:
                    stats.invalid_reasons[f"TIN triangle: {reason}"] += 1
                continue
            gid = self._next_geometry_id
            self._next_geometry_id += 1
            blob = polygon_blob(rings, srid, mbrs[i]) if finite[i] else None
            geometry_rows.append(
                (
                    gid, gml_id, obj_id, obj_gml_id, cls, model, building, part, room, lod, prop,
                    kind, int(reversed_), n_rings, n_points[i],
                    areas[i] if math.isfinite(areas[i]) else None,
                    int(is_valid), reason, counts[i], tri_areas[i], None, None, source_file_id,
                    None, blob,
                )
            )  # fmt: skip
            if blob is not None:
                x0, y0, x1, y1 = mbrs[i]
                rtree_rows.append((gid, x0, x1, y0, y1))
            stats.polygons += 1
            if not is_valid:
                stats.invalid_polygons += 1
                key = (reason or "invalid").split(" (")[0]
                stats.invalid_reasons[key] += 1
                stats.invalid_example.setdefault(key, gml_id or obj_gml_id or "")
            if counts[i]:
                stats.triangles += counts[i]
                render_rows.append(
                    (
                        gid, obj_id, cls, model, building, part, room, lod, None, None,
                        counts[i], tris_map[offsets[i] : offsets[i + 1]].tobytes(),
                    )
                )  # fmt: skip
            for agg in aggregates:
                member_rows.append((agg, gid))
        self._sink(_GEOMETRY_SQL, geometry_rows)
        self._sink(_RENDER_SQL, render_rows)
        if member_rows:
            self._sink("INSERT INTO geometry_members VALUES (?, ?)", member_rows)
        # The spatial index's own trigger is suspended during the load (schema.py): it costs 3×
        # this direct insert of the bbox the polygon's geometry blob carries.
        self._sink(
            f"INSERT INTO {schema.GEOMETRIES_RTREE}(pkid, xmin, xmax, ymin, ymax) "
            "VALUES (?, ?, ?, ?, ?)",
            rtree_rows,
        )
        if terrain_rows:
            self._sink(_TERRAIN_SQL, terrain_rows)
