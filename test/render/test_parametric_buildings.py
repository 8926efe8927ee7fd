"""The parametric test models (issue #21): deterministic per seed, varied as drawn, valid
CityGML that the importer reads back with exactly the generated doors, and a door approach the
simulator can record on them.

The checks of the geometry read the written XML with lxml (not the generator's own structures),
so a wrongly oriented or unclosed ring shows as the file has it.
"""

from __future__ import annotations

import subprocess
import sys
from itertools import combinations
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from lxml import etree
from rosbags.highlevel import AnyReader

from cityar_import.database_info import database_info
from cityar_import.importer import import_files
from cityar_ros import topics
from cityar_sim.parametric_buildings import (
    NEIGHBOUR_GAP_M,
    GeneratedCity,
    OpeningTruth,
    generate_city,
)
from cityar_store.city_store import CityStore

CITYAR = Path(sys.executable).parent / "cityar"
NS = {
    "gml": "http://www.opengis.net/gml",
    "bldg": "http://www.opengis.net/citygml/building/2.0",
}
# Generation only (no import): enough seeds that every drawn variant occurs.
SEEDS = range(40)
# Seeds imported once per module.
IMPORTED_SEEDS = (1, 2, 3, 4, 5)
MM = 1e-3


@pytest.fixture(scope="module")
def cities() -> dict[int, GeneratedCity]:
    return {seed: generate_city(seed) for seed in SEEDS}


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory, cities) -> dict[int, Path]:
    folder = tmp_path_factory.mktemp("parametric")
    dbs = {}
    for seed in IMPORTED_SEEDS:
        gml = folder / f"seed{seed}.gml"
        gml.write_text(cities[seed].citygml, encoding="utf-8")
        dbs[seed] = folder / f"seed{seed}.sqlite"
        import_files([gml], dbs[seed], progress=False)
    return dbs


def cityar(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(CITYAR), *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def newell(ring: np.ndarray) -> np.ndarray:
    p = ring - ring.mean(axis=0)
    n = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)
    return n / np.linalg.norm(n)


def ring_points(ring: etree._Element) -> np.ndarray:
    """A LinearRing's points (K×3), asserting that it is closed; the closing point dropped."""
    values = np.array(ring.findtext("gml:posList", namespaces=NS).split(), float).reshape(-1, 3)
    assert np.array_equal(values[0], values[-1]), "ring not closed"
    return values[:-1]


def test_same_seed_same_bytes_other_seeds_other_models(cities) -> None:
    assert generate_city(7).citygml == cities[7].citygml
    first = generate_city(7)
    assert [d.gml_id for d in first.doors] == [d.gml_id for d in cities[7].doors]
    texts = [cities[s].citygml for s in range(10)]
    assert len(set(texts)) == len(texts)
    origins = {tuple(cities[s].origin_model_m) for s in range(10)}
    assert len(origins) == 10


def test_the_site_is_varied_as_drawn(cities) -> None:
    lods, roofs, corners, reveals, plinths, per_building_doors = set(), set(), set(), [], [], set()
    doubles, singles = [], []
    for city in cities.values():
        e, n, h = city.origin_model_m
        assert 3.0e5 <= e <= 7.0e5 and 5.2e6 <= n <= 6.0e6 and 30.0 <= h <= 400.0
        assert 2 <= len(city.buildings) <= 4
        main = city.buildings[0]
        assert main.lod == 3 and main.doors
        shapes = [shapely.Polygon(b.footprint_model_m) for b in city.buildings]
        for shape in shapes[1:]:
            gap = shapes[0].distance(shape)
            assert NEIGHBOUR_GAP_M[0] - 0.01 <= gap <= NEIGHBOUR_GAP_M[1] + 0.01
        for a, b in combinations(shapes, 2):
            assert a.distance(b) >= NEIGHBOUR_GAP_M[0] - 0.01
        for b, shape in zip(city.buildings, shapes, strict=True):
            lods.add(b.lod)
            roofs.add(b.roof)
            corners.add(len(b.footprint_model_m))
            assert shape.is_valid and shape.exterior.is_ccw
            edges = np.diff(np.vstack([b.footprint_model_m, b.footprint_model_m[:1]]), axis=0)
            lengths = np.linalg.norm(edges, axis=1)
            # No facade is axis-aligned.
            azimuth = np.degrees(np.arctan2(edges[:, 1], edges[:, 0])) % 90.0
            assert np.all((azimuth > 4.0) & (azimuth < 86.0))
            if len(b.footprint_model_m) == 4:
                assert 6.0 - MM <= lengths[0] <= 20.0 + MM and 6.0 - MM <= lengths[1] <= 15.0 + MM
            assert 1 <= b.storeys <= 4 and 2.7 <= b.storey_height_m <= 3.6
            assert 0.0 <= b.plinth_m <= 0.35 and 0.0 <= b.reveal_depth_m <= 0.25
            assert b.walls == len(b.footprint_model_m)
            if b.lod == 2:
                assert not b.doors and not b.windows
                continue
            reveals.append(b.reveal_depth_m)
            plinths.append(b.plinth_m)
            assert 1 <= len(b.doors) <= 3
            per_building_doors.add(len(b.doors))
            facades = {tuple(np.round(d.normal, 6)) for d in b.doors}
            assert 1 <= len(facades) <= 2
            for d in b.doors:
                assert d.sill_m == pytest.approx(b.plinth_m)
                (doubles if d.double else singles).append(d.width_m)
            for w in b.windows:
                assert 0.8 - MM <= w.width_m <= 1.6 + MM and 1.0 - MM <= w.height_m <= 1.8 + MM
                sill_in_storey = (w.sill_m - b.plinth_m) % b.storey_height_m
                assert 0.7 - MM <= sill_in_storey <= 1.1 + MM
    assert lods == {2, 3} and roofs == {"flat", "gabled"} and corners == {4, 6}
    assert min(reveals) == 0.0 and max(reveals) > 0.05
    assert min(plinths) == 0.0 and max(plinths) > 0.05
    assert per_building_doors == {1, 2, 3}
    assert doubles and min(doubles) >= 1.6 - MM and max(doubles) <= 2.2 + MM
    assert singles and min(singles) >= 0.85 - MM and max(singles) <= 1.1 + MM


def _check_door(door: OpeningTruth, footprint: np.ndarray) -> None:
    c = door.corners_model_m
    tl, tr, br, bl = c
    assert np.linalg.norm(tl - bl) == pytest.approx(np.linalg.norm(tr - br), abs=MM)
    assert 2.0 - MM <= np.linalg.norm(tl - bl) <= 2.5 + MM
    assert tl[2] == pytest.approx(tr[2], abs=MM) and bl[2] == pytest.approx(br[2], abs=MM)
    # A rectangle: right angles, and its four corners in one vertical plane.
    for a, b, o in ((tl, br, tr), (tr, bl, br), (br, tl, bl), (bl, tr, tl)):
        u, v = a - o, b - o
        assert abs(u @ v) < 1e-3 * np.linalg.norm(u) * np.linalg.norm(v)
    # TL TR BR BL runs clockwise seen from outside: the reversed order is the outward winding.
    normal = newell(c[::-1])
    assert abs(normal[2]) < 1e-4
    assert normal @ door.normal == pytest.approx(1.0, abs=1e-6)
    assert np.linalg.norm(tl[:2] - bl[:2]) < MM
    # Outward: in front of the door is outside the footprint, behind it inside; for a
    # rectangle, away from its centre.
    centre = c.mean(axis=0)[:2]
    shape = shapely.Polygon(footprint)
    assert not shape.contains(shapely.Point(centre + 0.3 * door.normal[:2]))
    assert shape.contains(shapely.Point(centre - (door.reveal_depth_m + 0.3) * door.normal[:2]))
    if len(footprint) == 4:
        assert door.normal[:2] @ (centre - footprint.mean(axis=0)) > 0.0


def test_doors_are_upright_rectangles_facing_out(cities) -> None:
    for city in cities.values():
        for b in city.buildings:
            for door in b.doors:
                _check_door(door, b.footprint_model_m)


def test_rings_are_closed_and_face_out(cities) -> None:
    """Read back from the XML: walls face out of the footprint, roofs up, grounds down, holes
    against their polygon, openings like their wall, reveal faces toward the opening's axis."""
    for seed in range(12):
        city = cities[seed]
        root = etree.fromstring(city.citygml.encode())
        ids = root.xpath("//@gml:id", namespaces=NS)
        assert len(ids) == len(set(ids))
        for building, truth in zip(
            root.iterfind(".//bldg:Building", NS), city.buildings, strict=True
        ):
            shape = shapely.Polygon(truth.footprint_model_m)
            for ground in building.iterfind(".//bldg:GroundSurface//gml:Polygon", NS):
                exterior = ring_points(ground.find("gml:exterior/gml:LinearRing", NS))
                assert newell(exterior)[2] == pytest.approx(-1.0)
            for roof in building.iterfind(".//bldg:RoofSurface//gml:Polygon", NS):
                exterior = ring_points(roof.find("gml:exterior/gml:LinearRing", NS))
                n = newell(exterior)
                assert n[2] > 0.3
                if truth.roof == "gabled":
                    away = exterior.mean(axis=0)[:2] - truth.footprint_model_m.mean(axis=0)
                    assert n[:2] @ away > 0.0
            for wall in building.iterfind(".//bldg:WallSurface", NS):
                _check_wall(wall, shape)


def _check_wall(wall: etree._Element, shape: shapely.Polygon) -> None:
    own = [
        p
        for p in wall.iterfind(".//gml:Polygon", NS)
        if not any(a.tag.endswith("}opening") for a in p.iterancestors())
    ]
    main, *reveals = own
    exterior = ring_points(main.find("gml:exterior/gml:LinearRing", NS))
    n = newell(exterior)
    assert abs(n[2]) < 1e-4
    centre = exterior.mean(axis=0)[:2]
    # The wall's centroid lies on the footprint's edge (its ring is in the edge's plane).
    assert not shape.contains(shapely.Point(centre + 0.3 * n[:2]))
    assert shape.contains(shapely.Point(centre - 0.3 * n[:2]))
    for hole in main.iterfind("gml:interior/gml:LinearRing", NS):
        assert newell(ring_points(hole)) @ n == pytest.approx(-1.0, abs=1e-6)
    openings = [
        ring_points(p.find("gml:exterior/gml:LinearRing", NS))
        for p in wall.iterfind("bldg:opening//gml:Polygon", NS)
    ]
    for ring in openings:
        assert newell(ring) @ n == pytest.approx(1.0, abs=1e-6)
    centres = np.array([r.mean(axis=0) for r in openings]).reshape(-1, 3)
    for p in reveals:
        quad = ring_points(p.find("gml:exterior/gml:LinearRing", NS))
        q = quad.mean(axis=0)
        nearest = centres[np.argmin(np.linalg.norm(centres - q, axis=1))]
        assert newell(quad) @ (nearest - q) > 0.0


def test_the_store_reads_back_exactly_the_generated_doors(cities, imported) -> None:
    for seed, db in imported.items():
        city = cities[seed]
        expected = {d.gml_id: d for d in city.doors}
        info = database_info(db)
        assert info["invalid_polygons"] == 0
        assert info["srid"] == 25832
        assert info["counts"] == {"CityModel": 1, **city.counts()}
        with CityStore(db) as store:
            origin = store.origin_model_m
            doors = store.doors()
            assert sorted(d.gml_id for d in doors) == sorted(expected)
            for door in doors:
                truth = expected[door.gml_id]
                got = door.corners.corners_map_m + origin
                assert np.abs(got - truth.corners_model_m).max() < MM, door.gml_id
                assert door.corners.normal_map @ truth.normal == pytest.approx(1.0, abs=1e-6)
                assert door.name == truth.name and door.building_id == truth.building_id
                reveal = store.opening_reveal_m(door.gml_id, truth.normal)
                assert reveal == pytest.approx(truth.reveal_depth_m, abs=2 * MM)
            windows = {w.gml_id: w for w in store.doors(classes=("Window",))}
            assert sorted(windows) == sorted(w.gml_id for w in city.windows)
            for w in city.windows:
                got = windows[w.gml_id].corners.corners_map_m + origin
                assert np.abs(got - w.corners_model_m).max() < MM
            buildings = {gml_id for gml_id, _ in store.all_buildings()}
            assert buildings == {b.gml_id for b in city.buildings}


def test_command_writes_the_model_and_refuses_to_overwrite(tmp_path, cities) -> None:
    helped = cityar("generate-buildings", "--help")
    assert helped.returncode == 0 and "--replace" in helped.stdout
    out = tmp_path / "city.gml"
    made = cityar("generate-buildings", "--seed", "3", "--out", str(out))
    assert made.returncode == 0, made.stderr
    assert out.read_bytes() == cities[3].citygml.encode()
    again = cityar("generate-buildings", "--seed", "4", "--out", str(out))
    assert again.returncode == 2 and "--replace" in again.stderr and "Traceback" not in again.stderr
    assert out.read_bytes() == cities[3].citygml.encode()
    replaced = cityar("generate-buildings", "--seed", "4", "--out", str(out), "--replace")
    assert replaced.returncode == 0, replaced.stderr
    assert out.read_bytes() == cities[4].citygml.encode()
    db = tmp_path / "city.sqlite"
    done = cityar("import", str(out), "--db", str(db), "--no-progress")
    assert done.returncode == 0, done.stderr
    assert database_info(db)["counts"]["Door"] == len(cities[4].doors)


def test_a_door_approach_on_a_generated_model_sees_its_doors(cities, imported, tmp_path) -> None:
    bag = tmp_path / "approach"
    done = cityar(
        "simulate",
        str(imported[1]),
        *("--scenario", "door-approach", "--out", str(bag), "--seed", "1"),
        *("--width", "320", "--height", "240"),
    )
    assert done.returncode == 0, done.stderr
    seen: list[set[str]] = []
    images = []
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic == topics.TRUTH_DOORS:
                msg = reader.deserialize(raw, conn.msgtype)
                seen.append({d.door_id for d in msg.doors})
            elif conn.topic == topics.CAMERA_IMAGE_COMPRESSED and len(images) < 3:
                images.append(reader.deserialize(raw, conn.msgtype).data)
    with_door = [ids for ids in seen if ids]
    assert len(with_door) > 0.5 * len(seen)
    assert set().union(*with_door) <= {d.gml_id for d in cities[1].doors}
    img = cv2.imdecode(np.frombuffer(images[0], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (240, 320, 3) and img.std() > 10
