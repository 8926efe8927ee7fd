"""When a node that shows the city model around the camera asks the store for a new selection:
at the first position, when the camera left the last selection's neighbourhood (closer inside a
building, where the next room may be a wall away), and after a refusal only later or farther
away. Positions in ``map`` (m), times in monotonic seconds handed in by the caller."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INDOOR_CASES = ("in_room", "in_building")


@dataclass
class SceneFollow:
    """The selection a node shows and when it wants the next one; distances in m, s."""

    reselect_distance_m: float = 5.0
    reselect_distance_indoor_m: float = 1.0
    retry_after_s: float = 5.0
    selected_at_map_m: np.ndarray | None = None
    case: str = ""
    object_ids: tuple[str, ...] = ()
    triangle_count: int = 0
    refused_at: tuple[float, np.ndarray] | None = None

    def wants_scene(self, position_map_m: np.ndarray, now_s: float) -> bool:
        """True when the scene around ``position_map_m`` should be asked for now."""
        p = np.asarray(position_map_m, dtype=np.float64)
        if self.refused_at is not None:
            refused_s, refused_map_m = self.refused_at
            moved = float(np.linalg.norm(p - refused_map_m))
            return now_s - refused_s >= self.retry_after_s or moved >= self.reselect_distance_m
        if self.selected_at_map_m is None:
            return True
        moved = float(np.linalg.norm(p - self.selected_at_map_m))
        limit = (
            self.reselect_distance_indoor_m
            if self.case in INDOOR_CASES
            else self.reselect_distance_m
        )
        return moved > limit

    def selected(
        self,
        position_map_m: np.ndarray,
        case: str,
        object_ids: tuple[str, ...],
        triangle_count: int,
    ) -> bool:
        """The store answered a selection at ``position_map_m``; True when it holds other objects
        than the one shown (then it is to be shown), False when only the place moved."""
        changed = (object_ids, triangle_count) != (self.object_ids, self.triangle_count) or (
            self.selected_at_map_m is None
        )
        self.selected_at_map_m = np.asarray(position_map_m, dtype=np.float64).copy()
        self.case = case
        self.object_ids = object_ids
        self.triangle_count = triangle_count
        self.refused_at = None
        return changed

    def refused(self, position_map_m: np.ndarray, now_s: float) -> None:
        """The store refused (or did not answer) the selection at ``position_map_m``."""
        self.refused_at = (now_s, np.asarray(position_map_m, dtype=np.float64).copy())
