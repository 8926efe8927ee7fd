"""The eval scores as strict JSON: a statistic of nothing (no tracked poses, no fixes) is null."""

from __future__ import annotations

import json
import math

import numpy as np

from cityar_tracker.graph.graph_scoring import _summary, json_ready


def test_empty_statistics_become_null_and_the_rest_stays():
    scores = {
        "tracked_pose": _summary(np.zeros(0), np.zeros(0)),
        "fused": _summary(np.array([0.1, 0.3]), np.array([1.0, 2.0])),
        "frames": 600,
        "latency": {"p95": [1.5, math.inf]},
    }
    text = json.dumps(json_ready(scores), allow_nan=False)
    back = json.loads(text)
    assert back["tracked_pose"]["n"] == 0 and back["tracked_pose"]["position_err_m"] is None
    assert math.isclose(back["fused"]["position_err_m"], 0.2)
    assert back["frames"] == 600 and back["latency"]["p95"] == [1.5, None]
