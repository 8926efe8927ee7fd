"""Render-ready data a selection returns: triangles batched per material, plus object metadata."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Diffuse RGBA (0..1) of objects without an X3DMaterial, by CityGML class, so an unstyled model
# still reads as roofs, walls and openings; the batch id is "default:<class>".
DEFAULT_RGBA: dict[str, tuple[float, float, float, float]] = {
    "RoofSurface": (0.70, 0.25, 0.20, 1.0),
    "WallSurface": (0.85, 0.83, 0.78, 1.0),
    "GroundSurface": (0.45, 0.42, 0.40, 1.0),
    "ClosureSurface": (0.80, 0.80, 0.80, 0.3),
    "OuterCeilingSurface": (0.75, 0.75, 0.72, 1.0),
    "OuterFloorSurface": (0.60, 0.58, 0.55, 1.0),
    "InteriorWallSurface": (0.92, 0.90, 0.86, 1.0),
    "CeilingSurface": (0.95, 0.95, 0.95, 1.0),
    "FloorSurface": (0.55, 0.45, 0.35, 1.0),
    "Door": (0.45, 0.28, 0.15, 1.0),
    "Window": (0.55, 0.75, 0.90, 0.6),
    "BuildingFurniture": (0.60, 0.40, 0.25, 1.0),
    "BuildingInstallation": (0.50, 0.50, 0.55, 1.0),
    "IntBuildingInstallation": (0.50, 0.50, 0.55, 1.0),
    "TINRelief": (0.45, 0.55, 0.35, 1.0),
    # Bridges and tunnels: concrete; their installations as a building's.
    "Bridge": (0.66, 0.66, 0.64, 1.0),
    "BridgePart": (0.62, 0.62, 0.60, 1.0),
    "BridgeConstructionElement": (0.58, 0.58, 0.58, 1.0),
    "BridgeConstructiveElement": (0.58, 0.58, 0.58, 1.0),
    "BridgeInstallation": (0.50, 0.50, 0.55, 1.0),
    "Tunnel": (0.55, 0.53, 0.50, 1.0),
    "TunnelPart": (0.52, 0.50, 0.48, 1.0),
    "TunnelInstallation": (0.50, 0.50, 0.55, 1.0),
    "TunnelConstructiveElement": (0.50, 0.50, 0.55, 1.0),
    # Transportation: ground surfaces in asphalt greys, markings white.
    "TransportationComplex": (0.35, 0.35, 0.37, 1.0),
    "Road": (0.35, 0.35, 0.37, 1.0),
    "Railway": (0.45, 0.38, 0.32, 1.0),
    "Track": (0.55, 0.48, 0.38, 1.0),
    "Square": (0.60, 0.58, 0.55, 1.0),
    "Intersection": (0.35, 0.35, 0.37, 1.0),
    "TrafficArea": (0.30, 0.30, 0.32, 1.0),
    "AuxiliaryTrafficArea": (0.62, 0.60, 0.57, 1.0),
    "Marking": (0.95, 0.95, 0.95, 1.0),
    # Vegetation, furniture, generic objects.
    "SolitaryVegetationObject": (0.25, 0.50, 0.20, 1.0),
    "PlantCover": (0.35, 0.60, 0.25, 1.0),
    "CityFurniture": (0.40, 0.30, 0.25, 1.0),
    "GenericCityObject": (0.70, 0.60, 0.80, 1.0),
    "GenericOccupiedSpace": (0.70, 0.60, 0.80, 1.0),
    "GenericUnoccupiedSpace": (0.70, 0.60, 0.80, 0.5),
    "GenericThematicSurface": (0.70, 0.60, 0.80, 1.0),
    "OtherConstruction": (0.65, 0.60, 0.55, 1.0),
    "WaterSurface": (0.25, 0.45, 0.70, 0.8),
}
FALLBACK_RGBA = (0.80, 0.80, 0.80, 1.0)


@dataclass(frozen=True)
class MeshBatch:
    """Triangles sharing one material (one draw call), map frame.

    ``vertices_map_m`` is (3·T)×3 float32 (three vertices per triangle, counter-clockwise seen
    from the polygon's front); ``triangle_object_index`` (T,) uint32 indexes the scene's
    ``object_ids``. A textured batch (a ParameterizedTexture on its polygons) has ``st``, (3·T)×2
    float32 texture coordinates per vertex (0..1 across the image, t up from its bottom row,
    repeated), and ``texture_path``, the image file (None: not on this machine);
    ``diffuse_rgba`` is then the colour drawn where the image cannot be read.
    """

    material_id: str
    diffuse_rgba: tuple[float, float, float, float]
    vertices_map_m: np.ndarray
    triangle_object_index: np.ndarray
    st: np.ndarray | None = None
    texture_path: str | None = None

    @property
    def triangle_count(self) -> int:
        return len(self.triangle_object_index)


@dataclass(frozen=True)
class Scene:
    """What a selection (thesis Fig 4.5) found around a position.

    ``case`` is ``outside``, ``in_building`` or ``in_room``; ids are gml:ids ("" when none).
    ``object_ids``/``object_classes`` list every object a triangle belongs to (terrain triangles
    belong to their TINRelief). ``terrain_points_map_m`` (N×3 float64) are the DTM points within
    the radius. ``polygon_count`` counts city-object polygons (terrain triangles are extra, in
    their own batch). ``origin_model_m`` is the map frame's origin in the model CRS (m).
    ``max_lod`` / ``lod_range``: the LOD choice and the LODs drawn. ``selected_at_map_m`` (3,
    float64) is the position (map, m) the selection was made for
    (default: the map origin); the overlay orders its triangles near to far from there and asks
    again once the camera moved away. A scene rebuilt from a SelectScene response has no terrain
    points (N = 0): the response does not carry them.
    """

    case: str
    city_model_id: str
    building_id: str
    room_id: str
    origin_model_m: np.ndarray
    srid: int
    object_ids: list[str]
    object_classes: list[str]
    batches: list[MeshBatch]
    polygon_count: int
    terrain_points_map_m: np.ndarray
    query_ms: float = 0.0
    buildings_in_radius: list[str] = field(default_factory=list)
    selected_at_map_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # The LOD asked for (None: each object's highest) and the lowest and highest LOD drawn
    # (-1: geometry without an LOD; None: nothing drawn).
    max_lod: int | None = None
    lod_range: tuple[int, int] | None = None
    # Top-level features other than buildings drawn (bridges, roads, trees, …), gml:ids.
    features_in_radius: list[str] = field(default_factory=list)

    @property
    def triangle_count(self) -> int:
        return sum(b.triangle_count for b in self.batches)
