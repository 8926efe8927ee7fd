"""An independent reading of the sample CityGML files (lxml), for expected values in tests."""

from __future__ import annotations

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
