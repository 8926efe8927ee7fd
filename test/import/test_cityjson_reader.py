"""CityJSON 1.1 / 2.0 and CityJSONSeq import (cityjson_reader.py): the same records, and so the
same database, as CityGML with that content.

The expected counts per sample are written out here, and checked against counts made from the
JSON itself, independently of the reader (surfaces of the stored object types, semantic surfaces
by type).
"""

from __future__ import annotations

import copy
import hashlib
import json
import sqlite3
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from cityar_import.citygml_reader import FeatureBatch
from cityar_import.cityjson_reader import CityJSONReader, is_cityjson
from cityar_import.errors import CityJSONSyntaxError
from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_tracker.cli import main

DATA = Path(__file__).resolve().parents[2] / "data" / "cityjson"
STORED_TYPES = {
    "Building", "BuildingPart", "BuildingInstallation", "BuildingConstructiveElement",
    "BuildingFurniture", "BuildingRoom", "TINRelief", "Bridge", "BridgePart",
    "BridgeInstallation", "BridgeConstructiveElement", "BridgeRoom", "BridgeFurniture", "Tunnel",
    "TunnelPart", "TunnelInstallation", "TunnelConstructiveElement", "TunnelHollowSpace",
    "TunnelFurniture", "Road", "Railway", "Waterway", "TransportSquare", "PlantCover",
    "SolitaryVegetationObject", "CityFurniture", "WaterBody", "LandUse", "GenericCityObject",
    "OtherConstruction", "CityObjectGroup",
}  # fmt: skip
SEMANTIC_CLASSES = {
    "RoofSurface", "WallSurface", "GroundSurface", "ClosureSurface", "CeilingSurface",
    "InteriorWallSurface", "FloorSurface", "OuterCeilingSurface", "OuterFloorSurface", "Door",
    "Window", "TrafficArea", "AuxiliaryTrafficArea", "TransportationMarking",
    "TransportationHole", "WaterSurface", "WaterGroundSurface", "WaterClosureSurface",
}  # fmt: skip
# CityJSON semantic surface types stored under their CityGML 3.0 names.
STORED_AS = {"TransportationMarking": "Marking", "TransportationHole": "HoleSurface"}
LEVELS = {
    "MultiSurface": 1,
    "CompositeSurface": 1,
    "Solid": 2,
    "MultiSolid": 3,
    "CompositeSolid": 3,
}

# Per sample: objects by class, polygons by the class of the object holding them, appearance
# records by class, what is skipped.
SAMPLES: dict[str, dict[str, dict[str, int]]] = {
    "minimal.json": {"objects": {"CityModel": 1}, "polygons": {}, "appearances": {}},
    "corpus_cityjson_minimal.city.json": {
        "objects": {"CityModel": 1},
        "polygons": {},
        "appearances": {},
    },
    "cube.json": {
        "objects": {"CityModel": 1, "Building": 1},
        "polygons": {"Building": 6},
        "appearances": {},
    },
    "rectangle.json": {
        "objects": {"CityModel": 1, "Building": 1},
        "polygons": {"Building": 1},
        "appearances": {},
    },
    "multi_lod.json": {
        "objects": {
            "CityModel": 1,
            "Building": 10,
            "GroundSurface": 10,
            "RoofSurface": 10,
            "WallSurface": 15,
        },
        # LOD 1.2 and 1.3 have no semantics (on the Building), LOD 2.2 all of it.
        "polygons": {"Building": 404, "GroundSurface": 60, "RoofSurface": 84, "WallSurface": 204},
        "appearances": {},
    },
    "rotterdam_subset.json": {
        "objects": {
            "CityModel": 1,
            "Building": 16,
            "RoofSurface": 16,
            "GroundSurface": 16,
            "WallSurface": 16,
        },
        "polygons": {"RoofSurface": 41, "GroundSurface": 16, "WallSurface": 191},
        "appearances": {"ParameterizedTexture": 74},
    },
    "dummy.json": {
        "objects": {"CityModel": 1, "Building": 1, "SolitaryVegetationObject": 1},
        "polygons": {"Building": 16, "SolitaryVegetationObject": 3},
        "appearances": {"X3DMaterial": 3, "ParameterizedTexture": 2},
    },
    "corpus_cityjson_fake_complete.city.json": {
        "objects": {
            "CityModel": 1,
            "BuildingPart": 1,
            "RoofSurface": 1,
            "Address": 1,
            "SolitaryVegetationObject": 1,
            "CityObjectGroup": 1,
        },
        # The +PatioDoor surface (not stored) leaves its polygon with its parent RoofSurface.
        "polygons": {
            "BuildingPart": 2,
            "RoofSurface": 3,
            "SolitaryVegetationObject": 3,
            "CityObjectGroup": 1,
        },
        "appearances": {"X3DMaterial": 2, "ParameterizedTexture": 1},
        "skipped": {
            "+NoiseBuilding": 1,
            "semantic surface +PatioDoor (its polygons kept on its parent)": 1,
            "location of Address": 1,
        },
    },
    "corpus_appearance_complete.city.json": {
        "objects": {"CityModel": 1, "Building": 2},
        "polygons": {"Building": 2},
        "appearances": {"X3DMaterial": 3, "ParameterizedTexture": 2},
    },
    "composite_solid_with_material.json": {
        "objects": {"CityModel": 1},
        "polygons": {},
        "appearances": {},
        "skipped": {"+GenericCityObject": 1},
    },
    "multisurface_with_material.json": {
        "objects": {"CityModel": 1, "CityFurniture": 1},
        "polygons": {"CityFurniture": 193},
        "appearances": {"X3DMaterial": 5},
        # Its material values index past the material list.
        "skipped": {"material reference out of range": 193},
    },
    "corpus_geometry_instance.city.json": {
        "objects": {"CityModel": 1, "GenericCityObject": 1},
        "polygons": {},
        "appearances": {},
        "skipped": {"non-surface geometry template of a GeometryInstance": 2},
    },
    "all_feature_classes.city.json": {
        "objects": {
            "CityModel": 1,
            "Bridge": 1,
            "BridgePart": 1,
            "BridgeConstructiveElement": 1,
            "BridgeRoom": 1,
            "GroundSurface": 1,
            "RoofSurface": 1,
            "WallSurface": 1,
            "Tunnel": 1,
            "HollowSpace": 1,
            "Road": 1,
            "TrafficArea": 1,
            "AuxiliaryTrafficArea": 1,
            "Marking": 1,
            "Square": 1,
            "WaterBody": 1,
            "WaterSurface": 1,
            "WaterGroundSurface": 1,
            "PlantCover": 1,
            "LandUse": 1,
            "CityFurniture": 1,
            "OtherConstruction": 1,
            "CityObjectGroup": 1,
        },
        # The bridge's LOD1 solid is its own, its LOD2 surfaces its semantic surfaces'.
        "polygons": {
            "Bridge": 6,
            "GroundSurface": 1,
            "RoofSurface": 1,
            "WallSurface": 4,
            "BridgePart": 6,
            "BridgeConstructiveElement": 1,
            "BridgeRoom": 6,
            "Tunnel": 6,
            "HollowSpace": 6,
            "TrafficArea": 1,
            "AuxiliaryTrafficArea": 2,
            "Marking": 1,
            "Square": 1,
            "WaterSurface": 1,
            "WaterGroundSurface": 1,
            "PlantCover": 1,
            "LandUse": 1,
            "CityFurniture": 6,
            "OtherConstruction": 6,
        },
        "appearances": {},
    },
}


def read(path: Path) -> tuple[CityJSONReader, list[FeatureBatch]]:
    reader = CityJSONReader(path)
    return reader, list(reader)


def counted(batches: list[FeatureBatch]) -> tuple[Counter[str], Counter[str], Counter[str]]:
    objects = Counter(o.cls for b in batches for o in b.objects)
    polygons = Counter(o.cls for b in batches for o in b.objects for _ in o.polygons)
    appearances = Counter(a.cls for b in batches for a in b.appearances)
    return objects, polygons, appearances


def independent_counts(doc: dict) -> tuple[int, Counter[str]]:
    """Surfaces of the stored object types (a GeometryInstance: its template's), and their
    stored semantic surfaces by type, counted from the JSON."""
    n_surfaces = 0
    semantic: Counter[str] = Counter()

    def surfaces(node: list, level: int) -> int:
        return len(node) if level == 1 else sum(surfaces(child, level - 1) for child in node)

    for obj in doc["CityObjects"].values():
        if obj["type"] not in STORED_TYPES:  # (a stored object under a skipped one is kept)
            continue
        for geom in obj.get("geometry", []):
            if geom["type"] == "GeometryInstance":
                geom = doc["geometry-templates"]["templates"][geom["template"]]
            if geom["type"] in LEVELS:
                n_surfaces += surfaces(geom["boundaries"], LEVELS[geom["type"]])
                for s in geom.get("semantics", {}).get("surfaces", []):
                    if s["type"] in SEMANTIC_CLASSES:
                        semantic[STORED_AS.get(s["type"], s["type"])] += 1
    return n_surfaces, semantic


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_counts(name: str) -> None:
    expected = SAMPLES[name]
    reader, batches = read(DATA / name)
    objects, polygons, appearances = counted(batches)
    assert objects == Counter(expected["objects"])
    assert polygons == Counter(expected["polygons"])
    assert appearances == Counter(expected["appearances"])
    assert reader.skipped == Counter(expected.get("skipped", {}))
    assert batches[0].objects[0].cls == "CityModel"
    doc = json.loads((DATA / name).read_text())
    n_surfaces, semantic = independent_counts(doc)
    assert sum(polygons.values()) == n_surfaces
    stored_semantic = SEMANTIC_CLASSES | set(STORED_AS.values())
    assert Counter({c: n for c, n in objects.items() if c in stored_semantic}) == semantic
    assert reader.version == f"CityJSON {doc['version']}"


def test_one_batch_per_top_level_building_parents_first() -> None:
    _, batches = read(DATA / "multi_lod.json")
    assert len(batches) == 1 + 10
    for batch in batches[1:]:
        building, *surfaces = batch.objects
        assert building.cls == "Building" and all(s.parent is building for s in surfaces)
        assert {s.cls for s in surfaces} == {"GroundSurface", "RoofSurface", "WallSurface"}
        assert building.lod == 1 and all(s.lod == 2 for s in surfaces)
        props = {p.property for o in batch.objects for p in o.polygons}
        assert props == {"lod1.2Solid", "lod1.3Solid", "lod2.2Solid"}


def test_vertices_are_transformed() -> None:
    doc = json.loads((DATA / "rotterdam_subset.json").read_text())
    oid, obj = next(iter(doc["CityObjects"].items()))
    first = obj["geometry"][0]["boundaries"][0][0][0]  # a RoofSurface's first vertex
    integer = doc["vertices"][first]
    scale, translate = doc["transform"]["scale"], doc["transform"]["translate"]
    want = [integer[i] * scale[i] + translate[i] for i in range(3)]
    _, batches = read(DATA / "rotterdam_subset.json")
    roof = next(o for o in batches[1].objects if o.cls == "RoofSurface")
    assert roof.gml_id == f"{oid}.geometry[0].semantics.surfaces[0]" and roof.parent is not None
    assert roof.parent.gml_id == oid
    assert roof.polygons[0].rings[0][0].tolist() == pytest.approx(want, abs=1e-9)
    assert want == pytest.approx(
        [90988.791, 435638.657, 10.652], abs=1e-9
    )  # by hand: int × 0.001 + t


def test_attributes_typed_and_generic(tmp_path: Path) -> None:
    db = tmp_path / "dummy.sqlite"
    assert main(["import", str(DATA / "dummy.json"), "--db", str(db), "--no-progress"]) == 0
    row = (
        sqlite3.connect(db)
        .execute(
            "SELECT gml_id, measured_height_m, roof_type, year_of_construction, attributes, "
            "generic_attributes, lod FROM buildings"
        )
        .fetchone()
    )
    assert row[:4] == ("102636712", 22.3, "gable", 1904)
    assert json.loads(row[4]) == {
        "measuredHeight": [22.3],
        "roofType": ["gable"],
        "yearOfConstruction": [1904],
    }
    assert json.loads(row[5]) == {"owner": "Elvis Presley"}
    assert row[6] == 2  # lod 1.1 and 2.1: the highest


def test_fake_complete_address_extension_and_parents(tmp_path: Path) -> None:
    db = tmp_path / "fake.sqlite"
    name = "corpus_cityjson_fake_complete.city.json"
    assert main(["import", str(DATA / name), "--db", str(db), "--no-progress"]) == 0
    conn = sqlite3.connect(db)
    part = conn.execute(
        "SELECT id, parent_gml_id, measured_height_m, roof_type, generic_attributes, lod "
        "FROM building_parts"
    ).fetchone()
    # Its parent +NoiseBuilding is not stored: it hangs on the CityModel.
    model_gml_id = conn.execute("SELECT gml_id FROM city_models").fetchone()[0]
    assert model_gml_id == "eaeceeaa-3f66-429a-b81d-bbc6140b8c1c"
    assert part[1:4] == (model_gml_id, 22.3, "gable") and part[5] == 2
    assert json.loads(part[4]) == {"residential": True, "nr_doors": 3}
    address = conn.execute(
        "SELECT parent_id, country, locality, thoroughfare, house_number, postal_code "
        "FROM addresses"
    ).fetchone()
    assert address == (part[0], "Canada", "Chibougamau", "rue de la Patate", "1", "H0H 0H0")
    roof = conn.execute(
        "SELECT parent_id, building_part_id, generic_attributes FROM boundary_surfaces"
    ).fetchone()
    assert roof == (part[0], part[0], '{"surfaceAttribute": true}')
    assert conn.execute("SELECT value FROM metadata WHERE key = 'srid'").fetchone() == ("2355",)


# A Building with a BuildingPart (parents / children), the part's Solid with a WallSurface
# holding a Door and a Window (semantic parent), a RoofSurface and a GroundSurface; an
# installation as a GeometryInstance of a template with a semantic RoofSurface.
HOUSE = {
    "type": "CityJSON",
    "version": "2.0",
    "transform": {"scale": [0.01, 0.01, 0.01], "translate": [500000.0, 5600000.0, 100.0]},
    "metadata": {"referenceSystem": "urn:ogc:def:crs:EPSG::7415"},
    "CityObjects": {
        "house": {"type": "Building", "children": ["part", "chimney"]},
        "part": {
            "type": "BuildingPart",
            "parents": ["house"],
            "attributes": {"function": ["residential", "office"], "storeysAboveGround": 2},
            "geometry": [
                {
                    "type": "Solid",
                    "lod": "2.2",
                    "boundaries": [
                        [
                            [[0, 3, 2, 1]],
                            [[4, 5, 6, 7]],
                            [[0, 1, 5, 4], [8, 9, 10]],
                            [[1, 2, 6, 5]],
                            [[2, 3, 7, 6]],
                            [[3, 0, 4, 7]],
                            [[8, 9, 10]],
                            [[8, 10, 9]],
                        ]
                    ],
                    "semantics": {
                        "surfaces": [
                            {"type": "GroundSurface"},
                            {"type": "RoofSurface", "slope": 0},
                            {"type": "WallSurface", "children": [3, 4]},
                            {"type": "Door", "parent": 2},
                            {"type": "Window", "parent": 2},
                        ],
                        "values": [[0, 1, 2, 2, 2, 2, 3, 4]],
                    },
                }
            ],
        },
        "chimney": {
            "type": "BuildingInstallation",
            "parents": ["house"],
            "geometry": [
                {
                    "type": "GeometryInstance",
                    "template": 0,
                    "boundaries": [6],
                    "transformationMatrix": [
                        2.0, 0.0, 0.0, 1.0,
                        0.0, 2.0, 0.0, 0.0,
                        0.0, 0.0, 2.0, 0.0,
                        0.0, 0.0, 0.0, 1.0,
                    ],
                }
            ],
        },
        "tree": {"type": "SolitaryVegetationObject"},
    },
    "geometry-templates": {
        "templates": [
            {
                "type": "MultiSurface",
                "lod": "2",
                "boundaries": [[[0, 1, 2, 3]], [[0, 1, 4]]],
                "semantics": {"surfaces": [{"type": "RoofSurface"}], "values": [0, None]},
            }
        ],
        "vertices-templates": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]],
    },
    "vertices": [
        [0, 0, 0], [1000, 0, 0], [1000, 1000, 0], [0, 1000, 0],
        [0, 0, 600], [1000, 0, 600], [1000, 1000, 600], [0, 1000, 600],
        [200, 0, 100], [400, 0, 100], [300, 0, 300],
    ],
}  # fmt: skip


def write(tmp_path: Path, name: str, doc: dict) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_hierarchy_openings_and_template_in_the_database(tmp_path: Path) -> None:
    src = write(tmp_path, "house.city.json", HOUSE)
    db = tmp_path / "house.sqlite"
    assert main(["import", str(src), "--db", str(db), "--no-progress"]) == 0
    conn = connect_spatialite(db, read_only=True)
    (house_id,) = conn.execute("SELECT id FROM buildings WHERE gml_id = 'house'").fetchone()
    part = conn.execute(
        "SELECT id, parent_id, building_id, function, storeys_above_ground FROM building_parts"
    ).fetchone()
    assert part[1:] == (house_id, house_id, "residential | office", 2)
    surfaces = dict(
        conn.execute(
            "SELECT s.class, count(g.id) FROM boundary_surfaces s "
            "LEFT JOIN geometries g ON g.object_id = s.id GROUP BY s.class"
        ).fetchall()
    )
    # Ground, roof and 4 walls of the part's Solid; the chimney template's RoofSurface.
    assert surfaces == {"GroundSurface": 1, "RoofSurface": 2, "WallSurface": 4}
    wall = "part.geometry[0].semantics.surfaces[2]"
    openings = conn.execute(
        "SELECT class, parent_gml_id, building_id, building_part_id FROM openings ORDER BY class"
    ).fetchall()
    assert openings == [
        ("Door", wall, house_id, part[0]),
        ("Window", wall, house_id, part[0]),
    ]
    hole = conn.execute(
        "SELECT n_rings, n_points, area_m2 FROM geometries WHERE object_gml_id = ? AND n_rings = 2",
        (wall,),
    ).fetchone()
    assert hole == (2, 7, pytest.approx(10 * 6 - 0.5 * 2 * 2))
    # The template: × 2, + (1, 0, 0) (the matrix's translation), + the reference point.
    ref = np.array([500010.0, 5600010.0, 106.0])
    rings = {
        gml_id: np.array(json.loads(text)["coordinates"][0])
        for gml_id, text in conn.execute(
            "SELECT o.gml_id, AsGeoJSON(geom) FROM geometries g JOIN objects o "
            "ON o.id = g.object_id WHERE o.gml_id LIKE 'chimney%'"
        )
    }
    roof, chimney_only = rings["chimney.geometry[0].semantics.surfaces[0]"], rings["chimney"]
    square = ref + np.array([[1, 0, 0], [3, 0, 0], [3, 2, 0], [1, 2, 0], [1, 0, 0]])
    np.testing.assert_allclose(roof, square, rtol=0, atol=1e-6)
    triangle = ref + np.array([[1, 0, 0], [3, 0, 0], [1, 0, 2], [1, 0, 0]])
    np.testing.assert_allclose(chimney_only, triangle, rtol=0, atol=1e-6)
    chimney = conn.execute(
        "SELECT parent_id, lod FROM building_installations WHERE gml_id = 'chimney'"
    ).fetchone()
    assert chimney == (house_id, 2)
    props = {r[0] for r in conn.execute("SELECT DISTINCT property FROM geometries")}
    assert props == {"lod2.2Solid", "lod2GeometryInstance"}
    # EPSG:7415 (Amersfoort / RD New + NAP height) is stored as its horizontal part.
    assert conn.execute("SELECT value FROM metadata WHERE key = 'srid'").fetchone() == ("28992",)
    messages = dict(
        conn.execute("SELECT kind, count FROM import_messages WHERE kind LIKE 'skipped %'")
    )
    assert messages == {}
    tree = conn.execute(
        "SELECT class, building_id = id FROM solitary_vegetation_objects"
    ).fetchall()
    assert tree == [("SolitaryVegetationObject", 1)]


@pytest.mark.parametrize(
    ("crs", "srid"),
    [
        ("https://www.opengis.net/def/crs/EPSG/0/7415", 28992),
        ("urn:ogc:def:crs:EPSG::7415", 28992),
        ("http://www.opengis.net/def/crs/EPSG/0/25832", 25832),
    ],
)
def test_reference_system(crs: str, srid: int, tmp_path: Path) -> None:
    doc = copy.deepcopy(HOUSE)
    doc["metadata"]["referenceSystem"] = crs
    summary = import_files([write(tmp_path, "h.json", doc)], tmp_path / "h.sqlite", progress=False)
    assert summary.srid == srid and summary.files[0].srs_name == crs
    assert summary.files[0].kind == "cityjson" and summary.files[0].version == "CityJSON 2.0"


def test_tin_relief_triangles_go_to_the_terrain(tmp_path: Path) -> None:
    doc = {
        "type": "CityJSON",
        "version": "2.0",
        "transform": {"scale": [1.0, 1.0, 1.0], "translate": [0.0, 0.0, 0.0]},
        "CityObjects": {
            "dtm": {
                "type": "TINRelief",
                "geometry": [
                    {
                        "type": "CompositeSurface",
                        "lod": "1",
                        "boundaries": [[[0, 1, 2]], [[0, 2, 3]]],
                    }
                ],
            }
        },
        "vertices": [[0, 0, 0], [10, 0, 1], [10, 10, 2], [0, 10, 1]],
    }
    db = tmp_path / "tin.sqlite"
    import_files([write(tmp_path, "tin.json", doc)], db, progress=False)
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT count(*) FROM terrain_triangles").fetchone() == (2,)
    assert conn.execute("SELECT class, lod FROM relief_features").fetchone() == ("TINRelief", 1)


def info(db: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    capsys.readouterr()
    assert main(["info", str(db), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_rotterdam_through_cityar_import(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "rotterdam.sqlite"
    assert (
        main(["import", str(DATA / "rotterdam_subset.json"), "--db", str(db), "--no-progress"]) == 0
    )
    out = info(db, capsys)
    assert out["counts"] == {
        "Building": 16,
        "CityModel": 1,
        "GroundSurface": 16,
        "ParameterizedTexture": 74,
        "Polygon": 248,
        "RoofSurface": 16,
        "Triangle": 0,
        "WallSurface": 16,
    }
    # 12 rings of fewer than 3 distinct points in the source.
    assert out["invalid_polygons"] == 12
    doc = json.loads((DATA / "rotterdam_subset.json").read_text())
    used = sorted(
        {
            i
            for obj in doc["CityObjects"].values()
            for g in obj["geometry"]
            for s in g["boundaries"]
            for ring in s
            for i in ring
        }
    )
    points = (
        np.array(doc["vertices"])[used] * doc["transform"]["scale"] + doc["transform"]["translate"]
    )
    np.testing.assert_allclose(out["bbox"], [*points.min(axis=0), *points.max(axis=0)], atol=1e-6)
    conn = sqlite3.connect(db)
    # Every surface but the 16 with [[null]] texture values has its texture.
    assert conn.execute("SELECT count(texture_id) FROM geometries").fetchone() == (232,)
    assert conn.execute("SELECT kind, citygml_version FROM source_files").fetchone() == (
        "cityjson",
        "CityJSON 2.0",
    )


def test_appearance_default_theme_first(tmp_path: Path) -> None:
    db = tmp_path / "app.sqlite"
    import_files([DATA / "corpus_appearance_complete.city.json"], db, progress=False)
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT value FROM metadata WHERE key = 'appearance_theme'").fetchone() == (
        '"warm"',
    )
    rows = conn.execute(
        "SELECT g.object_gml_id, a.theme, a.diffuse_r, a.diffuse_g, a.diffuse_b, a.transparency, "
        "a.is_smooth FROM geometries g LEFT JOIN appearances a ON a.id = g.material_id "
        "ORDER BY g.id"
    ).fetchall()
    # building-1 has only a "cool" material: not the theme the database shows.
    assert rows == [
        ("building-0", "warm", 0.5, 0.6, 0.7, 0.9, 1),
        ("building-1", None, None, None, None, None, None),
    ]
    textures = conn.execute(
        "SELECT a.theme, a.image_uri, a.wrap_mode, a.border_color, t.target_gml_id, t.ring_gml_id, "
        "t.tex_coords FROM appearances a JOIN appearance_targets t ON t.appearance_id = a.id "
        "WHERE a.class = 'ParameterizedTexture' ORDER BY a.id, t.rowid"
    ).fetchall()
    assert [r[:6] for r in textures] == [
        ("day-textures", "day.png", None, None, "building-0.geometry[0].boundaries[0]",
         "building-0.geometry[0].boundaries[0][0]"),
        ("night-textures", "night.png", "wrap", "0.0 0.1 0.2 1.0",
         "building-0.geometry[0].boundaries[0]", "building-0.geometry[0].boundaries[0][0]"),
        ("night-textures", "night.png", "wrap", "0.0 0.1 0.2 1.0",
         "building-1.geometry[0].boundaries[0]", "building-1.geometry[0].boundaries[0][0]"),
    ]  # fmt: skip
    st = np.frombuffer(textures[0][6], "<f4").reshape(-1, 2)
    np.testing.assert_array_equal(st, [[0, 0], [1, 0], [1, 1], [0, 1]])


def _renumber(node: object, old_to_new: dict[int, int]) -> object:
    """Vertex indices -> indices into the vertices in the order first used."""
    if isinstance(node, list):
        return [_renumber(n, old_to_new) for n in node]
    assert isinstance(node, int)
    return old_to_new.setdefault(node, len(old_to_new))


def to_sequence(doc: dict) -> list[dict]:
    """A CityJSON document as CityJSONSeq: the header, then one feature per top-level object
    with its children and its own vertices."""
    header = {k: v for k, v in doc.items() if k not in ("CityObjects", "vertices", "appearance")}
    header.update({"CityObjects": {}, "vertices": []})
    lines = [header]
    for oid, obj in doc["CityObjects"].items():
        if obj.get("parents"):
            continue
        old_to_new: dict[int, int] = {}
        objects = {}
        for member in [oid, *obj.get("children", [])]:
            o = copy.deepcopy(doc["CityObjects"][member])
            for g in o.get("geometry", []):
                g["boundaries"] = _renumber(g["boundaries"], old_to_new)
            objects[member] = o
        vertices = [doc["vertices"][i] for i in old_to_new]
        lines.append(
            {"type": "CityJSONFeature", "id": oid, "CityObjects": objects, "vertices": vertices}
        )
    return lines


def test_cityjsonseq_feature_by_feature(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    doc = json.loads((DATA / "multi_lod.json").read_text())
    seq = tmp_path / "multi_lod.city.jsonl"
    seq.write_text("".join(json.dumps(line) + "\n" for line in to_sequence(doc)))
    read_bytes: list[int] = []
    reader = CityJSONReader(seq, on_chunk=lambda data: read_bytes.append(len(data)))
    batches = iter(reader)
    model, first = next(batches), next(batches)
    # Read line by line: two batches have read the header and the first feature only.
    lines = seq.read_bytes().splitlines(keepends=True)
    assert sum(read_bytes) == len(lines[0]) + len(lines[1])
    assert [o.cls for o in model.objects] == ["CityModel"]
    assert first.objects[0].gml_id == next(iter(doc["CityObjects"]))
    rest = list(batches)
    assert len(rest) == 9 and reader.version == "CityJSON 2.0"
    _, whole = read(DATA / "multi_lod.json")
    assert counted([model, first, *rest]) == counted(whole)
    # The database is the whole file's.
    a, b = tmp_path / "seq.sqlite", tmp_path / "whole.sqlite"
    assert main(["import", str(seq), "--db", str(a), "--no-progress"]) == 0
    assert main(["import", str(DATA / "multi_lod.json"), "--db", str(b), "--no-progress"]) == 0
    seq_info, whole_info = info(a, capsys), info(b, capsys)
    assert seq_info == whole_info
    assert seq_info["counts"]["Polygon"] == 752


def test_cityjsonseq_pretty_printed_and_without_header(tmp_path: Path) -> None:
    doc = json.loads((DATA / "cube.json").read_text())
    pretty = tmp_path / "cube.jsonl"
    pretty.write_text("".join(json.dumps(line, indent=2) + "\n" for line in to_sequence(doc)))
    _, batches = read(pretty)
    assert counted(batches)[:2] == (
        Counter({"CityModel": 1, "Building": 1}),
        Counter({"Building": 6}),
    )
    # The conformance corpus's one CityJSONFeature, pretty-printed and without its header line.
    reader, batches = read(DATA / "corpus_cityjsonfeature_minimal.city.jsonl")
    assert counted(batches)[0] == Counter({"CityModel": 1, "Building": 1})
    assert reader.version == "CityJSON" and not reader.srs_names
    assert list(reader.skipped) == [
        "CityJSON header (missing: vertices read untransformed, no CRS)"
    ]


def test_routing_by_name_and_content(tmp_path: Path) -> None:
    assert is_cityjson(Path("a.json")) and is_cityjson(Path("b.CITY.JSONL"))
    assert not is_cityjson(DATA.parent / "citygml" / "b1_lod2_cs_w_sem.gml")
    sniffed = tmp_path / "cube.model"
    sniffed.write_bytes((DATA / "cube.json").read_bytes())
    assert is_cityjson(sniffed)
    summary = import_files([sniffed], tmp_path / "c.sqlite", progress=False)
    assert summary.files[0].kind == "cityjson" and summary.files[0].polygons == 6


def test_worker_process_reads_cityjson_alike(tmp_path: Path) -> None:
    a = import_files(
        [DATA / "rotterdam_subset.json"], tmp_path / "a.sqlite", progress=False, worker=False
    )
    b = import_files(
        [DATA / "rotterdam_subset.json"], tmp_path / "b.sqlite", progress=False, worker=True
    )
    assert a.files[0].classes == b.files[0].classes and a.files[0].polygons == b.files[0].polygons
    bad = copy.deepcopy(HOUSE)
    bad["CityObjects"]["part"]["geometry"][0]["boundaries"][0][1][0][2] = 11
    with pytest.raises(
        CityJSONSyntaxError, match=r"boundaries\[0\]\[1\]\[0\]\[2\]: vertex index 11"
    ):
        import_files([write(tmp_path, "bad.json", bad)], tmp_path / "x.sqlite", worker=True)
    assert not (tmp_path / "x.sqlite").exists()


def _seq_lines(lines: list[dict]) -> str:
    return "".join(json.dumps(line) + "\n" for line in lines)


def _broken(edit: str) -> dict:
    doc = copy.deepcopy(HOUSE)
    geom = doc["CityObjects"]["part"]["geometry"][0]
    if edit == "index":
        geom["boundaries"][0][2][1][1] = 99
    elif edit == "negative":
        geom["boundaries"][0][3][0][0] = -1
    elif edit == "boundaries_type":
        geom["boundaries"] = "oops"
    elif edit == "index_type":
        geom["boundaries"][0][0][0][1] = "3"
    elif edit == "semantic_value":
        geom["semantics"]["values"][0][7] = 5
    elif edit == "vertex":
        doc["vertices"][4] = [0, 0]
    elif edit == "template":
        doc["CityObjects"]["chimney"]["geometry"][0]["template"] = 3
    elif edit == "cityobjects":
        doc["CityObjects"] = []
    return doc


HOUSE_TEXT = json.dumps(HOUSE)
CUT = HOUSE_TEXT.index(", ", 900) + 1  # after a comma: the JSON text just stops
# header, "house" (with its part and chimney), "tree"
HOUSE_SEQ = to_sequence(HOUSE)
BAD_FEATURE = copy.deepcopy(HOUSE_SEQ[1])
BAD_FEATURE["CityObjects"]["part"]["geometry"][0]["boundaries"][0][2][1][1] = 99
HOUSE_LINE = json.dumps(HOUSE_SEQ[1])
HALF_A_LINE = HOUSE_LINE[: HOUSE_LINE.index(", ", len(HOUSE_LINE) // 2) + 1]

BROKEN = {
    # case: (file name, file text, the JSON path or position, the reason)
    "truncated": ("t.json", HOUSE_TEXT[:CUT], f":1:{CUT + 1}:", "(the text ends here: truncated?)"),
    "empty": ("e.json", "", ":1:1:", "the file is empty"),
    "index": (
        "i.json",
        json.dumps(_broken("index")),
        ': CityObjects["part"].geometry[0].boundaries[0][2][1][1]:',
        "vertex index 99 out of range (11 vertices)",
    ),
    "negative": (
        "n.json",
        json.dumps(_broken("negative")),
        ': CityObjects["part"].geometry[0].boundaries[0][3][0][0]:',
        "vertex index -1 out of range",
    ),
    "boundaries_type": (
        "b.json",
        json.dumps(_broken("boundaries_type")),
        ': CityObjects["part"].geometry[0].boundaries:',
        'expected a list, got "oops"',
    ),
    "index_type": (
        "x.json",
        json.dumps(_broken("index_type")),
        ': CityObjects["part"].geometry[0].boundaries[0][0][0][1]:',
        'a vertex index is an integer, got "3"',
    ),
    "semantic_value": (
        "s.json",
        json.dumps(_broken("semantic_value")),
        ': CityObjects["part"].geometry[0].semantics.values[0][7]:',
        "semantic surface 5 out of range (5 surfaces)",
    ),
    "vertex": ("v.json", json.dumps(_broken("vertex")), ": vertices[4]:", "a vertex is 3 numbers"),
    "template": (
        "g.json",
        json.dumps(_broken("template")),
        ': CityObjects["chimney"].geometry[0].template:',
        "template 3 does not exist (1 templates)",
    ),
    "cityobjects": ("c.json", json.dumps(_broken("cityobjects")), ": CityObjects:", "expected"),
    "version": (
        "w.json",
        json.dumps({**HOUSE, "version": "3.0"}),
        ": CityJSON version",
        'version "3.0" is not supported',
    ),
    "not_cityjson": (
        "f.json",
        '{"type": "FeatureCollection", "features": []}',
        ":",
        "not a CityJSON file",
    ),
    "seq_line": (
        "q.jsonl",
        _seq_lines([*HOUSE_SEQ, BAD_FEATURE]),
        ':4: CityObjects["part"].geometry[0].boundaries[0][2][1][1]:',
        "vertex index 99 out of range (11 vertices)",
    ),
    "seq_truncated": (
        "r.jsonl",
        _seq_lines(HOUSE_SEQ[:1]) + HALF_A_LINE + "\n" + _seq_lines(HOUSE_SEQ[2:]),
        ":2:",
        "not complete where line 3 starts a new one (truncated line?)",
    ),
    "seq_end_truncated": (
        "u.jsonl",
        _seq_lines(HOUSE_SEQ[:2]) + HALF_A_LINE,
        ":3:",
        "not closed at the end of the file (truncated?)",
    ),
    "seq_syntax": (
        "y.jsonl",
        _seq_lines(HOUSE_SEQ) + '{"type": "CityJSONFeature",, }\n',
        ":4:28:",
        "Expecting property name",
    ),
    "seq_type": (
        "z.jsonl",
        _seq_lines(HOUSE_SEQ) + '{"type": "CityJSON", "version": "2.0"}\n',
        ":4: (root):",
        'expected a CityJSONFeature, got "CityJSON"',
    ),
}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_malformed_input_names_the_place_and_leaves_no_database(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name, text, where, reason = BROKEN[case]
    bad = tmp_path / name
    bad.write_text(text)
    existing = tmp_path / "existing.sqlite"
    good = write(tmp_path, "good.json", HOUSE)  # the same CRS: the error is the file's
    assert main(["import", str(good), "--db", str(existing), "--no-progress"]) == 0
    before = _sha(existing)
    capsys.readouterr()
    for db in (tmp_path / "new.sqlite", existing):
        assert main(["import", str(bad), "--db", str(db), "--no-progress"]) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err
        first = err.splitlines()[0]
        assert first.startswith(f"cityar import: {bad}{where}"), first
        assert reason in first, first
    assert not (tmp_path / "new.sqlite").exists()
    assert _sha(existing) == before
    assert not list(tmp_path.glob(".*importing")) and not list(tmp_path.glob(".*.rtree"))
