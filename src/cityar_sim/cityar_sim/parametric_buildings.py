"""Seeded parametric CityGML 2.0 city models with doors and windows (issue #21).

:func:`generate_city` draws, from one seed, a small site the door-based absolute pose was never
tuned on: one main LOD3 building and one to three neighbours (LOD2 without openings or LOD3),
each a rectangle (6-20 m × 6-15 m) or an L-shape, rotated by a yaw that is never a multiple of
90° (no axis-aligned facades), 1-4 storeys of 2.7-3.6 m, a flat or gabled roof, standing on a
plinth of 0-0.35 m. LOD3 walls have a grid of windows per storey and 1-3 single or double doors
on the ground storey of one or two facades, set back in a reveal of 0-0.25 m (0: flush). A flat
TIN terrain lies under the site at the ground height; X3D materials give every building its own
wall and roof colour.

The encoding follows the shipped ``data/citygml/Building_LOD3-EPSG25832.gml``: each LOD3
WallSurface holds a CompositeSurface of the wall polygon (windows and raised doors as interior
rings, a door standing on the terrain as a notch in the exterior ring, because a hole may not
touch the outer ring along an edge) and the reveal's quads (its two jambs, its head and its sill;
no sill under a door standing on the terrain, where it would lie in the terrain's plane), and
``bldg:opening`` → ``bldg:Door`` / ``bldg:Window`` with a ``lod3MultiSurface`` polygon at the
back of the reveal. Every ring is closed and counter-clockwise seen from outside the solid
(holes clockwise); a reveal's quads face the opening's axis.

Coordinates are EPSG:25832 (x east, y north, metres) with heights in DHHN92 (EPSG:5783, z up),
rounded to 0.1 mm; the truth (:class:`GeneratedCity`) holds the same rounded values as the file,
so a reader finds exactly these corners. The function is pure: the same seed gives the same
bytes, every gml:id is derived from the seed and the object's place in the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from cityar_sim.errors import SimulationError

SRS_NAME = "urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::5783"
# Coordinates are written with this many decimals (0.1 mm); the truth is rounded alike.
DECIMALS = 4
# Gaps (m) between a neighbour's footprint and the main building's; neighbours keep the lower
# bound to each other too.
NEIGHBOUR_GAP_M = (4.0, 25.0)
# The terrain reaches this far (m) beyond the buildings: past the farthest door-approach start.
TERRAIN_MARGIN_M = 40.0
# Least wall (m) left between an opening and a wall's end, and above a window (to the storey
# above or the eave).
WALL_END_MARGIN_M = 0.5
WINDOW_HEAD_MARGIN_M = 0.25
# A door's head stays this far (m) below the ceiling of the ground storey.
DOOR_HEAD_MARGIN_M = 0.15
# Least wall (m) between a door and a window or another door beside it.
DOOR_CLEARANCE_M = 0.3
# A facade gets doors only when at least this long (m): a double door and both end margins.
DOOR_FACADE_MIN_M = 3.6

_NAMESPACES = (
    'xmlns="http://www.opengis.net/citygml/2.0" '
    'xmlns:gml="http://www.opengis.net/gml" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:dem="http://www.opengis.net/citygml/relief/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
    'xsi:schemaLocation="'
    "http://www.opengis.net/citygml/building/2.0 "
    "http://schemas.opengis.net/citygml/building/2.0/building.xsd "
    "http://www.opengis.net/citygml/relief/2.0 "
    "http://schemas.opengis.net/citygml/relief/2.0/relief.xsd "
    "http://www.opengis.net/citygml/appearance/2.0 "
    'http://schemas.opengis.net/citygml/appearance/2.0/appearance.xsd"'
)
_CODELISTS = "http://www.sig3d.org/codelists/standard/building/2.0/_AbstractBuilding_"
_ROOF_TYPE = {"flat": 1000, "gabled": 1030}


@dataclass(frozen=True)
class OpeningTruth:
    """A generated door or window as the file holds it.

    ``corners_model_m`` 4×3: top-left, top-right, bottom-right, bottom-left seen from outside
    (EPSG:25832 + height, m), at the back of the reveal; ``normal`` the unit outward normal
    (horizontal); ``sill_m`` the bottom edge's height above the terrain (m); ``reveal_depth_m``
    how far it sits behind the wall's face.
    """

    gml_id: str
    object_class: str
    name: str
    building_id: str
    corners_model_m: np.ndarray
    normal: np.ndarray
    width_m: float
    height_m: float
    sill_m: float
    reveal_depth_m: float
    double: bool = False


@dataclass(frozen=True)
class BuildingTruth:
    """A generated building: ``footprint_model_m`` (N×2, EPSG:25832 m, counter-clockwise seen
    from above), ``yaw_deg`` the footprint's rotation (counter-clockwise from east), ``height_m``
    from the terrain to the top (eave or ridge), ``walls`` its WallSurface count."""

    gml_id: str
    name: str
    lod: int
    footprint_model_m: np.ndarray
    yaw_deg: float
    storeys: int
    storey_height_m: float
    plinth_m: float
    roof: str
    height_m: float
    reveal_depth_m: float
    walls: int
    polygons: int
    doors: tuple[OpeningTruth, ...]
    windows: tuple[OpeningTruth, ...]


@dataclass(frozen=True)
class GeneratedCity:
    """A generated model: the CityGML document and what it contains. ``origin_model_m`` is
    the site's reference point (EPSG:25832 easting, northing, terrain height; m)."""

    seed: int
    citygml: str
    origin_model_m: np.ndarray
    buildings: tuple[BuildingTruth, ...]
    terrain_triangles: int
    materials: int

    @property
    def doors(self) -> tuple[OpeningTruth, ...]:
        """Every door, building by building."""
        return tuple(d for b in self.buildings for d in b.doors)

    @property
    def windows(self) -> tuple[OpeningTruth, ...]:
        """Every window, building by building."""
        return tuple(w for b in self.buildings for w in b.windows)

    def counts(self) -> dict[str, int]:
        """Objects and geometry elements by CityGML class, as ``cityar info`` counts them."""
        return {
            "Building": len(self.buildings),
            "WallSurface": sum(b.walls for b in self.buildings),
            "RoofSurface": sum(1 if b.roof == "flat" else 2 for b in self.buildings),
            "GroundSurface": len(self.buildings),
            "Door": len(self.doors),
            "Window": len(self.windows),
            "ReliefFeature": 1,
            "TINRelief": 1,
            "Polygon": sum(b.polygons for b in self.buildings),
            "Triangle": self.terrain_triangles,
            "X3DMaterial": self.materials,
        }


def generate_city(seed: int) -> GeneratedCity:
    """The model for ``seed`` (≥ 0): a CityGML 2.0 document and its truth (module docstring)."""
    if seed < 0:
        raise SimulationError(f"the seed must not be negative, got {seed}")
    rng = np.random.default_rng(seed)
    site = _Site(
        np.round(
            [rng.uniform(3.0e5, 7.0e5), rng.uniform(5.2e6, 6.0e6), rng.uniform(30.0, 400.0)], 2
        )
    )
    specs = [_draw_spec(rng, lod=3)]
    for _ in range(int(rng.integers(1, 4))):
        specs.append(_draw_spec(rng, lod=int(rng.choice([2, 3]))))
    placed = _place(rng, specs)
    prefix = f"pb{seed}"
    buildings = []
    for i, (spec, footprint) in enumerate(placed):
        label = "main" if i == 0 else f"neighbour {i}"
        buildings.append(_build(rng, site, spec, footprint, f"{prefix}_b{i}", label))
    return _document(seed, site, buildings, [footprint for _, footprint in placed])


# ---- drawing the buildings ------------------------------------------------------------------


@dataclass(frozen=True)
class _Spec:
    """What is drawn per building before it is placed (lengths in m, footprint in its own
    frame centred on its box)."""

    lod: int
    footprint: np.ndarray
    gable_edges: tuple[int, ...]
    yaw_rad: float
    storeys: int
    storey_height_m: float
    plinth_m: float
    roof_pitch_rad: float
    reveal_depth_m: float
    window_size_m: tuple[float, float]
    window_sill_m: float
    window_pier_m: float

    @property
    def roof(self) -> str:
        return "gabled" if self.gable_edges else "flat"

    @property
    def eave_m(self) -> float:
        """Height of the walls' top (m above the terrain)."""
        return self.plinth_m + self.storeys * self.storey_height_m


def _draw_spec(rng: np.random.Generator, lod: int) -> _Spec:
    length, depth = rng.uniform(6.0, 20.0), rng.uniform(6.0, 15.0)
    hx, hy = length / 2, depth / 2
    gable_edges: tuple[int, ...] = ()
    if rng.random() < 0.25:
        # L-shape: the (+x, +y) corner of the building's frame cut away; every wall stays
        # ≥ 2.1 m long.
        cx, cy = rng.uniform(0.35, 0.6) * length, rng.uniform(0.35, 0.6) * depth
        footprint = [(-hx, -hy), (hx, -hy), (hx, hy - cy), (hx - cx, hy - cy), (hx - cx, hy)]
        footprint.append((-hx, hy))
    else:
        footprint = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        if rng.random() < 0.5:
            # The ridge runs along the longer side, so the gables are the short walls.
            gable_edges = (1, 3) if length >= depth else (0, 2)
    # Yaw within 5-85° of a multiple of 90°: no facade is axis-aligned.
    yaw = np.radians(rng.uniform(5.0, 85.0) + 90.0 * rng.integers(0, 4))
    storeys = int(rng.integers(1, 5))
    storey_h = rng.uniform(2.7, 3.6)
    plinth = 0.0 if rng.random() < 0.35 else rng.uniform(0.05, 0.35)
    reveal = 0.0 if rng.random() < 0.3 else rng.uniform(0.05, 0.25)
    window_w, window_h = rng.uniform(0.8, 1.6), rng.uniform(1.0, 1.8)
    sill = rng.uniform(0.7, 1.1)
    window_h = min(window_h, storey_h - WINDOW_HEAD_MARGIN_M - sill)
    return _Spec(
        lod=lod,
        footprint=np.asarray(footprint, np.float64),
        gable_edges=gable_edges,
        yaw_rad=float(yaw),
        storeys=storeys,
        storey_height_m=float(storey_h),
        plinth_m=float(plinth),
        roof_pitch_rad=float(np.radians(rng.uniform(20.0, 45.0))),
        reveal_depth_m=float(reveal),
        window_size_m=(float(window_w), float(window_h)),
        window_sill_m=float(sill),
        window_pier_m=float(rng.uniform(0.8, 2.0)),
    )


def _placed(spec: _Spec, centre: np.ndarray) -> np.ndarray:
    """The footprint turned counter-clockwise by its yaw and moved to ``centre`` (site frame,
    m); a rotation keeps it counter-clockwise."""
    c, s = np.cos(spec.yaw_rad), np.sin(spec.yaw_rad)
    return spec.footprint @ np.array([[c, s], [-s, c]]) + centre


def _place(rng: np.random.Generator, specs: list[_Spec]) -> list[tuple[_Spec, np.ndarray]]:
    """Each building with its footprint (N×2, site frame: m east and north of the origin): the
    main building at the origin, each neighbour in a drawn direction at a drawn gap from it,
    none closer than the least gap to another. A neighbour that finds no free place in 50
    draws is left out."""
    main = _placed(specs[0], np.zeros(2))
    placed = [(specs[0], main)]
    main_shape = shapely.Polygon(main)
    for spec in specs[1:]:
        for _ in range(50):
            gap = rng.uniform(*NEIGHBOUR_GAP_M)
            angle = rng.uniform(0.0, 2.0 * np.pi)
            direction = np.array([np.cos(angle), np.sin(angle)])
            # The gap grows from 0 (overlap at the origin) past ``gap`` at 100 m: bisect.
            lo, hi = 0.0, 100.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                near = main_shape.distance(shapely.Polygon(_placed(spec, mid * direction))) < gap
                lo, hi = (mid, hi) if near else (lo, mid)
            candidate = _placed(spec, hi * direction)
            shape = shapely.Polygon(candidate)
            if all(shape.distance(shapely.Polygon(p)) >= NEIGHBOUR_GAP_M[0] for _, p in placed[1:]):
                placed.append((spec, candidate))
                break
    return placed


# ---- geometry ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Site:
    """The site's origin (EPSG:25832 easting, northing, terrain height; m)."""

    origin_model_m: np.ndarray

    def model(self, x_m: float, y_m: float, z_m: float) -> np.ndarray:
        """A site point (m east, north of the origin, up from the terrain) in the model CRS,
        rounded as written."""
        return np.round(self.origin_model_m + np.array([x_m, y_m, z_m]), DECIMALS)


@dataclass(frozen=True)
class _Wall:
    """One footprint edge as a facade: ``p0`` its left end and ``p1`` its right end seen from
    outside (site frame, m). Wall coordinates: ``u`` along it from ``p0``, ``v`` up from the
    terrain, ``depth`` into the building."""

    site: _Site
    p0: np.ndarray
    p1: np.ndarray

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def along(self) -> np.ndarray:
        return (self.p1 - self.p0) / self.length_m

    @property
    def normal(self) -> np.ndarray:
        """Unit outward normal (3D, horizontal): the footprint is counter-clockwise."""
        a = self.along
        return np.array([a[1], -a[0], 0.0])

    def point(self, u_m: float, v_m: float, depth_m: float = 0.0) -> np.ndarray:
        # The wall's ends are the footprint's vertices bit for bit, so walls, roof and ground
        # share their corners exactly.
        t = u_m / self.length_m
        xy = self.p1 if t == 1.0 else self.p0 + t * (self.p1 - self.p0)
        xy = xy - depth_m * self.normal[:2]
        return self.site.model(float(xy[0]), float(xy[1]), v_m)


@dataclass(frozen=True)
class _Rect:
    """An opening's rectangle on a wall (m, wall coordinates)."""

    u0: float
    u1: float
    v0: float
    v1: float


@dataclass
class _Polygon:
    gml_id: str
    exterior: np.ndarray
    interiors: list[np.ndarray] = field(default_factory=list)


@dataclass
class _Opening:
    object_class: str
    gml_id: str
    name: str
    polygon: _Polygon


@dataclass
class _Surface:
    object_class: str
    gml_id: str
    name: str
    polygons: list[_Polygon]
    openings: list[_Opening] = field(default_factory=list)


@dataclass
class _Building:
    gml_id: str
    name: str
    spec: _Spec
    surfaces: list[_Surface]
    truth: BuildingTruth
    year: int


def _newell(ring: np.ndarray) -> np.ndarray:
    """Unnormalised normal of a ring (K×3, unclosed) by Newell's method; the ring's centroid is
    subtracted first, so UTM-size coordinates lose no precision."""
    p = ring - ring.mean(axis=0)
    return np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)


def _facing(ring: list[np.ndarray] | np.ndarray, toward: np.ndarray) -> np.ndarray:
    """The ring, reversed if needed so that it is counter-clockwise seen from ``toward``."""
    ring = np.asarray(ring, np.float64)
    return ring if float(_newell(ring) @ toward) > 0.0 else ring[::-1].copy()


def _rect_ring(wall: _Wall, r: _Rect, depth_m: float) -> list[np.ndarray]:
    return [
        wall.point(r.u0, r.v0, depth_m),
        wall.point(r.u1, r.v0, depth_m),
        wall.point(r.u1, r.v1, depth_m),
        wall.point(r.u0, r.v1, depth_m),
    ]


def _reveal_quads(wall: _Wall, r: _Rect, depth_m: float) -> list[np.ndarray]:
    """The reveal's faces, each facing the opening's axis: jambs, head and (off the terrain) the
    sill."""
    up = np.array([0.0, 0.0, 1.0])
    along = np.array([*wall.along, 0.0])
    faces = [
        ((r.u0, r.v0), (r.u0, r.v1), along),
        ((r.u1, r.v0), (r.u1, r.v1), -along),
        ((r.u0, r.v1), (r.u1, r.v1), -up),
    ]
    if r.v0 > 0.0:
        faces.append(((r.u0, r.v0), (r.u1, r.v0), up))
    return [
        _facing(
            [
                wall.point(*a, 0.0),
                wall.point(*b, 0.0),
                wall.point(*b, depth_m),
                wall.point(*a, depth_m),
            ],
            toward,
        )
        for a, b, toward in faces
    ]


def _wall_outline(
    wall: _Wall, eave_m: float, ridge_m: float | None, notches: list[_Rect]
) -> np.ndarray:
    """The wall's exterior ring, counter-clockwise from outside: along the bottom (around the
    doors that stand on the terrain), up the right end, the gable's apex, down the left end."""
    ring = [wall.point(0.0, 0.0)]
    for r in sorted(notches, key=lambda r: r.u0):
        ring += [
            wall.point(r.u0, 0.0),
            wall.point(r.u0, r.v1),
            wall.point(r.u1, r.v1),
            wall.point(r.u1, 0.0),
        ]
    ring += [wall.point(wall.length_m, 0.0), wall.point(wall.length_m, eave_m)]
    if ridge_m is not None:
        ring.append(wall.point(0.5 * wall.length_m, ridge_m))
    ring.append(wall.point(0.0, eave_m))
    return np.asarray(ring)


def _door_rects(
    rng: np.random.Generator, spec: _Spec, walls: list[_Wall]
) -> dict[int, list[tuple[_Rect, bool]]]:
    """Doors of a LOD3 building: 1-3 on 1-2 facades, as (rect, double) per wall index. A door
    that finds no free place on its facade in 30 draws is left out (never the first there)."""
    eligible = [i for i, w in enumerate(walls) if w.length_m >= DOOR_FACADE_MIN_M]
    n_doors = int(rng.integers(1, 4))
    n_facades = min(int(rng.integers(1, 3)), n_doors, len(eligible))
    facades = sorted(int(i) for i in rng.choice(eligible, size=n_facades, replace=False))
    out: dict[int, list[tuple[_Rect, bool]]] = {}
    for k in range(n_doors):
        wall_index = facades[k % n_facades]
        wall = walls[wall_index]
        double = bool(rng.random() < 0.35)
        width = rng.uniform(1.6, 2.2) if double else rng.uniform(0.85, 1.1)
        height = rng.uniform(2.0, min(2.5, spec.storey_height_m - DOOR_HEAD_MARGIN_M))
        placed = out.setdefault(wall_index, [])
        margin = WALL_END_MARGIN_M + 0.1 + width / 2
        for _ in range(30):
            centre = rng.uniform(margin, wall.length_m - margin)
            rect = _Rect(
                centre - width / 2, centre + width / 2, spec.plinth_m, spec.plinth_m + height
            )
            # Two clearances apart: room for the wall between them, not for a window.
            if all(
                rect.u1 + 2 * DOOR_CLEARANCE_M < other.u0
                or other.u1 + 2 * DOOR_CLEARANCE_M < rect.u0
                for other, _ in placed
            ):
                placed.append((rect, double))
                break
    return out


def _window_rects(spec: _Spec, wall: _Wall, doors: list[_Rect]) -> list[_Rect]:
    """A centred grid per storey; ground-storey windows give way to the doors."""
    width, height = spec.window_size_m
    pitch = width + spec.window_pier_m
    columns = int((wall.length_m - 2 * WALL_END_MARGIN_M + spec.window_pier_m) // pitch)
    out = []
    for storey in range(spec.storeys):
        v0 = spec.plinth_m + storey * spec.storey_height_m + spec.window_sill_m
        for k in range(columns):
            centre = 0.5 * wall.length_m + (k - 0.5 * (columns - 1)) * pitch
            rect = _Rect(centre - width / 2, centre + width / 2, v0, v0 + height)
            if storey == 0 and any(
                rect.u1 + DOOR_CLEARANCE_M > d.u0 and d.u1 + DOOR_CLEARANCE_M > rect.u0
                for d in doors
            ):
                continue
            out.append(rect)
    return out


def _build(
    rng: np.random.Generator,
    site: _Site,
    spec: _Spec,
    footprint: np.ndarray,
    gml_id: str,
    label: str,
) -> _Building:
    n = len(footprint)
    walls = [_Wall(site, footprint[i], footprint[(i + 1) % n]) for i in range(n)]
    eave = spec.eave_m
    ridge = None
    if spec.gable_edges:
        span = walls[spec.gable_edges[0]].length_m
        ridge = eave + 0.5 * span * np.tan(spec.roof_pitch_rad)
    doors = _door_rects(rng, spec, walls) if spec.lod == 3 else {}
    lod = spec.lod
    depth = spec.reveal_depth_m
    surfaces: list[_Surface] = []
    door_truth: list[OpeningTruth] = []
    window_truth: list[OpeningTruth] = []
    ground = np.asarray([site.model(x, y, 0.0) for x, y in footprint])
    surfaces.append(
        _Surface(
            "GroundSurface",
            f"{gml_id}_ground",
            "Ground",
            [_Polygon(f"{gml_id}_ground_p0", _facing(ground, np.array([0.0, 0.0, -1.0])))],
        )
    )
    for i, wall in enumerate(walls):
        sid = f"{gml_id}_wall{i}"
        azimuth = np.degrees(np.arctan2(wall.normal[0], wall.normal[1])) % 360.0
        door_rects = [r for r, _ in doors.get(i, [])]
        window_rects = _window_rects(spec, wall, door_rects) if lod == 3 else []
        notches = [r for r in door_rects if r.v0 == 0.0]
        holes = [r for r in door_rects if r.v0 > 0.0] + window_rects
        outline = _wall_outline(wall, eave, ridge if i in spec.gable_edges else None, notches)
        outward = wall.normal
        main = _Polygon(
            f"{sid}_p0",
            _facing(outline, outward),
            [_facing(_rect_ring(wall, r, 0.0), -outward) for r in holes],
        )
        surface = _Surface("WallSurface", sid, f"Wall {i + 1} facing {azimuth:.0f}°", [main])
        openings = [("Door", r, double) for r, double in doors.get(i, [])]
        openings += [("Window", r, False) for r in window_rects]
        for object_class, r, double in openings:
            if depth > 0.0:
                for quad in _reveal_quads(wall, r, depth):
                    k = len(surface.polygons)
                    surface.polygons.append(_Polygon(f"{sid}_p{k}", quad))
            truth_list = door_truth if object_class == "Door" else window_truth
            oid = f"{gml_id}_{object_class.lower()}{len(truth_list) + 1}"
            name = f"{object_class} {len(truth_list) + 1} {label}"
            ring = _facing(_rect_ring(wall, r, depth), outward)
            surface.openings.append(_Opening(object_class, oid, name, _Polygon(f"{oid}_p", ring)))
            corners = np.array(
                [
                    wall.point(r.u0, r.v1, depth),
                    wall.point(r.u1, r.v1, depth),
                    wall.point(r.u1, r.v0, depth),
                    wall.point(r.u0, r.v0, depth),
                ]
            )
            truth_list.append(
                OpeningTruth(
                    gml_id=oid,
                    object_class=object_class,
                    name=name,
                    building_id=gml_id,
                    corners_model_m=corners,
                    normal=outward.copy(),
                    width_m=float(r.u1 - r.u0),
                    height_m=float(r.v1 - r.v0),
                    sill_m=float(r.v0),
                    reveal_depth_m=depth,
                    double=double,
                )
            )
        surfaces.append(surface)
    surfaces += _roofs(site, spec, footprint, walls, gml_id, ridge)
    year = int(rng.integers(1890, 2024))
    truth = BuildingTruth(
        gml_id=gml_id,
        name=f"Parametric building, {label}",
        lod=lod,
        footprint_model_m=ground[:, :2].copy(),
        yaw_deg=float(np.degrees(spec.yaw_rad)),
        storeys=spec.storeys,
        storey_height_m=spec.storey_height_m,
        plinth_m=spec.plinth_m,
        roof=spec.roof,
        height_m=float(eave if ridge is None else ridge),
        reveal_depth_m=depth if lod == 3 else 0.0,
        walls=len(walls),
        polygons=sum(len(s.polygons) + len(s.openings) for s in surfaces),
        doors=tuple(door_truth),
        windows=tuple(window_truth),
    )
    return _Building(gml_id, truth.name, spec, surfaces, truth, year)


def _roofs(
    site: _Site,
    spec: _Spec,
    footprint: np.ndarray,
    walls: list[_Wall],
    gml_id: str,
    ridge_m: float | None,
) -> list[_Surface]:
    up = np.array([0.0, 0.0, 1.0])
    if ridge_m is None:
        top = [site.model(x, y, spec.eave_m) for x, y in footprint]
        return [
            _Surface(
                "RoofSurface",
                f"{gml_id}_roof0",
                "Roof",
                [_Polygon(f"{gml_id}_roof0_p0", _facing(top, up))],
            )
        ]
    out = []
    n = len(walls)
    eave_walls = [i for i in range(n) if i not in spec.gable_edges]
    for k, i in enumerate(eave_walls):
        wall, after, before = walls[i], walls[(i + 1) % n], walls[(i - 1) % n]
        # The ridge ends are the gables' apexes, computed the way the gable walls compute them.
        quad = [
            wall.point(0.0, spec.eave_m),
            wall.point(wall.length_m, spec.eave_m),
            after.point(0.5 * after.length_m, ridge_m),
            before.point(0.5 * before.length_m, ridge_m),
        ]
        sid = f"{gml_id}_roof{k}"
        out.append(
            _Surface(
                "RoofSurface",
                sid,
                f"Roof {k + 1}",
                [_Polygon(f"{sid}_p0", _facing(quad, wall.normal + up))],
            )
        )
    return out


# ---- the document ---------------------------------------------------------------------


def _pos_list(ring: np.ndarray) -> str:
    closed = np.vstack([ring, ring[:1]])
    return " ".join(f"{v:.{DECIMALS}f}" for v in closed.ravel())


def _polygon_xml(p: _Polygon, indent: str) -> list[str]:
    lines = [
        f'{indent}<gml:Polygon gml:id="{p.gml_id}">',
        f"{indent}  <gml:exterior><gml:LinearRing>",
        f'{indent}    <gml:posList srsDimension="3">{_pos_list(p.exterior)}</gml:posList>',
        f"{indent}  </gml:LinearRing></gml:exterior>",
    ]
    for hole in p.interiors:
        lines += [
            f"{indent}  <gml:interior><gml:LinearRing>",
            f'{indent}    <gml:posList srsDimension="3">{_pos_list(hole)}</gml:posList>',
            f"{indent}  </gml:LinearRing></gml:interior>",
        ]
    lines.append(f"{indent}</gml:Polygon>")
    return lines


def _multi_surface_xml(
    lod: int, ms_id: str, polygons: list[_Polygon], indent: str, composite_id: str | None
) -> list[str]:
    lines = [
        f"{indent}<bldg:lod{lod}MultiSurface>",
        f'{indent}  <gml:MultiSurface gml:id="{ms_id}">',
    ]
    inner = indent + "    "
    if composite_id is not None:
        lines += [
            f"{inner}<gml:surfaceMember>",
            f'{inner}  <gml:CompositeSurface gml:id="{composite_id}">',
        ]
        inner += "    "
    for p in polygons:
        lines.append(f"{inner}<gml:surfaceMember>")
        lines += _polygon_xml(p, inner + "  ")
        lines.append(f"{inner}</gml:surfaceMember>")
    if composite_id is not None:
        inner = indent + "    "
        lines += [f"{inner}  </gml:CompositeSurface>", f"{inner}</gml:surfaceMember>"]
    lines += [f"{indent}  </gml:MultiSurface>", f"{indent}</bldg:lod{lod}MultiSurface>"]
    return lines


def _building_xml(b: _Building) -> list[str]:
    spec = b.spec
    heights = " ".join([f"{spec.storey_height_m:.3f}"] * spec.storeys)
    lines = [
        "  <cityObjectMember>",
        f'    <bldg:Building gml:id="{b.gml_id}">',
        f"      <gml:name>{b.name}</gml:name>",
        f'      <bldg:function codeSpace="{_CODELISTS}function.xml">1000</bldg:function>',
        f"      <bldg:yearOfConstruction>{b.year}</bldg:yearOfConstruction>",
        f'      <bldg:roofType codeSpace="{_CODELISTS}roofType.xml">{_ROOF_TYPE[spec.roof]}'
        "</bldg:roofType>",
        f'      <bldg:measuredHeight uom="#m">{b.truth.height_m:.3f}</bldg:measuredHeight>',
        f"      <bldg:storeysAboveGround>{spec.storeys}</bldg:storeysAboveGround>",
        f'      <bldg:storeyHeightsAboveGround uom="#m">{heights}</bldg:storeyHeightsAboveGround>',
    ]
    for s in b.surfaces:
        # A LOD3 wall with reveals is one connected surface: a CompositeSurface, as in the sample.
        composite = f"{s.gml_id}_cs" if len(s.polygons) > 1 else None
        lines += [
            "      <bldg:boundedBy>",
            f'        <bldg:{s.object_class} gml:id="{s.gml_id}">',
            f"          <gml:name>{s.name}</gml:name>",
        ]
        lines += _multi_surface_xml(spec.lod, f"{s.gml_id}_ms", s.polygons, " " * 10, composite)
        for o in s.openings:
            lines += [
                "          <bldg:opening>",
                f'            <bldg:{o.object_class} gml:id="{o.gml_id}">',
                f"              <gml:name>{o.name}</gml:name>",
            ]
            lines += _multi_surface_xml(3, f"{o.gml_id}_ms", [o.polygon], " " * 14, None)
            lines += [f"            </bldg:{o.object_class}>", "          </bldg:opening>"]
        lines += [f"        </bldg:{s.object_class}>", "      </bldg:boundedBy>"]
    lines += ["    </bldg:Building>", "  </cityObjectMember>"]
    return lines


def _terrain_xml(prefix: str, triangles: list[np.ndarray]) -> list[str]:
    lines = [
        "  <cityObjectMember>",
        f'    <dem:ReliefFeature gml:id="{prefix}_relief">',
        "      <gml:name>Terrain</gml:name>",
        "      <dem:lod>3</dem:lod>",
        "      <dem:reliefComponent>",
        f'        <dem:TINRelief gml:id="{prefix}_tin">',
        "          <gml:name>Ground</gml:name>",
        "          <dem:lod>3</dem:lod>",
        "          <dem:tin>",
        f'            <gml:TriangulatedSurface gml:id="{prefix}_tin_surface">',
        "              <gml:trianglePatches>",
    ]
    for tri in triangles:
        lines += [
            "                <gml:Triangle><gml:exterior><gml:LinearRing>",
            f'                  <gml:posList srsDimension="3">{_pos_list(tri)}</gml:posList>',
            "                </gml:LinearRing></gml:exterior></gml:Triangle>",
        ]
    lines += [
        "              </gml:trianglePatches>",
        "            </gml:TriangulatedSurface>",
        "          </dem:tin>",
        "        </dem:TINRelief>",
        "      </dem:reliefComponent>",
        "    </dem:ReliefFeature>",
        "  </cityObjectMember>",
    ]
    return lines


def _material_xml(gml_id: str, rgb: np.ndarray, targets: list[str]) -> list[str]:
    colour = " ".join(f"{c:.3f}" for c in rgb)
    lines = [
        "      <app:surfaceDataMember>",
        f'        <app:X3DMaterial gml:id="{gml_id}">',
        f"          <app:diffuseColor>{colour}</app:diffuseColor>",
    ]
    lines += [f"          <app:target>#{t}</app:target>" for t in targets]
    lines += ["        </app:X3DMaterial>", "      </app:surfaceDataMember>"]
    return lines


def _document(
    seed: int, site: _Site, buildings: list[_Building], footprints: list[np.ndarray]
) -> GeneratedCity:
    prefix = f"pb{seed}"
    # The colours come from a stream of their own, so a change to them moves no geometry.
    rng = np.random.default_rng([seed, 1])
    corners = np.vstack(footprints)
    lo = corners.min(axis=0) - TERRAIN_MARGIN_M
    hi = corners.max(axis=0) + TERRAIN_MARGIN_M
    square = [
        site.model(x, y, 0.0)
        for x, y in ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1]))
    ]
    up = np.array([0.0, 0.0, 1.0])
    terrain = [
        _facing([square[0], square[1], square[2]], up),
        _facing([square[0], square[2], square[3]], up),
    ]
    points = np.vstack(
        [np.vstack([s.polygons[0].exterior for s in b.surfaces]) for b in buildings] + terrain
    )
    lower = " ".join(f"{v:.{DECIMALS}f}" for v in points.min(axis=0))
    upper = " ".join(f"{v:.{DECIMALS}f}" for v in points.max(axis=0))
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<!-- Generated by cityar_sim.parametric_buildings (cityar generate-buildings) -->",
        f"<CityModel {_NAMESPACES}>",
        f"  <gml:name>CityAR parametric buildings, seed {seed}</gml:name>",
        "  <gml:boundedBy>",
        f'    <gml:Envelope srsDimension="3" srsName="{SRS_NAME}">',
        f"      <gml:lowerCorner>{lower}</gml:lowerCorner>",
        f"      <gml:upperCorner>{upper}</gml:upperCorner>",
        "    </gml:Envelope>",
        "  </gml:boundedBy>",
    ]
    for b in buildings:
        lines += _building_xml(b)
    lines += _terrain_xml(prefix, terrain)
    lines += [
        "  <app:appearanceMember>",
        "    <app:Appearance>",
        "      <app:theme>generated</app:theme>",
    ]
    materials = 0
    for b in buildings:
        # Plaster-like wall colours (light, little saturation) and tile or slate roofs.
        wall = np.clip(rng.uniform(0.65, 0.95) + rng.uniform(-0.12, 0.12, 3), 0.0, 1.0)
        roof = rng.choice([np.array([0.55, 0.25, 0.18]), np.array([0.3, 0.3, 0.33])])
        roof = np.clip(roof * rng.uniform(0.8, 1.2), 0.0, 1.0)
        for kind, rgb in (("WallSurface", wall), ("RoofSurface", roof)):
            targets = [f"{s.gml_id}_ms" for s in b.surfaces if s.object_class == kind]
            lines += _material_xml(f"{b.gml_id}_{kind[:4].lower()}_material", rgb, targets)
            materials += 1
    lines += ["    </app:Appearance>", "  </app:appearanceMember>", "</CityModel>", ""]
    return GeneratedCity(
        seed=seed,
        citygml="\n".join(lines),
        origin_model_m=site.origin_model_m.copy(),
        buildings=tuple(b.truth for b in buildings),
        terrain_triangles=len(terrain),
        materials=materials,
    )
