"""Overlay frame time with and without textures on a textured street, at 1280×720.

The sample is made here: two rows of box buildings along a street running north, every wall and
roof a polygon with a ParameterizedTexture (TexCoordList), one 512×512 photo-like image per
building (its own file), written as CityGML, imported, selected by the store like any model. Two
overlay renderers on one scene, one drawing the textures and one not, render the same poses
walking down the street, alternating frame by frame, so both see the same machine load. Each
frame: render (colour, ids, depth read back) and the shaded composite on a camera frame. Prints
median, p95 and worst ms; asserts nothing about time.
Run: ``.venv/bin/pytest test/bench/bench_textured_overlay.py -s -o addopts=""``
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from cityar_import.importer import import_files
from cityar_render.overlay import OverlayRenderer, OverlayStyle
from cityar_render.renderer import Lighting
from cityar_ros.camera_model import CameraModel
from cityar_store.city_store import CityStore

X, Y, Z = 280100.0, 5657100.0, 50.0
NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
N_PER_SIDE = 10
FRAMES = 40


def _faces(x0: float, y0: float, w: float, d: float, h: float) -> list[list[tuple]]:
    """The four walls (counter-clockwise from outside) and the roof of a box, model CRS."""
    a, b, c, e = (x0, y0), (x0 + w, y0), (x0 + w, y0 + d), (x0, y0 + d)
    walls = [
        [(*p, z) for p, z in ((p0, Z), (p1, Z), (p1, Z + h), (p0, Z + h))]
        for p0, p1 in ((a, b), (b, c), (c, e), (e, a))
    ]
    roof = [(*a, Z + h), (*b, Z + h), (*c, Z + h), (*e, Z + h)]
    return [*walls, roof]


def _st(face: list[tuple]) -> list[tuple[float, float]]:
    """Texture coordinates spanning the face once (s along its first edge, t along its second)."""
    p = np.asarray(face, float)
    u, v = p[1] - p[0], p[3] - p[0]
    return [(float((q - p[0]) @ u / (u @ u)), float((q - p[0]) @ v / (v @ v))) for q in p]


def _street(folder: Path, seed: int = 3) -> Path:
    rng = np.random.default_rng(seed)
    members, appearances = [], []
    for i in range(2 * N_PER_SIDE):
        side, k = divmod(i, N_PER_SIDE)
        x0 = -18.0 if side == 0 else 8.0
        w, d, h = 10.0, rng.uniform(9, 12), rng.uniform(9, 20)
        image = folder / f"facade_{i}.jpg"
        # Photo-like: blurred noise with a window grid, so mipmaps have something to filter.
        rgb = cv2.GaussianBlur(rng.integers(0, 255, (512, 512, 3), dtype=np.uint8), (0, 0), 3)
        rgb[::64, :] = rgb[:, ::64] = 40
        cv2.imwrite(str(image), rgb)
        polygons, targets = [], []
        for f, face in enumerate(_faces(X + x0, Y + 12.0 * k, w, d, h)):
            face = [*face, face[0]]
            pid = f"b{i}_f{f}"
            pos = " ".join(f"{px} {py} {pz}" for px, py, pz in face)
            corners_st = _st(face[:4])
            st = " ".join(f"{s} {t}" for s, t in [*corners_st, corners_st[0]])
            polygons.append(
                f'<gml:surfaceMember><gml:Polygon gml:id="{pid}"><gml:exterior><gml:LinearRing '
                f'gml:id="{pid}_r"><gml:posList>{pos}</gml:posList></gml:LinearRing>'
                "</gml:exterior></gml:Polygon></gml:surfaceMember>"
            )
            targets.append(
                f'<app:target uri="#{pid}"><app:TexCoordList><app:textureCoordinates '
                f'ring="#{pid}_r">{st}</app:textureCoordinates></app:TexCoordList></app:target>'
            )
        members.append(
            f'<core:cityObjectMember><bldg:Building gml:id="b{i}"><bldg:boundedBy>'
            f'<bldg:WallSurface gml:id="b{i}_w"><bldg:lod2MultiSurface><gml:MultiSurface '
            f'srsName="EPSG:25832">{"".join(polygons)}</gml:MultiSurface>'
            "</bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy></bldg:Building>"
            "</core:cityObjectMember>"
        )
        appearances.append(
            "<app:surfaceDataMember><app:ParameterizedTexture>"
            f"<app:imageURI>{image.name}</app:imageURI>{''.join(targets)}"
            "</app:ParameterizedTexture></app:surfaceDataMember>"
        )
    doc = (
        f'<?xml version="1.0"?><core:CityModel {NS}>{"".join(members)}<app:appearanceMember>'
        f"<app:Appearance><app:theme>photo</app:theme>{''.join(appearances)}</app:Appearance>"
        "</app:appearanceMember></core:CityModel>"
    )
    path = folder / "street.gml"
    path.write_text(doc)
    return path


def _pose(centre_map: np.ndarray, step: int) -> np.ndarray:
    """Walking north down the street at 1.6 m, looking north, turning ±30° left and right."""
    yaw = np.radians(30.0 * np.sin(step / 5.0))
    forward = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    right = np.array([np.cos(yaw), -np.sin(yaw), 0.0])
    r_cam_from_map = np.stack([right, [0.0, 0.0, -1.0], forward])
    eye = centre_map + np.array([0.0, 1.5 * step, 1.6])
    t = np.eye(4)
    t[:3, :3] = r_cam_from_map
    t[:3, 3] = -r_cam_from_map @ eye
    return t


def test_bench_textured_overlay(tmp_path: Path) -> None:
    db = tmp_path / "street.sqlite"
    import_files([_street(tmp_path)], db, progress=False)
    with CityStore(db) as store:
        start_map = store.to_map((X, Y - 5.0, Z))
        scene = store.select(start_map, radius_m=200, in_map_frame=True)
    textured_batches = sum(b.st is not None for b in scene.batches)
    camera = CameraModel(
        k=np.array([[1000.0, 0, 639.5], [0, 1000.0, 359.5], [0, 0, 1]]), width=1280, height=720
    )
    rgb = np.full((720, 1280, 3), 90, np.uint8)
    lighting = Lighting()
    times: dict[str, list[float]] = {"textured": [], "untextured": []}
    with (
        OverlayRenderer(camera) as textured,
        OverlayRenderer(camera, draw_textures=False) as plain,
    ):
        t0 = time.perf_counter()
        textured.set_scene(scene)
        upload_textured_ms = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        plain.set_scene(scene)
        upload_plain_ms = 1e3 * (time.perf_counter() - t0)
        for step in range(-3, FRAMES):  # three warm-up frames each
            pose = _pose(start_map, max(step, 0))
            for name, overlay in (("textured", textured), ("untextured", plain)):
                t0 = time.perf_counter()
                overlay.overlay(rgb, pose, OverlayStyle.SHADED, lighting)
                if step >= 0:
                    times[name].append(1e3 * (time.perf_counter() - t0))
        gl = textured.gl_renderer
    print(
        f"\n{scene.triangle_count} triangles, {len(scene.batches)} batches "
        f"({textured_batches} textured, 20 images 512×512), 1280×720 shaded, {gl}, "
        f"load {Path('/proc/loadavg').read_text().split()[0]}"
    )
    print(f"upload: textured {upload_textured_ms:.0f} ms, untextured {upload_plain_ms:.0f} ms")
    for name, values in times.items():
        v = np.asarray(values)
        print(
            f"{name:10s} median {np.median(v):6.1f} ms  p95 {np.percentile(v, 95):6.1f} ms  "
            f"worst {v.max():6.1f} ms  ({len(v)} frames)"
        )
