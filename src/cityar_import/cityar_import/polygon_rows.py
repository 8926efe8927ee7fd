"""Polygons of a batch of city objects -> triangulated rows of geometries, render_triangles,
geometry_members and terrain_triangles, and the entries of the geometries R*Tree.

The database writer (database_writer.py) hands its polygons over as a :class:`PolygonBatch`:
plain arrays, tuples and the gml:posList texts it leaves unparsed, which pickle in one piece; with
them its objects' rows, completed here with their bboxes (object_bboxes.py). The importer runs
:class:`PolygonWriter` on them in its own process, so that with a worker process (row_stream.py)
the polygon rows run beside the reading instead of after it, on the core that would otherwise
wait for the worker; the triangulation runs on whichever side has time for it (the worker
triangulates a batch while the importer is behind). Either way the rows are the same.
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import repeat

import numpy as np

from cityar_import import segments
from cityar_import.gml_geometry import ring_points
from cityar_import.object_bboxes import (
    PendingObjects,
    object_rows,
    owner_columns,
    polygon_boxes,
    union,
)
from cityar_import.triangulation import TriangulatedBatch, triangulate_polygons

_WKB_POLYGON_HEADER = struct.Struct("<BII")
_WKB_COUNT = struct.Struct("<I")
# SpatiaLite BLOB geometry: start 0x00, little-endian 0x01, SRID, MBR, 0x7C, then the WKB body
# (class type, rings) and an end byte 0xFE.
_BLOB_HEADER = struct.Struct("<BBi4dB")

# Material, texture and copy_of are settled by the finish (database_finish.py): NULL in the SQL,
# not bound per row (binding None costs sqlite3 0.3-0.6 µs, more than an int).
_GEOMETRY_SQL = f"INSERT INTO geometries VALUES ({', '.join('?' * 20)}, NULL, NULL, ?, NULL, ?)"
_RENDER_SQL = f"INSERT INTO render_triangles VALUES ({', '.join('?' * 8)}, NULL, NULL, ?, ?)"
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


def polygon_blobs(
    points: np.ndarray,
    ring_sizes: np.ndarray,
    rings_per_polygon: np.ndarray,
    outer_mbr: np.ndarray,
    srid: int,
    wanted: np.ndarray,
) -> list[bytes | None]:
    """:func:`polygon_blob` of every polygon where ``wanted`` (else None), from concatenated
    rings (see PolygonBatch). Polygons of one ring are packed as numpy records, many at once, by
    their number of points: per polygon, struct packing and joining cost 10× that.
    """
    blobs: list[bytes | None] = [None] * len(rings_per_polygon)
    ring_start = segments.starts(ring_sizes)
    first_ring = segments.starts(rings_per_polygon)
    for p in np.flatnonzero(wanted & (rings_per_polygon != 1)).tolist():
        r0 = first_ring[p]
        rings = [
            points[ring_start[r] : ring_start[r] + ring_sizes[r]]
            for r in range(r0, r0 + rings_per_polygon[p])
        ]
        blobs[p] = polygon_blob(rings, srid, tuple(outer_mbr[p].tolist()))
    polygon = np.flatnonzero(wanted & (rings_per_polygon == 1))
    ring = first_ring[polygon]
    n = ring_sizes[ring]
    usable = n >= 3
    polygon, ring, n = polygon[usable], ring[usable], n[usable]
    start = ring_start[ring]
    closed = np.all(points[start] == points[start + n - 1], axis=1)
    n_closed = n + ~closed
    for size in np.unique(n_closed).tolist():
        group = n_closed == size
        starts = start[group]
        index = starts[:, None] + np.arange(size)
        open_ = ~closed[group]
        index[open_, -1] = starts[open_]
        records = np.empty(len(starts), dtype=_single_ring_blob(size))
        records["start"] = 0
        records["little_endian"] = 1
        records["srid"] = srid
        records["mbr"] = outer_mbr[polygon[group]]
        records["mbr_end"] = 0x7C
        records["class"] = 1003
        records["n_rings"] = 1
        records["n_points"] = size
        records["points"] = points[index]
        records["end"] = 0xFE
        data = records.tobytes()
        k = records.dtype.itemsize
        for j, p in enumerate(polygon[group].tolist()):
            blobs[p] = data[j * k : (j + 1) * k]
    return blobs


def _single_ring_blob(n_points: int) -> np.dtype:
    """The SpatiaLite BLOB of a POLYGON Z of one ring with ``n_points`` as a packed record."""
    return np.dtype(
        [("start", "u1"), ("little_endian", "u1"), ("srid", "<i4"), ("mbr", "<f8", 4),
         ("mbr_end", "u1"), ("class", "<u4"), ("n_rings", "<u4"), ("n_points", "<u4"),
         ("points", "<f8", (n_points, 3)), ("end", "u1")]
    )  # fmt: skip


# Where a polygon's tuple in a PolygonBatch holds its reversed flag and its parse error.
_REVERSED, _PARSE_ERROR = 4, 5


@dataclass
class PolygonBatch:
    """P polygons as concatenated rings, with what their rows say about their owners; and the
    owners' rows, whose bboxes wait for the polygons' coordinates (object_bboxes.py).

    ``points`` (N, 3) float64 in the model CRS, ``ring_sizes`` (R,), ``rings_per_polygon`` (P,)
    outer ring first; ``polygons`` one tuple a polygon: (gml_id, lod, property, geometry type,
    reversed, parse error, aggregate gml_ids), in the order of their owners in ``objects``
    (``polygon_counts`` each), whose rows give the owners' columns. Rings whose size is -1 are
    still the gml:posList texts ``ring_texts`` (in ring order), parsed by :meth:`resolve`;
    ``points`` holds the others.
    """

    points: np.ndarray
    ring_sizes: np.ndarray
    rings_per_polygon: np.ndarray
    polygons: list[tuple]
    objects: PendingObjects
    ring_texts: list[str] = field(default_factory=list)
    # Set where the polygons were triangulated before they came (see row_stream.py).
    triangulation: TriangulatedBatch | None = None

    def resolve(self) -> None:
        """Parse the rings left as texts (reversed where their polygon is), as the reader would
        have: an unreadable ring is empty and its polygon gets the parse error."""
        if not self.ring_texts:
            return
        sizes = self.ring_sizes
        deferred = sizes < 0
        polygon_of_ring = np.repeat(np.arange(len(self.rings_per_polygon)), self.rings_per_polygon)
        parsed: list[np.ndarray] = []
        polygons = self.polygons
        for text, p in zip(self.ring_texts, polygon_of_ring[deferred].tolist(), strict=True):
            ring, error = ring_points(text, polygons[p][_REVERSED])
            if error is not None:
                meta = polygons[p]
                polygons[p] = (*meta[:_PARSE_ERROR], error, *meta[_PARSE_ERROR + 1 :])
            parsed.append(ring)
        if deferred.all():
            pieces = parsed
        else:
            eager = iter(np.split(self.points, np.cumsum(sizes[~deferred])[:-1]))
            texts = iter(parsed)
            pieces = [next(texts) if d else next(eager) for d in deferred.tolist()]
        self.points = np.concatenate(pieces) if pieces else np.zeros((0, 3))
        self.ring_sizes = np.array([len(r) for r in pieces], dtype=np.intp)
        self.ring_texts = []

    def outer_mbr(self) -> np.ndarray:
        """(P, 4) min_x, min_y, max_x, max_y of each outer ring's finite points: SpatiaLite's MBR
        of a polygon, in its BLOB and its R*Tree (rings resolved)."""
        xy = self.points[:, :2].copy()
        xy[~np.isfinite(self.points).all(axis=1)] = np.nan
        outer = segments.starts(self.rings_per_polygon)
        first = segments.starts(self.ring_sizes)[outer]
        end = first + self.ring_sizes[outer]
        return np.hstack(
            [segments.segment_min(xy, first, end), segments.segment_max(xy, first, end)]
        )

    def triangulate(self) -> TriangulatedBatch:
        """The polygons' triangulation (computed once)."""
        if self.triangulation is None:
            self.resolve()
            self.triangulation = triangulate_polygons(
                self.points, self.ring_sizes, self.rings_per_polygon
            )
        return self.triangulation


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
    """Triangulates PolygonBatches of one source file and hands their rows to ``sink``, each
    polygon's id and MBR (min x, min y, max x, max y) to ``spatial_index`` (rtree_pack.py).

    ``model_content``: by city model id, the union of its objects' bboxes so far (min x, y, z,
    max x, y, z; model CRS).
    """

    def __init__(
        self,
        sink: Callable[[str, list[tuple]], None],
        spatial_index: Callable[[np.ndarray, np.ndarray], None],
        *,
        srid: int,
        origin: np.ndarray,
        source_file_id: int,
        first_geometry_id: int,
    ) -> None:
        self._sink = sink
        self._spatial_index = spatial_index
        self.srid = srid
        self.origin = np.asarray(origin, dtype=np.float64)
        self.source_file_id = source_file_id
        self._next_geometry_id = first_geometry_id
        self.stats = PolygonStats()
        self.model_content: dict[int, tuple[float, ...]] = {}

    def write(self, polygons: PolygonBatch) -> None:
        """Triangulate ``polygons`` and pass on their rows, their owners' rows first."""
        polygons.resolve()
        by_table, rtree_rows, content = object_rows(
            polygons.objects,
            *polygon_boxes(polygons.points, polygons.ring_sizes, polygons.rings_per_polygon),
        )
        for model, box in content.items():
            known = self.model_content.get(model)
            self.model_content[model] = box if known is None else union(known, box)
        for table, rows in by_table.items():
            self._sink(f"INSERT INTO {table} VALUES ({', '.join('?' * len(rows[0]))})", rows)
        if rtree_rows:
            self._sink("INSERT INTO object_bbox_rtree VALUES (?, ?, ?, ?, ?, ?, ?)", rtree_rows)
        if not polygons.polygons:
            return
        points = polygons.points
        rings_per_polygon = polygons.rings_per_polygon
        batch = polygons.triangulate()
        objects = polygons.objects
        owners = [
            owner
            for row, count in zip(objects.rows, objects.polygon_counts, strict=True)
            if count
            for owner in repeat(owner_columns(row), count)
        ]
        obj_id, obj_gml_id, cls, model, building, part, room = zip(*owners, strict=True)
        gml_id, lod, prop, kind, reversed_, parse_error, aggregates = zip(
            *polygons.polygons, strict=True
        )
        n = len(obj_id)
        stats = self.stats
        srid = self.srid
        source_file_id = self.source_file_id
        counts = batch.triangle_counts.tolist()
        offsets = batch.offsets.tolist()
        # Polygon by polygon only for the invalid ones and the TIN triangles, in order, so that
        # the reasons are counted in the order they first occur.
        tin = [c == "TINRelief" and k == "Triangle" for c, k in zip(cls, kind, strict=True)]
        special = (
            ~batch.valid | np.array([e is not None for e in parse_error]) | np.array(tin, bool)
        )
        keep = list(range(n))
        terrain_rows = []
        next_id = self._next_geometry_id
        geometry_id: list[int | None] = [None] * n
        for i in range(n):
            if not tin[i]:
                geometry_id[i] = next_id
                next_id += 1
        self._next_geometry_id = next_id
        for i in np.flatnonzero(special).tolist():
            reason = parse_error[i] or batch.reasons[i]
            if tin[i]:
                if counts[i] == 1:
                    tm = batch.triangles[offsets[i]] - self.origin
                    wkb = polygon_wkb([batch.triangles[offsets[i]]])
                    terrain_rows.append(
                        (obj_id[i], source_file_id, *tm.ravel().tolist(), wkb, srid)
                    )
                    stats.terrain_triangles += 1
                else:
                    stats.invalid_reasons[f"TIN triangle: {reason}"] += 1
                continue
            stats.invalid_polygons += 1
            key = (reason or "invalid").split(" (")[0]
            stats.invalid_reasons[key] += 1
            stats.invalid_example.setdefault(key, gml_id[i] or obj_gml_id[i] or "")
        if any(tin):
            keep = [i for i in keep if not tin[i]]
        finite = np.array([r is None or "NaN" not in r for r in batch.reasons], dtype=bool)
        outer_mbr = polygons.outer_mbr()
        blobs = polygon_blobs(
            points, polygons.ring_sizes, rings_per_polygon, outer_mbr, srid,
            finite & ~np.array(tin, dtype=bool),
        )  # fmt: skip
        areas = batch.area_m2
        area = np.where(np.isfinite(areas), areas, 0.0).tolist()
        for i in np.flatnonzero(~np.isfinite(areas)).tolist():
            area[i] = None
        valid = (batch.valid & np.array([e is None for e in parse_error])).astype(int).tolist()
        reasons = [e or r for e, r in zip(parse_error, batch.reasons, strict=True)]

        def pick(column: Sequence[object]) -> list[object]:
            return column if len(keep) == n else [column[i] for i in keep]  # type: ignore[return-value]

        ids = pick(geometry_id)
        cols = (gml_id, obj_id, obj_gml_id, cls, model, building, part, room, lod, prop, kind)
        geometry_rows = list(
            zip(
                ids, *(pick(c) for c in cols),
                pick([int(r) for r in reversed_]), pick(rings_per_polygon.tolist()),
                pick(batch.n_points.tolist()), pick(area), pick(valid), pick(reasons),
                pick(counts), pick(batch.triangulated_area_m2.tolist()),
                repeat(source_file_id), pick(blobs),
                strict=False,
            )
        )  # fmt: skip
        stats.polygons += len(keep)
        indexed = [i for i in keep if blobs[i] is not None]
        self._spatial_index(
            np.array([geometry_id[i] for i in indexed], dtype=np.int64), outer_mbr[indexed]
        )
        triangles_map = (batch.triangles - self.origin).astype("<f4").tobytes()
        size = 9 * 4  # bytes of one triangle
        render_rows = [
            (ids[j], obj_id[i], cls[i], model[i], building[i], part[i], room[i], lod[i],
             counts[i], triangles_map[offsets[i] * size : offsets[i + 1] * size])
            for j, i in enumerate(keep)
            if counts[i]
        ]  # fmt: skip
        stats.triangles += sum(counts[i] for i in keep)
        member_rows = [(agg, ids[j]) for j, i in enumerate(keep) for agg in aggregates[i]]
        self._sink(_GEOMETRY_SQL, geometry_rows)
        self._sink(_RENDER_SQL, render_rows)
        if member_rows:
            self._sink("INSERT INTO geometry_members VALUES (?, ?)", member_rows)
        if terrain_rows:
            self._sink(_TERRAIN_SQL, terrain_rows)
