"""The importer writes SpatiaLite's geometry BLOBs and fills the geometries R*Tree itself: both
must be exactly what SpatiaLite's GeomFromWKB and CreateSpatialIndex would have made."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_import.importer import import_files
from cityar_import.polygon_rows import polygon_blob, polygon_blobs, polygon_wkb
from cityar_import.spatialite import connect_spatialite

SQUARE = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [10.0, 10.0, 5.0], [0.0, 10.0, 5.0]])
HOLE_OUTSIDE = np.array([[20.0, 20.0, 5.0], [30.0, 20.0, 5.0], [30.0, 30.0, 5.0]])
UTM = np.array([280000.0, 5657000.0, 0.0])


@pytest.mark.parametrize(
    "rings",
    [
        [SQUARE],
        [np.vstack([SQUARE, SQUARE[:1]])],  # already closed
        [SQUARE + UTM + 0.25, 0.5 * SQUARE[::-1] + UTM + 2.0],
        [SQUARE, HOLE_OUTSIDE],  # invalid: SpatiaLite's MBR is the outer ring's
    ],
)
def test_polygon_blob_is_geom_from_wkb(rings: list[np.ndarray]) -> None:
    conn = connect_spatialite(":memory:")
    outer = rings[0]
    mbr = (*outer[:, :2].min(axis=0), *outer[:, :2].max(axis=0))
    expected = conn.execute("SELECT GeomFromWKB(?, 25832)", (polygon_wkb(rings),)).fetchone()[0]
    assert polygon_blob(rings, 25832, mbr) == expected
    assert polygon_blob([SQUARE[:2]], 25832, mbr) is None


def test_polygon_blobs_are_polygon_blob_of_each() -> None:
    rng = np.random.default_rng(3)
    polygons = []
    for k in range(60):
        n_rings = 1 if k % 5 else 2
        rings = []
        for _ in range(n_rings):
            ring = rng.uniform(-50, 50, (int(rng.integers(1, 9)), 3)) + UTM
            if k % 3 == 0 and len(ring) > 1:
                ring = np.vstack([ring, ring[:1]])  # already closed
            rings.append(ring)
        polygons.append(rings)
    rings = [r for p in polygons for r in p]
    mbr = np.array([(*p[0][:, :2].min(axis=0), *p[0][:, :2].max(axis=0)) for p in polygons])
    wanted = rng.uniform(size=len(polygons)) < 0.8
    blobs = polygon_blobs(
        np.concatenate(rings), np.array([len(r) for r in rings]),
        np.array([len(p) for p in polygons]), mbr, 25832, wanted,
    )  # fmt: skip
    expected = [
        polygon_blob(p, 25832, tuple(m)) if w else None
        for p, m, w in zip(polygons, mbr.tolist(), wanted, strict=True)
    ]
    assert blobs == expected
    assert sum(b is not None for b in blobs) > 20


def _ring(points: np.ndarray) -> str:
    closed = np.vstack([points, points[:1]]) + UTM
    return " ".join(f"{v:.3f}" for v in closed.ravel())


def test_rtree_is_what_create_spatial_index_builds(tmp_path: Path, sample_citygml: Path) -> None:
    src = tmp_path / "hole_outside.gml"
    src.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"
  xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:gml="http://www.opengis.net/gml">
<core:cityObjectMember><bldg:Building gml:id="b"><bldg:lod2MultiSurface><gml:MultiSurface
  srsName="EPSG:25832" srsDimension="3"><gml:surfaceMember><gml:Polygon>
  <gml:exterior><gml:LinearRing><gml:posList>{_ring(SQUARE)}</gml:posList></gml:LinearRing>
  </gml:exterior><gml:interior><gml:LinearRing><gml:posList>{_ring(HOLE_OUTSIDE)}</gml:posList>
  </gml:LinearRing></gml:interior></gml:Polygon></gml:surfaceMember></gml:MultiSurface>
</bldg:lod2MultiSurface></bldg:Building></core:cityObjectMember>
</core:CityModel>
""")
    for path in (src, sample_citygml / "lod4_building_v2.gml"):
        db = tmp_path / f"{path.stem}.sqlite"
        import_files([path], db, progress=False)
        conn = connect_spatialite(db)
        conn.execute("CREATE VIRTUAL TABLE temp.fresh USING rtree(pkid, xmin, xmax, ymin, ymax)")
        conn.execute(
            "INSERT INTO temp.fresh SELECT id, MbrMinX(geom), MbrMaxX(geom), MbrMinY(geom), "
            "MbrMaxY(geom) FROM geometries WHERE geom IS NOT NULL"
        )
        ours = conn.execute("SELECT * FROM idx_geometries_geom ORDER BY pkid").fetchall()
        fresh = conn.execute("SELECT * FROM temp.fresh ORDER BY pkid").fetchall()
        assert ours == fresh and len(ours) > 0
        # ...and it stays a working spatial index: the triggers are back after the import.
        triggers = {
            r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'trigger'")
        }
        assert {"gii_geometries_geom", "ggi_geometries_geom"} <= triggers
