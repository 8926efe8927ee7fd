"""Door detector on synthetic, labelled photographs (door_scenes): detection, rejection of
door-free scenes, sub-pixel corners, corner order, and the `cityar detect-doors` contract."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cityar_testing.door_scenes import DOOR_KINDS, render_scene
from cityar_tracker.absolute_pose.door_detector import DoorDetector, DoorDetectorConfig
from cityar_tracker.absolute_pose.door_shape import default_camera_matrix
from cityar_tracker.absolute_pose.quad_refinement import refine_quads
from cityar_tracker.errors import TrackerError

# The edge stage alone (the learned stage off): what its own tests (world shape, floor line) do.
EDGES = DoorDetectorConfig(door_net=False)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    union = cv2.contourArea(a.astype(np.float32)) + cv2.contourArea(b.astype(np.float32)) - inter
    return float(inter / union)


@pytest.fixture(scope="module")
def door_scenes():
    rng = np.random.default_rng(20)
    scenes = []
    for i, kind in enumerate(DOOR_KINDS * 2):
        near = i < len(DOOR_KINDS)
        scenes.append(
            render_scene(
                rng,
                kind=kind,
                distance_m=rng.uniform(3, 4) if near else rng.uniform(6, 9),
                angle_deg=rng.uniform(-10, 10)
                if i % 2
                else rng.uniform(30, 60) * rng.choice([-1, 1]),
                dark=i % 5 == 4,
            )
        )
    return scenes


@pytest.fixture(scope="module")
def detections(door_scenes):
    detector = DoorDetector()
    return [detector.detect(s.image) for s in door_scenes]


def test_finds_doors_of_every_kind(door_scenes, detections):
    found = [
        any(_iou(d.corners_px, s.corners_px) > 0.75 for d in r.doors)
        for s, r in zip(door_scenes, detections, strict=True)
    ]
    assert sum(found) >= 0.8 * len(found), [
        s.kind for s, f in zip(door_scenes, found, strict=True) if not f
    ]


def test_corners_are_sub_pixel_and_ordered(door_scenes, detections):
    errors = []
    for s, r in zip(door_scenes, detections, strict=True):
        for d in r.doors:
            if _iou(d.corners_px, s.corners_px) > 0.9:
                errors.extend(np.linalg.norm(d.corners_px - s.corners_px, axis=1))
                tl, tr, br, bl = d.corners_px
                assert tl[0] < tr[0] and bl[0] < br[0] and tl[1] < bl[1] and tr[1] < br[1]
    assert len(errors) >= 20
    assert np.median(errors) < 0.6


def test_door_free_scenes_give_few_detections():
    rng = np.random.default_rng(21)
    detector = DoorDetector()
    false_positives = 0
    for i in range(8):
        scene = render_scene(
            rng,
            kind=None,
            distance_m=rng.uniform(3, 9),
            angle_deg=rng.uniform(-60, 60),
            dark=i == 3,
        )
        false_positives += bool(detector.detect(scene.image).doors)
    assert false_positives <= 1


def test_flat_image_has_no_door():
    assert DoorDetector().detect(np.full((480, 640, 3), 128, np.uint8)).doors == []


def test_cli_json_contract(tmp_path: Path, door_scenes, detections):
    # A scene whose door the detector gets right, so the check is about pixel coordinates.
    scene = next(
        s
        for s, r in zip(door_scenes, detections, strict=True)
        if r.doors and _iou(r.doors[0].corners_px, s.corners_px) > 0.9
    )
    big = cv2.resize(scene.image, (1280, 960), interpolation=cv2.INTER_LINEAR)
    path = tmp_path / "door.png"
    cv2.imwrite(str(path), big)
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((240, 320, 3), 90, np.uint8))
    cityar = Path(sys.executable).parent / "cityar"
    out = subprocess.run(
        [str(cityar), "detect-doors", str(path), str(flat), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    lines = [json.loads(line) for line in out.stdout.strip().splitlines()]
    assert [line["image"] for line in lines] == [str(path), str(flat)]
    assert lines[1]["doors"] == [] and lines[0]["ms"] > 0
    corners = np.array(lines[0]["doors"][0]["corners"])
    assert corners.shape == (4, 2) and 0 <= lines[0]["doors"][0]["score"] <= 1
    # The command reports the detector's corners in the input image's pixels.
    expected = DoorDetector().detect(cv2.imread(str(path))).doors[0].corners_px
    assert np.max(np.abs(corners - expected)) < 2e-3
    assert np.all(corners[:, 0] > 0) and np.all(corners[:, 0] < 1280) and corners[:, 1].max() < 960


def test_cli_reports_an_unreadable_image_in_its_line_and_goes_on(tmp_path: Path):
    bad = tmp_path / "not_an_image.jpg"
    bad.write_text("hello")
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((240, 320, 3), 90, np.uint8))
    grey_alpha = tmp_path / "grey_alpha.png"
    cv2.imwrite(str(grey_alpha), np.full((50, 40, 4), 90, np.uint8))
    missing = tmp_path / "missing.png"
    cityar = Path(sys.executable).parent / "cityar"
    images = [bad, flat, missing, grey_alpha]
    out = subprocess.run(
        [str(cityar), "detect-doors", *map(str, images), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1
    lines = [json.loads(line) for line in out.stdout.strip().splitlines()]
    assert [line["image"] for line in lines] == [str(p) for p in images]
    assert "cannot read as an image" in lines[0]["error"]
    assert lines[1]["doors"] == [] and "error" not in lines[1]
    assert lines[2]["error"] == "no such file"
    assert lines[3]["doors"] == []
    assert "2 of 4 images failed" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize(
    "shape",
    [
        (0, 0, 3),
        (1, 1, 3),
        (2, 3),
        (17, 17, 3),
        (1, 2000, 3),
        (2000, 1, 3),
        (480, 640, 1),
        (480, 640, 4),
    ],
)
def test_any_image_size_and_channel_count_is_detected_in_without_error(shape):
    rng = np.random.default_rng(sum(shape))
    image = rng.integers(0, 255, shape, np.uint8)
    assert isinstance(DoorDetector().detect(image).doors, list)


def test_an_image_that_is_not_8_bit_is_refused_with_the_reason():
    with pytest.raises(TrackerError, match="8-bit"):
        DoorDetector().detect(np.zeros((480, 640, 3), np.uint16))
    with pytest.raises(TrackerError, match="grey, BGR or BGRA"):
        DoorDetector().detect(np.zeros((480, 640, 2), np.uint8))


def test_many_candidates_on_a_large_image_are_refined_in_one_pass():
    """Hundreds of door-like rectangles on a 12 MP image: more samples than cv2.remap takes in
    one column (its 32767-row limit crashed the refinement before)."""
    image = np.full((3000, 4000, 3), 200, np.uint8)
    for u in range(0, 3900, 60):
        for v in range(0, 2900, 140):
            cv2.rectangle(image, (u, v), (u + 30, v + 110), (40, 40, 40), 2)
    rng = np.random.default_rng(3)
    corners = np.array([[0, 0], [30, 0], [30, 110], [0, 110]], float)
    quads = corners[None] + rng.uniform(0, 3800, (400, 1, 2)) + rng.normal(0, 1, (400, 4, 2))
    refined = refine_quads(image, quads, search_px=3.0)
    assert refined.shape == (400, 4, 2) and np.all(np.isfinite(refined))
    assert isinstance(DoorDetector().detect(image).doors, list)


def test_line_fit_refinement_recovers_sub_pixel_corners():
    """A tilted, anti-aliased quadrilateral (dark on bright, noise) is refined from corners
    ~1.5 px off to within 0.2 px; the other quad of the same call, on a flat image
    region, keeps its coarse corners."""
    rng = np.random.default_rng(5)
    truth = np.array([[51.3, 30.7], [131.6, 33.2], [133.9, 322.4], [49.2, 319.1]])
    # Drawn 16× larger and area-averaged (fillPoly's boundary pixels add < 0.04 px).
    up = 16
    big = np.full((360 * up, 320 * up), 200, np.uint8)
    # Pixel centres at integers: a point u maps to (u + 0.5)·up − 0.5 in the big image.
    poly = np.round(((truth + 0.5) * up - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(big, [poly], 70, lineType=cv2.LINE_8, shift=4)
    image = cv2.resize(big, (320, 360), interpolation=cv2.INTER_AREA).astype(np.float64)
    image = np.clip(image + rng.normal(0, 2.0, image.shape), 0, 255).astype(np.uint8)
    coarse = truth + rng.uniform(-1.5, 1.5, truth.shape)
    flat = np.array([[200.0, 100.0], [300.0, 100.0], [300.0, 300.0], [200.0, 300.0]])
    refined = refine_quads(image, np.stack([coarse, flat]), search_px=3.0)
    assert np.linalg.norm(refined[0] - truth, axis=1).max() < 0.2
    assert np.array_equal(refined[1], flat)


def _wall_view(
    rectangles_m: list[tuple[float, float, float, float]], angle_deg: float
) -> np.ndarray:
    """A 640×480 view of a plain wall (world y = 0, x -4…2 m, z up 0…3 m) on a darker floor from 4 m and
    ``angle_deg`` off its normal, eye at 1.5 m, looking at (0, 0, 1.2 m); each rectangle
    (x0, x1, z0, z1 in m on the wall) dark; drawn 4× larger and area-averaged."""
    k = default_camera_matrix(640, 480, 0.87)
    a = np.radians(angle_deg)
    eye = np.array([4.0 * np.sin(a), -4.0 * np.cos(a), 1.5])
    forward = np.array([0.0, 0.0, 1.2]) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    r_cam_from_world = np.stack([right, np.cross(forward, right), forward])

    def image_of(x0: float, x1: float, z0: float, z1: float) -> np.ndarray:
        corners = np.array([[x0, 0.0, z1], [x1, 0.0, z1], [x1, 0.0, z0], [x0, 0.0, z0]])
        uv = ((corners - eye) @ r_cam_from_world.T) @ k.T
        return uv[:, :2] / uv[:, 2:]

    up = 4
    big = np.full((480 * up, 640 * up, 3), (60, 90, 120), np.uint8)
    shapes = [(image_of(-4.0, 2.0, 0.0, 3.0), (190, 195, 200))]
    shapes += [(image_of(*r), (70, 60, 50)) for r in rectangles_m]
    for quad, colour in shapes:
        pts = np.round(((quad + 0.5) * up - 0.5) * 16).astype(np.int32)
        cv2.fillPoly(big, [pts], colour, lineType=cv2.LINE_AA, shift=4)
    return cv2.resize(big, (640, 480), interpolation=cv2.INTER_AREA)


def test_world_shape_tells_a_door_from_a_door_like_poster():
    """At 55° an A-size poster (0.6 × 0.85 m, hung at 1.1 m) looks as tall and narrow in the
    image as a door: the quadrilateral tests pass it, the world-shape test does not. The door
    (0.9 × 2.0 m on the floor) passes both."""
    door = _wall_view([(-0.45, 0.45, 0.0, 2.0)], 55.0)
    poster = _wall_view([(-0.3, 0.3, 1.1, 1.95)], 55.0)
    # The floor-line test off: it rejects the poster as well (wall below it).
    without_shape = DoorDetector(
        dataclasses.replace(
            EDGES,
            min_metric_aspect=0.0,
            max_metric_aspect=np.inf,
            eye_level_share=(-np.inf, np.inf),
            floor_line=False,
        )
    )
    assert without_shape.detect(poster).doors
    assert DoorDetector(dataclasses.replace(EDGES, floor_line=False)).detect(poster).doors == []
    assert DoorDetector(EDGES).detect(door).doors


@pytest.mark.parametrize("angle_deg", [0.0, 8.0])
def test_floor_line_tells_a_door_from_a_door_shaped_poster_seen_frontally(angle_deg):
    """Seen frontally the world shape cannot place the eye level, and a 0.6 × 1.2 m poster
    hung 1 m up has a door's aspect; it has wall below it where a door's bottom continues
    into the floor line. A door on the floor and one 0.3 m up a plinth (the wall's foot
    below it) stand on a floor line."""
    poster = _wall_view([(-0.3, 0.3, 1.0, 2.2)], angle_deg)
    without_floor = DoorDetector(dataclasses.replace(EDGES, floor_line=False))
    assert without_floor.detect(poster).doors
    assert DoorDetector(EDGES).detect(poster).doors == []
    for bottom_m in (0.0, 0.3):
        door = _wall_view([(-0.45, 0.45, bottom_m, bottom_m + 2.0)], angle_deg)
        assert DoorDetector(EDGES).detect(door).doors


def test_a_floor_line_below_the_bottom_runs_on_under_the_door():
    """A picture hung beside a poster, its bottom 0.2 m lower, continues no floor line under
    the poster: the wall's foot below a plinth would."""
    poster_and_picture = _wall_view([(-0.3, 0.3, 1.0, 2.2), (0.33, 1.5, 0.8, 1.6)], 0.0)
    # The picture is too wide for a door; the poster is found where a line beside it will do.
    beside_is_enough = DoorDetector(dataclasses.replace(EDGES, floor_line_near_rel=1.0))
    assert beside_is_enough.detect(poster_and_picture).doors
    assert DoorDetector(EDGES).detect(poster_and_picture).doors == []


def test_a_double_door_is_found_when_the_model_expects_one():
    """A double door (1.8 × 2.1 m: height / width 1.17) is squatter than the single doors the
    default shape tests hold (1.5–4); told the candidate doors' aspects, the detector takes it
    in (its outline or its frame's), and its default configuration is untouched."""
    found = missed = 0
    for seed, angle in zip(range(4), (0.0, 20.0, -30.0, 40.0), strict=True):
        scene = render_scene(
            np.random.default_rng(seed), distance_m=5.0, angle_deg=angle, door_size_m=(1.8, 2.1)
        )
        detector = DoorDetector(DoorDetectorConfig(door_net=False))
        plain = detector.detect(scene.image, camera_matrix=scene.k)
        told = detector.detect(scene.image, camera_matrix=scene.k, door_aspects=(1.17, 2.3))
        missed += not any(_hit(d.corners_px, scene.corners_px) for d in plain.doors)
        found += any(_hit(d.corners_px, scene.corners_px) for d in told.doors)
    assert missed == 4 and found == 4
    assert DoorDetectorConfig().holding(1.8, 3.0) == DoorDetectorConfig()


def _hit(corners_px: np.ndarray, truth_px: np.ndarray) -> bool:
    """The door's outline or its frame's (the scenes' frames are ~5 % of the door's width)."""
    width_px = float(np.linalg.norm(truth_px[1] - truth_px[0]))
    return float(np.abs(corners_px - truth_px).max()) < 0.1 * width_px
