"""ROS 2 shell of the city store: four services over one read-only database.

Run: ``python -m cityar_store.store_node --ros-args -p db:=PATH [-p body_height_m:=1.6]
[-p default_radius_m:=100.0] [-p lod:=-1]`` (``lod`` 0-4: every selection draws each object at
its highest LOD up to that one; -1, the default: at its highest; the answer's message names the
LODs drawn). Services (cityar_msgs/srv): ``/cityar/store/select_scene``
(SelectScene), ``/cityar/store/object_info`` (ObjectInfo), ``/cityar/store/opening_corners``
(OpeningCorners), ``/cityar/store/terrain_height`` (TerrainHeight). Calls run concurrently
(multi-threaded executor, reentrant group; the store keeps one SQLite connection per thread).
A missing or damaged database, an unknown id or a position that is not finite is answered with
``success = false`` and a message, and logged; the node keeps serving (a database that appears
later is opened on the next call). A position outside every city model is a selection like any
other (case ``outside``, what lies within the radius), decided by the core.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from cityar_ros import topics
from cityar_store.city_store import DEFAULT_RADIUS_M, CityStore, open_store
from cityar_store.errors import StoreError
from cityar_store.scene import Scene
from cityar_store.terrain_height import BODY_HEIGHT_M


def fill_select_response(scene: Scene, response: Any) -> Any:
    """Copy a Scene into a SelectScene.Response (float32/uint32 arrays as array.array: fast).
    A textured batch carries its texture coordinates and its image's absolute path on this
    machine (the render node reads the file: both run on one machine)."""
    from cityar_ros.ros_conversions import MeshFields, mesh_batch_to_msg

    response.success = True
    lods = "none" if scene.lod_range is None else "..".join(map(str, sorted(set(scene.lod_range))))
    response.message = (
        f"{scene.case}: {len(scene.object_ids)} objects, {scene.polygon_count} polygons, "
        f"{scene.triangle_count} triangles; LOD "
        f"{'highest' if scene.max_lod is None else f'<= {scene.max_lod}'}, drawn {lods}"
    )
    response.selection_case = scene.case
    response.city_model_id = scene.city_model_id
    response.building_id = scene.building_id
    response.room_id = scene.room_id
    response.origin_model_crs_m = scene.origin_model_m.astype(np.float64)
    response.srid = scene.srid
    response.object_ids = list(scene.object_ids)
    response.object_classes = list(scene.object_classes)
    response.batches = [
        mesh_batch_to_msg(
            MeshFields(
                b.material_id,
                b.diffuse_rgba,
                b.vertices_map_m,
                b.triangle_object_index,
                b.st,
                # A relative path is relative to this node's working directory; the render
                # node may run in another.
                None if b.texture_path is None else os.path.abspath(b.texture_path),
            )
        )
        for b in scene.batches
    ]
    response.polygon_count = scene.polygon_count
    response.query_ms = scene.query_ms
    return response


class StoreService:
    """Opens the store on first use and turns each request into a core call."""

    def __init__(
        self,
        db_path: str,
        body_height_m: float,
        default_radius_m: float,
        log: Any,
        max_lod: int | None = None,
    ):
        if max_lod is not None and not 0 <= max_lod <= 4:
            raise StoreError(f"parameter 'lod' is {max_lod}: 0-4, or -1 for each object's highest")
        self._max_lod = max_lod
        self._db_path = db_path
        self._body_height_m = body_height_m
        self._default_radius_m = default_radius_m
        self._log = log
        self._store: CityStore | None = None
        self._lock = threading.Lock()

    def store(self) -> CityStore:
        with self._lock:
            if self._store is None:
                if not self._db_path:
                    raise StoreError("parameter 'db' is empty: start the node with -p db:=PATH")
                self._store = open_store(self._db_path, body_height_m=self._body_height_m)
            return self._store

    def close(self) -> None:
        with self._lock:
            if self._store is not None:
                self._store.close()

    def _fail(self, service: str, response: Any, err: Exception) -> Any:
        response.success = False
        response.message = str(err)
        self._log.error(f"{service}: {err}")
        return response

    def select_scene(self, request: Any, response: Any) -> Any:
        try:
            p = request.position
            radius = request.radius_m if request.radius_m > 0 else self._default_radius_m
            scene = self.store().select(
                (p.x, p.y, p.z),
                radius_m=radius,
                in_map_frame=request.in_map_frame,
                max_lod=self._max_lod,
            )
        except StoreError as err:
            return self._fail("select_scene", response, err)
        return fill_select_response(scene, response)

    def object_info(self, request: Any, response: Any) -> Any:
        try:
            info = self.store().object_info(request.object_id)
        except StoreError as err:
            return self._fail("object_info", response, err)
        response.success = True
        response.message = f"{info.object_class} {info.gml_id}"
        response.object_class = info.object_class
        response.info_json = json.dumps(info.info, default=str)
        response.parent_chain = list(info.parent_chain)
        return response

    def opening_corners(self, request: Any, response: Any) -> Any:
        from geometry_msgs.msg import Point, Vector3

        camera = None
        if request.has_camera_position:
            c = request.camera_position_map_m
            camera = (c.x, c.y, c.z)
        try:
            got = self.store().opening_corners(request.opening_id, camera)
        except StoreError as err:
            return self._fail("opening_corners", response, err)
        response.success = True
        response.message = f"{'solid' if got.is_solid else 'surface'} opening"
        response.corners_map_m = [
            Point(x=float(x), y=float(y), z=float(z)) for x, y, z in got.corners_map_m
        ]
        n = got.normal_map
        response.normal_map = Vector3(x=float(n[0]), y=float(n[1]), z=float(n[2]))
        response.width_m = got.width_m
        response.height_m = got.height_m
        return response

    def terrain_height(self, request: Any, response: Any) -> Any:
        body = request.body_height_m if request.body_height_m >= 0 else self._body_height_m
        try:
            got = self.store().terrain_height(request.x_map_m, request.y_map_m)
        except StoreError as err:
            return self._fail("terrain_height", response, err)
        response.success = True
        response.message = f"{got.method} ({got.n_points} points)"
        response.terrain_z_map_m = got.terrain_z_map_m
        response.device_z_map_m = got.terrain_z_map_m + body
        response.method = got.method
        response.n_points = got.n_points
        return response


def guarded(name: str, handler: Callable[[Any, Any], Any], log: Any) -> Callable[[Any, Any], Any]:
    """The handler, but an unexpected exception becomes ``success = false`` and a logged
    traceback instead of ending the executor (and the node)."""

    def call(request: Any, response: Any) -> Any:
        try:
            return handler(request, response)
        except Exception as err:  # the node must outlive any single bad call
            log.error(f"{name}: internal error: {err!r}\n{traceback.format_exc()}")
            response.success = False
            response.message = f"internal error in the store: {err!r}"
            return response

    return call


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from cityar_msgs.srv import ObjectInfo, OpeningCorners, SelectScene, TerrainHeight
    from cityar_ros.ros_env import EXIT_PERMANENT, apply_to_current_process

    apply_to_current_process()
    rclpy.init(args=sys.argv if argv is None else argv)
    node = rclpy.create_node("store_node")
    service: StoreService | None = None
    try:
        db = node.declare_parameter("db", "").value
        body = node.declare_parameter("body_height_m", BODY_HEIGHT_M).value
        radius = node.declare_parameter("default_radius_m", DEFAULT_RADIUS_M).value
        lod = int(node.declare_parameter("lod", -1).value)
        if not -1 <= lod <= 4:
            # Fatal and EXIT_PERMANENT (the finally ends the node): a restart cannot fix it.
            node.get_logger().fatal(
                f"parameter 'lod' is {lod}: 0-4, or -1 for each object's highest"
            )
            return EXIT_PERMANENT
        service = StoreService(
            db, float(body), float(radius), node.get_logger(), None if lod == -1 else lod
        )
        try:
            store = service.store()
            node.get_logger().info(f"serving {db} (srid {store.srid}) under {topics.STORE_PREFIX}/")
        except StoreError as err:
            node.get_logger().error(f"{err}; every call fails until the database is there")
        group = ReentrantCallbackGroup()
        for srv_type, service_name, handler in (
            (SelectScene, topics.SELECT_SCENE, service.select_scene),
            (ObjectInfo, topics.OBJECT_INFO, service.object_info),
            (OpeningCorners, topics.OPENING_CORNERS, service.opening_corners),
            (TerrainHeight, topics.TERRAIN_HEIGHT, service.terrain_height),
        ):
            node.create_service(
                srv_type,
                service_name,
                guarded(service_name.rsplit("/", 1)[1], handler, node.get_logger()),
                callback_group=group,
            )
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if service is not None:
            service.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
