"""What CityGML 3.0 calls differently: its names mapped onto the schema's, for the one reader.

The streaming reader (citygml_reader.py) reads CityGML 1.0, 2.0 and 3.0 alike, by local name;
these are the 3.0 names it needs besides (the schema, schema.py, is CityGML 2.0's Table 4.1):

- **Feature properties.** A 3.0 space holds its boundary surfaces in ``core:boundary`` (2.0:
  ``bldg:boundedBy``), a construction surface its openings' surfaces in ``con:fillingSurface``, a
  constructive element its Door / Window in ``con:filling``; a Building its parts, rooms,
  installations, furniture, constructive elements and subdivisions in ``bldg:buildingPart``,
  ``bldg:buildingRoom``, ``bldg:buildingInstallation``, ``bldg:buildingFurniture``,
  ``bldg:buildingConstructiveElement``, ``bldg:buildingSubdivision``.
- **Classes.** ``bldg:BuildingRoom`` is the schema's Room, ``con:DoorSurface`` /
  ``con:WindowSurface`` (an opening as a surface of its wall) its Door / Window, as ``con:Door``
  / ``con:Window`` (an opening as a space) are; a door's or window's own opening surfaces are
  that opening (their polygons go to it). ``bldg:Storey`` and ``bldg:BuildingUnit`` (logical
  subdivisions) have no table: they are skipped and counted, their stored children kept under
  the nearest stored ancestor.
- **Properties** skipped and counted, never stored as attributes: ``dynamizer`` (Dynamizers,
  time series), ``pointCloud``.
- **Values** the schema's typed columns take from 2.0 names: ``con:height`` with status
  ``measured`` from the lowest ground point to the highest roof edge (or point) is
  ``measuredHeight``; the year of ``con:dateOfConstruction`` / ``con:dateOfDemolition`` is
  ``yearOfConstruction`` / ``yearOfDemolition``.
- **Addresses** in xAL 3 (``xAL:Country/xAL:NameElement``, ``xAL:Thoroughfare/xAL:Number``,
  ``xAL:PostCode/xAL:Identifier``, …) as the address columns.
- **CRS.** A ``core:engineeringCRS`` (a local CRS defined in the file) is kept as the CityModel's
  ``engineeringCRS`` attribute; its coordinates are not transformed.
"""

from __future__ import annotations

import re

from lxml import etree

from cityar_import.gml_geometry import local_name
from cityar_import.schema import TABLE_OF_CLASS

VERSION = "3.0"
XAL3_NAMESPACE = "urn:oasis:names:tc:ciq:xal:3"

FEATURE_PROPERTIES = frozenset(
    {
        "boundary",
        "fillingSurface",
        "filling",
        "buildingPart",
        "buildingRoom",
        "buildingInstallation",
        "buildingFurniture",
        "buildingConstructiveElement",
        "buildingSubdivision",
        "storey",
        "address",
        "reliefComponent",
        "bridgePart",
        "bridgeRoom",
        "bridgeInstallation",
        "bridgeConstructiveElement",
        "bridgeFurniture",
        "tunnelPart",
        "hollowSpace",
        "tunnelInstallation",
        "tunnelConstructiveElement",
        "tunnelFurniture",
        "section",
        "intersection",
        "trafficSpace",
        "auxiliaryTrafficSpace",
        "clearanceSpace",
        "hole",
        "marking",
    }
)
SKIPPED_PROPERTIES = frozenset({"dynamizer", "pointCloud"})

# 3.0 class -> the schema class it is stored as, where the names differ.
RENAMED = {"BuildingRoom": "Room", "DoorSurface": "Door", "WindowSurface": "Window"}
# Classes not stored whose stored children are kept under their nearest stored ancestor.
PASSED_THROUGH = frozenset({"Storey", "BuildingUnit"})
OPENINGS = frozenset({"Door", "Window"})


def is_citygml3(namespace: str) -> bool:
    """Whether ``namespace`` is one of CityGML 3.0's (core, building, construction, …)."""
    return namespace.startswith("http://www.opengis.net/citygml/") and namespace.endswith("/3.0")


def stored_classes() -> dict[str, str]:
    """Local name of a 3.0 feature -> the schema class it is stored as ("" for PASSED_THROUGH)."""
    classes = {c: c for c in TABLE_OF_CLASS if c != "CityModel"}
    classes.update(RENAMED)
    classes.update(dict.fromkeys(PASSED_THROUGH, ""))
    return classes


def _children(el: etree._Element) -> dict[str, list[etree._Element]]:
    out: dict[str, list[etree._Element]] = {}
    for sub in el:
        if type(sub.tag) is str:
            out.setdefault(local_name(sub.tag), []).append(sub)
    return out


def _first_text(elements: list[etree._Element] | None) -> str:
    for el in elements or ():
        text = (el.text or "").strip()
        if text:
            return text
    return ""


def _year(el: etree._Element) -> str | None:
    m = re.match(r"\s*(-?\d{4})", el.text or "")
    return m.group(1) if m else None


_YEARS = {"dateOfConstruction": "yearOfConstruction", "dateOfDemolition": "yearOfDemolition"}
_HIGH_REFERENCES = frozenset({"highestRoofEdge", "highestPoint"})


def derived_attribute(name: str, el: etree._Element) -> tuple[str, object] | None:
    """The 2.0 attribute a 3.0 property gives the typed columns: (name, value), or None."""
    year_name = _YEARS.get(name)
    if year_name is not None:
        year = _year(el)
        return None if year is None else (year_name, year)
    if name != "height":
        return None
    for height in el:
        if type(height.tag) is not str or local_name(height.tag) != "Height":
            continue
        parts = _children(height)
        if (
            _first_text(parts.get("status")) == "measured"
            and _first_text(parts.get("lowReference")) == "lowestGroundPoint"
            and _first_text(parts.get("highReference")) in _HIGH_REFERENCES
            and parts.get("value")
        ):
            value = parts["value"][0]
            text = (value.text or "").strip()
            uom = value.get("uom")
            return "measuredHeight", ({"value": text, "uom": uom} if uom else text)
    return None


def xal3_address(address: etree._Element) -> dict[str, str]:
    """An xAL 3 ``xAL:Address`` -> the address columns (country, locality, thoroughfare,
    house_number, postal_code); "" where the address has none."""
    parts = _children(address)

    def names(of: str) -> list[etree._Element]:
        found: list[etree._Element] = []
        for el in parts.get(of, ()):
            found.extend(_children(el).get("NameElement", ()))
        return found

    street = names("Thoroughfare")
    whole = [el for el in street if el.get(f"{{{XAL3_NAMESPACE}}}NameType") == "NameAndType"]
    thoroughfare = _first_text(whole) or " ".join(
        t for t in ((el.text or "").strip() for el in street) if t
    )
    number = ""
    for of in ("Thoroughfare", "Premises"):
        for el in parts.get(of, ()):
            number = number or _first_text(_children(el).get("Number"))
    postal = ""
    for el in parts.get("PostCode", ()):
        postal = postal or _first_text(_children(el).get("Identifier"))
    return {
        "country": _first_text(names("Country")),
        "locality": _first_text(names("Locality")),
        "thoroughfare": thoroughfare,
        "house_number": number,
        "postal_code": postal,
    }


def engineering_crs(prop: etree._Element, id_attribute: str) -> dict[str, str]:
    """A ``core:engineeringCRS`` -> what names and places it: its gml:id, identifier, the anchor
    point (``anchorDefinition``) and the CRS the anchor is given in (its codeSpace)."""
    out: dict[str, str] = {}
    for crs in prop:
        if type(crs.tag) is not str:
            continue
        gml_id = crs.get(id_attribute)
        if gml_id:
            out["gml_id"] = gml_id
        for el in crs.iter():
            if type(el.tag) is not str:
                continue
            name = local_name(el.tag)
            text = (el.text or "").strip()
            if name == "identifier" and el.getparent() is crs and text:
                out["identifier"] = text
            elif name == "anchorDefinition":
                out["anchorDefinition"] = text
                if el.get("codeSpace"):
                    out["anchorCRS"] = el.get("codeSpace", "")
    return out
