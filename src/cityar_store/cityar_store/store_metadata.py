"""What a city database says about itself: schema version, map origin, CRS, bbox, encoding."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from cityar_store.errors import StoreError
from cityar_store.store_backend import StoreDatabase

SUPPORTED_SCHEMA_VERSIONS = (1,)


@dataclass(frozen=True)
class StoreMetadata:
    """``origin_model_m`` (3, float64): the map origin in the model CRS; ``srid``: EPSG code of
    the model CRS (0 unknown); ``bbox_model_m``: 6 floats, model CRS (m); ``utf8``: whether the
    database's text is UTF-8 (the folded render rows rely on it); ``vertical_srid``: EPSG code
    of the heights' CRS (0 not stated, also in databases imported before it was recorded)."""

    origin_model_m: np.ndarray
    srid: int
    bbox_model_m: list[float]
    utf8: bool
    vertical_srid: int = 0


def read_metadata(db: StoreDatabase) -> StoreMetadata:
    """The metadata table, checked; StoreError for a foreign or damaged file or an unsupported
    schema."""
    meta = {k: json.loads(v) for k, v in db.metadata_rows()}
    version = meta.get("schema_version")
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise StoreError(
            f"{db.path} has schema version {version}; this store reads "
            f"{SUPPORTED_SCHEMA_VERSIONS} (re-import it with this version of `cityar import`)"
        )
    origin = np.asarray(meta.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)
    bbox = [float(v) for v in meta.get("bbox") or [0.0] * 6]
    # Every map position is offset by the origin: one that is no 3-vector of numbers (a damaged
    # metadata row) would fail later, in any query, far from its cause.
    if origin.shape != (3,) or not np.isfinite(origin).all() or len(bbox) != 6:
        raise StoreError(
            f"{db.path} has damaged metadata (origin {meta.get('origin')!r}, bbox "
            f"{meta.get('bbox')!r}); import it again with `cityar import`"
        )
    return StoreMetadata(
        origin_model_m=origin,
        srid=int(meta.get("srid") or 0),
        vertical_srid=int(meta.get("vertical_srid") or 0),
        bbox_model_m=bbox,
        utf8=db.text_is_utf8(),
    )
