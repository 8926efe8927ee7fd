"""Simulator benchmark: frames simulated per second on the shared LOD4 model.

Stages: the renderer alone (colour + ids + depth read back, with and without the distortion
warp), one full camera frame (render, truth doors, blur, vignetting, noise, JPEG), and a whole
door-approach bag (IMU, magnetometer, truth, bag writing included). Prints a table of speed and
memory; asserts nothing about time.

Run: ``.venv/bin/pytest test/bench/bench_simulate.py -s -o addopts=""``.
"""

from __future__ import annotations

import itertools
import resource
import shutil
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from cityar_render.renderer import Lighting, Renderer
from cityar_sim import sim_trajectories as traj
from cityar_sim.camera_effects import GOOD_LIGHT
from cityar_sim.phone_camera import nexus5_camera
from cityar_sim.scene_dressing import dress_world
from cityar_sim.sim_world import load_sim_world
from cityar_sim.simulate import PhoneCamera, SimulationRequest, simulate_bag, visible_doors

FRAMES = 20


def _rss_mb() -> float:
    return psutil.Process().memory_info().rss / 2**20


@pytest.mark.timeout(1800)
def test_bench_simulate(sample_citygml: Path, tmp_path: Path) -> None:
    from cityar_import.importer import import_files

    db = tmp_path / "lod4.sqlite"
    import_files([sample_citygml / "lod4_building_v2.gml"], db, progress=False)
    world = load_sim_world(db)
    view = traj.door_views(world)[0]
    rng = np.random.default_rng(0)
    path, _ = traj.door_approach(view, rng)
    poses = path.t_map_from_cam(np.linspace(0.0, path.duration_s - 0.1, FRAMES))
    region = (view.room.min_map_m, view.room.max_map_m) if view.room else None
    dressed = dress_world(world, rng, path.position_map_m.mean(0), region)
    n_tri = sum(b.triangle_count for b in dressed.batches)
    rows = []
    for width, height in ((320, 240), (640, 480), (1280, 960)):
        for distortion in (False, True):
            camera = nexus5_camera(width, height, distortion=distortion)
            with Renderer(camera) as renderer:
                scene = renderer.upload(dressed.batches)
                renderer.render(scene, np.linalg.inv(poses[0]))
                t0 = time.perf_counter()
                for pose in poses:
                    renderer.render(scene, np.linalg.inv(pose), Lighting())
                dt = (time.perf_counter() - t0) / FRAMES
                internal = "x".join(map(str, renderer.internal_size))
            rows.append(
                (
                    f"render {width}x{height}",
                    "plumb_bob" if distortion else "none",
                    internal,
                    1.0 / dt,
                    dt * 1e3,
                    _rss_mb(),
                )
            )
        camera = nexus5_camera(width, height)
        cam = PhoneCamera(world, dressed, camera)
        try:
            cam.shoot(poses[0], poses[1], Lighting(), GOOD_LIGHT, rng, (0.1, 0.1, 0.1, 1.0))
            t0 = time.perf_counter()
            for a, b in itertools.pairwise(poses):
                _, frame, _ = cam.shoot(a, b, Lighting(), GOOD_LIGHT, rng, (0.1, 0.1, 0.1, 1.0))
                visible_doors(world, camera, a, frame)
            dt = (time.perf_counter() - t0) / (FRAMES - 1)
        finally:
            cam.release()
        rows.append(
            (
                f"camera frame {width}x{height}",
                "plumb_bob",
                "+effects+JPEG+truth",
                1.0 / dt,
                dt * 1e3,
                _rss_mb(),
            )
        )
    for width, fps in ((320, 10.0), (640, 10.0)):
        out = tmp_path / f"bag{width}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        summary = simulate_bag(
            world, SimulationRequest("door-approach", seed=1, width=width, fps=fps), out
        )
        dt = time.perf_counter() - t0
        n = summary.counts["/phone/camera/image_raw/compressed"]
        size_mb = sum(f.stat().st_size for f in out.iterdir()) / 2**20
        rows.append(
            (
                f"door-approach bag {width}x{width * 3 // 4}",
                f"{n} frames",
                f"{summary.duration_s:.1f} s, {size_mb:.1f} MB",
                n / dt,
                dt / n * 1e3,
                _rss_mb(),
            )
        )
    print(
        f"\nsimulator benchmark: LOD4 model + dressing = {n_tri} triangles, "
        f"{len(dressed.batches)} draw calls, {FRAMES} poses of a door approach"
    )
    print(
        f"{'stage':32} {'distortion':12} {'detail':24} {'frames/s':>9} {'ms/frame':>9} "
        f"{'RSS MB':>7}"
    )
    for stage, dist, detail, fps_, ms, rss in rows:
        print(f"{stage:32} {dist:12} {detail:24} {fps_:9.1f} {ms:9.1f} {rss:7.0f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MB; OpenGL renderer: llvmpipe unless a GPU driver is present")
