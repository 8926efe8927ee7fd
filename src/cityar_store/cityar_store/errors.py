"""The one error type of cityar_store."""

from __future__ import annotations


class StoreError(Exception):
    """A city-database request that cannot be answered: missing or damaged DB, unknown id, a
    position that is not finite, or a database that lacks what the store needs. The message says
    which (and names the file where the database is the cause)."""
