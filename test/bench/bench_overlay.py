"""Overlay frames/s at 640×480 and 1280×720 for 50k-triangle street scenes.

Each frame renders colour, object ids and depth, reads all three back and composites the overlay
on a camera frame. Two scenes: a street canyon (two rows of buildings with tessellated facades,
what a city selection looks like: the front facades hide the rest) and scattered boxes (the worst
case: many surfaces behind each other, depth complexity ~16 at 720p). Rows: ``render`` (colour,
ids and the depth buffer read back), ``render + depth_m`` (the depth buffer also turned into
metres, as the edges and x-ray styles and picking use it), then each style end to end. Prints a
table (speed and memory) and the camera frame → augmented frame latency of the render node's path;
asserts nothing about time. Timing on a shared machine is noisy: ``best ms`` is the least loaded
frame, the mean and p95 include the load (printed).
Run: ``.venv/bin/pytest test/bench/bench_overlay.py -s -o addopts=""``
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np
import psutil
import pytest

from cityar_render.overlay import (
    XRAY_OCCLUDER_CLASSES,
    OverlayRenderer,
    OverlayStyle,
    composite_edges,
    composite_shaded,
    composite_xray,
)
from cityar_render.renderer import Frame, Lighting, depth_from_window
from cityar_ros.camera_model import CameraModel
from cityar_store.scene import MeshBatch, Scene
from cityar_testing.overlay_scenes import scene_of_batches

N_TRIANGLES = 50_000
N_MATERIALS = 12
FRAMES = 15
WARMUP = 3


def _canyon_scene(seed: int = 7) -> Scene:
    """Two rows of buildings along a 16 m wide street running north; each building's six faces
    are objects (walls, roof, ground) tessellated into n×n quads to reach ~50k triangles."""
    rng = np.random.default_rng(seed)
    n_per_side, n = 32, 8
    grid = np.linspace(0.0, 1.0, n + 1)
    u, v = np.meshgrid(grid[:-1], grid[:-1])
    du = 1.0 / n
    quads = np.stack(
        [
            np.c_[u.ravel(), v.ravel()],
            np.c_[u.ravel() + du, v.ravel()],
            np.c_[u.ravel() + du, v.ravel() + du],
            np.c_[u.ravel(), v.ravel() + du],
        ],
        1,
    )
    unit_tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])  # (2n², 3, 2)
    # Each face of the unit cube as origin + u·a + v·b.
    faces = [
        ((0, 0, 0), (1, 0, 0), (0, 0, 1), "WallSurface"),
        ((0, 1, 0), (1, 0, 0), (0, 0, 1), "WallSurface"),
        ((0, 0, 0), (0, 1, 0), (0, 0, 1), "WallSurface"),
        ((1, 0, 0), (0, 1, 0), (0, 0, 1), "WallSurface"),
        ((0, 0, 1), (1, 0, 0), (0, 1, 0), "RoofSurface"),
        ((0, 0, 0), (1, 0, 0), (0, 1, 0), "GroundSurface"),
    ]
    face_tris = np.stack(
        [np.asarray(o) + unit_tris[..., :1] * a + unit_tris[..., 1:] * b for o, a, b, _ in faces]
    )  # (6, 2n², 3, 3)
    positions, index, material, ids, classes = [], [], [], [], []
    for side in (-1.0, 1.0):
        y = 0.0
        for _ in range(n_per_side):
            width, depth, height = rng.uniform(8, 15), rng.uniform(10, 15), rng.uniform(8, 25)
            x0 = 8.0 if side > 0 else -8.0 - depth
            m = int(rng.integers(0, N_MATERIALS))
            for f, (_, _, _, cls) in enumerate(faces):
                tris = face_tris[f] * [depth, width, height] + [x0, y, 0.0]
                positions.append(tris)
                index.append(np.full(len(tris), len(ids)))
                material.append(np.full(len(tris), m))
                ids.append(f"bldg_{len(ids) // 6}_{cls}_{f}")
                classes.append(cls)
            y += width
    tris = np.concatenate(positions).astype(np.float32)
    index, material = np.concatenate(index), np.concatenate(material)
    meshes = [
        MeshBatch(
            material_id=f"mat_{m}",
            diffuse_rgba=(*rng.uniform(0.2, 1.0, 3), 1.0),
            vertices_map_m=tris[material == m].reshape(-1, 3),
            triangle_object_index=index[material == m].astype(np.uint32),
        )
        for m in range(N_MATERIALS)
    ]
    # Each face one polygon.
    return scene_of_batches(ids, classes, meshes, polygon_count=len(ids))


def _scattered_scene(seed: int = 7) -> Scene:
    """Boxes (12 triangles each, one object per box) scattered along a street running north."""
    rng = np.random.default_rng(seed)
    n_boxes = N_TRIANGLES // 12
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) / 2
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tri_index = np.array([[a, b, c] for a, b, c, _ in faces] + [[a, c, d] for a, _, c, d in faces])
    side = rng.choice([-1.0, 1.0], n_boxes)
    centres = np.c_[
        side * rng.uniform(8.0, 30.0, n_boxes),
        rng.uniform(0.0, 250.0, n_boxes),
        rng.uniform(0.0, 20.0, n_boxes),
    ]
    sizes = rng.uniform(0.5, 6.0, (n_boxes, 3))
    boxes = corners[None] * sizes[:, None] + centres[:, None]
    tris = boxes[:, tri_index].astype(np.float32)  # (n_boxes, 12, 3, 3)
    material = rng.integers(0, N_MATERIALS, n_boxes)
    meshes = []
    for m in range(N_MATERIALS):
        chosen = np.flatnonzero(material == m)
        meshes.append(
            MeshBatch(
                material_id=f"mat_{m}",
                diffuse_rgba=(*rng.uniform(0.2, 1.0, 3), 1.0),
                vertices_map_m=tris[chosen].reshape(-1, 3),
                triangle_object_index=np.repeat(chosen, 12).astype(np.uint32),
            )
        )
    classes = ["WallSurface" if i % 3 else "BuildingInstallation" for i in range(n_boxes)]
    ids = [f"box_{i}" for i in range(n_boxes)]
    return scene_of_batches(ids, classes, meshes, polygon_count=6 * n_boxes)


def _camera(width: int, height: int) -> CameraModel:
    f = 0.9 * width
    k = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return CameraModel(k=k, width=width, height=height)


def _pose(step: int) -> np.ndarray:
    r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    yaw = 0.15 * np.sin(step / 7.0)
    ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    r = ry @ r
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = -r @ np.array([0.0, -20.0 + 0.5 * step, 1.6])
    return t


def _timed(step, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU seconds (all threads: llvmpipe renders on several) of each call."""
    for i in range(WARMUP):
        step(i)
    wall, cpu = [], []
    for i in range(WARMUP, WARMUP + frames):
        w0, c0 = time.perf_counter(), time.process_time()
        step(i)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return np.asarray(wall), np.asarray(cpu)


@pytest.mark.timeout(1200)
def test_bench_overlay() -> None:
    process = psutil.Process()
    light = Lighting(to_light_map=(0.3, -0.5, 0.8))
    rows = []
    gl = ""
    scenes = {"canyon": _canyon_scene(), "scattered": _scattered_scene()}
    for (scene_name, scene), (width, height) in itertools.product(
        scenes.items(), ((640, 480), (1280, 720))
    ):
        camera_rgb = np.random.default_rng(1).integers(0, 255, (height, width, 3), np.uint8)
        rss_before = process.memory_info().rss
        with OverlayRenderer(_camera(width, height)) as overlay:
            overlay.set_scene(scene)
            gl, draws = gl or overlay.gl_renderer, overlay.draw_calls
            covered = np.mean([np.mean(overlay.render(_pose(i), light).ids > 0) for i in range(5)])
            wall, cpu = _timed(lambda i: overlay.render(_pose(i), light), FRAMES)
            size = f"{scene_name} {width}x{height}"
            rows.append((size, "render", wall, cpu, covered))
            wall, cpu = _timed(lambda i: overlay.render(_pose(i), light).depth_m, FRAMES)
            rows.append((size, "render + depth_m", wall, cpu, covered))
            for style in OverlayStyle:
                wall, cpu = _timed(
                    lambda i, s=style, c=camera_rgb: overlay.overlay(c, _pose(i), s, light), FRAMES
                )
                rows.append((size, f"overlay {style.value}", wall, cpu, covered))
            rss = process.memory_info().rss
        rows[-1] = (*rows[-1], (rss - rss_before) / 2**20, rss / 2**20)
    print(
        f"\noverlay bench: {', '.join(f'{k} {v.triangle_count}' for k, v in scenes.items())} "
        f"triangles, {draws} draw calls (one per "
        f"material), colour + id + depth read back, GL: {gl}, {psutil.cpu_count()} CPUs, "
        f"{FRAMES} frames each, load average {psutil.getloadavg()[0]:.1f}"
    )
    print(
        f"{'scene, size':>20} {'pipeline':>16} {'fps':>6} {'mean ms':>8} {'median':>7} "
        f"{'p95 ms':>7} {'best ms':>7} {'CPU ms':>7} {'covered':>7} {'RSS MiB':>8}"
    )
    for row in rows:
        size, name, wall, cpu, cov = row[:5]
        memory = f"{row[6]:8.0f}" if len(row) > 5 else ""
        print(
            f"{size:>20} {name:>16} {1.0 / wall.mean():>6.1f} {1e3 * wall.mean():>8.1f} "
            f"{1e3 * np.median(wall):>7.1f} {1e3 * np.percentile(wall, 95):>7.1f} "
            f"{1e3 * wall.min():>7.1f} "
            f"{1e3 * cpu.mean():>7.1f} {cov:>7.0%} {memory}"
        )


@pytest.mark.timeout(1200)
def test_bench_overlay_stages() -> None:
    """Where a 1280×720 overlay frame's time goes, per scene (median ms over the same poses):
    the rendering with its read-back (the read waits for llvmpipe's rasterizer, so this is
    vertex work, rasterisation and the copies together), the depth buffer turned into metres,
    the x-ray's second rendering (the non-hull objects), and each style's compositing alone."""
    light = Lighting(to_light_map=(0.3, -0.5, 0.8))
    width, height = 1280, 720
    camera_rgb = np.random.default_rng(1).integers(0, 255, (height, width, 3), np.uint8)
    print(f"\noverlay stages at {width}x{height}, median ms over {FRAMES} frames")
    print(
        f"{'scene':>9} {'render+read':>11} {'depth_m':>7} {'inner render':>12} "
        f"{'shaded':>6} {'edges':>6} {'xray':>6} {'load':>5}"
    )
    for scene_name, scene in (("canyon", _canyon_scene()), ("scattered", _scattered_scene())):
        ms = _stage_ms(scene, camera_rgb, light)
        print(
            f"{scene_name:>9} {ms['render']:>11.1f} {ms['depth']:>7.1f} {ms['inner']:>12.1f} "
            f"{ms['shaded']:>6.1f} {ms['edges']:>6.1f} {ms['xray']:>6.1f} "
            f"{psutil.getloadavg()[0]:>5.1f}"
        )


def _stage_ms(scene: Scene, camera_rgb: np.ndarray, light: Lighting) -> dict[str, float]:
    """Median ms of each stage of :func:`test_bench_overlay_stages` for one scene."""
    height, width = camera_rgb.shape[:2]
    hull = np.array([c in XRAY_OCCLUDER_CLASSES for c in scene.object_classes], bool)
    with (
        OverlayRenderer(_camera(width, height)) as overlay,
        OverlayRenderer(_camera(width, height)) as inner_overlay,
    ):
        overlay.set_scene(scene)
        has_inner = not hull.all()
        if has_inner:
            inner_overlay.set_scene(_keep_objects(scene, ~hull))
        frames = [overlay.render(_pose(i), light) for i in range(FRAMES)]
        inners = [
            inner_overlay.render(_pose(i), light) if has_inner else None for i in range(FRAMES)
        ]
        times = {
            "render": _timed(lambda i: overlay.render(_pose(i), light), FRAMES)[0],
            "depth": _timed(lambda i: depth_from_window_of(frames[i % FRAMES]), FRAMES)[0],
            "inner": _timed(lambda i: inner_overlay.render(_pose(i), light), FRAMES)[0]
            if has_inner
            else np.zeros(1),
        }
        # Frame.depth_m is cached: computed here, so the compositing below is timed alone.
        for frame in frames + [f for f in inners if f is not None]:
            assert frame.depth_m.shape == (height, width)
        p = overlay.params
        times["shaded"] = _timed(
            lambda i: composite_shaded(camera_rgb, frames[i % FRAMES], p), FRAMES
        )[0]
        times["edges"] = _timed(
            lambda i: composite_edges(camera_rgb, frames[i % FRAMES], p), FRAMES
        )[0]
        times["xray"] = _timed(
            lambda i: composite_xray(camera_rgb, frames[i % FRAMES], inners[i % FRAMES], hull, p),
            FRAMES,
        )[0]
    return {k: 1e3 * float(np.median(v)) for k, v in times.items()}


def depth_from_window_of(frame: Frame) -> np.ndarray:
    """The frame's depth in metres computed afresh (``Frame.depth_m`` caches it)."""
    return depth_from_window(frame.window_depth, frame.ids, frame.near_m, frame.far_m)


def _keep_objects(scene: Scene, keep_object: np.ndarray) -> Scene:
    """``scene`` with only the triangles of the kept objects (what x-ray renders a second time)."""
    meshes = []
    for mesh in scene.batches:
        kept = keep_object[np.asarray(mesh.triangle_object_index, np.int64)]
        meshes.append(
            dataclasses.replace(
                mesh,
                vertices_map_m=np.asarray(mesh.vertices_map_m)
                .reshape(-1, 3, 3)[kept]
                .reshape(-1, 3),
                triangle_object_index=np.asarray(mesh.triangle_object_index)[kept],
                st=None
                if mesh.st is None
                else np.asarray(mesh.st).reshape(-1, 3, 2)[kept].reshape(-1, 2),
            )
        )
    return dataclasses.replace(scene, batches=meshes)


@pytest.mark.timeout(1200)
def test_bench_frame_latency(tmp_path) -> None:
    """Camera frame (JPEG) → augmented frame logged to an .rrd, as the render node does it
    (decode, render with the phone's distortion, composite, log both frames), p50/p95."""
    import cv2

    from cityar_render.render_node import OverlaySession
    from cityar_render.rerun_logger import RerunLogger
    from cityar_ros.image_messages import image_from_compressed
    from cityar_sim.phone_camera import nexus5_camera

    scene = dataclasses.replace(_canyon_scene(), selected_at_map_m=np.array([0.0, -20.0, 1.6]))
    rows = []
    for (width, height), style in itertools.product(((640, 480), (1280, 960)), OverlayStyle):
        camera = nexus5_camera(width, height)
        session = OverlaySession(RerunLogger(rrd_path=tmp_path / f"{width}_{style}.rrd"), style)
        session.set_camera(camera)
        session.set_scene(scene)
        rgb = np.random.default_rng(3).integers(0, 255, (height, width, 3), np.uint8)
        ok, jpeg = cv2.imencode(".jpg", rgb)
        assert ok
        msg = type("CompressedImage", (), {"format": "jpeg", "data": jpeg.tobytes()})
        latencies = []
        try:
            for i in range(WARMUP + FRAMES):
                stamp = i * 33_333_333
                session.add_pose(stamp, np.linalg.inv(_pose(i)))
                received = time.monotonic_ns()
                image = image_from_compressed(msg, "rgb")
                out = session.augment(stamp, image, msg.data, received)
                assert out is not None
                if i >= WARMUP:
                    latencies.append((time.monotonic_ns() - received) / 1e6)
        finally:
            session.close()
        rows.append((f"{width}x{height}", style.value, np.percentile(latencies, [50, 95])))
    print(
        f"\nframe latency (JPEG in → augmented frame in the .rrd), Nexus 5 camera with "
        f"distortion, canyon scene {scene.triangle_count} triangles, load average "
        f"{psutil.getloadavg()[0]:.1f}"
    )
    print(f"{'size':>9} {'style':>6} {'p50 ms':>7} {'p95 ms':>7}")
    for size, style, (p50, p95) in rows:
        print(f"{size:>9} {style:>6} {p50:>7.1f} {p95:>7.1f}")
