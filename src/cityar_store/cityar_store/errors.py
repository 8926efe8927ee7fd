"""The one error type of cityar_store."""

from __future__ import annotations


class StoreError(Exception):
    """A city-database request that cannot be answered: missing DB, unknown id, position outside
    every city model, or a database that lacks what the store needs. The message says which."""
