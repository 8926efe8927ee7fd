"""A damaged city database, reported as what it is: a StoreError naming the file.

The store trusts what it reads (``cityar import`` wrote it). A damaged file breaks that trust:
SQLite reports the damage it notices (a truncated file, pages overwritten: "database disk image
is malformed", which :class:`~cityar_store.store_connection.StoreConnection` already turns into
StoreError), but damage inside a record it does not notice reaches Python as a value of the
wrong type, size or encoding (a BLOB cut short, a count gone negative, text that is no UTF-8),
and the decoding of it then fails with whatever numpy, shapely, json or sqlite3 raise. Every
read of :class:`~cityar_store.city_store.CityStore` runs under :func:`reading`, so a caller (a
node at start-up, a service call, a command) sees StoreError, never a traceback from deep in
the decoding.
"""

from __future__ import annotations

import functools
import sqlite3
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Concatenate, ParamSpec, Protocol, TypeVar

import shapely.errors

from cityar_store.errors import StoreError

_REMEDY = "import it again (`cityar import FILE --db DB --replace`)"

# What decoding a wrong value raises. Not caught: MemoryError and the errors of the program
# itself (NameError, AssertionError, …): those are no sign of a damaged file.
DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    sqlite3.Error,
    ValueError,  # UnicodeDecodeError, json's JSONDecodeError, numpy's shape and count errors
    TypeError,  # NULL or a BLOB where a number is expected
    IndexError,
    KeyError,
    AttributeError,  # NULL where text is expected
    ArithmeticError,
    struct.error,
    shapely.errors.ShapelyError,  # a WKB that GEOS cannot read
)


@contextmanager
def reading(path: Path) -> Iterator[None]:
    """Run a read of the database at ``path``; an error of :data:`DAMAGE_ERRORS` becomes
    StoreError naming the file (the original is its ``__cause__``). StoreError passes."""
    try:
        yield
    except StoreError:
        raise
    except DAMAGE_ERRORS as err:
        raise StoreError(
            f"reading the city database {path} failed ({type(err).__name__}: {err}): the file "
            f"looks damaged; {_REMEDY}"
        ) from err


def is_damage(err: sqlite3.Error) -> bool:
    """Whether SQLite found the file damaged ("database disk image is malformed")."""
    return getattr(err, "sqlite_errorname", "") == "SQLITE_CORRUPT"


def sqlite_failure(path: Path, what: str, err: sqlite3.Error) -> StoreError:
    """StoreError for an sqlite3 error while ``what`` (e.g. "query") on ``path``; for a damaged
    file it says so, and what to do about it."""
    message = f"{what} on {path} failed: {err}"
    if is_damage(err):
        message += f": the file is damaged; {_REMEDY}"
    return StoreError(message)


class _HasPath(Protocol):
    path: Path


S = TypeVar("S", bound=_HasPath)
P = ParamSpec("P")
R = TypeVar("R")


def reports_damage(method: Callable[Concatenate[S, P], R]) -> Callable[Concatenate[S, P], R]:
    """A method of an object with ``path`` (the database) run under :func:`reading`."""

    @functools.wraps(method)
    def call(self: S, /, *args: P.args, **kwargs: P.kwargs) -> R:
        with reading(self.path):
            return method(self, *args, **kwargs)

    return call
