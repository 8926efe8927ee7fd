"""Steps, walls and the particle filter; a simulated walk through a synthetic floor plan."""

from __future__ import annotations

import math

import numpy as np
import shapely

from cityar_sim.phone_sensors import simulate_imu
from cityar_testing.motions import walk
from cityar_testing.walk_scenario import room_score, run_walk
from cityar_tracker.position.pedestrian_dead_reckoning import (
    StepDetector,
    WallParticleFilter,
    cut_openings,
    segments_cross,
    walking_heading_rad,
)

# 20 m x 10 m building: room A west (x < 8), B south-east, C north-east; doors between them.
ROOMS = {
    "A": shapely.box(0.0, 0.0, 8.0, 10.0),
    "B": shapely.box(8.0, 0.0, 20.0, 5.0),
    "C": shapely.box(8.0, 5.0, 20.0, 10.0),
}
FOOTPRINTS = [("building", shapely.box(0.0, 0.0, 20.0, 10.0))]
WALLS = np.array(
    [
        [[0, 0], [20, 0]],
        [[20, 0], [20, 10]],
        [[20, 10], [0, 10]],
        [[0, 10], [0, 0]],
        [[8, 0], [8, 10]],
        [[8, 5], [20, 5]],
    ],
    float,
)
DOORS = np.array([[[20, 2.0], [20, 3.2]], [[12.0, 5], [13.2, 5]], [[8, 7.0], [8, 8.2]]])
ROUTE = [[30.0, 2.6], [16.0, 2.6], [12.6, 2.6], [12.6, 8.0], [4.0, 7.6], [4.0, 2.0], [6.0, 2.0]]


def room_at(x: float, y: float):
    for name, poly in ROOMS.items():
        if shapely.contains_xy(poly, x, y):
            return name
    return None


def test_segment_crossing_and_door_cutting():
    walls = cut_openings(WALLS, DOORS)
    p = np.array([[25.0, 2.6], [25.0, 4.0], [10.0, 2.6], [12.6, 4.0], [12.6, 4.0]])
    q = np.array([[15.0, 2.6], [15.0, 4.0], [10.0, 3.0], [12.6, 6.0], [16.0, 6.0]])
    crossed = segments_cross(p, q, walls[:, 0], walls[:, 1])
    assert crossed.tolist() == [False, True, False, False, True]
    assert segments_cross(p, q, WALLS[:, 0], WALLS[:, 1])[0]  # uncut: the door is shut


def test_steps_are_detected_and_measured_on_a_simulated_walk():
    traj, true_steps = walk(np.array([[0.0, 0.0], [30.0, 0.0]]))
    imu = simulate_imu(traj, np.random.default_rng(0))
    det = StepDetector()
    steps = [
        s
        for k in range(imu.stamp_ns.size)
        if (s := det.update(int(imu.stamp_ns[k]), imu.accel_mps2[k]))
    ]
    assert abs(len(steps) - len(true_steps)) <= 2
    walked = sum(s.length_m for s in steps)
    assert abs(walked - 30.0) < 3.0


def test_walking_heading_from_upright_and_flat_phones():
    from scipy.spatial.transform import Rotation

    from cityar_testing.motions import UPRIGHT

    for yaw in (0.0, 1.0, -2.5):
        facing = Rotation.from_euler("z", yaw - math.pi / 2)
        upright = (facing * UPRIGHT).as_quat(scalar_first=True)
        flat = facing.as_quat(scalar_first=True)  # screen up, top of the phone ahead
        assert math.isclose(walking_heading_rad(upright), yaw, abs_tol=1e-9)
        assert math.isclose(walking_heading_rad(flat), yaw, abs_tol=1e-9)


def test_particles_die_in_walls_and_the_survivors_find_the_room():
    walls = cut_openings(WALLS, DOORS)
    pf = WallParticleFilter(walls, np.random.default_rng(0), room_at=room_at)
    pf.start([12.6, 3.8], 0.3)  # in B, in front of the door to C
    for _ in range(4):
        pf.step(0.7, math.pi / 2)  # north through the door
    assert pf.estimate().room_id == "C"
    assert pf.reseeds == 0
    pf.start([16.0, 3.8], 0.3)  # in B, in front of a solid wall
    for _ in range(3):
        pf.step(0.7, math.pi / 2)
    assert pf.estimate().room_id == "B"
    assert np.all(pf.xy[:, 1] < 5.0)  # the wall holds every particle, roughening included
    for _ in range(3):
        pf.step(0.7, math.pi / 2)  # pressing on: every particle dies, the filter reseeds
    assert pf.reseeds >= 1


def test_pdr_room_is_right_on_a_walk_through_the_floor_plan():
    """Three seeded walks in from outside through B, C and A; the thesis's claim is room-level
    tracking, the issue's bar 90 % of the estimates after the first 5 s indoors."""
    walls = cut_openings(WALLS, DOORS)
    scores = []
    for seed in (1, 2, 3):
        result = run_walk(ROUTE, FOOTPRINTS, walls, room_at, seed=seed)
        score, n = room_score(result, room_at)
        assert n > 30
        pdr = [e for e in result.estimates if e.source == "pdr"]
        assert pdr and all(np.all(np.isfinite(e.covariance_m2)) for e in pdr)
        scores.append(score)
    print(f"\nPDR room correctness, synthetic 3-room plan: {[round(s, 3) for s in scores]}")
    assert min(scores) >= 0.9


def test_pdr_room_on_the_lod4_building_from_the_store(tmp_path, sample_citygml):
    """The same walk logic on the real LOD4 sample through the store: walls from its wall
    surfaces with its doors cut out, footprint, room lookup by the store's selection."""
    import subprocess
    import sys
    from pathlib import Path

    import pyproj

    from cityar_store.city_store import CityStore
    from cityar_tracker.position.store_estimator import read_floor_plan

    db = tmp_path / "lod4.sqlite"
    cityar = Path(sys.executable).parent / "cityar"
    done = subprocess.run(
        [str(cityar), "import", str(sample_citygml / "lod4_building_v2.gml"), "--db", str(db)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    with CityStore(db) as store:
        plan = read_floor_plan(store, np.array([12.0, 9.5]), 100.0)
        n_fp, n_walls, n_doors = len(plan.footprints), len(plan.walls_xy_m), plan.n_doors
        assert (n_fp, n_doors) == (1, 2) and n_walls > 20
        footprints = [(f.building_id, f.polygon_map) for f in store.footprints()]
        from cityar_tracker.position.pedestrian_dead_reckoning import cut_openings
        from cityar_tracker.position.store_estimator import door_sills_xy

        walls = cut_openings(
            store.wall_segments(footprints[0][0]),
            door_sills_xy([d.corners.corners_map_m for d in store.doors()]),
        )

        def store_room(x, y):
            from cityar_store.errors import StoreError

            try:
                room = store.decide((x, y, 1.6), in_map_frame=True).room
            except StoreError:
                return None
            return room.gml_id if room is not None else None

        origin = store.origin_model_m
        lon, lat = pyproj.Transformer.from_crs(25832, 4326, always_xy=True).transform(*origin[:2])
        # In through the east door (x 16.9, y 9..10), a loop round the room, back to the door.
        route = [[24.0, 9.5], [15.0, 9.5], [9.0, 9.5], [9.0, 8.2], [15.0, 8.2], [15.0, 10.8],
                 [9.0, 10.8], [9.0, 9.5]]  # fmt: skip
        result = run_walk(
            route,
            footprints,
            walls,
            store_room,
            seed=4,
            origin_crs_m=origin,
            lat_lon_deg=(lat, lon),
        )
        score, n = room_score(result, store_room)
    print(f"\nPDR room correctness, LOD4 sample building (1 room): {score:.3f} over {n} estimates")
    assert n > 20 and score >= 0.9
