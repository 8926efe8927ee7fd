"""``cityar simulate`` on a PostGIS city database: the same scenario from the same model in
PostGIS and in SpatiaLite gives the same frames' truth (camera and IMU poses, the doors seen,
their corners) and the same topics."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from cityar_import.postgis_import import import_into_postgis
from cityar_testing.postgres_cluster import PostgisCluster

TRUTH = ("/ground_truth/camera_pose", "/ground_truth/imu_pose")


def _simulate(db: str, out: Path) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", "simulate", db, "--scenario",
         "door-approach", "--seed", "3", "--fps", "2", "--light", "good", "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _truth(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic in TRUTH:
                p, q = msg.pose.position, msg.pose.orientation
                out.setdefault(conn.topic, []).append((t, p.x, p.y, p.z, q.x, q.y, q.z, q.w))
            elif conn.topic == "/ground_truth/doors":
                doors = [(d.door_id, [(c.x, c.y) for c in d.corners_px]) for d in msg.doors]
                out.setdefault(conn.topic, []).append((t, sorted(doors)))
    return out


def test_a_scenario_from_postgis_has_the_truth_of_the_same_from_spatialite(
    postgis: PostgisCluster, lod4_db: Path, sample_citygml: Path, tmp_path: Path
) -> None:
    url = postgis.new_database("simulate")
    import_into_postgis([sample_citygml / "lod4_building_v2.gml"], url, progress=False)
    from_lite = _simulate(str(lod4_db), tmp_path / "lite")
    from_postgis = _simulate(url, tmp_path / "postgis")
    assert from_postgis["counts"] == from_lite["counts"]
    assert from_postgis["info"] == from_lite["info"]
    lite, server = _truth(tmp_path / "lite"), _truth(tmp_path / "postgis")
    assert set(lite) == {*TRUTH, "/ground_truth/doors"} and lite.keys() == server.keys()
    for topic in TRUTH:
        np.testing.assert_allclose(server[topic], lite[topic], rtol=0, atol=1e-9)
    assert [t for t, _ in server["/ground_truth/doors"]] == [
        t for t, _ in lite["/ground_truth/doors"]
    ]
    seen = 0
    for (_, a), (_, b) in zip(
        server["/ground_truth/doors"], lite["/ground_truth/doors"], strict=True
    ):
        assert [d[0] for d in a] == [d[0] for d in b]
        for (_, ca), (_, cb) in zip(a, b, strict=True):
            np.testing.assert_allclose(ca, cb, rtol=0, atol=1e-3)
        seen += len(a)
    assert seen > 0  # the approach sees its door
