"""Textures drawn: a CityGML wall with a ParameterizedTexture, imported, selected and rendered."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cityar_import.importer import import_files
from cityar_render.overlay import OverlayRenderer
from cityar_render.renderer import Lighting
from cityar_ros.camera_model import CameraModel
from cityar_store.city_store import CityStore
from cityar_store.scene import DEFAULT_RGBA, Scene
from cityar_testing.overlay_scenes import K, t_cam_from_map_looking_north

X, Y, Z = 280100.0, 5657100.0, 50.0
NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
# A 4 m × 4 m wall facing south (counter-clockwise seen from there), s along x, t up.
WALL = [(0, 0), (4, 0), (4, 4), (0, 4), (0, 0)]
# The image's quadrants (rows top-down) as they must show on the wall: t runs up from the
# image's bottom row, so its top half is the wall's upper half.
QUADRANTS = {"top_left": (255, 0, 0), "top_right": (0, 255, 0), "bottom_left": (0, 0, 255)}
QUADRANTS["bottom_right"] = (255, 255, 255)
FLAT = Lighting(ambient=1.0, diffuse=0.0)


def _checkerboard(path: Path) -> None:
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[:32, :32], rgb[:32, 32:] = QUADRANTS["top_left"], QUADRANTS["top_right"]
    rgb[32:, :32], rgb[32:, 32:] = QUADRANTS["bottom_left"], QUADRANTS["bottom_right"]
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _citygml(image_uri: str) -> str:
    ring = " ".join(f"{X + dx} {Y + 4} {Z + dz}" for dx, dz in WALL)
    st = " ".join(f"{dx / 4} {dz / 4}" for dx, dz in WALL)
    return (
        f'<?xml version="1.0"?><core:CityModel {NS}><core:cityObjectMember>'
        '<bldg:Building gml:id="b"><bldg:boundedBy><bldg:WallSurface gml:id="w">'
        '<bldg:lod2MultiSurface><gml:MultiSurface srsName="EPSG:25832"><gml:surfaceMember>'
        '<gml:Polygon gml:id="wall"><gml:exterior><gml:LinearRing gml:id="wall_r">'
        f"<gml:posList>{ring}</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>"
        "</gml:surfaceMember></gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface>"
        "</bldg:boundedBy></bldg:Building></core:cityObjectMember><app:appearanceMember>"
        "<app:Appearance><app:theme>photo</app:theme><app:surfaceDataMember>"
        f"<app:ParameterizedTexture><app:imageURI>{image_uri}</app:imageURI>"
        '<app:target uri="#wall"><app:TexCoordList><app:textureCoordinates ring="#wall_r">'
        f"{st}</app:textureCoordinates></app:TexCoordList></app:target>"
        "</app:ParameterizedTexture></app:surfaceDataMember></app:Appearance>"
        "</app:appearanceMember></core:CityModel>"
    )


def _scene(tmp_path: Path, image_uri: str) -> tuple[Scene, np.ndarray]:
    """The selection around the wall and the camera pose 6 m south of its centre."""
    src = tmp_path / "city" / "wall.gml"
    src.parent.mkdir(parents=True, exist_ok=True)
    src.write_text(_citygml(image_uri))
    import_files([src], tmp_path / "city.sqlite", progress=False)
    with CityStore(tmp_path / "city.sqlite") as store:
        centre_map = store.to_map((X + 2, Y + 4, Z + 2))
        scene = store.select(centre_map - (0, 6, 0), radius_m=50, in_map_frame=True)
    return scene, t_cam_from_map_looking_north(tuple(centre_map - (0, 6, 0)))


def _pixel(camera: CameraModel, t_cam_from_map: np.ndarray, point_map: np.ndarray) -> tuple:
    p = t_cam_from_map[:3, :3] @ point_map + t_cam_from_map[:3, 3]
    u, v, w = camera.k @ p
    return round(v / w), round(u / w)


@pytest.fixture
def camera() -> CameraModel:
    return CameraModel(k=K, width=640, height=480)


def test_the_checkerboard_lands_on_the_wall(tmp_path: Path, camera: CameraModel) -> None:
    _checkerboard(tmp_path / "city" / "tex" / "checker.png")
    scene, t = _scene(tmp_path, "tex/checker.png")
    (batch,) = scene.batches
    assert batch.st is not None and batch.texture_path == str(tmp_path / "city/tex/checker.png")
    centre = t[:3, :3].T @ (np.array([0, 0, 6.0]) - t[:3, 3])
    quadrant_centres = {
        "top_left": centre + np.array((-1, 0, 1), float),
        "top_right": centre + np.array((1, 0, 1), float),
        "bottom_left": centre + np.array((-1, 0, -1), float),
        "bottom_right": centre + np.array((1, 0, -1), float),
    }
    with OverlayRenderer(camera) as textured, OverlayRenderer(camera, draw_textures=False) as plain:
        textured.set_scene(scene)
        plain.set_scene(scene)
        frame = textured.render(t, FLAT)
        untextured = plain.render(t, FLAT)
        assert textured.textures is not None and not textured.textures.missing
    for name, point in quadrant_centres.items():
        pixel = _pixel(camera, t, point)
        assert np.abs(frame.colour_rgba[pixel][:3].astype(int) - QUADRANTS[name]).max() <= 3, name
    wall_rgb = np.round(255 * np.array(DEFAULT_RGBA["WallSurface"][:3]))
    pixel = _pixel(camera, t, quadrant_centres["top_left"])
    assert np.abs(untextured.colour_rgba[pixel][:3] - wall_rgb).max() <= 2
    # The texture changes the colour only: the ids and the depth are those of the plain render.
    np.testing.assert_array_equal(frame.ids, untextured.ids)
    np.testing.assert_array_equal(frame.depth_m, untextured.depth_m)


def test_a_missing_image_falls_back_to_the_colour_and_is_named_once(
    tmp_path: Path, camera: CameraModel, caplog: pytest.LogCaptureFixture
) -> None:
    scene, t = _scene(tmp_path, "nowhere.png")
    with OverlayRenderer(camera) as overlay:
        overlay.set_scene(scene)
        overlay.set_scene(scene)
        frame = overlay.render(t, FLAT)
        assert overlay.textures is not None
        assert overlay.textures.missing == {str(tmp_path / "city" / "nowhere.png")}
    assert sum("nowhere.png" in r.getMessage() for r in caplog.records) == 1
    wall_rgb = np.round(255 * np.array(DEFAULT_RGBA["WallSurface"][:3]))
    assert np.abs(frame.colour_rgba[240, 318][:3] - wall_rgb).max() <= 2
