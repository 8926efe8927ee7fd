"""Renderer core: exact projection, ids, depth, and distortion against cv2.projectPoints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_closed_surfaces import box

from cityar_render.errors import RenderError
from cityar_render.renderer import Batch, Lighting, Renderer, welded
from cityar_ros.camera_model import CameraModel
from cityar_testing.render_truth_check import misclassified_far_from_edge

# Thesis Table 5.1 (Nexus 5, C1) scaled from 3264x2448 to 640x480.
_SCALE = 640 / 3264
K = np.array(
    [
        [2841.648444 * _SCALE, 0.0, 1648.266667 * _SCALE],
        [0.0, 2841.648444 * _SCALE, 1233.133333 * _SCALE],
        [0.0, 0.0, 1.0],
    ]
)
DIST = np.array([0.06926731, -0.07528287, -0.00030605, 0.00041346, 0.0])


def quad(corners: np.ndarray) -> np.ndarray:
    """Two triangles of the quad a-b-c-d."""
    a, b, c, d = corners
    return np.array([a, b, c, a, c, d], dtype=np.float64)


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """t_cam_from_map of a camera_optical frame at eye looking at target."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = -r @ eye
    return t


DOOR_MAP = np.array([[-0.5, 5.0, 2.1], [0.5, 5.0, 2.1], [0.5, 5.0, 0.0], [-0.5, 5.0, 0.0]])


def door_scene(renderer: Renderer):
    wall = quad(np.array([[-6, 5.01, 4], [6, 5.01, 4], [6, 5.01, -2], [-6, 5.01, -2.0]]))
    return renderer.upload(
        [
            Batch(wall, object_ids=[7, 7], colour_rgba=(0.8, 0.8, 0.8, 1.0), name="wall"),
            Batch(quad(DOOR_MAP), object_ids=[3, 3], colour_rgba=(0.5, 0.3, 0.1, 1.0)),
        ]
    )


def transform(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


def test_undistorted_silhouette_matches_project_points():
    camera = CameraModel(k=K, width=640, height=480)
    with Renderer(camera) as renderer:
        scene = door_scene(renderer)
        t = look_at(np.array([1.3, 0.5, 1.5]), np.array([0.0, 5.0, 1.0]))
        frame = renderer.render(scene, t, Lighting())
    door_px = camera.project(transform(t, DOOR_MAP)).astype(np.float32)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    inside = np.zeros((480, 640), bool)
    # Pixel centres strictly inside the projected quad (pointPolygonTest > 0).
    poly = door_px.reshape(-1, 1, 2)
    dist = np.array(
        [
            cv2.pointPolygonTest(poly, (float(a), float(b)), True)
            for a, b in zip(u.ravel(), v.ravel(), strict=True)
        ]
    ).reshape(480, 640)
    inside = dist > 0
    mismatched = (frame.ids == 4) != inside
    # Pixels exactly on an edge may go either way; no other pixel may differ.
    assert np.all(np.abs(dist[mismatched]) < 1e-3), np.abs(dist[mismatched]).max()
    assert inside.sum() > 5000


@pytest.mark.parametrize(
    ("target", "supersample"),
    [
        ((1.0, 5.0, 0.45), None),
        ((-1.0, 5.0, 0.45), None),
        ((1.0, 5.0, 1.6), None),
        ((-1.0, 5.0, 1.6), 3.0),
    ],
)
def test_distorted_corners_within_half_pixel(target, supersample):
    camera = CameraModel(k=K, width=640, height=480, dist=DIST)
    # The door in each image quadrant in turn, where the distortion moves corners by 1-3 px.
    t = look_at(np.array([0.0, 0.0, 1.0]), np.array(target))
    with Renderer(camera, supersample=supersample) as renderer:
        frame = renderer.render(door_scene(renderer), t)
    truth = camera.project(transform(t, DOOR_MAP))
    far, area = misclassified_far_from_edge(frame.ids == 4, camera, t, DOOR_MAP)
    assert area > 5000 and far == 0, far
    assert np.all((truth > 0) & (truth < [639, 479]))
    # The distortion is large enough here that ignoring it would fail the check.
    pinhole = CameraModel(k=K, width=640, height=480).project(transform(t, DOOR_MAP))
    assert np.linalg.norm(pinhole - truth, axis=1).max() > 1.0


def test_ids_depth_and_lighting():
    camera = CameraModel(k=K, width=320, height=240)
    k_small = K.copy()
    k_small[:2] *= 0.5
    camera = CameraModel(k=k_small, width=320, height=240)
    with Renderer(camera) as renderer:
        scene = door_scene(renderer)
        t = look_at(np.array([0.0, 0.0, 1.0]), np.array([0.0, 5.0, 1.0]))
        lit = renderer.render(scene, t, Lighting(to_light_map=(0, -1, 0), ambient=0.2, diffuse=0.8))
        dark = renderer.render(scene, t, Lighting(to_light_map=(0, 1, 0), ambient=0.2, diffuse=0.8))
        assert scene.draw_calls == 2
    ids = set(np.unique(lit.ids).tolist())
    assert ids == {4, 8}  # door 3 and wall 7, +1; the wall fills the view
    door = lit.ids == 4
    assert np.allclose(lit.depth_m[door], 5.0, atol=1e-4)
    assert np.allclose(lit.depth_m[lit.ids == 8], 5.01, atol=1e-4)
    # Light from behind the camera brightens the wall facing it; from behind the wall only ambient.
    assert lit.colour_rgba[..., 0][~door].mean() > 2.5 * dark.colour_rgba[..., 0][~door].mean()
    # Background (looking away) is id 0 and infinite depth, in a fresh renderer and after a
    # rendering of the scene, under a transparent and a coloured background.
    away = renderer_frame_away(camera, t)
    assert np.all(away.ids == 0) and np.all(np.isinf(away.depth_m))
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])
    with Renderer(camera) as renderer:
        scene = door_scene(renderer)
        for background in ((0.0, 0.0, 0.0, 0.0), (0.2, 0.4, 0.6, 1.0)):
            assert np.any(renderer.render(scene, t, background_rgba=background).ids > 0)
            away = renderer.render(scene, flip @ t, background_rgba=background)
            assert np.all(away.ids == 0) and np.all(np.isinf(away.depth_m))
            assert np.all(away.colour_rgba == np.round(255 * np.array(background)))


def renderer_frame_away(camera, t):
    flip = np.diag([-1.0, 1.0, -1.0, 1.0])
    with Renderer(camera) as renderer:
        return renderer.render(door_scene(renderer), flip @ t)


def test_textured_batch_and_bad_input():
    tex = np.zeros((8, 8, 3), np.uint8)
    tex[:, :4] = 255
    camera = CameraModel(
        k=np.array([[100.0, 0, 63.5], [0, 100, 63.5], [0, 0, 1]]), width=128, height=128
    )
    pos = quad(np.array([[-1, -1, 5.0], [1, -1, 5], [1, 1, 5], [-1, 1, 5]]))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], float)
    with Renderer(camera) as renderer:
        scene = renderer.upload([Batch(pos, [0, 0], uv=uv, texture_rgb=tex)])
        frame = renderer.render(scene, np.eye(4), Lighting(ambient=1.0, diffuse=0.0))
        with pytest.raises(RenderError):
            renderer.render(scene, np.eye(3))
    row = frame.colour_rgba[64, :, 0].astype(int)
    assert row[50] > 200 and row[78] < 50
    with pytest.raises(RenderError):
        Batch(pos[:4], [0])
    with pytest.raises(RenderError):
        Batch(pos, [0, 0], uv=uv)


def test_renderers_side_by_side_do_not_mix():
    """Each Renderer has its own GL context; interleaved use must give what each gives alone."""
    tex_a = np.zeros((4, 4, 3), np.uint8)
    tex_a[:] = (255, 0, 0)
    tex_b = np.zeros((4, 4, 3), np.uint8)
    tex_b[:] = (0, 0, 255)
    camera = CameraModel(
        k=np.array([[100.0, 0, 63.5], [0, 100, 63.5], [0, 0, 1]]), width=128, height=128
    )
    pos = quad(np.array([[-1, -1, 5.0], [1, -1, 5], [1, 1, 5], [-1, 1, 5]]))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], float)
    light = Lighting(ambient=1.0, diffuse=0.0)
    with Renderer(camera) as a:
        scene_a = a.upload([Batch(pos, [0, 0], uv=uv, texture_rgb=tex_a)])
        alone = a.render(scene_a, np.eye(4), light)
        with Renderer(camera) as b:
            scene_b = b.upload([Batch(pos, [5, 5], uv=uv, texture_rgb=tex_b)])
            mixed_a = a.render(scene_a, np.eye(4), light)
            mixed_b = b.render(scene_b, np.eye(4), light)
            with pytest.raises(RenderError):
                a.render(scene_b, np.eye(4))
        after = a.render(scene_a, np.eye(4), light)
    assert np.array_equal(alone.colour_rgba, mixed_a.colour_rgba)
    assert np.array_equal(alone.colour_rgba, after.colour_rgba)
    assert tuple(mixed_a.colour_rgba[64, 64, :3]) == (255, 0, 0)
    assert tuple(mixed_b.colour_rgba[64, 64, :3]) == (0, 0, 255)
    assert mixed_b.ids[64, 64] == 6 and mixed_a.ids[64, 64] == 1


def test_depth_resolution_of_the_depth_buffer():
    """depth_m comes from the 24-bit depth buffer: within two of its steps, z²·(1/n − 1/f)·2⁻²⁴,
    of the true z along a floor receding from 1 m to 300 m."""
    camera = CameraModel(k=K, width=640, height=480)
    floor = quad(np.array([[-300, 1.5, 1.0], [300, 1.5, 1.0], [300, 1.5, 300], [-300, 1.5, 300]]))
    with Renderer(camera) as renderer:
        frame = renderer.render(renderer.upload([Batch(floor, [0, 0])]), np.eye(4))
    rows = np.arange(480)[:, None]
    fy, cy = K[1, 1], K[1, 2]
    with np.errstate(divide="ignore"):
        truth = np.broadcast_to(1.5 * fy / (rows - cy), (480, 640))  # the ray's z at y = 1.5
    floor_px = (frame.ids == 1) & (truth < 290.0)
    assert floor_px.sum() > 50_000 and truth[floor_px].max() > 100.0
    step = truth**2 * (1.0 / camera.near_m - 1.0 / camera.far_m) * 2.0**-24
    error = np.abs(frame.depth_m - truth)
    assert np.all(error[floor_px] <= 2.0 * step[floor_px] + 1e-6 * truth[floor_px])


def test_welded_shares_equal_vertices_in_order_of_first_use():
    rng = np.random.default_rng(3)
    records = np.zeros(600, dtype=[("p", "f4", 3), ("id", "i4")])
    records["p"] = rng.integers(0, 4, (600, 3))
    records["id"] = rng.integers(0, 2, 600)
    vertices, index = welded(records)
    assert index.dtype == np.uint32 and np.array_equal(vertices[index], records)
    assert len(np.unique(vertices)) == len(vertices) < len(records)
    # First use order: each new vertex index appears after all the smaller ones.
    assert index[0] == 0 and np.all(np.diff(np.maximum.accumulate(index)) <= 1)


def test_culling_closed_surfaces_keeps_the_picture():
    """Boxes wound at random (closed) and an open wall, rendered with and without back-face
    culling from outside, from inside a box and just outside one (the near plane in it): the
    same ids, the depth buffer within two of its 24-bit steps (the renderer's accuracy)."""
    rng = np.random.default_rng(8)
    batches = []
    for i in range(12):
        lo = rng.uniform([-6, 4, -1], [6, 12, 2])
        tri = box(lo, rng.uniform(0.5, 2.5, 3), rng)
        batches.append(Batch(tri.reshape(-1, 3), [i] * 12, colour_rgba=(0.8, 0.3, 0.2, 1.0)))
    wall = quad(np.array([[-8, 14, 4], [8, 14, 4], [8, 14, -2], [-8, 14, -2.0]]))
    batches.append(Batch(wall, [20, 20]))
    inside = batches[3].positions_map_m.reshape(-1, 3).mean(axis=0)
    face_y = batches[5].positions_map_m[:, 1].min()
    eyes = [(0.0, -2.0, 0.5), (4.0, 0.0, 3.0), tuple(inside), (-3.0, 16.0, 1.0)]
    targets = [
        (0.0, 8.0, 0.5),
        (-2.0, 10.0, 0.0),
        tuple(inside + np.array([0.0, 3.0, 0.0])),
        (0, 8, 0),
    ]
    x5, z5 = batches[5].positions_map_m[:, [0, 2]].mean(axis=0)
    eyes.append((x5, face_y - 0.03, z5))  # 3 cm before a face: the near plane (5 cm) cuts it
    targets.append((x5, face_y + 5.0, z5))
    camera = CameraModel(k=K, width=320, height=240)
    with Renderer(camera) as renderer:
        culled, plain = renderer.upload(batches), renderer.upload(batches, cull_closed=False)
        assert culled.draw_calls == plain.draw_calls == len(batches)
        for eye, target in zip(eyes, targets, strict=True):
            t = look_at(np.array(eye), np.array(target))
            a, b = renderer.render(culled, t), renderer.render(plain, t)
            assert np.any(b.ids > 0)
            assert np.array_equal(a.ids, b.ids), (eye, int((a.ids != b.ids).sum()))
            # A triangle turned round interpolates its depth from its corners in another order.
            step = np.abs(a.window_depth.astype(np.int64) - b.window_depth) / 2**8
            assert step.max() <= 2.0
