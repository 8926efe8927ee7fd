"""srsName spellings of CityGML files -> the horizontal EPSG code, via pyproj.

Handled: ``EPSG:25832``, ``urn:ogc:def:crs:EPSG::25832`` (with or without a version),
``http://www.opengis.net/def/crs/EPSG/0/25832``, compound ``urn:ogc:def:crs,crs:EPSG::25832,crs:
EPSG::5783``, ``EPSG:25832*EPSG:7837`` and the German AdV names ``urn:adv:crs:ETRS89_UTM32*
DE_DHHN92_NH``. A spelling none of these cover resolves to ``None`` so the caller keeps it verbatim
and warns: a CRS is never guessed.
"""

from __future__ import annotations

import functools
import re

import pyproj
from pyproj.exceptions import CRSError

# AdV (German surveying authorities) horizontal CRS names -> EPSG. Heights (DE_DHHN92_NH, …) are
# the vertical part of the compound name and do not change the horizontal code.
_ADV_HORIZONTAL: dict[str, int] = {
    "ETRS89_UTM31": 25831,
    "ETRS89_UTM32": 25832,
    "ETRS89_UTM33": 25833,
    "ETRS89_3GK3": 5677,
    "DE_DHDN_3GK2": 31466,
    "DE_DHDN_3GK3": 31467,
    "DE_DHDN_3GK4": 31468,
    "DE_DHDN_3GK5": 31469,
    "ETRS89_LAT-LON": 4258,
}

_EPSG_CODE = re.compile(r"EPSG(?::[\d.]*)?[:/](?:0/)?(\d+)", re.IGNORECASE)


def _horizontal_epsg(crs: pyproj.CRS) -> int | None:
    if crs.is_compound and crs.sub_crs_list:
        crs = crs.sub_crs_list[0]
    return crs.to_epsg()


@functools.lru_cache(maxsize=256)
def horizontal_epsg(srs_name: str) -> int | None:
    """The horizontal EPSG code named by ``srs_name``, or ``None`` when it cannot be resolved."""
    name = srs_name.strip()
    if not name:
        return None
    adv = re.match(r"urn:adv:crs:([A-Za-z0-9_\-]+)", name)
    if adv:
        code = _ADV_HORIZONTAL.get(adv.group(1).upper())
        if code is not None:
            return code
    first = name.split("*")[0]
    try:
        epsg = _horizontal_epsg(pyproj.CRS.from_user_input(first))
        if epsg is not None:
            return epsg
    except CRSError:
        pass
    codes = _EPSG_CODE.findall(name)
    if codes:
        try:
            return _horizontal_epsg(pyproj.CRS.from_epsg(int(codes[0])))
        except CRSError:
            return None
    return None


@functools.cache
def transformer(
    from_crs: int | str | pyproj.CRS, to_crs: int | str | pyproj.CRS
) -> pyproj.Transformer:
    """The one place a CRS transformer is made: x/y in each CRS's easting/northing or lon/lat
    order (``always_xy``), built once per pair and shared (pyproj's Transformer is thread-safe
    since 3.1: it keeps one PROJ object per thread). A CRS is given as anything pyproj takes
    that is hashable (EPSG code, user string, ``pyproj.CRS``: hashed by its WKT); the same CRS
    spelled two ways gets two equal transformers. ``pyproj.exceptions.CRSError`` for a CRS
    PROJ does not know (not cached: the next call tries again)."""
    return pyproj.Transformer.from_crs(from_crs, to_crs, always_xy=True)
