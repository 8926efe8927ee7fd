"""When the model-marker node asks for a new selection, on plain positions and times."""

from __future__ import annotations

import numpy as np

from cityar_render.scene_follow import SceneFollow


def test_the_first_position_asks_then_only_a_move_beyond_the_distance() -> None:
    follow = SceneFollow(reselect_distance_m=5.0, reselect_distance_indoor_m=1.0)
    assert follow.wants_scene(np.zeros(3), 0.0)
    assert follow.selected(np.zeros(3), "outside", ("a", "b"), 120)
    assert not follow.wants_scene(np.array([4.9, 0.0, 0.0]), 1.0)
    assert follow.wants_scene(np.array([5.1, 0.0, 0.0]), 1.0)


def test_indoors_a_shorter_move_asks() -> None:
    follow = SceneFollow(reselect_distance_m=5.0, reselect_distance_indoor_m=1.0)
    follow.selected(np.zeros(3), "in_room", ("room",), 40)
    assert not follow.wants_scene(np.array([0.0, 0.9, 0.0]), 1.0)
    assert follow.wants_scene(np.array([0.0, 1.1, 0.0]), 1.0)


def test_the_same_objects_elsewhere_are_no_change_to_show() -> None:
    follow = SceneFollow()
    assert follow.selected(np.zeros(3), "outside", ("a",), 10)
    assert not follow.selected(np.array([6.0, 0.0, 0.0]), "outside", ("a",), 10)
    # ... but the selection's place moved with it.
    assert not follow.wants_scene(np.array([10.0, 0.0, 0.0]), 1.0)
    assert follow.selected(np.array([12.0, 0.0, 0.0]), "outside", ("a", "b"), 30)


def test_after_a_refusal_only_later_or_farther() -> None:
    follow = SceneFollow(reselect_distance_m=5.0, retry_after_s=5.0)
    follow.refused(np.zeros(3), 10.0)
    assert not follow.wants_scene(np.array([1.0, 0.0, 0.0]), 12.0)
    assert follow.wants_scene(np.array([1.0, 0.0, 0.0]), 15.0)
    assert follow.wants_scene(np.array([6.0, 0.0, 0.0]), 11.0)
    follow.selected(np.zeros(3), "outside", ("a",), 10)
    assert follow.refused_at is None
