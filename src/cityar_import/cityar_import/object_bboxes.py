"""A flush's city objects -> their table rows with bboxes, and the object_bbox_rtree rows.

An object's bbox (model CRS) is its gml:Envelope where the file gives one, else the union of its
own polygons' and its children's bboxes (finite points only). The database writer
(database_writer.py) makes the object rows without their bbox columns and hands over what the
bboxes need; they are completed where the polygons' coordinates are parsed (polygon_rows.py): in
the importer, beside a worker process's reading (row_stream.py), which bounds the import.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass, field

import numpy as np

from cityar_import import schema, segments

# Classes whose bboxes go into object_bbox_rtree: what the selection searches spatially (every
# top-level feature: bridges, roads, trees, …, as buildings). Surfaces, openings and furniture
# are reached through their building / room ids instead (an R*Tree insert costs ~20 µs, as much
# as the rest of an object's row).
RTREE_CLASSES = frozenset(
    {"CityModel", "BuildingPart", "Room", "ReliefFeature"} | schema.FEATURE_ROOT_CLASSES
)
_COLUMNS = [name for name, _ in schema.COMMON_COLUMNS]
# Where min_x .. max_z, bbox_source go in an object table's row.
_BBOX_AT = _COLUMNS.index("min_x")
# An object's columns that its polygons' rows repeat (polygon_rows.py), from its pending row.
owner_columns = operator.itemgetter(
    *(_COLUMNS.index(c) for c in ("id", "gml_id", "class", "city_model_id", "building_id",
                                  "building_part_id", "room_id"))
)  # fmt: skip
_MODEL_AT = _COLUMNS.index("city_model_id")
_NO_BBOX = (None,) * 7

Box = tuple[float, float, float, float, float, float]


@dataclass
class PendingObjects:
    """One flush's objects, parents before children, one entry an object in each list.

    ``rows``: the object's row of ``tables`` without its seven bbox columns; ``parents``: the
    index here of the object whose bbox this one's widens, -1 for none (no parent, or a
    CityModel: its bbox is settled at the end, database_finish.py); ``envelopes``: (min x, y, z,
    max x, y, z) or None; ``polygon_counts``: how many of the flush's polygons, in order, are the
    object's own.
    """

    tables: list[str] = field(default_factory=list)
    rows: list[tuple] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    envelopes: list[Box | None] = field(default_factory=list)
    polygon_counts: list[int] = field(default_factory=list)


def union(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """Union of two ``(min_x, min_y, min_z, max_x, max_y, max_z)`` boxes."""
    return (
        min(a[0], b[0]), min(a[1], b[1]), min(a[2], b[2]),
        max(a[3], b[3]), max(a[4], b[4]), max(a[5], b[5]),
    )  # fmt: skip


def polygon_boxes(
    points: np.ndarray, ring_sizes: np.ndarray, rings_per_polygon: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) minima and maxima of each polygon's finite points (inf / -inf where none)."""
    finite = points.copy()
    finite[~np.isfinite(points).all(axis=1)] = np.nan
    poly_sizes = (
        np.add.reduceat(ring_sizes, segments.starts(rings_per_polygon))
        if len(rings_per_polygon)
        else np.zeros(0, np.intp)
    )
    first = segments.starts(poly_sizes)
    end = first + poly_sizes
    return segments.segment_min(finite, first, end), segments.segment_max(finite, first, end)


def object_rows(
    objects: PendingObjects, polygon_min: np.ndarray, polygon_max: np.ndarray
) -> tuple[dict[str, list[tuple]], list[tuple], dict[int, tuple[float, ...]]]:
    """The objects' rows by table (in the order tables first occur) with their bbox columns,
    their object_bbox_rtree rows, and by city model id the union of the bboxes of its objects
    among them (the content a model's own bbox is widened to, database_finish.py);
    ``polygon_min`` / ``polygon_max`` from :func:`polygon_boxes`."""
    counts = np.array(objects.polygon_counts, dtype=np.intp)
    first = segments.starts(counts)
    own_box = np.hstack(
        [segments.segment_min(polygon_min, first, first + counts),
         segments.segment_max(polygon_max, first, first + counts)]
    )  # fmt: skip
    has_own = own_box[:, 0] != np.inf
    own = dict(
        zip(np.flatnonzero(has_own).tolist(), map(tuple, own_box[has_own].tolist()), strict=True)
    )
    n = len(objects.rows)
    bboxes: list[tuple[float, ...] | None] = [None] * n
    sources: list[str | None] = [None] * n
    below: dict[int, tuple[float, ...]] = {}
    parents, envelopes = objects.parents, objects.envelopes
    for k in range(n - 1, -1, -1):
        box = own.get(k)
        child = below.get(k)
        if child is not None:
            box = child if box is None else union(box, child)
        envelope = envelopes[k]
        if envelope is not None:
            box, sources[k] = envelope, "envelope"
        elif box is not None:
            sources[k] = "computed"
        bboxes[k] = box
        parent = parents[k]
        if parent >= 0 and box is not None:
            prev = below.get(parent)
            below[parent] = box if prev is None else union(prev, box)
    by_table: dict[str, list[tuple]] = {}
    rtree_rows = []
    boxed: list[tuple[float, ...]] = []
    boxed_models: list[int | None] = []
    for table, row, box, source in zip(objects.tables, objects.rows, bboxes, sources, strict=True):
        rows = by_table.get(table)
        if rows is None:
            rows = by_table[table] = []
        if box is None:
            rows.append(row[:_BBOX_AT] + _NO_BBOX + row[_BBOX_AT:])
            continue
        rows.append(row[:_BBOX_AT] + box + (source,) + row[_BBOX_AT:])
        if row[2] in RTREE_CLASSES:
            rtree_rows.append((row[0], box[0], box[3], box[1], box[4], box[2], box[5]))
        if table != "city_models":
            boxed.append(box)
            boxed_models.append(row[_MODEL_AT])
    return by_table, rtree_rows, _content_boxes(boxed, boxed_models)


def _content_boxes(
    boxes: list[tuple[float, ...]], models: list[int | None]
) -> dict[int, tuple[float, ...]]:
    """Union of ``boxes`` by city model id (objects outside any model left out)."""
    content: dict[int, tuple[float, ...]] = {}
    distinct = set(models)
    for model in distinct - {None}:
        if len(distinct) == 1:
            of_model = boxes
        else:
            of_model = [b for b, m in zip(boxes, models, strict=True) if m == model]
        columns = list(zip(*of_model, strict=True))
        content[model] = (*map(min, columns[:3]), *map(max, columns[3:]))
    return content
