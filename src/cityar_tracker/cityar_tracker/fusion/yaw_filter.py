"""The yaw offset of ``map`` from the orientation filter's ``world`` (both z up), filtered over
the anchors' measurements of it, with the gyro's scale error about the vertical.

The optical yaw of one door fix scatters by degrees (a small, far quadrilateral) while the offset
only drifts with the gyro bias, so the measurements are averaged by their variance: a Kalman
filter of the offset, random walk ``yaw_drift_rad_per_sqrt_s``. A phone gyro's scale error
(0.1–0.3 %) turns the offset by that share of every turn — 0.7° a full turn — so the filter also
estimates the offset's change per radian the orientation filter turned about its vertical
(``gyro_scale_prior``, random walk ``gyro_scale_drift_per_sqrt_s``), learnt from the corrections
measurements make after turns. A measurement beyond ``jump_threshold_rad`` of the prediction
restarts the offset there (the scale kept); one beyond ``scale_gate_chi2`` of what the
uncertainty explains moves the offset only. Config: ``FusionConfig``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cityar_tracker.fusion.angles import wrap_rad
from cityar_tracker.fusion.fusion_config import FusionConfig


@dataclass(frozen=True)
class YawState:
    """The yaw offset of ``map`` from the filter's world at ``stamp_ns`` (rad) and its change
    per radian the filter turned about its vertical since (``scale``, rad/rad), with their 2×2
    covariance (rad², rad; rad, 1); ``turned_rad``: the filter's accumulated turn at
    ``stamp_ns``."""

    stamp_ns: int
    turned_rad: float
    offset_rad: float
    scale: float
    covariance: np.ndarray


class YawFilter:
    """Feed each anchor's yaw offset measurement in stamp order with the orientation filter's
    accumulated turn at its stamp; ask for the offset's change since after further turns."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self._cfg = config or FusionConfig()
        self._state: YawState | None = None

    @property
    def state(self) -> YawState | None:
        """The estimate after the last measurement; None before the first."""
        return self._state

    def update(
        self,
        stamp_ns: int,
        turned_rad: float,
        yaw_rad: float,
        variance_rad2: float,
        adopt: bool = False,
    ) -> float:
        """The yaw offset (rad) after a measurement ``yaw_rad`` of σ² ``variance_rad2`` taken
        at ``stamp_ns``, when the filter had turned ``turned_rad``: sharp measurements weigh
        more than loose ones; a disagreement beyond the jump threshold (or the first
        measurement) restarts the offset there, the scale kept.

        ``adopt``: the measurement becomes the offset (a pose tracked from the fusion's own
        prediction already holds it); the correction it makes still teaches the scale."""
        offset_rad = self._filtered(stamp_ns, turned_rad, yaw_rad, variance_rad2)
        if not adopt:
            return offset_rad
        assert self._state is not None  # _filtered always leaves a state
        self._state = dataclasses.replace(self._state, offset_rad=yaw_rad)
        return yaw_rad

    def turn_since(self, turned_rad: float) -> tuple[float, float] | None:
        """The offset's change (rad) the scale gives once the filter has turned to
        ``turned_rad``, since the last measurement, and its variance (rad²); None before the
        first measurement."""
        state = self._state
        if state is None:
            return None
        d_turn = turned_rad - state.turned_rad
        return state.scale * d_turn, float(state.covariance[1, 1]) * d_turn**2

    def _filtered(
        self, stamp_ns: int, turned_rad: float, yaw_rad: float, variance_rad2: float
    ) -> float:
        variance_rad2 = max(variance_rad2, 1e-12)
        state = self._state
        if state is not None:
            d_turn = turned_rad - state.turned_rad
            dt_s = abs(stamp_ns - state.stamp_ns) / 1e9
            f = np.array([[1.0, d_turn], [0.0, 1.0]])
            p = f @ state.covariance @ f.T + np.diag(
                [
                    self._cfg.yaw_drift_rad_per_sqrt_s**2 * dt_s,
                    self._cfg.gyro_scale_drift_per_sqrt_s**2 * dt_s,
                ]
            )
            predicted = state.offset_rad + state.scale * d_turn
            innovation = wrap_rad(yaw_rad - predicted)
            if abs(innovation) <= self._cfg.jump_threshold_rad:
                total = p[0, 0] + variance_rad2
                if innovation**2 > self._cfg.scale_gate_chi2 * total:
                    # Beyond what the scale's uncertainty explains (a wrong door, a smeared
                    # track): 4° after a quarter turn would teach it 0.6 %, 2° a turn from
                    # then on. Uncorrelated, the offset alone takes it, as without a scale.
                    p = np.diag(np.diag(p))
                gain = p[:, 0] / total
                self._state = YawState(
                    stamp_ns,
                    turned_rad,
                    wrap_rad(predicted + gain[0] * innovation),
                    state.scale + gain[1] * innovation,
                    p - np.outer(gain, p[0]),
                )
                return self._state.offset_rad
        scale, scale_var = (
            (0.0, self._cfg.gyro_scale_prior**2)
            if state is None
            else (state.scale, float(state.covariance[1, 1]))
        )
        self._state = YawState(
            stamp_ns, turned_rad, yaw_rad, scale, np.diag([variance_rad2, scale_var])
        )
        return yaw_rad
