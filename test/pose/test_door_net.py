"""The learned door stage: decoding the network's grid into door regions, how the detector
combines them with the doors found by their edges, and the shipped weights (issue #21)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cityar_testing.door_scenes import render_scene
from cityar_tracker.absolute_pose.door_detector import Door, _with_regions
from cityar_tracker.absolute_pose.door_net import (
    INPUT_PX,
    STRIDE,
    DoorNet,
    DoorNetConfig,
    DoorRegion,
    box_iou,
    decode,
    letterbox,
)
from cityar_tracker.errors import TrackerError

GRID = INPUT_PX // STRIDE


def _grid_with(boxes: list[tuple[float, float, float, float, float]]) -> np.ndarray:
    """A network output (6×G×G) in which each (x0, y0, x1, y1, probability) box, in
    letterbox px, covers its cells with that probability and their exact distances."""
    out = np.full((6, GRID, GRID), -10.0, np.float32)
    centres = (np.arange(GRID) + 0.5) * STRIDE
    cx, cy = np.meshgrid(centres, centres)
    for x0, y0, x1, y1, p in boxes:
        inside = (cx > x0) & (cx < x1) & (cy > y0) & (cy < y1)
        out[0][inside] = np.log(p / (1 - p))
        for k, d in enumerate((cx - x0, cy - y0, x1 - cx, y1 - cy)):
            out[2 + k][inside] = d[inside] / INPUT_PX
    return out


def test_a_door_block_decodes_to_its_box_in_image_pixels():
    # A 640×480 image letterboxes at scale 0.3 with 24 px of black above and below.
    out = _grid_with([(40.0, 30.0, 88.0, 150.0, 0.9)])
    regions = decode(out, 0.3, 0.0, 24.0, 640, 480, DoorNetConfig())
    assert len(regions) == 1
    np.testing.assert_allclose(
        regions[0].box_px, [40 / 0.3, 6 / 0.3, 88 / 0.3, 126 / 0.3], rtol=1e-5
    )
    assert regions[0].score == pytest.approx(0.9, abs=1e-6)


def test_separate_doors_stay_apart_and_weak_cells_propose_nothing():
    out = _grid_with([(10, 40, 50, 180, 0.95), (120, 40, 160, 180, 0.8), (60, 10, 100, 30, 0.1)])
    regions = decode(out, 1.0, 0.0, 0.0, INPUT_PX, INPUT_PX, DoorNetConfig())
    assert [round(r.score, 2) for r in regions] == [0.95, 0.8]
    np.testing.assert_allclose(regions[1].box_px, [120, 40, 160, 180], rtol=1e-5)


def test_no_cell_above_the_threshold_is_no_region():
    out = _grid_with([(10, 40, 50, 180, 0.1)])
    assert decode(out, 1.0, 0.0, 0.0, INPUT_PX, INPUT_PX, DoorNetConfig()) == []


def test_a_region_is_clipped_to_the_image():
    out = _grid_with([(0.0, 20.0, 60.0, 192.0, 0.9)])
    out[2] = np.where(out[0] > 0, out[2] + 0.1, out[2])  # the box reaches past the left edge
    (region,) = decode(out, 1.0, 0.0, 0.0, INPUT_PX, INPUT_PX, DoorNetConfig())
    assert region.box_px[0] == 0.0 and region.box_px[3] <= INPUT_PX


def test_letterbox_centres_the_image_and_keeps_its_aspect():
    square, scale, ox, oy = letterbox(np.full((100, 400, 3), 255, np.uint8))
    assert square.shape == (INPUT_PX, INPUT_PX, 3)
    assert scale == INPUT_PX / 400 and ox == 0.0 and oy == (INPUT_PX - 48) // 2
    assert square[int(oy) + 1, 5].min() == 255 and square[0, 5].max() == 0


def _door(x0: float, y0: float, x1: float, y1: float) -> Door:
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)
    return Door(corners, 0.7)


def test_doors_found_by_their_edges_are_kept_where_a_region_confirms_them():
    confirmed, unconfirmed = _door(100, 50, 179, 249), _door(400, 50, 479, 249)
    region = DoorRegion(np.array([98.0, 45.0, 185.0, 255.0]), 0.9)
    kept = _with_regions([confirmed, unconfirmed], [region], 0.3, 0.6)
    assert kept == [confirmed]


def test_a_region_no_edges_outline_becomes_a_box_door():
    region = DoorRegion(np.array([300.0, 40.0, 380.0, 260.0]), 0.8)
    (door,) = _with_regions([_door(10, 10, 60, 200)], [region], 0.3, 0.6)
    assert not door.from_edges and door.score == 0.8
    np.testing.assert_allclose(door.corners_px[0], [299.5, 39.5])
    np.testing.assert_allclose(door.corners_px[2], [379.5, 259.5])


def test_a_weak_region_confirms_an_edge_door_but_is_no_door_alone():
    edge_door = _door(100, 50, 179, 249)
    weak = DoorRegion(np.array([98.0, 45.0, 185.0, 255.0]), 0.3)
    elsewhere = DoorRegion(np.array([300.0, 40.0, 380.0, 260.0]), 0.3)
    assert _with_regions([edge_door], [weak, elsewhere], 0.3, 0.6) == [edge_door]


def test_missing_weights_say_how_to_get_them(tmp_path: Path):
    with pytest.raises(TrackerError, match="make train-door-net"):
        DoorNet(DoorNetConfig(weights=tmp_path / "none.onnx"))


def test_unreadable_weights_are_refused_with_the_file_named(tmp_path: Path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a network")
    with pytest.raises(TrackerError, match=r"bad\.onnx"):
        DoorNet(DoorNetConfig(weights=bad))


@pytest.mark.parametrize("shape", [(480, 640), (480, 640, 3), (31, 17, 3), (1200, 900, 3)])
def test_the_shipped_network_runs_on_any_image(shape):
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, shape, dtype=np.uint8)
    out = DoorNet().grid(image)[0]
    assert out.shape == (6, GRID, GRID) and np.isfinite(out).all()
    for region in DoorNet().regions(image):
        x0, y0, x1, y1 = region.box_px
        assert 0 <= x0 < x1 <= shape[1] and 0 <= y0 < y1 <= shape[0]


def test_the_shipped_network_marks_the_door_of_a_synthetic_photo():
    # A seed the training's scenes do not draw from (they use 1021).
    scene = render_scene(np.random.default_rng(5), kind="wood", distance_m=4.0, angle_deg=15.0)
    truth = np.array([*scene.corners_px.min(axis=0), *scene.corners_px.max(axis=0)]) + 0.5
    regions = DoorNet().regions(scene.image)
    assert regions, "the shipped network sees no door in a plain synthetic door photo"
    assert box_iou(truth, np.array([regions[0].box_px]))[0] >= 0.5


def test_the_shipped_network_sees_no_door_on_a_door_free_wall():
    scene = render_scene(np.random.default_rng(6), kind=None, distance_m=4.0)
    assert all(r.score < 0.5 for r in DoorNet().regions(scene.image))
