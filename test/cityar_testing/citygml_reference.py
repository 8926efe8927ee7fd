"""An independent reading of the sample CityGML files (lxml), for expected values in tests."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree


@dataclass
class XmlBuilding:
    """A top-level building as the file states it: id, name, height, bbox of all its
    coordinates (model CRS), its gml:Polygon elements."""

    gml_id: str
    element: etree._Element
    bbox: np.ndarray
    polygons: list[etree._Element]

    @property
    def measured_height(self) -> float | None:
        text = self.element.findtext("{*}measuredHeight")
        return None if text is None else float(text)

    @property
    def name(self) -> str | None:
        return self.element.findtext("{http://www.opengis.net/gml}name")


def coordinates(element: etree._Element) -> np.ndarray:
    """Every 3D coordinate (posList and pos) below an element, N×3."""
    chunks = [
        np.asarray(e.text.split(), float)
        for e in element.iter(
            "{http://www.opengis.net/gml}posList", "{http://www.opengis.net/gml}pos"
        )
        if e.text and e.text.strip()
    ]
    return np.concatenate(chunks).reshape(-1, 3) if chunks else np.zeros((0, 3))


def xml_buildings(path: Path) -> list[XmlBuilding]:
    tree = etree.parse(str(path))
    out = []
    for member in tree.iter("{*}cityObjectMember"):
        for b in member.iterchildren("{*}Building"):
            pts = coordinates(b)
            bbox = np.r_[pts.min(axis=0), pts.max(axis=0)]
            polygons = list(b.iter("{http://www.opengis.net/gml}Polygon"))
            out.append(XmlBuilding(b.get("{http://www.opengis.net/gml}id"), b, bbox, polygons))
    return out


# Every CityGML 1.0/2.0/3.0 feature class the importer stores, by local name, written out here
# independently of cityar_import's schema; 3.0 names stored under another class.
FEATURE_CLASSES = frozenset(
    [
        "Building",
        "BuildingPart",
        "BuildingInstallation",
        "IntBuildingInstallation",
        "BuildingConstructiveElement",
        "BuildingFurniture",
        "Room",
        "BuildingRoom",
        "RoofSurface",
        "WallSurface",
        "GroundSurface",
        "ClosureSurface",
        "CeilingSurface",
        "InteriorWallSurface",
        "FloorSurface",
        "OuterCeilingSurface",
        "OuterFloorSurface",
        "Door",
        "Window",
        "DoorSurface",
        "WindowSurface",
        "Address",
        "ReliefFeature",
        "TINRelief",
        "MassPointRelief",
        "BreaklineRelief",
        "RasterRelief",
        "Bridge",
        "BridgePart",
        "BridgeInstallation",
        "IntBridgeInstallation",
        "BridgeConstructionElement",
        "BridgeConstructiveElement",
        "BridgeFurniture",
        "BridgeRoom",
        "Tunnel",
        "TunnelPart",
        "TunnelInstallation",
        "IntTunnelInstallation",
        "TunnelConstructiveElement",
        "TunnelFurniture",
        "HollowSpace",
        "TransportationComplex",
        "Road",
        "Railway",
        "Track",
        "Square",
        "Waterway",
        "Section",
        "Intersection",
        "TrafficSpace",
        "AuxiliaryTrafficSpace",
        "ClearanceSpace",
        "Hole",
        "TrafficArea",
        "AuxiliaryTrafficArea",
        "HoleSurface",
        "Marking",
        "SolitaryVegetationObject",
        "PlantCover",
        "CityFurniture",
        "WaterBody",
        "WaterSurface",
        "WaterGroundSurface",
        "WaterClosureSurface",
        "LandUse",
        "GenericCityObject",
        "GenericOccupiedSpace",
        "GenericUnoccupiedSpace",
        "GenericLogicalSpace",
        "GenericThematicSurface",
        "OtherConstruction",
        "CityObjectGroup",
    ]
)
STORED_AS = {"BuildingRoom": "Room", "DoorSurface": "Door", "WindowSurface": "Window"}
# Thematic surfaces: what "semantic surfaces" counts, by the class of the feature they bound.
SEMANTIC_SURFACES = frozenset(
    [
        "RoofSurface",
        "WallSurface",
        "GroundSurface",
        "ClosureSurface",
        "CeilingSurface",
        "InteriorWallSurface",
        "FloorSurface",
        "OuterCeilingSurface",
        "OuterFloorSurface",
        "Door",
        "Window",
        "TrafficArea",
        "AuxiliaryTrafficArea",
        "HoleSurface",
        "Marking",
        "WaterSurface",
        "WaterGroundSurface",
        "WaterClosureSurface",
    ]
)
_POLYGON_NAMES = frozenset({"Polygon", "Triangle", "Rectangle"})


@dataclass
class ClassCounts:
    """Per stored class: objects, polygons they hold (TIN triangles included; an implicit
    geometry's template once per use) and (feature class, surface class) semantic surfaces."""

    objects: Counter[str]
    polygons: Counter[str]
    semantic_surfaces: Counter[tuple[str, str]]


def _feature_class(el: etree._Element) -> str | None:
    if type(el.tag) is not str:
        return None
    qname = etree.QName(el)
    if not (qname.namespace or "").startswith("http://www.opengis.net/citygml"):
        return None  # an xAL Address is the CityGML Address's content
    name = qname.localname
    return STORED_AS.get(name, name) if name in FEATURE_CLASSES else None


def class_counts(path: Path) -> ClassCounts:
    """Counts by local name from the XML alone: each feature element of a stored class is an
    object (a 3.0 door's own DoorSurface is that Door), each polygon belongs to its nearest
    feature ancestor, an ImplicitGeometry's xlink:href template counts its polygons again."""
    tree = etree.parse(str(path))
    objects: Counter[str] = Counter()
    polygons: Counter[str] = Counter()
    semantic: Counter[tuple[str, str]] = Counter()
    templates: dict[str, int] = {}
    for el in tree.iter():
        if type(el.tag) is str and etree.QName(el).localname in (
            "relativeGMLGeometry",
            "relativeGeometry",
        ):
            for geom in el:
                gml_id = geom.get("{http://www.opengis.net/gml}id") or geom.get(
                    "{http://www.opengis.net/gml/3.2}id"
                )
                if gml_id:
                    templates[gml_id] = sum(
                        1
                        for p in geom.iter()
                        if type(p.tag) is str and etree.QName(p).localname in _POLYGON_NAMES
                    )

    def owner(el: etree._Element) -> etree._Element | None:
        up = el.getparent()
        while up is not None:
            cls = _feature_class(up)
            if cls is not None:
                parent = up.getparent()
                above = None if parent is None else parent.getparent()
                if cls in ("Door", "Window") and above is not None and _feature_class(above) == cls:
                    return above  # a 3.0 Door's DoorSurface: the Door's polygons
                return up
            up = up.getparent()
        return None

    for el in tree.iter():
        cls = _feature_class(el)
        if cls is not None:
            host = owner(el)
            if host is not None and _feature_class(host) == cls and cls in ("Door", "Window"):
                continue  # the DoorSurface of a 3.0 Door is no object of its own
            objects[cls] += 1
            if cls in SEMANTIC_SURFACES and host is not None:
                semantic[(_feature_class(host) or "", cls)] += 1
            continue
        if type(el.tag) is not str:
            continue
        name = etree.QName(el).localname
        if name in _POLYGON_NAMES:
            host = owner(el)
            if host is not None:
                polygons[_feature_class(host) or ""] += 1
        elif name in ("relativeGMLGeometry", "relativeGeometry"):
            href = el.get("{http://www.w3.org/1999/xlink}href")
            host = owner(el)
            if href and host is not None:
                polygons[_feature_class(host) or ""] += templates.get(href.lstrip("#"), 0)
    return ClassCounts(objects, polygons, semantic)
