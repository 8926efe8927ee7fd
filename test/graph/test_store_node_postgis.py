"""The store node serving from PostgreSQL + PostGIS: started with ``-p db:=postgresql://…`` in a
real ROS 2 graph, its four services answer another process as the node over the SpatiaLite file
of the same model does (the client is test_store_node.py run as a script)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cityar_import.postgis_import import import_into_postgis
from cityar_testing.node_process import start_node, stop_node
from cityar_testing.postgres_cluster import PostgisCluster

CLIENT = Path(__file__).with_name("test_store_node.py")
LOD4 = Path(__file__).resolve().parents[2] / "data" / "citygml" / "lod4_building_v2.gml"
EXTERIOR_DOOR = "GML_93096bbb-5155-47fb-ae2c-e2f9327f3007"
BUILDING = "GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"
IN_ROOM_MODEL_M = {"x": 458880.0, "y": 5438352.5, "z": 113.6}
SPEC = {
    "select": [
        {"position": IN_ROOM_MODEL_M, "in_map_frame": False, "radius_m": 100.0},
        {"position": {"x": 458860.0, "y": 5438340.0, "z": 113.0}, "in_map_frame": False},
    ],
    "concurrent_select": {"position": IN_ROOM_MODEL_M, "n": 6},
    "object_info": [BUILDING, EXTERIOR_DOOR],
    "opening_corners": [{"id": EXTERIOR_DOOR}, {"id": EXTERIOR_DOOR, "camera": [0.0, 0.0, 0.0]}],
    "terrain_height": [{"x": 2.0, "y": 18.0, "body": 1.5}],
}


def _answers(db: str, env: dict[str, str]) -> dict[str, Any]:
    node = start_node("cityar_store.store_node", env, "--ros-args", "-p", f"db:={db}")
    try:
        done = subprocess.run(
            [sys.executable, str(CLIENT), json.dumps(SPEC)],
            env=env,
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert node.poll() is None, "the store node died"
    finally:
        log = stop_node(node)
    assert done.returncode == 0, f"{done.stderr[-3000:]}\nnode log:\n{log[-3000:]}"
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.graph
def test_store_node_serves_from_postgis(
    postgis: PostgisCluster, lod4_db: Path, ros_env: dict[str, str]
) -> None:
    url = postgis.new_database("store_node")
    import_into_postgis([LOD4], url, progress=False)
    from_postgis = _answers(url, ros_env)
    from_spatialite = _answers(str(lod4_db), ros_env)
    room = from_postgis["select"][0]
    assert room["success"], room["message"]
    assert room["selection_case"] == "in_room" and room["building_id"] == BUILDING
    assert from_postgis["concurrent_select"]["n_ok"] == SPEC["concurrent_select"]["n"]
    assert all(r["success"] for r in from_postgis["object_info"] + from_postgis["opening_corners"])
    assert from_postgis == from_spatialite
