"""Terrain height: barycentric in a TIN triangle, else inverse distance of the nearest points."""

from __future__ import annotations

import numpy as np
import pytest

from cityar_store.errors import StoreError
from cityar_store.terrain_height import height_from_points, height_in_tin, terrain_height

# A plane z = 100 + 0.1 x + 0.2 y over two triangles covering [0, 10]².
PLANE = lambda x, y: 100.0 + 0.1 * x + 0.2 * y  # noqa: E731
CORNERS = [(0, 0), (10, 0), (10, 10), (0, 10)]
TIN = np.array(
    [
        [(x, y, PLANE(x, y)) for x, y in tri]
        for tri in ([CORNERS[0], CORNERS[1], CORNERS[2]], [CORNERS[0], CORNERS[2], CORNERS[3]])
    ],
    dtype=float,
)


@pytest.mark.parametrize("xy", [(1.0, 0.5), (9.0, 9.5), (5.0, 5.0), (0.0, 10.0), (3.3, 7.7)])
def test_tin_interpolation_reproduces_a_plane(xy: tuple[float, float]) -> None:
    assert height_in_tin(*xy, TIN) == pytest.approx(PLANE(*xy))


def test_outside_the_tin_falls_back_to_nearest_points() -> None:
    assert height_in_tin(11.0, 5.0, TIN) is None
    points = TIN.reshape(-1, 3)
    got = terrain_height(11.0, 5.0, TIN, points)
    assert got.method == "nearest_points"
    lo, hi = points[:, 2].min(), points[:, 2].max()
    assert lo <= got.terrain_z_map_m <= hi


def test_inverse_distance_weights() -> None:
    pts = np.array([[0.0, 0.0, 10.0], [2.0, 0.0, 20.0], [100.0, 0.0, 99.0]])
    z, n = height_from_points(1.0, 0.0, pts, k=2)
    assert (z, n) == (pytest.approx(15.0), 2)
    z, n = height_from_points(0.5, 0.0, pts, k=2)
    # weights 1/0.25 and 1/2.25
    assert z == pytest.approx((10 / 0.25 + 20 / 2.25) / (1 / 0.25 + 1 / 2.25))
    assert height_from_points(2.0, 0.0, pts) == (20.0, 1)


def test_no_terrain_is_an_error() -> None:
    with pytest.raises(StoreError, match="no terrain"):
        height_from_points(0.0, 0.0, np.zeros((0, 3)))
