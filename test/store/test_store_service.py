"""The store node's shell without ROS: its select_scene handler answers with the core's
selection, a position outside every model included; only a position that is not finite fails."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

from cityar_msgs.srv import SelectScene
from cityar_store.store_node import StoreService

IN_ROOM = (458880.0, 5438352.5, 113.6)


class _Log:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


def _select(service: StoreService, x: float, y: float, z: float, radius_m: float = 0.0) -> object:
    request = SelectScene.Request()
    request.position.x, request.position.y, request.position.z = x, y, z
    request.radius_m = radius_m
    return service.select_scene(request, SelectScene.Response())


def test_select_scene_outside_every_model_and_at_an_invalid_position(lod4_db: Path) -> None:
    log = _Log()
    service = StoreService(str(lod4_db), 1.6, 100.0, log)
    try:
        far = _select(service, 0.0, 0.0, 0.0)
        past_edge = _select(service, IN_ROOM[0] + 22.0, IN_ROOM[1], IN_ROOM[2], radius_m=30.0)
        invalid = _select(service, math.nan, IN_ROOM[1], IN_ROOM[2])
    finally:
        service.close()
    assert far.success, far.message
    assert (far.selection_case, far.city_model_id, far.building_id) == ("outside", "", "")
    assert far.object_ids == [] and far.batches == [] and far.polygon_count == 0
    assert past_edge.success and past_edge.selection_case == "outside"
    assert past_edge.city_model_id == "" and past_edge.polygon_count > 0
    assert "WallSurface" in past_edge.object_classes
    assert not invalid.success and "not a finite point" in invalid.message
    assert log.errors == [f"select_scene: {invalid.message}"]


def test_the_handler_converts_plain_requests_too(lod4_db: Path) -> None:
    # What the handler reads of a request: position, radius_m, in_map_frame.
    service = StoreService(str(lod4_db), 1.6, 100.0, _Log())
    try:
        request = SimpleNamespace(
            position=SimpleNamespace(x=IN_ROOM[0], y=IN_ROOM[1], z=IN_ROOM[2]),
            radius_m=0.0,
            in_map_frame=False,
        )
        reply = service.select_scene(request, SelectScene.Response())
    finally:
        service.close()
    assert reply.success and reply.selection_case == "in_room"
