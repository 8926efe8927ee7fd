"""From magnetic north to the model's grid north: declination (WMM) and meridian convergence.

``map`` is grid-north aligned (docs/CONVENTIONS.md). A compass heading refers to magnetic north;
the declination D (World Magnetic Model, offline via pygeomag, positive when magnetic north lies
east of true north) turns it to true north, and the meridian convergence γ of the model CRS
(pyproj, positive when grid north lies east of true north) turns true north to grid north
(thesis eq 2.25-2.26). With headings as counter-clockwise rotations about Up (ENU):

    ψ_true = ψ_magnetic − D,    ψ_grid = ψ_true + γ,    so  ψ_map = ψ_magnetic + (γ − D).

``HeadingCorrection.yaw_map_from_magnetic_rad`` is that sum; the orientation core applies it once.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

import pyproj

from cityar_import.srs import transformer
from cityar_tracker.errors import TrackerError


def _decimal_year(when: dt.date) -> float:
    from pygeomag import decimal_year_from_date

    return float(decimal_year_from_date(when))


def declination_rad(lat_deg: float, lon_deg: float, alt_m: float, when: dt.date) -> float:
    """Magnetic declination (rad, east positive) from the World Magnetic Model at a WGS84 place
    (deg, ellipsoidal height in m) and date; the 2025 model from 2025 on, the 2020 one before."""
    return math.radians(_wmm(lat_deg, lon_deg, alt_m, when).d)


@dataclass(frozen=True)
class MagneticReference:
    """What an undisturbed magnetometer should read: field norm (Tesla) and dip (rad, positive
    when the field points below the horizon, as in the northern hemisphere)."""

    norm_t: float
    dip_rad: float


def _wmm(lat_deg: float, lon_deg: float, alt_m: float, when: dt.date):
    from pygeomag import GeoMag

    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        raise TrackerError(
            f"geomagnetic model: latitude/longitude out of range: {lat_deg}, {lon_deg}"
        )
    year = _decimal_year(when)
    coefficients = "wmm/WMM_2025.COF" if year >= 2025.0 else "wmm/WMM_2020.COF"
    return GeoMag(coefficients_file=coefficients).calculate(
        glat=lat_deg,
        glon=lon_deg,
        alt=alt_m / 1000.0,
        time=year,
        allow_date_outside_lifespan=True,
    )


def magnetic_reference(
    lat_deg: float, lon_deg: float, alt_m: float, when: dt.date
) -> MagneticReference:
    """The WMM field norm and dip at a WGS84 place (deg, m) and date."""
    result = _wmm(lat_deg, lon_deg, alt_m, when)
    return MagneticReference(norm_t=result.f * 1e-9, dip_rad=math.radians(result.i))


def meridian_convergence_rad(lat_deg: float, lon_deg: float, crs: pyproj.CRS | str | int) -> float:
    """Meridian convergence of ``crs`` at a WGS84 place (rad, grid north east of true north
    positive). Zero for a geographic CRS."""
    try:
        crs_obj = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as err:
        raise TrackerError(f"meridian convergence: unknown CRS {crs!r}: {err}") from None
    if not crs_obj.is_projected:
        return 0.0
    factors = pyproj.Proj(crs_obj).get_factors(lon_deg, lat_deg)
    return math.radians(factors.meridian_convergence)


@dataclass(frozen=True)
class HeadingCorrection:
    """The two rotations about Up between magnetic and grid north, in rad."""

    declination_rad: float = 0.0
    meridian_convergence_rad: float = 0.0

    @property
    def yaw_map_from_magnetic_rad(self) -> float:
        """Counter-clockwise rotation about Up taking magnetic-north ENU axes to ``map`` axes."""
        return self.meridian_convergence_rad - self.declination_rad

    @classmethod
    def at(
        cls,
        lat_deg: float,
        lon_deg: float,
        crs: pyproj.CRS | str | int,
        when: dt.date | None = None,
        alt_m: float = 0.0,
    ) -> HeadingCorrection:
        """Both corrections at a WGS84 place for a model in ``crs`` (date: today by default)."""
        when = dt.date.today() if when is None else when
        return cls(
            declination_rad=declination_rad(lat_deg, lon_deg, alt_m, when),
            meridian_convergence_rad=meridian_convergence_rad(lat_deg, lon_deg, crs),
        )

    @classmethod
    def at_map_point(
        cls,
        position_crs_m: tuple[float, float, float],
        crs: pyproj.CRS | str | int,
        when: dt.date | None = None,
    ) -> HeadingCorrection:
        """Both corrections at a point given in the model CRS (e.g. the DB origin), metres."""
        to_wgs84 = transformer(crs, "EPSG:4326")
        lon, lat = to_wgs84.transform(position_crs_m[0], position_crs_m[1])
        return cls.at(float(lat), float(lon), crs, when, alt_m=float(position_crs_m[2]))
