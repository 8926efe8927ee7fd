"""Scoring the door detector on labelled photographs (issue #21): YOLO labels, box IoU and the
TP / TN decision, on hand-made labels and quadrilaterals (no photos needed)."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_testing.door_photos import (
    box_iou,
    door_boxes,
    find_photo_folder,
    parse_yolo_labels,
    quad_box,
    score_photo,
)

# A 1000×500 px photo with one door: centre (0.5, 0.6), 0.2 wide, 0.6 tall (relative).
WIDTH, HEIGHT = 1000, 500
LABELS = "0 0.5 0.6 0.2 0.6\n1 0.55 0.6 0.02 0.02\n\n2 0.1 0.5 0.1 0.4\n"


def quad_of_box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """The quadrilateral (TL, TR, BR, BL, px centres) whose bounding box is the relative box."""
    u0, u1 = x0 * WIDTH - 0.5, x1 * WIDTH - 0.5
    v0, v1 = y0 * HEIGHT - 0.5, y1 * HEIGHT - 0.5
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])


def test_labels_are_read_as_boxes_relative_to_the_image_and_only_class_0_is_a_door():
    labels = parse_yolo_labels(LABELS)
    assert [lb.cls for lb in labels] == [0, 1, 2]
    np.testing.assert_allclose(labels[0].box, [0.4, 0.3, 0.6, 0.9])
    np.testing.assert_allclose(door_boxes(labels), [[0.4, 0.3, 0.6, 0.9]])


def test_a_box_reaching_past_the_image_is_clipped_to_it():
    (label,) = parse_yolo_labels("0 0.95 0.5 0.2 1.2")
    np.testing.assert_allclose(label.box, [0.85, 0.0, 1.0, 1.0])


@pytest.mark.parametrize("line", ["0 0.5 0.5 0.2", "door 0.5 0.5 0.2 0.3", "0 0.5 0.5 -0.1 0.3"])
def test_a_malformed_label_line_is_an_error_naming_its_line(line):
    with pytest.raises(ValueError, match="line 2"):
        parse_yolo_labels("1 0.1 0.1 0.1 0.1\n" + line)


def test_a_photo_without_labels_has_no_door():
    assert door_boxes(parse_yolo_labels("")).shape == (0, 4)
    assert door_boxes(parse_yolo_labels("2 0.5 0.5 0.4 0.8\n3 0.2 0.5 0.3 0.9")).shape == (0, 4)


def test_box_iou_of_identical_disjoint_and_half_overlapping_boxes():
    assert box_iou((0, 0, 1, 1), (0, 0, 1, 1)) == pytest.approx(1.0)
    assert box_iou((0, 0, 1, 1), (2, 0, 3, 1)) == 0.0
    # Overlap 0.5 of each unit box: 0.5 / 1.5.
    assert box_iou((0, 0, 1, 1), (0.5, 0, 1.5, 1)) == pytest.approx(1 / 3)
    assert box_iou((0, 0, 0, 0), (0, 0, 0, 0)) == 0.0


def test_the_bounding_box_of_a_slanted_quad_spans_its_extreme_corners_in_relative_units():
    quad = np.array([[99.5, 49.5], [299.5, 99.5], [299.5, 449.5], [99.5, 399.5]])
    np.testing.assert_allclose(quad_box(quad, WIDTH, HEIGHT), [0.1, 0.1, 0.3, 0.9])


def test_a_quad_on_the_labelled_door_makes_the_photo_a_true_positive():
    doors = door_boxes(parse_yolo_labels(LABELS))
    score = score_photo(doors, [quad_of_box(0.41, 0.32, 0.6, 0.88)], WIDTH, HEIGHT)
    assert score.outcome == "TP"
    assert score.best_iou > 0.85
    assert score.unmatched_quads == 0


def test_a_quad_overlapping_the_door_by_less_than_half_is_a_miss_and_counts_as_unmatched():
    doors = door_boxes(parse_yolo_labels(LABELS))
    # The door's upper half only: IoU 0.5 (up to rounding) is a match, just below is not.
    half = quad_of_box(0.4, 0.3, 0.6, 0.6)
    at_half = score_photo(doors, [half], WIDTH, HEIGHT)
    assert at_half.best_iou == pytest.approx(0.5)
    assert at_half.outcome == "TP"
    # The threshold itself matches (≥, not >).
    assert score_photo(doors, [half], WIDTH, HEIGHT, match_iou=at_half.best_iou).outcome == "TP"
    below = quad_of_box(0.4, 0.3, 0.6, 0.59)
    score = score_photo(doors, [below], WIDTH, HEIGHT)
    assert score.outcome == "FN"
    assert score.unmatched_quads == 1


def test_one_matching_quad_among_others_is_enough_and_the_others_are_unmatched():
    doors = door_boxes(parse_yolo_labels(LABELS))
    quads = [quad_of_box(0.05, 0.3, 0.15, 0.7), quad_of_box(0.4, 0.3, 0.6, 0.9)]
    score = score_photo(doors, quads, WIDTH, HEIGHT)
    assert (score.outcome, score.unmatched_quads) == ("TP", 1)


def test_a_door_photo_with_no_quad_is_a_false_negative():
    doors = door_boxes(parse_yolo_labels(LABELS))
    assert score_photo(doors, [], WIDTH, HEIGHT) == score_photo(doors, (), WIDTH, HEIGHT)
    assert score_photo(doors, [], WIDTH, HEIGHT).outcome == "FN"


def test_a_door_free_photo_is_a_true_negative_only_without_any_quad():
    cabinet = door_boxes(parse_yolo_labels("2 0.5 0.5 0.4 0.8"))
    assert score_photo(cabinet, [], WIDTH, HEIGHT).outcome == "TN"
    score = score_photo(cabinet, [quad_of_box(0.3, 0.1, 0.7, 0.9)], WIDTH, HEIGHT)
    assert (score.outcome, score.unmatched_quads) == ("FP", 1)


def test_the_photos_are_the_folder_the_environment_names(tmp_path, monkeypatch):
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    monkeypatch.setenv("CITYAR_DOOR_PHOTOS", str(tmp_path))
    assert find_photo_folder() == tmp_path
    # A folder without labels/ is not a photo set; nor is no folder named at all.
    monkeypatch.setenv("CITYAR_DOOR_PHOTOS", str(tmp_path / "images"))
    assert find_photo_folder() is None
    monkeypatch.delenv("CITYAR_DOOR_PHOTOS")
    assert find_photo_folder() is None
