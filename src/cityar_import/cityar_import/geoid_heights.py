"""Ellipsoidal heights (what a phone's GNSS reports) <-> the model's heights, through a geoid grid.

Phones report heights above the WGS84 ellipsoid (GRS80's, ETRS89's, is the same to 0.1 mm);
city models carry physical heights: in Germany normal heights in DHHN2016 / DHHN92 (quasigeoid
GCG2016 / GCG2011) or normal-orthometric "NN" heights (DHHN12, DHHN85), about 36-50 m below the
ellipsoidal ones. ``model = ellipsoidal - N(lat, lon)`` with ``N`` the geoid undulation (m).

The grid is EGM96 (``egm96_15.gtx``, 15' global grid, Debian's ``proj-data``, installed by
scripts/setup.sh; nothing is downloaded at run time). Accuracy, stated per height system in
:attr:`ModelHeights.accuracy_m`:

- EGM96 height (EPSG:5773): the grid *is* the datum; interpolating the 15' grid costs a few cm
  (up to ~0.1 m in mountains).
- German heights (DHHN2016, DHHN92, DHHN12, DHHN85, SNN76): EGM96 stands in for the German
  quasigeoid GCG2016, which proj-data does not ship; the two differ by about 1 m, up to ~2 m
  (EGM96's own error over Europe plus the German datum's offset). Not measured here.
- Any other vertical CRS, or none stated: heights taken as above the geoid (EGM96), ~2 m where
  the datum is tied to mean sea level, unverified.
- A 3D geographic model CRS (EPSG:4979, EPSG:4937): ellipsoidal heights, no conversion.

The grid is named by its path in a PROJ pipeline, never found through a CRS pair: PROJ silently
replaces a CRS pair's missing grid by a "ballpark" 0 m, a pipeline fails loudly.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyproj
from pyproj.exceptions import CRSError, ProjError

from cityar_import.errors import CityImportError

GEOID_GRID = "egm96_15.gtx"
# Debian's proj-data; the PROJ data dirs named in the environment and pyproj's own come first.
_SYSTEM_PROJ_DIR = Path("/usr/share/proj")
EGM96_HEIGHT = 5773
GERMAN_HEIGHTS = frozenset({7837, 5783, 7699, 5784, 5785})
GERMAN_ACCURACY_M = 2.0
UNSTATED_ACCURACY_M = 2.0
EGM96_ACCURACY_M = 0.1


def geoid_grid_path() -> Path:
    """The EGM96 grid file; CityImportError naming what to install when it is nowhere."""
    dirs = [
        *(os.environ.get(v, "") for v in ("PROJ_DATA", "PROJ_LIB")),
        pyproj.datadir.get_data_dir(),
    ]
    candidates = [Path(d) for v in dirs for d in v.split(os.pathsep) if d] + [_SYSTEM_PROJ_DIR]
    for folder in candidates:
        if (folder / GEOID_GRID).is_file():
            return folder / GEOID_GRID
    raise CityImportError(
        f"geoid grid {GEOID_GRID} not found in {', '.join(map(str, candidates))}: install "
        "Debian's proj-data (bash scripts/setup.sh) to convert GNSS heights"
    )


@functools.cache
def _undulation_transformer() -> pyproj.Transformer:
    try:
        return pyproj.Transformer.from_pipeline(
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            f"+step +proj=vgridshift +grids={geoid_grid_path()} +multiplier=1 "
            "+step +proj=unitconvert +xy_in=rad +xy_out=deg"
        )
    except ProjError as err:
        raise CityImportError(f"geoid grid {GEOID_GRID} unreadable: {err}") from None


def geoid_undulation_m(lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike) -> np.ndarray:
    """EGM96 geoid undulation ``N`` (m, geoid above the ellipsoid) at WGS84 degrees."""
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    _, _, n_m = _undulation_transformer().transform(
        lon, lat, np.zeros(np.broadcast(lat, lon).shape)
    )
    n_m = np.asarray(n_m, np.float64)
    if not np.isfinite(n_m).all():
        raise CityImportError(f"no geoid undulation at lat {lat_deg}, lon {lon_deg} (degrees)")
    return n_m


def _is_ellipsoidal(vertical_srid: int) -> bool:
    try:
        crs = pyproj.CRS.from_epsg(vertical_srid)
    except CRSError:
        return False
    return crs.is_geographic and len(crs.axis_info) == 3


@dataclass(frozen=True)
class ModelHeights:
    """Converts between ellipsoidal heights (m) and the model's heights (m, its vertical CRS
    ``vertical_srid``; 0 = not stated). ``through_geoid``: whether EGM96 is applied (False for
    ellipsoidal model heights); ``accuracy_m``: about how far the converted height can be off
    from the model's datum (1 sigma-ish, the grid's, not the GNSS's); ``description`` says it
    in words for a log line."""

    vertical_srid: int
    through_geoid: bool
    accuracy_m: float
    description: str

    def model_height_m(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, ellipsoidal_height_m: npt.ArrayLike
    ) -> np.ndarray:
        """The model's height (m) of a WGS84 position with an ellipsoidal height (m)."""
        h = np.asarray(ellipsoidal_height_m, np.float64)
        return h - geoid_undulation_m(lat_deg, lon_deg) if self.through_geoid else h

    def ellipsoidal_height_m(
        self, lat_deg: npt.ArrayLike, lon_deg: npt.ArrayLike, model_height_m: npt.ArrayLike
    ) -> np.ndarray:
        """The ellipsoidal height (m), what a phone reports, of a model height (m)."""
        h = np.asarray(model_height_m, np.float64)
        return h + geoid_undulation_m(lat_deg, lon_deg) if self.through_geoid else h


def model_heights(vertical_srid: int) -> ModelHeights:
    """The conversion for a model whose heights are in EPSG:``vertical_srid`` (0: not stated).
    CityImportError when the geoid grid is missing (checked here, not at the first fix)."""
    if vertical_srid and _is_ellipsoidal(vertical_srid):
        return ModelHeights(vertical_srid, False, 0.0, f"EPSG:{vertical_srid}: ellipsoidal")
    geoid_undulation_m(0.0, 0.0)
    if vertical_srid == EGM96_HEIGHT:
        accuracy, how = EGM96_ACCURACY_M, "EGM96 heights through the EGM96 grid"
    elif vertical_srid in GERMAN_HEIGHTS:
        accuracy = GERMAN_ACCURACY_M
        how = "German heights through EGM96 (not the quasigeoid GCG2016)"
    elif vertical_srid:
        accuracy, how = UNSTATED_ACCURACY_M, "heights above the geoid through EGM96 (unverified)"
    else:
        accuracy = UNSTATED_ACCURACY_M
        how = "no vertical CRS stated: heights taken as above the geoid, through EGM96"
    name = f"EPSG:{vertical_srid}" if vertical_srid else "model heights"
    return ModelHeights(vertical_srid, True, accuracy, f"{name}: {how}, ±{accuracy:g} m")
