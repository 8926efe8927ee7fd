"""The overlay's renderer draws what the selection returns beside buildings: a bridge (its
surfaces, railing and pillar), the road under it as its traffic areas, coloured by class."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_renderer import K, look_at, transform

from cityar_import.importer import import_files
from cityar_render.overlay import batches_per_material
from cityar_render.renderer import Lighting, Renderer
from cityar_ros.camera_model import CameraModel
from cityar_store.city_store import open_store
from cityar_store.scene import DEFAULT_RGBA

SAMPLE = Path(__file__).resolve().parents[2] / "data" / "citygml" / "all_feature_classes_v2.gml"


@pytest.fixture(scope="module")
def bridge_scene(tmp_path_factory: pytest.TempPathFactory):
    db = tmp_path_factory.mktemp("bridge") / "bridge.sqlite"
    import_files([SAMPLE], db, progress=False)
    with open_store(db) as store:
        return store.select((25.0, -12.0, 1.6), radius_m=40.0, in_map_frame=True)


def test_bridge_and_road_are_drawn_where_they_project(bridge_scene) -> None:
    camera = CameraModel(k=K, width=640, height=480)
    # On the far pavement, looking north at the bridge's south face over the road.
    eye = np.array([25.0, -12.0, 1.6])
    t = look_at(eye, np.array([25.0, 0.0, 2.0]))
    with Renderer(camera) as renderer:
        frame = renderer.render(renderer.upload(batches_per_material(bridge_scene)), t, Lighting())
    classes = np.array(["background", *bridge_scene.object_classes])
    seen = classes[frame.ids]

    def at(p_map: tuple[float, float, float]) -> str:
        u, v = camera.project(transform(t, np.array([p_map])))[0]
        return str(seen[round(float(v)), round(float(u))])

    # The middle of the deck's south face, of the pillar's, of the lane and of the far pavement.
    assert at((30.0, 0.0, 5.5)) == "WallSurface"
    assert at((25.0, 2.0, 2.5)) == "BridgePart"
    assert at((25.0, -7.0, 0.0)) == "TrafficArea"
    assert at((25.0, -4.5, 0.0)) == "AuxiliaryTrafficArea"
    assert at((30.0, 0.0, 6.5)) == "BridgeConstructionElement"  # the railing
    # Coloured by class: the lane in its asphalt grey, lit (never brighter than the base).
    lane = frame.colour_rgba[seen == "TrafficArea"][:, :3].astype(float) / 255.0
    base = np.array(DEFAULT_RGBA["TrafficArea"][:3])
    assert lane.size and np.all(lane.mean(axis=0) <= base + 0.02)
    wall = frame.colour_rgba[seen == "WallSurface"][:, :3].astype(float).mean(axis=0) / 255.0
    assert np.linalg.norm(wall - lane.mean(axis=0)) > 0.2
