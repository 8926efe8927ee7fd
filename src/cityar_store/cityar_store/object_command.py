"""`cityar object DB ID`: everything the database knows of one CityGML object."""

from __future__ import annotations

import argparse
import json
import sys

from cityar_store.city_store import open_store
from cityar_store.errors import StoreError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("db", help="city database (from `cityar import`)")
    parser.add_argument("id", help="the object's gml:id")


def run(args: argparse.Namespace) -> int:
    try:
        with open_store(args.db) as store:
            info = store.object_info(args.id)
    except StoreError as err:
        print(f"cityar object: {err}", file=sys.stderr)
        return 1
    out = {
        "id": info.gml_id,
        "class": info.object_class,
        "parent_chain": info.parent_chain,
        "info": info.info,
    }
    print(json.dumps(out, indent=2, default=str))
    return 0
