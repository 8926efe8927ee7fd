"""Everything the database knows of one object: its columns, decoded attributes, addresses,
materials and the chain of its parents."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from cityar_store.store_backend import StoreDatabase


@dataclass(frozen=True)
class ObjectInfo:
    """Everything the database knows of one object.

    ``info`` holds the object's columns (bbox in the model CRS, m), ``attributes`` and
    ``generic_attributes`` decoded from JSON, ``addresses`` and ``materials`` (lists of dicts);
    ``parent_chain`` the gml:ids from its parent up to its city model.
    """

    gml_id: str
    object_class: str
    info: dict[str, Any]
    parent_chain: list[str]


def object_info(db: StoreDatabase, gml_id: str) -> ObjectInfo:
    """All columns, attributes, generic attributes, addresses, materials and parent chain;
    StoreError for an unknown gml:id."""
    key, object_class, table = db.object_row(gml_id)
    info = db.query_dicts(f"SELECT * FROM {table} WHERE id = ?", (key,))[0]
    for column in ("attributes", "generic_attributes"):
        if isinstance(info.get(column), str):
            info[column] = json.loads(info[column])
    info["addresses"] = _addresses(db, key)
    info["materials"] = _object_materials(db, key)
    return ObjectInfo(gml_id, object_class, info, _parent_chain(db, key, table))


def _addresses(db: StoreDatabase, key: int) -> list[dict[str, Any]]:
    return db.query_dicts(
        "SELECT gml_id, country, locality, thoroughfare, house_number, postal_code, formatted "
        "FROM addresses WHERE parent_id = ?",
        (key,),
    )


def _object_materials(db: StoreDatabase, key: int) -> list[dict[str, Any]]:
    return db.query_dicts(
        "SELECT gml_id, class, theme, diffuse_r, diffuse_g, diffuse_b, transparency, "
        "shininess FROM appearances WHERE id IN "
        "(SELECT DISTINCT material_id FROM geometries WHERE object_id = ?)",
        (key,),
    )


def _parent_chain(db: StoreDatabase, key: int, table: str) -> list[str]:
    chain: list[str] = []
    seen = {key}
    parent = db.query(f"SELECT parent_id FROM {table} WHERE id = ?", (key,))[0][0]
    while parent is not None and parent not in seen:
        seen.add(parent)
        rows = db.query("SELECT gml_id, table_name FROM objects WHERE id = ?", (parent,))
        if not rows:
            break
        gml_id, parent_table = rows[0]
        chain.append(gml_id)
        parent = db.query(f"SELECT parent_id FROM {parent_table} WHERE id = ?", (parent,))[0][0]
    return chain
