"""Exterior doors are filmed from outside (issue #21's generated models).

The door scenarios on a model without LOD4 rooms stood the camera inside the empty building,
and a rotated building's axis-aligned box counted the street in front of it as indoors (no GNSS
fix). Here, on models of ``generate_city``: every door view is an outward side, every camera
position of the door scenarios lies outside every footprint on the door's normal side, every door
in a bag's truth is seen from outside and every GNSS epoch outdoors has its fix; the shipped
LOD3 sample simulates alike, and the LOD4 room approach is the one the shipped bag holds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from rosbags.highlevel import AnyReader

from cityar_import.importer import import_files
from cityar_ros import topics
from cityar_sim import sim_trajectories as traj
from cityar_sim.parametric_buildings import generate_city
from cityar_sim.sim_world import SimDoor, SimWorld, load_sim_world
from cityar_sim.simulate import START_NS, SimulationRequest, simulate_bag

REPO = Path(__file__).resolve().parents[2]
# 11: the simulator filmed its doors from inside for every simulate seed 0-10; 1 and 5: the
# buildings' boxes held 40-100 % of an approach from outside; 5: a neighbour stands where the
# drawn approach angles lead (the path turns the other way round the door).
GENERATED_SEEDS = (1, 5, 11)
SIM_SEEDS = range(8)


@pytest.fixture(scope="module")
def worlds(tmp_path_factory: pytest.TempPathFactory) -> dict[int, SimWorld]:
    folder = tmp_path_factory.mktemp("outside")
    out = {}
    for seed in GENERATED_SEEDS:
        gml = folder / f"seed{seed}.gml"
        gml.write_text(generate_city(seed).citygml, encoding="utf-8")
        import_files([gml], folder / f"seed{seed}.sqlite", progress=False)
        out[seed] = load_sim_world(folder / f"seed{seed}.sqlite")
    return out


def door_by_id(world: SimWorld) -> dict[str, SimDoor]:
    """Each door under the gml:ids the truth may name it by (its front's and its back's)."""
    out = {d.gml_id: d for d in world.doors}
    out.update({d.back_gml_id: d for d in world.doors if d.back_gml_id})
    return out


def in_front_m(door: SimDoor, points_map_m: np.ndarray) -> np.ndarray:
    """Signed horizontal distance (m) of the points in front of the door along its normal."""
    p = np.asarray(points_map_m, float).reshape(-1, 3)
    return (p[:, :2] - door.centre_map_m[:2]) @ door.normal_map[:2]


def read_bag(bag: Path) -> tuple[np.ndarray, list[list[str]], np.ndarray]:
    """Truth camera positions (N×3, map, m), the door ids in each frame's truth, fix stamps (ns)."""
    positions, doors, fixes = [], [], []
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            if conn.topic == topics.TRUTH_CAMERA_POSE:
                p = reader.deserialize(raw, conn.msgtype).pose.position
                positions.append([p.x, p.y, p.z])
            elif conn.topic == topics.TRUTH_DOORS:
                doors.append([d.door_id for d in reader.deserialize(raw, conn.msgtype).doors])
            elif conn.topic == topics.FIX:
                fixes.append(t)
    return np.array(positions), doors, np.array(fixes, np.int64)


def test_indoor_is_the_footprint_not_the_box(worlds) -> None:
    world = worlds[1]
    f = world.footprints[0]
    lo_x, lo_y, hi_x, hi_y = f.polygon_map.bounds
    gx, gy = np.meshgrid(np.linspace(lo_x, hi_x, 40), np.linspace(lo_y, hi_y, 40))
    eye = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, f.min_z_m + 1.5)]
    box = np.all((eye >= world.buildings_min_map_m[0]) & (eye <= world.buildings_max_map_m[0]), 1)
    inside = shapely.contains_xy(f.polygon_map, eye[:, 0], eye[:, 1])
    # The building is rotated: much of its box is street, which is not indoors.
    assert np.all(box) and np.count_nonzero(~inside) > 0.2 * inside.size
    others = np.zeros(len(eye), bool)
    for g in world.footprints[1:]:
        others |= shapely.contains_xy(g.polygon_map, eye[:, 0], eye[:, 1])
    assert np.array_equal(world.indoor(eye), inside | others)
    assert np.array_equal(world.in_footprint(eye), inside | others)
    # Above the roof is not indoors either.
    assert not np.any(world.indoor(eye[inside] + [0.0, 0.0, f.max_z_m - f.min_z_m + 0.5]))


def test_roomless_doors_are_viewed_from_their_outward_side_only(worlds) -> None:
    for seed, world in worlds.items():
        views = traj.door_views(world)
        assert views, seed
        for v in views:
            assert v.room is None and v.keep_out_map is not None
            assert v.side_normal_map @ v.door.normal_map > 0.99, (seed, v.door.gml_id)
            straight = v.position(np.linspace(0.5, v.free_m, 50), np.zeros(50), np.full(50, 1.5))
            assert not np.any(world.in_footprint(straight)), (seed, v.door.gml_id)


@pytest.mark.parametrize("scenario", ["door-approach", "look-around", "rest"])
def test_door_scenario_paths_keep_out_of_every_building(worlds, scenario: str) -> None:
    make = {
        "door-approach": traj.door_approach,
        "look-around": lambda view, rng: traj.look_around(view, rng, turns=2),
        "rest": lambda view, rng: traj.rest(view, rng, duration_s=2.0),
    }[scenario]
    for seed, world in worlds.items():
        for view in traj.door_views(world):
            for sim_seed in SIM_SEEDS:
                path, _ = make(view, np.random.default_rng(sim_seed))
                where = (seed, view.door.gml_id, sim_seed)
                assert not np.any(world.in_footprint(path.position_map_m)), where
                assert not np.any(world.indoor(path.position_map_m)), where
                assert np.all(in_front_m(view.door, path.position_map_m) > 1.0), where


def test_clamped_door_image_positions_are_outside(worlds) -> None:
    """door-images places its camera with ``DoorView.clamp``: anywhere in 3-9 m and ±70°."""
    rng = np.random.default_rng(0)
    for world in worlds.values():
        for view in traj.door_views(world):
            far = min(traj.DOOR_DISTANCE_RANGE_M[1], view.free_m)
            distance = rng.uniform(traj.DOOR_DISTANCE_RANGE_M[0], far, 200)
            angle = np.radians(rng.uniform(-70.0, 70.0, 200))
            pos = view.clamp(view.position(distance, angle, np.full(200, 1.5)))
            assert not np.any(world.in_footprint(pos))
            assert np.all(in_front_m(view.door, pos) > 0.5)


def assert_filmed_from_outside(world: SimWorld, bag: Path, duration_s: float) -> int:
    """The bag's checks; returns the number of frames with a door in the truth."""
    positions, doors, fixes = read_bag(bag)
    assert len(positions) == len(doors) > 0
    assert not np.any(world.in_footprint(positions))
    known = door_by_id(world)
    for eye, ids in zip(positions, doors, strict=True):
        for gml_id in ids:
            assert in_front_m(known[gml_id], eye)[0] > 0.0, gml_id
    # Outdoors throughout: a fix every second of the path (the GNSS runs at 1 Hz from t = 0).
    epochs = np.arange(0.0, duration_s + 1e-9, 1.0)
    assert len(fixes) == len(epochs)
    assert np.all(np.abs(fixes - START_NS - epochs * 1e9) < 1e6)
    return sum(1 for ids in doors if ids)


@pytest.mark.parametrize(("seed", "sim_seed"), [(11, 2), (1, 0), (5, 0)])
def test_door_approach_bags_film_exterior_doors_from_outside(
    worlds, tmp_path, seed: int, sim_seed: int
) -> None:
    request = SimulationRequest("door-approach", seed=sim_seed, width=320, height=240, fps=2.0)
    summary = simulate_bag(worlds[seed], request, tmp_path / "bag")
    with_door = assert_filmed_from_outside(worlds[seed], tmp_path / "bag", summary.duration_s)
    assert with_door > 0.5 * summary.counts[topics.TRUTH_DOORS]


def test_the_lod3_sample_is_filmed_from_outside(sample_citygml, tmp_path) -> None:
    db = tmp_path / "lod3.sqlite"
    import_files([sample_citygml / "Building_LOD3-EPSG25832.gml"], db, progress=False)
    world = load_sim_world(db)
    assert [v.side_normal_map @ v.door.normal_map > 0 for v in traj.door_views(world)] == [True]
    request = SimulationRequest("door-approach", seed=0, width=320, height=240, fps=2.0)
    summary = simulate_bag(world, request, tmp_path / "bag")
    assert assert_filmed_from_outside(world, tmp_path / "bag", summary.duration_s) > 0


def test_the_lod4_room_approach_is_the_shipped_bags(lod4_db, tmp_path) -> None:
    """The shipped bag (``make bags``: seed 7, 640×480, 10 fps, good light) walks in the room;
    its truth poses do not depend on the image size, so a small rendering must repeat them."""
    world = load_sim_world(lod4_db)
    request = SimulationRequest("door-approach", seed=7, width=160, height=120, light="good")
    summary = simulate_bag(world, request, tmp_path / "bag")
    assert summary.info["room"] is not None

    def poses(bag: Path) -> np.ndarray:
        out = []
        with AnyReader([bag]) as reader:
            conns = [c for c in reader.connections if c.topic == topics.TRUTH_CAMERA_POSE]
            for conn, t, raw in reader.messages(connections=conns):
                p = reader.deserialize(raw, conn.msgtype).pose
                out.append([t, p.position.x, p.position.y, p.position.z])
                out[-1] += [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
        return np.array(out)

    assert np.array_equal(poses(tmp_path / "bag"), poses(REPO / "bags" / "door_approach_lod4"))


def test_a_view_that_meets_no_building_is_free_to_its_reach() -> None:
    """A ray that misses every footprint (its intersection an empty line) is free all the way:
    generated site 6 crashed the door approach there."""
    footprints = shapely.union_all([shapely.box(0, 0, 10, 10), shapely.box(20, 0, 30, 10)])
    start, west = np.array([40.0, 50.0, 2.0]), np.array([-1.0, 0.0, 0.0])
    assert traj._free_of_footprints_m(footprints, start, west, 30.0) == 30.0
    towards = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2.0)
    free_m = traj._free_of_footprints_m(footprints, np.array([35.0, 15.0, 2.0]), towards, 30.0)
    assert free_m == pytest.approx(np.hypot(5.0, 5.0))
