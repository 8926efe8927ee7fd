"""Where the phone is, for the magnetic models: from the city DB or from explicit parameters; and
the magnetic → grid heading correction there.

The DB wins over the parameters because its origin and CRS are the ``map`` frame the output is
in; explicit declination / meridian convergence win over the models (a surveyed value, or 0 to
switch a correction off).
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass

from cityar_import.srs import transformer
from cityar_tracker.errors import TrackerError
from cityar_tracker.orientation.magnetic_model import (
    HeadingCorrection,
    MagneticReference,
    declination_rad,
    magnetic_reference,
    meridian_convergence_rad,
)


@dataclass(frozen=True)
class Place:
    """A WGS84 place (deg), its height (m) for the WMM and the model CRS ("" when unknown: no
    meridian convergence then)."""

    lat_deg: float
    lon_deg: float
    height_m: float
    crs: str


def place_from_parameters(db: str, latitude: float, longitude: float, crs: str) -> Place | None:
    """The model's place: the DB's origin (height: the origin's z) when ``db`` is set, else
    ``latitude``/``longitude`` (deg, NaN: unset; height 0) with ``crs``; None when neither says.
    TrackerError for an unreadable DB or one without a CRS."""
    if db:
        from cityar_store.city_store import open_store
        from cityar_store.errors import StoreError

        try:
            with open_store(db) as store:
                origin, srid = store.origin_model_m, store.srid
        except StoreError as err:
            raise TrackerError(str(err)) from None
        if srid <= 0:
            raise TrackerError(f"{db} has no CRS (srid): set latitude/longitude/crs instead")
        lon, lat = transformer(srid, "EPSG:4326").transform(origin[0], origin[1])
        return Place(float(lat), float(lon), float(origin[2]), f"EPSG:{srid}")
    if math.isfinite(latitude) and math.isfinite(longitude):
        return Place(latitude, longitude, 0.0, crs)
    return None


def heading_from_parameters(
    place: Place | None,
    when: dt.date,
    declination: float,
    meridian_convergence: float,
) -> tuple[HeadingCorrection, MagneticReference | None]:
    """The magnetic → grid correction (rad; NaN ``declination`` / ``meridian_convergence``:
    from the WMM on ``when`` / pyproj at ``place``, 0 without a place) and the WMM field there
    (None without a place)."""
    if math.isfinite(declination):
        dec = declination
    elif place is not None:
        dec = declination_rad(place.lat_deg, place.lon_deg, place.height_m, when)
    else:
        dec = 0.0
    if math.isfinite(meridian_convergence):
        conv = meridian_convergence
    elif place is not None and place.crs:
        conv = meridian_convergence_rad(place.lat_deg, place.lon_deg, place.crs)
    else:
        conv = 0.0
    reference = None
    if place is not None:
        reference = magnetic_reference(place.lat_deg, place.lon_deg, place.height_m, when)
    return HeadingCorrection(dec, conv), reference
