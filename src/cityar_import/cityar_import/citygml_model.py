"""What the streaming reader hands the database writer: plain records, no XML left in them.

Coordinates are float64 in the model CRS (metres), or still gml:posList texts (PolygonRecord).
Records of one top-level feature live only until the writer has stored them, so memory stays
bounded by the largest single feature.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class PolygonRecord:
    """One gml:Polygon / Triangle / Rectangle: rings (N_i, 3) float64, outer ring first.

    Or, where ``ring_texts`` is set, ``rings`` is empty and the rings are still these gml:posList
    texts (3D, outer ring first, in document order), parsed where there is time for it: by the
    importer (polygon_rows.py), or by gml_geometry.polygon_rings where the reader needs them.
    """

    rings: list[np.ndarray]
    gml_id: str | None
    geometry_type: str
    lod: int | None
    property: str
    reversed: bool
    aggregates: tuple[str, ...]
    parse_error: str | None = None
    ring_texts: list[str] | None = None


@dataclass(slots=True)
class GeometryRef:
    """An xlink:href to geometry defined elsewhere (resolved after the import)."""

    target_gml_id: str
    lod: int | None
    property: str
    reversed: bool = False


@dataclass(slots=True)
class CityObjectRecord:
    """One CityGML object (Building, WallSurface, Door, Address, …) of a feature tree."""

    cls: str
    gml_id: str | None
    parent: CityObjectRecord | None
    names: list[str] = field(default_factory=list)
    description: str | None = None
    attributes: dict[str, list[object]] = field(default_factory=dict)
    generic_attributes: dict[str, object] = field(default_factory=dict)
    envelope: tuple[float, float, float, float, float, float] | None = None
    polygons: list[PolygonRecord] = field(default_factory=list)
    refs: list[GeometryRef] = field(default_factory=list)
    address: dict[str, str] = field(default_factory=dict)
    lod: int | None = None
    # A CityObjectGroup's members: (gml:id without '#', role or None).
    members: list[tuple[str, str | None]] = field(default_factory=list)
    # Filled by the writer.
    id: int = 0
    context: tuple[int | None, int | None, int | None, int | None] = (None, None, None, None)


# The class of an appearance row that stands for ``surfaceDataMember xlink:href="#id"``: gml_id is
# the id referenced, theme and owner the referencing Appearance's. The finish copies the surface
# data with that id (and its targets) into it (database_finish.py).
SURFACE_DATA_REFERENCE = "SurfaceData xlink"


@dataclass(slots=True)
class AppearanceRecord:
    """One X3DMaterial / ParameterizedTexture / GeoreferencedTexture with its targets, or a
    reference to one (class ``SURFACE_DATA_REFERENCE``)."""

    cls: str
    gml_id: str | None
    theme: str | None
    owner: CityObjectRecord | None
    fields: dict[str, object]
    # (target gml:id without '#', ring gml:id or None, (K, 2) float32 texture coordinates or None)
    targets: list[tuple[str, str | None, np.ndarray | None]] = field(default_factory=list)
    # TexCoordGen targets: (target gml:id without '#', (3, 4) float64 worldToTexture, model CRS).
    generators: list[tuple[str, np.ndarray]] = field(default_factory=list)
