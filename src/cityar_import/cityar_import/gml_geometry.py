"""GML surface geometry -> PolygonRecords and GeometryRefs: GML 3.1.1 (CityGML 1.0/2.0) and
GML 3.2 (CityGML 3.0), whose elements differ only in their namespace (GMLNames).

Handles Polygon (exterior/interior, GML2 outer/innerBoundaryIs), Triangle, Rectangle,
PolygonPatch; the aggregates MultiSurface, CompositeSurface, Shell, Solid, MultiSolid,
CompositeSolid, Surface (patches), TriangulatedSurface, Tin, MultiGeometry; OrientableSurface
(``orientation="-"`` reverses its base surface); coordinates from posList, pos, coordinates or
point properties with srsDimension 2 or 3 (inherited from enclosing elements). ``xlink:href``
members become GeometryRefs that the writer resolves after the whole file is stored. Curves and
points are not surfaces: they are counted, not stored. Unreadable coordinates make an invalid
polygon (its parse error kept), or, where the collector is ``strict`` (CityGML 3.0), a
CoordinateError naming the line.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from lxml import etree

from cityar_import.citygml_model import GeometryRef, PolygonRecord

XLINK_HREF = "{http://www.w3.org/1999/xlink}href"


@dataclass(frozen=True, slots=True)
class GMLNames:
    """The gml:id attribute and the tags of the common case, in one GML version's namespace."""

    id: str
    polygon: str
    linear_ring: str
    pos_list: str

    @staticmethod
    def of(namespace: str) -> GMLNames:
        return GMLNames(
            *(f"{{{namespace}}}{n}" for n in ("id", "Polygon", "LinearRing", "posList"))
        )


GML31 = GMLNames.of("http://www.opengis.net/gml")  # CityGML 1.0 / 2.0
GML32 = GMLNames.of("http://www.opengis.net/gml/3.2")  # CityGML 3.0
GML_ID = GML31.id
_POLYGONS = {"Polygon", "Triangle", "Rectangle", "PolygonPatch"}
_AGGREGATES = {
    "MultiSurface",
    "CompositeSurface",
    "Shell",
    "Solid",
    "MultiSolid",
    "CompositeSolid",
    "Surface",
    "TriangulatedSurface",
    "Tin",
    "PolyhedralSurface",
    "MultiGeometry",
    "GeometricComplex",
}
_MEMBER_PROPERTIES = {
    "surfaceMember",
    "surfaceMembers",
    "solidMember",
    "solidMembers",
    "exterior",
    "interior",
    "patches",
    "trianglePatches",
    "polygonPatches",
    "geometryMember",
    "geometryMembers",
    "element",
    "baseSurface",
}
_NON_SURFACES = {
    "Point",
    "MultiPoint",
    "LineString",
    "MultiCurve",
    "CompositeCurve",
    "Curve",
    "OrientableCurve",
    "LinearRing",
    "MultiLineString",
}


_LOCAL_NAMES: dict[str, str] = {}


def local_name(tag: str) -> str:
    """``{namespace}name`` -> ``name`` (cached: a file has few distinct tags)."""
    name = _LOCAL_NAMES.get(tag)
    if name is None:
        name = tag.rpartition("}")[2]
        if len(_LOCAL_NAMES) < 10_000:
            _LOCAL_NAMES[tag] = name
    return name


def href_id(href: str) -> str:
    """``#id`` / ``file.gml#id`` -> ``id``."""
    return href.rpartition("#")[2]


class CoordinateError(ValueError):
    """Unreadable coordinates met by a strict collector; ``line``: the line of their element."""

    def __init__(self, message: str, line: int | None) -> None:
        super().__init__(message)
        self.line = line


@dataclass
class GeometryCollector:
    """Where geometry's polygons, references, skipped elements and srsNames go; ``gml``: the GML
    namespace's names; ``strict``: unreadable coordinates raise CoordinateError (instead of
    making an invalid polygon), so the reader parses every ring itself."""

    polygons: list[PolygonRecord] = field(default_factory=list)
    refs: list[GeometryRef] = field(default_factory=list)
    skipped: Counter[str] = field(default_factory=Counter)
    srs_names: set[str] = field(default_factory=set)
    gml: GMLNames = GML31
    strict: bool = False


def parse_coordinates(text: str, dim: int) -> np.ndarray:
    """Whitespace-separated numbers -> (N, 3) float64 (z = 0 for 2D); ValueError when malformed."""
    values = np.array(text.split(), dtype=np.float64)
    if dim not in (2, 3) or len(values) % dim:
        raise ValueError(f"{len(values)} numbers do not form points of dimension {dim}")
    pts = values.reshape(-1, dim)
    if dim == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    return pts


def _dimension(el: etree._Element, inherited: int) -> int:
    dim = el.get("srsDimension")
    if dim is None:
        dim = el.get("dimension")
        if dim is None:
            return inherited
    return int(dim) if dim.isdigit() else inherited


# What a polygon's child is: True an outer boundary, False an inner one (decided once per tag).
_BOUNDARY_OUTER = {"exterior": True, "outerBoundaryIs": True, "interior": False,
                   "innerBoundaryIs": False}  # fmt: skip
_BOUNDARY_OF_TAG: dict[object, bool | None] = {}
_UNSEEN = object()


def _boundary(tag: str) -> bool | None:
    outer = _BOUNDARY_OUTER.get(local_name(tag))
    if len(_BOUNDARY_OF_TAG) < 10_000:
        _BOUNDARY_OF_TAG[tag] = outer
    return outer


def _gml2_coordinates(el: etree._Element) -> np.ndarray:
    cs = el.get("cs", ",")
    ts = el.get("ts", " ")
    decimal = el.get("decimal", ".")
    text = (el.text or "").strip()
    if decimal != ".":
        text = text.replace(".", "\0").replace(decimal, ".")
    tuples = [t.split(cs) for t in text.split(ts) if t.strip()] if ts.strip() else None
    if tuples is None:
        tuples = [t.split(cs) for t in text.split() if t]
    dims = {len(t) for t in tuples}
    if len(dims) != 1:
        raise ValueError("coordinates tuples of mixed dimension")
    dim = dims.pop()
    return parse_coordinates(" ".join(v for t in tuples for v in t), dim)


def parse_ring(ring: etree._Element, dim: int, srs_names: set[str] | None = None) -> np.ndarray:
    """A LinearRing (posList | pos* | coordinates | pointProperty*) or a Ring of curve members
    -> (N, 3) float64."""
    dim = _dimension(ring, dim)
    parts: list[np.ndarray] = []
    for child in ring:
        tag = child.tag
        if type(tag) is not str:
            continue
        name = _LOCAL_NAMES.get(tag) or local_name(tag)
        if name == "posList":
            if srs_names is not None:
                srs = child.get("srsName")
                if srs:
                    srs_names.add(srs)
            return parse_coordinates(child.text or "", _dimension(child, dim))
        if name in ("pos", "coord"):
            if name == "coord":
                text = " ".join((c.text or "") for c in child if type(c.tag) is str)
                parts.append(parse_coordinates(text, len(child)))
            else:
                parts.append(parse_coordinates(child.text or "", _dimension(child, dim)))
        elif name == "coordinates":
            return _gml2_coordinates(child)
        elif name in ("pointProperty", "pointRep"):
            for pos in child.iter("{*}pos"):
                parts.append(parse_coordinates(pos.text or "", _dimension(pos, dim)))
        elif name == "curveMember":
            # gml:Ring: curve segments one after another, each starting where the last ended.
            for seg in child.iter("{*}posList", "{*}pos"):
                pts = parse_coordinates(seg.text or "", _dimension(seg, dim))
                if parts and len(pts) and np.array_equal(parts[-1][-1], pts[0]):
                    pts = pts[1:]
                parts.append(pts)
    if not parts:
        return np.zeros((0, 3))
    return np.concatenate(parts)


# srsDimension values as they are written; any other spelling goes through _dimension.
_DIMENSIONS = {"2": 2, "3": 3}


def _boundary_rings(el: etree._Element) -> Iterator[tuple[bool, etree._Element]]:
    """(outer?, ring element) of polygon ``el``'s boundaries, in document order."""
    for child in el:
        tag = child.tag
        is_outer = _BOUNDARY_OF_TAG.get(tag, _UNSEEN)
        if is_outer is _UNSEEN:
            if type(tag) is not str:
                continue
            is_outer = _boundary(tag)
        if is_outer is None:
            continue
        for ring_el in child:
            if type(ring_el.tag) is str:
                yield is_outer is True, ring_el


def _pos_list_texts(
    el: etree._Element, dim: int, srs_names: set[str], gml: GMLNames
) -> list[str] | None:
    """The rings of polygon ``el`` as gml:posList texts, outer ring first, when every ring is a
    gml:LinearRing of one 3D posList and the exterior comes first (the common case); else None.
    """
    texts: list[str] = []
    outer_found = False
    for is_outer, ring_el in _boundary_rings(el):
        if ring_el.tag != gml.linear_ring or len(ring_el) != 1:
            return None
        pos_list = ring_el[0]
        if pos_list.tag != gml.pos_list:
            return None
        srs = pos_list.get("srsName")
        if srs:
            srs_names.add(srs)
        pos_dim = _DIMENSIONS.get(pos_list.get("srsDimension") or "")
        if pos_dim is None:
            pos_dim = _dimension(pos_list, _dimension(ring_el, _dimension(el, dim)))
        # An exterior after another ring would go first: the general path keeps that order.
        if pos_dim != 3 or (is_outer and texts):
            return None
        texts.append(pos_list.text or "")
        outer_found = outer_found or is_outer
    return texts if outer_found else None


def _polygon(
    el: etree._Element,
    name: str,
    lod: int | None,
    prop: str,
    reversed_: bool,
    aggregates: tuple[str, ...],
    dim: int,
    out: GeometryCollector,
) -> None:
    geometry_type = "Polygon" if name == "PolygonPatch" else name
    gml_id = el.get(out.gml.id)
    # The coordinates of the common case are parsed by the importer, in its own process: the
    # reader's bounds the import (row_stream.py). A strict collector parses them here, where
    # the line of an unreadable ring is known.
    texts = None if out.strict else _pos_list_texts(el, dim, out.srs_names, out.gml)
    if texts is not None:
        out.polygons.append(
            PolygonRecord([], gml_id, geometry_type, lod, prop, reversed_, aggregates, None, texts)
        )
        return
    rings: list[np.ndarray] = []
    error: str | None = None
    outer_found = False
    srs_names = out.srs_names
    for is_outer, ring_el in _boundary_rings(el):
        try:
            ring = parse_ring(ring_el, _dimension(el, dim), srs_names)
        except ValueError as err:
            if out.strict:
                line = next((c.sourceline for c in ring_el if type(c.tag) is str), None)
                raise CoordinateError(
                    f"unreadable coordinates in gml:{name} "
                    f"{repr(gml_id) if gml_id else '(no gml:id)'}: {err}",
                    line or ring_el.sourceline or el.sourceline,
                ) from None
            error = f"unreadable coordinates: {err}"
            ring = np.zeros((0, 3))
        if reversed_:
            ring = ring[::-1]
        if is_outer:
            rings.insert(0, ring)
            outer_found = True
        else:
            rings.append(ring)
    if not outer_found:
        error = error or "no exterior ring"
        rings.insert(0, np.zeros((0, 3)))
    out.polygons.append(
        PolygonRecord(rings, gml_id, geometry_type, lod, prop, reversed_, aggregates, error)
    )


def ring_points(text: str, reversed_: bool) -> tuple[np.ndarray, str | None]:
    """A 3D gml:posList text -> (N, 3) float64 (reversed where asked) and a parse error, as the
    reader's general path gives them (an unreadable ring is empty)."""
    try:
        ring = parse_coordinates(text, 3)
    except ValueError as err:
        return np.zeros((0, 3)), f"unreadable coordinates: {err}"
    return (ring[::-1] if reversed_ else ring), None


def polygon_rings(poly: PolygonRecord) -> tuple[list[np.ndarray], str | None]:
    """A polygon's rings and parse error, its posList texts parsed where they were left."""
    if poly.ring_texts is None:
        return poly.rings, poly.parse_error
    rings: list[np.ndarray] = []
    error = poly.parse_error
    for text in poly.ring_texts:
        ring, ring_error = ring_points(text, poly.reversed)
        rings.append(ring)
        error = ring_error or error
    return rings, error


def parse_geometry(
    el: etree._Element,
    lod: int | None,
    prop: str,
    out: GeometryCollector,
    *,
    reversed_: bool = False,
    aggregates: tuple[str, ...] = (),
    dim: int = 3,
) -> None:
    """Collect the polygons below geometry element ``el`` (a Polygon, Solid, MultiSurface, …)."""
    tag = el.tag
    if type(tag) is not str:
        return
    name = _LOCAL_NAMES.get(tag) or local_name(tag)
    srs = el.get("srsName")
    if srs:
        out.srs_names.add(srs)
    if name in _POLYGONS:
        _polygon(el, name, lod, prop, reversed_, aggregates, dim, out)
        return
    dim = _dimension(el, dim)
    if name == "OrientableSurface":
        flip = el.get("orientation", "+").strip() == "-"
        reversed_ = reversed_ != flip
    elif name not in _AGGREGATES:
        out.skipped[f"non-surface geometry {name}" if name in _NON_SURFACES else name] += 1
        return
    gml_id = el.get(out.gml.id)
    if gml_id:
        aggregates = (*aggregates, gml_id)
    polygon_tag = out.gml.polygon
    for member in el:
        mtag = member.tag
        if type(mtag) is not str:
            continue
        mname = _LOCAL_NAMES.get(mtag) or local_name(mtag)
        if mname not in _MEMBER_PROPERTIES:
            continue
        href = member.get(XLINK_HREF)
        if href:
            out.refs.append(GeometryRef(href_id(href), lod, prop, reversed_))
            continue
        for sub in member:
            if sub.tag == polygon_tag:  # the common case, without the general dispatch
                srs = sub.get("srsName")
                if srs:
                    out.srs_names.add(srs)
                _polygon(sub, "Polygon", lod, prop, reversed_, aggregates, dim, out)
            else:
                parse_geometry(
                    sub, lod, prop, out, reversed_=reversed_, aggregates=aggregates, dim=dim
                )


def parse_geometry_property(
    prop_el: etree._Element, lod: int | None, prop: str, out: GeometryCollector
) -> None:
    """A geometry property (``lod2Solid``, ``lod3MultiSurface``, …): its child or its xlink:href."""
    href = prop_el.get(XLINK_HREF)
    if href:
        out.refs.append(GeometryRef(href_id(href), lod, prop))
        return
    for child in prop_el:
        parse_geometry(child, lod, prop, out)


def transform_polygons(
    polygons: list[PolygonRecord], matrix: np.ndarray, reference_point: np.ndarray
) -> list[PolygonRecord]:
    """ImplicitGeometry: template coordinates -> matrix (4×4, row-major) -> + reference point."""
    out = []
    for p in polygons:
        rings = []
        template_rings, error = polygon_rings(p)
        for ring in template_rings:
            homogeneous = np.column_stack([ring, np.ones(len(ring))])
            moved = homogeneous @ matrix.T
            rings.append(moved[:, :3] + reference_point)
        out.append(
            PolygonRecord(rings, None, p.geometry_type, p.lod, p.property, p.reversed, (), error)
        )
    return out
