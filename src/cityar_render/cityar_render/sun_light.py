"""The sun as the scene's directional light (thesis 4.2.2, "Scene Illumination").

The sun's position comes from astral (azimuth from true north, elevation above the horizon) for
the device's geographic position and the frame's time. The map frame's axes are the model CRS's
grid axes, so the azimuth is turned into a grid bearing by projecting a short geodesic step along
it with pyproj: that applies the meridian convergence once, with the CRS's own sign convention.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import numpy as np
import pyproj
from astral import Observer
from astral.sun import azimuth, elevation

from cityar_import.srs import transformer
from cityar_render.errors import RenderError

_GEOD = pyproj.Geod(ellps="WGS84")
# Geodesic step used to find the grid bearing of an azimuth: short enough that the convergence
# does not change along it, long enough to stay far above float rounding at UTM magnitudes.
_BEARING_STEP_M = 10.0
# Diffuse strength of the sun while it is above the horizon, and the ambient term beside it; with
# the sun below the horizon only a brighter ambient lights the model, so it stays readable.
SUN_DIFFUSE = 0.75
SUN_AMBIENT = 0.35
NIGHT_AMBIENT = 0.7


@dataclass(frozen=True)
class SunLight:
    """The sun at one place and time.

    ``direction_map`` is the unit vector from the scene towards the sun in the map frame
    (x grid East, y grid North, z Up); ``diffuse`` and ``ambient`` are intensities in [0, 1]
    (``diffuse`` is 0 while the sun is below the horizon).
    """

    direction_map: np.ndarray
    azimuth_deg: float
    elevation_deg: float
    diffuse: float
    ambient: float


def _to_crs(srid: int) -> pyproj.Transformer:
    try:
        return transformer(4326, srid)
    except pyproj.exceptions.CRSError as err:
        raise RenderError(f"Unknown CRS EPSG:{srid} for the sun direction: {err}") from None


def _to_geographic(srid: int) -> pyproj.Transformer:
    try:
        return transformer(srid, 4326)
    except pyproj.exceptions.CRSError as err:
        raise RenderError(f"Unknown CRS EPSG:{srid} for the sun direction: {err}") from None


def grid_bearing_rad(lat_deg: float, lon_deg: float, azimuth_deg: float, srid: int) -> float:
    """Grid bearing (rad, clockwise from grid north) in EPSG:``srid`` of a true azimuth (deg)."""
    lon2, lat2, _ = _GEOD.fwd(lon_deg, lat_deg, azimuth_deg, _BEARING_STEP_M)
    x0, y0 = _to_crs(srid).transform(lon_deg, lat_deg)
    x1, y1 = _to_crs(srid).transform(lon2, lat2)
    return math.atan2(x1 - x0, y1 - y0)


def sun_light(lat_deg: float, lon_deg: float, stamp_ns: int, srid: int) -> SunLight:
    """The sun seen from (``lat_deg``, ``lon_deg``, WGS84) at ``stamp_ns`` (ns since the epoch,
    UTC), as a light in the map frame of a model in EPSG:``srid``."""
    when = dt.datetime.fromtimestamp(stamp_ns * 1e-9, tz=dt.UTC)
    observer = Observer(latitude=lat_deg, longitude=lon_deg, elevation=0.0)
    azimuth_deg = azimuth(observer, when)
    elevation_deg = elevation(observer, when)
    bearing = grid_bearing_rad(lat_deg, lon_deg, azimuth_deg, srid)
    el = math.radians(elevation_deg)
    direction = np.array(
        [math.cos(el) * math.sin(bearing), math.cos(el) * math.cos(bearing), math.sin(el)]
    )
    return SunLight(
        direction_map=direction,
        azimuth_deg=azimuth_deg,
        elevation_deg=elevation_deg,
        diffuse=SUN_DIFFUSE if elevation_deg > 0.0 else 0.0,
        ambient=SUN_AMBIENT if elevation_deg > 0.0 else NIGHT_AMBIENT,
    )


def sun_light_at_map_position(
    position_map_m: np.ndarray, origin_model_crs_m: np.ndarray, srid: int, stamp_ns: int
) -> SunLight:
    """The sun at a map-frame position (m) of a model whose map origin is ``origin_model_crs_m``
    (model CRS, m) in EPSG:``srid``."""
    position_crs = np.asarray(origin_model_crs_m, np.float64) + np.asarray(position_map_m)
    lon_deg, lat_deg = _to_geographic(srid).transform(position_crs[0], position_crs[1])
    if not (math.isfinite(lon_deg) and math.isfinite(lat_deg)):
        raise RenderError(
            f"Map position {list(position_map_m)} (origin {list(origin_model_crs_m)}) is outside "
            f"EPSG:{srid}; cannot place the sun"
        )
    return sun_light(lat_deg, lon_deg, stamp_ns, srid)
