"""Overlay frames/s at 640×480 and 1280×720 for a 50k-triangle street scene.

Each frame renders colour, object ids and depth, reads them back and composites the overlay on a
camera frame. Prints a table (speed and memory); asserts nothing about time.
Run: ``.venv/bin/pytest test/bench/bench_overlay.py -s -o addopts=""``
"""

from __future__ import annotations

import time

import numpy as np
import psutil
import pytest

from cityar_render.overlay import CityScene, OverlayRenderer, OverlayStyle, SceneMesh
from cityar_render.renderer import CameraModel, Lighting

N_TRIANGLES = 50_000
N_MATERIALS = 12
FRAMES = 20
WARMUP = 3


def _street_scene(seed: int = 7) -> CityScene:
    """Boxes (12 triangles each, one object per box) lining a street that runs north."""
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
            SceneMesh(
                material_id=f"mat_{m}",
                diffuse_rgba=(*rng.uniform(0.2, 1.0, 3), 1.0),
                vertices_map_m=tris[chosen].reshape(-1, 3),
                triangle_object_index=np.repeat(chosen, 12).astype(np.uint32),
            )
        )
    classes = ["WallSurface" if i % 3 else "BuildingInstallation" for i in range(n_boxes)]
    return CityScene([f"box_{i}" for i in range(n_boxes)], classes, meshes)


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
    scene = _street_scene()
    assert scene.triangle_count == N_TRIANGLES - N_TRIANGLES % 12
    process = psutil.Process()
    light = Lighting(to_light_map=(0.3, -0.5, 0.8))
    rows = []
    for width, height in ((640, 480), (1280, 720)):
        camera_rgb = np.random.default_rng(1).integers(0, 255, (height, width, 3), np.uint8)
        rss_before = process.memory_info().rss
        with OverlayRenderer(_camera(width, height)) as overlay:
            overlay.set_scene(scene)
            gl, draws = overlay.gl_renderer, overlay.draw_calls
            covered = np.mean([np.mean(overlay.render(_pose(i), light).ids > 0) for i in range(5)])
            wall, cpu = _timed(lambda i: overlay.render(_pose(i), light), FRAMES)
            rows.append((f"{width}x{height}", "render only", wall, cpu, covered))
            for style in OverlayStyle:
                wall, cpu = _timed(
                    lambda i, s=style, c=camera_rgb: overlay.overlay(c, _pose(i), s, light), FRAMES
                )
                rows.append((f"{width}x{height}", f"overlay {style.value}", wall, cpu, covered))
            rss = process.memory_info().rss
        rows[-1] = (*rows[-1], (rss - rss_before) / 2**20, rss / 2**20)
    print(
        f"\noverlay bench: {scene.triangle_count} triangles, {draws} draw calls (one per "
        f"material), colour + id + depth read back, GL: {gl}, {psutil.cpu_count()} CPUs, "
        f"{FRAMES} frames each, load average {psutil.getloadavg()[0]:.1f}"
    )
    print(
        f"{'size':>9} {'pipeline':>15} {'fps':>6} {'mean ms':>8} {'p95 ms':>7} "
        f"{'CPU ms':>7} {'covered':>7} {'RSS MiB':>8}"
    )
    for row in rows:
        size, name, wall, cpu, cov = row[:5]
        memory = f"{row[6]:8.0f}" if len(row) > 5 else ""
        print(
            f"{size:>9} {name:>15} {1.0 / wall.mean():>6.1f} {1e3 * wall.mean():>8.1f} "
            f"{1e3 * np.percentile(wall, 95):>7.1f} {1e3 * cpu.mean():>7.1f} {cov:>7.0%} {memory}"
        )
