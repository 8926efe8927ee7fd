"""The one error type of cityar_import: its message says what failed and where."""

from __future__ import annotations


class CityImportError(Exception):
    """An import or database error a user can act on (bad file, bad CRS, unreadable DB)."""


class CityGMLSyntaxError(CityImportError):
    """Malformed or hostile XML; the message reads ``file:line:col: reason`` (a CityGML 3.0 ring
    whose coordinates are unreadable: ``file:line: reason``, the line of its gml:posList)."""


class CityJSONSyntaxError(CityImportError):
    """Malformed CityJSON / CityJSONSeq; the message reads ``file:line:col: reason`` for a JSON
    syntax error, ``file: JSON path: reason`` (a CityJSON file) or ``file:line: JSON path: reason``
    (a CityJSONSeq line) for content that is not CityJSON."""
