"""The store node in a real ROS 2 graph: another process calls every service over DDS.

Run as a script (``python test_store_node.py SPEC_JSON``) this file is that other process: it
makes the calls the spec lists, concurrently where asked, and prints one JSON line of results.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from cityar_testing.node_process import start_node, stop_node

REPO = Path(__file__).resolve().parents[2]
EXTERIOR_DOOR = "GML_93096bbb-5155-47fb-ae2c-e2f9327f3007"
BUILDING = "GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"
CITY_MODEL = "GML_561a5a6f-ddad-4c3d-a507-3eb9ee0a8ecd"
IN_ROOM_MODEL_M = (458880.0, 5438352.5, 113.6)


def _start_node(db: Path, env: dict[str, str]) -> subprocess.Popen:
    return start_node("cityar_store.store_node", env, "--ros-args", "-p", f"db:={db}")


def _client(spec: dict[str, Any], env: dict[str, str]) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, __file__, json.dumps(spec)],
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.graph
def test_every_service_from_another_process(lod4_db: Path, ros_env: dict[str, str]) -> None:
    from cityar_store.city_store import CityStore

    with CityStore(lod4_db) as store:
        origin = store.origin_model_m
        room_id = store.decide(IN_ROOM_MODEL_M).room_id
    node = _start_node(lod4_db, ros_env)
    try:
        in_room = {"x": IN_ROOM_MODEL_M[0], "y": IN_ROOM_MODEL_M[1], "z": IN_ROOM_MODEL_M[2]}
        spec = {
            "select": [
                {"position": in_room, "in_map_frame": False, "radius_m": 100.0},
                {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "in_map_frame": False},
                {"position": {"x": float("nan"), "y": 0.0, "z": 0.0}, "in_map_frame": False},
            ],
            "concurrent_select": {"position": in_room, "n": 6},
            "object_info": [BUILDING, EXTERIOR_DOOR, "no-such-id"],
            "opening_corners": [
                {"id": EXTERIOR_DOOR},
                {"id": EXTERIOR_DOOR, "camera": [0.0, 0.0, 0.0]},
                {"id": BUILDING},
            ],
            "terrain_height": [
                {"x": 458870.0 - origin[0], "y": 5438361.0 - origin[1], "body": 1.5}
            ],
        }
        got = _client(spec, ros_env)
        assert node.poll() is None, "the node died"
        # The node still answers after the failed calls.
        again = _client({"object_info": [BUILDING]}, ros_env)
    finally:
        log = stop_node(node)

    room, far, invalid = got["select"]
    assert room["success"], room["message"]
    assert room["selection_case"] == "in_room"
    assert room["room_id"] == room_id and room["building_id"] == BUILDING
    assert room["city_model_id"] == CITY_MODEL
    assert room["origin"] == pytest.approx(list(origin))
    assert room["n_objects"] > 5 and room["n_batches"] > 1 and room["polygon_count"] > 10
    assert room["vertices_ok"] and room["index_ok"]
    assert "BuildingFurniture" in room["object_classes"]
    # Outside every model is an answer (nothing there); only a position that is no point fails.
    assert far["success"] and far["selection_case"] == "outside", far["message"]
    assert far["city_model_id"] == "" and far["n_objects"] == 0
    assert not invalid["success"] and "not a finite point" in invalid["message"]

    concurrent = got["concurrent_select"]
    assert concurrent["n_ok"] == 6
    assert len(set(concurrent["triangles"])) == 1

    building, door, unknown = got["object_info"]
    assert building["success"] and building["object_class"] == "Building"
    assert building["parent_chain"] == [CITY_MODEL]
    assert building["info"]["name"] == "Example Building LOD4"
    assert door["object_class"] == "Door" and door["parent_chain"][-2:] == [BUILDING, CITY_MODEL]
    assert not unknown["success"] and "no-such-id" in unknown["message"]

    east, west, not_an_opening = got["opening_corners"]
    assert east["success"], east["message"]
    # Door East: x = 458884.9, y 5438352..53, z 112.2..114.2 in the file; seen from the east.
    expected = [
        [458884.9, 5438352.0, 114.2],
        [458884.9, 5438353.0, 114.2],
        [458884.9, 5438353.0, 112.2],
        [458884.9, 5438352.0, 112.2],
    ]
    assert [[c - o for c, o in zip(p, origin, strict=True)] for p in expected] == [
        pytest.approx(c, abs=1e-6) for c in east["corners"]
    ]
    assert east["normal"] == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)
    assert (east["width_m"], east["height_m"]) == (pytest.approx(1.0), pytest.approx(2.0))
    assert west["normal"] == pytest.approx([-1.0, 0.0, 0.0], abs=1e-9)
    assert not not_an_opening["success"] and "not a Door or Window" in not_an_opening["message"]

    (terrain,) = got["terrain_height"]
    assert terrain["success"] and terrain["method"] == "tin"
    assert terrain["device_z_map_m"] == pytest.approx(terrain["terrain_z_map_m"] + 1.5)

    assert again["object_info"][0]["success"]
    assert "no-such-id" in log  # failures are logged


@pytest.mark.graph
def test_missing_database_is_an_error_status(tmp_path: Path, ros_env: dict[str, str]) -> None:
    node = _start_node(tmp_path / "absent.sqlite", ros_env)
    try:
        got = _client({"object_info": [BUILDING]}, ros_env)
        assert node.poll() is None
    finally:
        log = stop_node(node)
    (reply,) = got["object_info"]
    assert not reply["success"] and "no city database" in reply["message"]
    assert "no city database" in log


def _client_main(spec: dict[str, Any]) -> dict[str, Any]:
    """Call the store's services as the spec says; results as plain JSON-able dicts."""
    import rclpy
    from geometry_msgs.msg import Point

    from cityar_msgs.srv import ObjectInfo, OpeningCorners, SelectScene, TerrainHeight
    from cityar_ros.ros_env import apply_to_current_process

    apply_to_current_process()
    rclpy.init()
    node = rclpy.create_node("store_test_client")
    clients = {
        name: node.create_client(kind, f"/cityar/store/{name}")
        for name, kind in (
            ("select_scene", SelectScene),
            ("object_info", ObjectInfo),
            ("opening_corners", OpeningCorners),
            ("terrain_height", TerrainHeight),
        )
    }

    def wait(futures: list) -> list:
        deadline = time.monotonic() + 60
        while not all(f.done() for f in futures) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        return [f.result() for f in futures]

    def select_request(s: dict[str, Any]) -> Any:
        req = SelectScene.Request()
        req.position = Point(**s["position"])
        req.in_map_frame = s.get("in_map_frame", False)
        req.radius_m = s.get("radius_m", 0.0)
        return req

    out: dict[str, Any] = {}
    try:
        needed = [n for n in clients if n in spec or (n == "select_scene" and "select" in spec)]
        for name in needed:
            if not clients[name].wait_for_service(timeout_sec=30):
                raise RuntimeError(f"service {name} did not appear")
        if "select" in spec:
            out["select"] = []
            for s in spec["select"]:
                (r,) = wait([clients["select_scene"].call_async(select_request(s))])
                n_obj = len(r.object_ids)
                out["select"].append(
                    {
                        "success": r.success,
                        "message": r.message,
                        "selection_case": r.selection_case,
                        "city_model_id": r.city_model_id,
                        "building_id": r.building_id,
                        "room_id": r.room_id,
                        "origin": list(r.origin_model_crs_m),
                        "n_objects": n_obj,
                        "object_classes": sorted(set(r.object_classes)),
                        "n_batches": len(r.batches),
                        "polygon_count": r.polygon_count,
                        "vertices_ok": all(
                            len(b.vertices_map_m) == 9 * len(b.triangle_object_index)
                            for b in r.batches
                        ),
                        "index_ok": all(
                            max(b.triangle_object_index, default=0) < n_obj for b in r.batches
                        ),
                    }
                )
        if "concurrent_select" in spec:
            s = spec["concurrent_select"]
            replies = wait(
                [clients["select_scene"].call_async(select_request(s)) for _ in range(s["n"])]
            )
            out["concurrent_select"] = {
                "n_ok": sum(r.success for r in replies),
                "triangles": [
                    sum(len(b.triangle_object_index) for b in r.batches) for r in replies
                ],
            }
        if "object_info" in spec:
            out["object_info"] = []
            for object_id in spec["object_info"]:
                (r,) = wait(
                    [clients["object_info"].call_async(ObjectInfo.Request(object_id=object_id))]
                )
                out["object_info"].append(
                    {
                        "success": r.success,
                        "message": r.message,
                        "object_class": r.object_class,
                        "parent_chain": list(r.parent_chain),
                        "info": json.loads(r.info_json) if r.success else {},
                    }
                )
        if "opening_corners" in spec:
            out["opening_corners"] = []
            for s in spec["opening_corners"]:
                req = OpeningCorners.Request(opening_id=s["id"])
                if "camera" in s:
                    req.has_camera_position = True
                    req.camera_position_map_m = Point(
                        x=s["camera"][0], y=s["camera"][1], z=s["camera"][2]
                    )
                (r,) = wait([clients["opening_corners"].call_async(req)])
                out["opening_corners"].append(
                    {
                        "success": r.success,
                        "message": r.message,
                        "corners": [[p.x, p.y, p.z] for p in r.corners_map_m],
                        "normal": [r.normal_map.x, r.normal_map.y, r.normal_map.z],
                        "width_m": r.width_m,
                        "height_m": r.height_m,
                    }
                )
        if "terrain_height" in spec:
            out["terrain_height"] = []
            for s in spec["terrain_height"]:
                req = TerrainHeight.Request(x_map_m=s["x"], y_map_m=s["y"], body_height_m=s["body"])
                (r,) = wait([clients["terrain_height"].call_async(req)])
                out["terrain_height"].append(
                    {
                        "success": r.success,
                        "message": r.message,
                        "method": r.method,
                        "terrain_z_map_m": r.terrain_z_map_m,
                        "device_z_map_m": r.device_z_map_m,
                    }
                )
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return out


if __name__ == "__main__":
    print(json.dumps(_client_main(json.loads(sys.argv[1]))))
