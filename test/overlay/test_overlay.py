"""Batching per material, and the three overlay styles on real renderings."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from cityar_render.errors import RenderError
from cityar_render.overlay import (
    OverlayParams,
    OverlayRenderer,
    OverlayStyle,
    batches_per_material,
    composite_edges,
    composite_shaded,
    composite_xray,
    edge_mask,
    parse_style,
)
from cityar_render.renderer import Lighting
from cityar_ros.camera_model import CameraModel
from cityar_testing.overlay_scenes import scene_of_boxes, t_cam_from_map_looking_north

COLOURS = {
    "m_wall": (0.9, 0.1, 0.1, 1.0),
    "m_door": (0.1, 0.9, 0.1, 1.0),
    "m_roof": (0.1, 0.1, 0.9, 1.0),
}
CAMERA_AT = (0.0, -10.0, 1.5)
FLAT = Lighting(ambient=1.0, diffuse=0.0)


def _ten_objects_three_materials():
    boxes = []
    for i in range(10):
        material = ("m_wall", "m_door", "m_roof")[i % 3]
        boxes.append((f"OBJ_{i}", "Door", material, (-4.5 + i, 4.0, 1.5), (0.8, 0.8, 0.8)))
    return boxes


def test_batching_yields_one_draw_per_material(pinhole_camera: CameraModel) -> None:
    scene = scene_of_boxes(_ten_objects_three_materials(), COLOURS, meshes_per_box=3)
    assert len(scene.batches) == 30
    batches = batches_per_material(scene)
    assert sorted(b.name for b in batches) == ["m_door", "m_roof", "m_wall"]
    assert sum(b.triangle_count for b in batches) == scene.triangle_count == 120
    with OverlayRenderer(pinhole_camera) as overlay:
        overlay.set_scene(scene)
        assert overlay.draw_calls == 3
        frame = overlay.render(t_cam_from_map_looking_north(CAMERA_AT), FLAT)
    # Batching kept the object identity: every object shows up in the id buffer.
    assert set(np.unique(frame.ids)) == set(range(11))


def test_batching_rejects_an_index_outside_the_objects() -> None:
    scene = scene_of_boxes(_ten_objects_three_materials(), COLOURS)
    scene = dataclasses.replace(scene, object_ids=scene.object_ids[:5])
    with pytest.raises(RenderError, match="outside the scene's 5 objects"):
        batches_per_material(scene)


def test_shaded_blends_with_the_material_opacity(pinhole_camera: CameraModel) -> None:
    colours = dict(COLOURS, m_wall=(1.0, 0.0, 0.0, 0.5))
    scene = scene_of_boxes([("W", "WallSurface", "m_wall", (0.0, 0.0, 1.5), (4, 1, 3))], colours)
    camera_rgb = np.full((480, 640, 3), 100, np.uint8)
    with OverlayRenderer(pinhole_camera, OverlayParams(alpha=0.8)) as overlay:
        overlay.set_scene(scene)
        out = overlay.overlay(camera_rgb, t_cam_from_map_looking_north(CAMERA_AT), "shaded", FLAT)
    centre = out.augmented_rgb[242, 318].astype(float)
    weight = 0.8 * 0.5
    np.testing.assert_allclose(centre, [100 + (255 - 100) * weight, 60, 60], atol=2)
    background = out.frame.ids == 0
    assert background.any()
    assert np.all(out.augmented_rgb[background] == 100)


def test_edges_mark_silhouette_and_creases_not_faces(pinhole_camera: CameraModel) -> None:
    # A box to the right of the camera shows its south and west faces: a crease between them.
    scene = scene_of_boxes([("B", "Building", "m_wall", (3.0, 0.0, 1.5), (2, 2, 2))], COLOURS)
    with OverlayRenderer(pinhole_camera) as overlay:
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map_looking_north(CAMERA_AT), FLAT)
    edges = edge_mask(frame.ids, frame.depth_m, OverlayParams())
    row = 242  # the horizon row crosses the west face, the crease, the south face
    cols = np.flatnonzero(frame.ids[row] > 0)
    left, right = cols.min(), cols.max()
    interior = edges[row, left + 2 : right - 1]
    # The crease: the corner (2, -1, z) projects at u = cx + f·2/9.
    crease_u = 318 + 520 * 2.0 / 9.0
    assert edges[row, left] and edges[row, right]
    crease_cols = left + 2 + np.flatnonzero(interior)
    assert 1 <= crease_cols.size <= 2
    assert np.all(np.abs(crease_cols - crease_u) <= 1.5)
    camera_rgb = np.zeros((480, 640, 3), np.uint8)
    drawn = composite_edges(camera_rgb, frame)
    assert np.all(drawn[~edges] == 0)
    assert np.all(drawn[edges][:, 0] == 255)


def test_xray_dims_occluded_parts(pinhole_camera: CameraModel) -> None:
    # A wall (hull, red) in front hides the left half of a door (green) behind it.
    boxes = [
        ("WALL", "WallSurface", "m_wall", (-1.5, 0.0, 1.5), (3.0, 0.2, 3.0)),
        ("DOOR", "Door", "m_door", (0.0, 3.0, 1.5), (2.0, 0.2, 2.0)),
    ]
    scene = scene_of_boxes(boxes, COLOURS)
    camera_rgb = np.zeros((480, 640, 3), np.uint8)
    t = t_cam_from_map_looking_north(CAMERA_AT)
    params = OverlayParams()
    with OverlayRenderer(pinhole_camera, params) as overlay:
        overlay.set_scene(scene)
        out = overlay.overlay(camera_rgb, t, OverlayStyle.XRAY, FLAT)
    ids = out.frame.ids
    # Door pixels: visible right half (id 2 in front), hidden left half (wall in front).
    door_cols_visible = np.flatnonzero(ids[242] == 2)
    assert door_cols_visible.size > 10
    u_visible = int(np.median(door_cols_visible))
    # The door's left edge is at x = -1, 13 m away; the wall covers x < 0 at 10.1 m.
    u_hidden = round(318 + 520 * (-0.5) / 13.0)
    assert ids[242, u_hidden] == 1  # the wall is in front there
    visible_green = int(out.augmented_rgb[242, u_visible, 1])
    hidden_green = int(out.augmented_rgb[242, u_hidden, 1])
    wall_only_green = int(out.augmented_rgb[150, round(318 + 520 * (-2.5) / 10.1), 1])
    assert visible_green == pytest.approx(0.9 * 255 * params.xray_visible_alpha, abs=3)
    assert hidden_green == pytest.approx(
        0.1 * 255 * params.xray_hull_alpha * (1 - params.xray_hidden_alpha)
        + 0.9 * 255 * params.xray_hidden_alpha,
        abs=3,
    )
    assert wall_only_green < 10 < hidden_green < visible_green
    # The other styles do not show the hidden door at all.
    with OverlayRenderer(pinhole_camera, params) as overlay:
        overlay.set_scene(scene)
        shaded = overlay.overlay(camera_rgb, t, OverlayStyle.SHADED, FLAT)
    assert shaded.augmented_rgb[242, u_hidden, 1] < 20


def test_compositing_checks_sizes(pinhole_camera: CameraModel) -> None:
    scene = scene_of_boxes(_ten_objects_three_materials(), COLOURS)
    with OverlayRenderer(pinhole_camera) as overlay:
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map_looking_north(CAMERA_AT))
    with pytest.raises(RenderError, match="differs from the rendering"):
        composite_shaded(np.zeros((240, 320, 3), np.uint8), frame)


def test_unknown_style_names_the_choices() -> None:
    assert parse_style("edges") is OverlayStyle.EDGES
    with pytest.raises(RenderError, match="shaded, edges, xray"):
        parse_style("glow")


def test_shaded_matches_a_per_pixel_blend_with_distortion(distorted_camera: CameraModel) -> None:
    # The distortion warp interpolates colour and alpha at silhouettes: many distinct opacities.
    colours = dict(COLOURS, m_door=(0.1, 0.9, 0.1, 0.6))
    scene = scene_of_boxes(_ten_objects_three_materials(), colours)
    camera_rgb = np.random.default_rng(5).integers(0, 255, (480, 640, 3), np.uint8)
    params = OverlayParams(alpha=0.7)
    with OverlayRenderer(distorted_camera, params) as overlay:
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map_looking_north(CAMERA_AT))
    alpha = frame.colour_rgba[..., 3:].astype(float) * params.alpha / 255.0
    assert len(np.unique(alpha)) > 10
    expected = camera_rgb + (frame.colour_rgba[..., :3] - camera_rgb.astype(float)) * alpha
    got = composite_shaded(camera_rgb, frame, params)
    assert np.abs(got - expected).max() <= 1.0


def test_no_false_creases_on_a_plane_through_the_distortion_warp(
    distorted_camera: CameraModel,
) -> None:
    # A long wall to the right of the camera and the ground: two planes, seen at grazing angles
    # where the warp's nearest-sampled depth steps most.
    boxes = [
        ("WALL", "WallSurface", "m_wall", (4.0, 20.0, 5.0), (0.5, 60.0, 10.0)),
        ("GROUND", "GroundSurface", "m_roof", (0.0, 20.0, -0.05), (30.0, 60.0, 0.1)),
    ]
    scene = scene_of_boxes(boxes, COLOURS)
    with OverlayRenderer(distorted_camera) as overlay:
        assert overlay.warped
        overlay.set_scene(scene)
        frame = overlay.render(t_cam_from_map_looking_north(CAMERA_AT))
    interior = np.zeros(frame.ids.shape, bool)
    for label in (1, 2):
        inside = cv2.erode((frame.ids == label).view(np.uint8), np.ones((9, 9), np.uint8))
        interior |= inside.astype(bool)
    assert interior.sum() > 20_000
    edges = edge_mask(frame.ids, frame.depth_m, OverlayParams(), warped=True)
    assert edges[interior].sum() == 0
    # Without the allowance the sampling staircase shows up as creases.
    assert edge_mask(frame.ids, frame.depth_m, OverlayParams())[interior].sum() > 50


def test_xray_of_a_hull_only_scene_needs_no_second_render(pinhole_camera: CameraModel) -> None:
    scene = scene_of_boxes([("W", "WallSurface", "m_wall", (0.0, 0.0, 1.5), (4, 1, 3))], COLOURS)
    camera_rgb = np.full((480, 640, 3), 50, np.uint8)
    t = t_cam_from_map_looking_north(CAMERA_AT)
    with OverlayRenderer(pinhole_camera) as overlay:
        overlay.set_scene(scene)
        out = overlay.overlay(camera_rgb, t, "xray", FLAT)
        assert overlay._inner is None
    expected = composite_xray(camera_rgb, out.frame, None, np.array([True]))
    np.testing.assert_array_equal(out.augmented_rgb, expected)
    # The hull is tinted, not hidden: its interior got the faint hull opacity only.
    centre = out.augmented_rgb[242, 318].astype(float)
    assert centre[0] == pytest.approx(
        50 + (0.9 * 255 - 50) * OverlayParams().xray_hull_alpha, abs=2
    )
