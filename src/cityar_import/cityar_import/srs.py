"""srsName spellings of CityGML / CityJSON files -> the model's EPSG codes, via pyproj.

Handled: ``EPSG:25832``, ``urn:ogc:def:crs:EPSG::25832`` (with or without a version),
``urn:x-ogc:def:crs:EPSG:25832``, the OGC URIs ``http(s)://www.opengis.net/def/crs/EPSG/0/25832``,
``…/def/crs-compound?1=…/25832&2=…/7837`` and GML's ``…/gml/srs/epsg.xml#25832``, compound
``urn:ogc:def:crs,crs:EPSG::25832,crs:EPSG::7837``, ``EPSG:25832+7837``, ``EPSG:25832*EPSG:7837``,
compound codes (EPSG:5555 = UTM 32N + DHHN92), and the German AdV names
``urn:adv:crs:ETRS89_UTM32*DE_DHHN2016_NH``. :func:`horizontal_epsg` gives the horizontal part (the
SRID of the database), :func:`vertical_epsg` the heights' CRS (metadata ``vertical_srid``; a 3D
geographic CRS is its own, ellipsoidal, vertical CRS). A spelling none of these cover resolves to
``None``: the caller keeps it verbatim and treats the file as a local engineering CRS (SRID 0,
coordinates taken as metres, no GNSS placement). A CRS is never guessed.
"""

from __future__ import annotations

import functools
import re
import warnings

import pyproj
from pyproj.enums import WktVersion
from pyproj.exceptions import CRSError

# AdV (German surveying authorities) horizontal CRS names -> EPSG. ETRS89_3GK3 is ETRS89 on the
# 3-degree Gauss-Krüger zone 3 with the zone digit in the easting (Hamburg): EPSG:10285, not
# EPSG:5677 (DHDN, a different datum, ~100 m away). ETRS89 on GK zones 2, 4, 5 has no EPSG code.
_ADV_HORIZONTAL: dict[str, int] = {
    "ETRS89_UTM31": 25831,
    "ETRS89_UTM32": 25832,
    "ETRS89_UTM33": 25833,
    "ETRS89_3GK3": 10285,
    "DE_DHDN_3GK2": 31466,
    "DE_DHDN_3GK3": 31467,
    "DE_DHDN_3GK4": 31468,
    "DE_DHDN_3GK5": 31469,
    "ETRS89_LAT-LON": 4258,
}
# AdV height system names (the part after ``*``) -> EPSG vertical CRS. NH: normal heights,
# NOH: normal-orthometric heights ("NN").
_ADV_VERTICAL: dict[str, int] = {
    "DE_DHHN2016_NH": 7837,
    "DE_DHHN92_NH": 5783,
    "DE_DHHN12_NOH": 7699,
    "DE_DHHN85_NOH": 5784,
    "DE_SNN76_NH": 5785,
}

_EPSG_CODE = re.compile(r"EPSG(?::[\d.]*)?[:/](?:[\d.]+/)?(\d+)|epsg\.xml#(\d+)", re.IGNORECASE)
# urn:adv:crs:<horizontal>[*<height system>[*<quasigeoid>]], e.g. …*DE_DHHN2016_NH*GCG2016.
_ADV_NAME = re.compile(r"urn:adv:crs:([A-Za-z0-9_\-]+(?:\*[A-Za-z0-9_\-]+)*)", re.IGNORECASE)


def _parts(crs: pyproj.CRS) -> tuple[int | None, int | None]:
    """(horizontal, vertical) EPSG codes of one CRS."""
    if crs.is_compound and crs.sub_crs_list:
        subs = crs.sub_crs_list
        return subs[0].to_epsg(), subs[1].to_epsg() if len(subs) > 1 else None
    code = crs.to_epsg()
    if crs.is_vertical:
        return None, code
    if crs.is_geographic and len(crs.axis_info) == 3:
        return code, code  # ellipsoidal heights
    return code, None


def _from_epsg(code: str) -> tuple[int | None, int | None]:
    try:
        return _parts(pyproj.CRS.from_epsg(int(code)))
    except CRSError:
        return None, None


def _single(name: str) -> tuple[int | None, int | None]:
    try:
        horizontal, vertical = _parts(pyproj.CRS.from_user_input(name))
        if horizontal is not None or vertical is not None:
            return horizontal, vertical
    except CRSError:
        pass
    codes = [a or b for a, b in _EPSG_CODE.findall(name)]
    if not codes:
        return None, None
    horizontal, vertical = _from_epsg(codes[0])
    if len(codes) > 1 and vertical is None:
        vertical = _from_epsg(codes[1])[1]
    return horizontal, vertical


@functools.lru_cache(maxsize=256)
def crs_codes(srs_name: str) -> tuple[int | None, int | None]:
    """(horizontal, vertical) EPSG codes named by ``srs_name``; ``None`` for a part it does not
    name or that cannot be resolved."""
    name = srs_name.strip()
    if not name:
        return None, None
    adv = _ADV_NAME.fullmatch(name)
    if adv:
        horizontal_name, *heights = adv.group(1).upper().split("*")
        verticals = [_ADV_VERTICAL[h] for h in heights if h in _ADV_VERTICAL]
        return _ADV_HORIZONTAL.get(horizontal_name), verticals[0] if verticals else None
    first, _, second = name.partition("*")
    horizontal, vertical = _single(first)
    if second and vertical is None:
        vertical = _single(second)[1]
    return horizontal, vertical


def horizontal_epsg(srs_name: str) -> int | None:
    """The horizontal EPSG code named by ``srs_name``, or ``None`` when it cannot be resolved."""
    return crs_codes(srs_name)[0]


def vertical_epsg(srs_name: str) -> int | None:
    """The EPSG code of the heights' CRS named by ``srs_name`` (a vertical CRS such as 7837
    DHHN2016, or a 3D geographic CRS for ellipsoidal heights), or ``None`` when it names none."""
    return crs_codes(srs_name)[1]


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


def spatial_ref_sys_row(srid: int) -> tuple[str, int, str, str, str]:
    """``(auth_name, auth_srid, ref_sys_name, proj4text, srtext)`` of EPSG:``srid`` from pyproj's
    database, for a CRS newer than SpatiaLite's built-in EPSG list (EPSG:10285, ETRS89 / GK3).
    ``pyproj.exceptions.CRSError`` for a code PROJ does not know."""
    crs = pyproj.CRS.from_epsg(srid)
    with warnings.catch_warnings():
        # SpatiaLite wants the PROJ.4 string; the WKT beside it keeps what that string loses.
        warnings.simplefilter("ignore", UserWarning)
        proj4 = crs.to_proj4()
    return "epsg", srid, crs.name, proj4, crs.to_wkt(WktVersion.WKT1_GDAL)
