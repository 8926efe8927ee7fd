"""CityJSON 1.1 / 2.0 and CityJSONSeq reader: the same FeatureBatches as the CityGML reader.

The database writer cannot tell the two readers apart: a CityJSON file becomes the records a
CityGML file with the same content would (citygml_model.py), so everything downstream (rows,
triangulation, the finish) is shared.

- **Files.** A CityJSON file (``.json``, ``.city.json``) is one JSON object and is loaded whole
  with :mod:`json` (memory: a few times the file; streaming a single JSON object is out of
  scope). A CityJSONSeq file (``.jsonl``, ``.city.jsonl``) is read line by line: the first line,
  the ``CityJSON`` header (version, transform, metadata, geometry templates), then one
  ``CityJSONFeature`` a line, each its own FeatureBatch, so memory is bounded by the largest
  feature. A value spread over several lines (a pretty-printed feature) is gathered until its
  brackets close. A sequence without its header line is read with untransformed vertices and no
  CRS (and says so in ``skipped``).
- **Objects.** ``CityObjects`` of the classes the schema stores (schema.TABLE_OF_CLASS: every
  CityJSON type; ``BuildingRoom`` is CityGML's ``Room``, ``TunnelHollowSpace`` its
  ``HollowSpace``, ``TransportSquare`` its ``Square``) become CityObjectRecords, their
  ``gml_id`` the CityJSON id, their parent the first ``parents`` entry that is not a
  ``CityObjectGroup`` (groups are memberships, not composition: a group's ``children``, in 1.x
  its ``members``, with ``children_roles``, are its group_members rows), the roots under the
  CityModel. An object of any other type (``+Extension`` types) is skipped and counted; its
  stored children hang on its nearest stored ancestor.
- **Attributes.** The CityGML thematic names (``measuredHeight``, ``roofType``, ``function``,
  ``yearOfConstruction``, …) go to ``attributes`` (and so to the typed columns), every other
  attribute, and every unknown member of a CityObject (extension properties), to
  ``generic_attributes``, as in a CityGML file where they would be generic attributes.
  ``address`` entries become Address children; ``geographicalExtent`` is the envelope.
- **Geometry.** MultiSurface, CompositeSurface, Solid, MultiSolid and CompositeSolid: each
  surface one polygon, rings outer first, vertex indices resolved against ``vertices`` ×
  ``transform.scale`` + ``transform.translate``. ``lod`` ``"2.2"`` is LOD 2 in the records; the
  exact LOD stays in the property, ``lod2.2Solid``. Each ``semantics.surfaces`` entry of a stored
  boundary-surface or opening class (WallSurface, RoofSurface, …, Door, Window) becomes a child
  object holding the polygons whose ``semantics.values`` name it (CityGML's boundedBy; also a
  road's TrafficArea, AuxiliaryTrafficArea, ``TransportationMarking`` as ``Marking``,
  ``TransportationHole`` as ``HoleSurface``, a water body's WaterSurface, …), an
  opening with a ``parent`` the child of that surface; a surface of any other type leaves its
  polygons with its parent surface or the object (counted). In a TINRelief a surface of three
  vertices is a Triangle (terrain_triangles). MultiPoint and MultiLineString are counted, not
  stored (as curves and points in CityGML). A ``GeometryInstance`` is expanded: its template's
  surfaces × ``transformationMatrix`` (4×4, row-major) + the reference point.
- **Appearance.** Materials and textures become X3DMaterial / ParameterizedTexture records, one
  per (theme, material or texture) the file uses, targeting the polygons that use them (which
  get the gml:id ``<object id>.geometry[i].boundaries[…]``); the default themes first.
- **CRS.** ``metadata.referenceSystem`` (URL or URN) is the srsName the importer resolves
  (srs.py; a compound CRS such as EPSG:7415 resolves to its horizontal part, EPSG:28992).

Malformed input raises CityJSONSyntaxError naming the file and the line and column (JSON
syntax), or the JSON path (``CityObjects["b1"].geometry[0].boundaries[0][2][3]``), in a
CityJSONSeq with the line. Wrong appearance references are counted in ``skipped`` instead: they
cost a colour, not geometry.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import BinaryIO, NoReturn

import numpy as np

from cityar_import.citygml_model import AppearanceRecord, CityObjectRecord, PolygonRecord
from cityar_import.citygml_reader import FeatureBatch
from cityar_import.errors import CityImportError, CityJSONSyntaxError
from cityar_import.schema import TABLE_OF_CLASS

_CHUNK_BYTES = 1 << 20
_SNIFF_BYTES = 1 << 16
_CITYJSON_HEAD = re.compile(rb'"type"\s*:\s*"CityJSON')
_SUPPORTED_VERSIONS = ("1.0", "1.1", "2.0")
# Geometry type -> nesting levels of its boundaries above the surfaces.
_SURFACE_LEVELS = {
    "MultiSurface": 1,
    "CompositeSurface": 1,
    "Solid": 2,
    "MultiSolid": 3,
    "CompositeSolid": 3,
}
_NON_SURFACES = {"MultiPoint", "MultiLineString"}
# CityJSON type -> schema class where the names differ.
_RENAMED = {
    "BuildingRoom": "Room",
    "TunnelHollowSpace": "HollowSpace",
    "TransportSquare": "Square",
    "TransportationMarking": "Marking",
    "TransportationHole": "HoleSurface",
}
_SEMANTIC_TABLES = {"boundary_surfaces", "openings", "traffic_areas", "water_surfaces"}
# Every other table of the schema holds CityObjects of their own.
_OBJECT_TABLES = (
    frozenset(TABLE_OF_CLASS.values()) - _SEMANTIC_TABLES - {"city_models", "addresses"}
)
# Attribute names CityGML defines for the classes stored (the rest are generic attributes there).
_THEMATIC = frozenset(
    {
        "class",
        "function",
        "usage",
        "yearOfConstruction",
        "yearOfDemolition",
        "roofType",
        "measuredHeight",
        "storeysAboveGround",
        "storeysBelowGround",
        "storeyHeightsAboveGround",
        "storeyHeightsBelowGround",
        "creationDate",
        "terminationDate",
        "relativeToTerrain",
        "relativeToWater",
        # Bridges, transportation, vegetation, water (the typed columns of their tables).
        "isMovable",
        "surfaceMaterial",
        "species",
        "trunkDiameter",
        "crownDiameter",
        "averageHeight",
        "waterLevel",
    }
)
# Members of a CityObject read here; any other (an extension's) is kept as a generic attribute.
_OBJECT_KEYS = frozenset(
    {
        "type",
        "attributes",
        "geometry",
        "children",
        "parents",
        "geographicalExtent",
        "address",
        "children_roles",
        "members",
    }
)
# Members of the CityJSON object read here; any other is a generic attribute of the CityModel.
_ROOT_KEYS = frozenset(
    {
        "type",
        "version",
        "CityObjects",
        "vertices",
        "transform",
        "metadata",
        "appearance",
        "geometry-templates",
        "id",
    }
)
_ADDRESS_KEYS: dict[str, tuple[str, ...]] = {
    "country": ("CountryName", "Country", "country"),
    "locality": ("LocalityName", "Locality", "locality", "City", "city"),
    "thoroughfare": ("ThoroughfareName", "Thoroughfare", "street", "Street"),
    "house_number": ("ThoroughfareNumber", "HouseNumber", "PremiseNumber", "houseNumber"),
    "postal_code": ("PostalCode", "PostalCodeNumber", "Postcode", "postalCode", "postcode"),
}
_MIME_TYPES = {"PNG": "image/png", "JPG": "image/jpeg", "JPEG": "image/jpeg"}
_NO_HEADER = "CityJSON header (missing: vertices read untransformed, no CRS)"
# A JSON string on one line (JSON strings hold no raw line breaks).
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def is_cityjson(path: Path) -> bool:
    """Whether ``path`` goes to this reader: a ``.json`` / ``.jsonl`` name (``.city.json``,
    ``.city.jsonl`` included), or content starting with ``{`` and naming ``"type": "CityJSON"``
    (or ``CityJSONFeature``) near its start."""
    if Path(path).name.lower().endswith((".json", ".jsonl")):
        return True
    try:
        with Path(path).open("rb") as f:
            head = f.read(_SNIFF_BYTES)
    except OSError:
        return False
    head = head.removeprefix(b"\xef\xbb\xbf").lstrip()
    return head.startswith(b"{") and _CITYJSON_HEAD.search(head) is not None


def _short(value: object) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def _index(path: tuple[int, ...]) -> str:
    return "".join(f"[{i}]" for i in path)


def _object_path(oid: str) -> str:
    return f"CityObjects[{json.dumps(oid, ensure_ascii=False)}]"


def _is_number(value: object) -> bool:
    return type(value) in (int, float)


def _lod(raw: object) -> tuple[str | None, int | None]:
    """CityJSON lod (``"2.2"``, ``2`` in 1.0 files) -> (its text, its integer part)."""
    if raw is None or type(raw) not in (str, int, float):
        return None, None
    text = str(raw)
    m = re.match(r"\s*(\d+)", text)
    return text, int(m.group(1)) if m else None


def _extent(raw: object) -> tuple[float, float, float, float, float, float] | None:
    if type(raw) is not list or len(raw) != 6 or not all(_is_number(v) for v in raw):
        return None
    values = np.array(raw, dtype=np.float64)
    if not np.isfinite(values).all():
        return None
    lo = np.minimum(values[:3], values[3:]).tolist()
    hi = np.maximum(values[:3], values[3:]).tolist()
    return (lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])


def _depth(line: bytes) -> int:
    """Brackets a line opens minus those it closes, outside strings."""
    bare = _JSON_STRING.sub(b"", line)
    return bare.count(b"{") + bare.count(b"[") - bare.count(b"}") - bare.count(b"]")


class _NestingError(Exception):
    """A ``values`` array whose nesting does not follow the boundaries'."""


def _value_at(values: object, path: tuple[int, ...]) -> object:
    """The entry of a semantics / material / texture ``values`` array for the surface at
    ``path`` (None where the array is null or shorter there)."""
    node = values
    for i in path:
        if node is None:
            return None
        if type(node) is not list:
            raise _NestingError
        if i >= len(node):
            return None
        node = node[i]
    return node


@dataclass(slots=True)
class _Surface:
    """One surface of a geometry: where it sits in the boundaries, its rings (N, 3)."""

    path: tuple[int, ...]
    rings: list[np.ndarray]


@dataclass
class _Appearance:
    """A file's (or a feature's) ``appearance``: what its geometries' indices point into."""

    materials: list[dict[str, object]]
    textures: list[dict[str, object]]
    uv: np.ndarray
    default_material: str | None
    default_texture: str | None
    # By (theme, material index): the polygons' gml:ids.
    material_targets: dict[tuple[str, int], list[str]] = field(default_factory=dict)
    # By (theme, texture index): (polygon gml:id, ring gml:id, (K, 2) float32 coordinates).
    texture_targets: dict[tuple[str, int], list[tuple[str, str | None, np.ndarray | None]]] = field(
        default_factory=dict
    )


def _themes_first(keys: list[tuple[str, int]], default: str | None) -> list[tuple[str, int]]:
    return sorted(keys, key=lambda key: key[0] != default)


def _colour(value: object) -> str | None:
    if type(value) is list and value and all(_is_number(v) for v in value):
        return " ".join(str(float(v)) for v in value)
    return None


def _material_fields(material: dict[str, object]) -> dict[str, object]:
    fields: dict[str, object] = {}
    for key in ("ambientIntensity", "shininess", "transparency"):
        if _is_number(material.get(key)):
            fields[key] = str(material[key])
    for key in ("diffuseColor", "emissiveColor", "specularColor"):
        colour = _colour(material.get(key))
        if colour is not None:
            fields[key] = colour
    if type(material.get("isSmooth")) is bool:
        fields["isSmooth"] = "true" if material["isSmooth"] else "false"
    return fields


def _texture_fields(texture: dict[str, object]) -> dict[str, object]:
    fields: dict[str, object] = {}
    if type(texture.get("image")) is str:
        fields["imageURI"] = texture["image"]
    kind = texture.get("type")
    if type(kind) is str and kind.upper() in _MIME_TYPES:
        fields["mimeType"] = _MIME_TYPES[kind.upper()]
    for key in ("textureType", "wrapMode"):
        if type(texture.get(key)) is str:
            fields[key] = texture[key]
    colour = _colour(texture.get("borderColor"))
    if colour is not None:
        fields["borderColor"] = colour
    return fields


def _attributes(raw: dict[str, object], record: CityObjectRecord) -> None:
    """CityGML thematic names -> ``attributes`` (lists of values), the rest -> generic."""
    for name, value in raw.items():
        if name in _THEMATIC:
            values = [v for v in (value if type(value) is list else [value]) if v is not None]
            if values:
                record.attributes[name] = values
        else:
            record.generic_attributes[name] = value


class CityJSONReader:
    """Streams one CityJSON or CityJSONSeq file into FeatureBatches (see the module docstring).

    After iteration, as CityGMLReader: ``version`` (``"CityJSON 2.0"``), ``srs_names``
    (``metadata.referenceSystem``), ``skipped`` (what was not stored, by name, with counts).
    """

    def __init__(self, path: Path, on_chunk: Callable[[bytes], None] | None = None) -> None:
        self.path = Path(path)
        self._on_chunk = on_chunk
        self.version: str | None = None
        self.skipped: Counter[str] = Counter()
        self.model: CityObjectRecord | None = None
        self._srs: Counter[str] = Counter()
        self._line: int | None = None  # the CityJSONSeq line being read
        self._header_line: int | None = None
        self._transform: tuple[np.ndarray, np.ndarray] | None = None
        self._vertices: np.ndarray = np.zeros((0, 3))
        self._templates_raw: object = None
        self._templates: tuple[list[object], np.ndarray, dict[int, tuple | None]] | None = None
        self._header_appearance: _Appearance | None = None
        self._appearance: _Appearance | None = None

    @property
    def srs_names(self) -> Counter[str]:
        """CRS names the file gives (``metadata.referenceSystem``), with counts."""
        return Counter(dict(self._srs))

    def __iter__(self) -> Iterator[FeatureBatch]:
        if self.path.name.lower().endswith(".jsonl"):
            yield from self._read_sequence(report=True)
        else:
            yield from self._read_file()

    # -- errors ---------------------------------------------------------------------------------

    def _fail(self, where: str, reason: str) -> NoReturn:
        line = f":{self._line}" if self._line is not None else ""
        raise CityJSONSyntaxError(f"{self.path}{line}: {where}: {reason}")

    def _syntax_error(self, err: json.JSONDecodeError, first_line: int = 1) -> NoReturn:
        line = first_line + err.lineno - 1
        ends = " (the text ends here: truncated?)" if err.pos >= len(err.doc.rstrip()) else ""
        raise CityJSONSyntaxError(f"{self.path}:{line}:{err.colno}: {err.msg}{ends}") from None

    # -- the two file forms ---------------------------------------------------------------------

    def _read_file(self) -> Iterator[FeatureBatch]:
        chunks = []
        with self.path.open("rb") as f:
            while chunk := f.read(_CHUNK_BYTES):
                if self._on_chunk is not None:
                    self._on_chunk(chunk)
                chunks.append(chunk)
        data = b"".join(chunks)
        del chunks
        if not data.strip():
            raise CityJSONSyntaxError(f"{self.path}:1:1: the file is empty")
        try:
            doc = json.loads(data)
        except UnicodeDecodeError as err:
            raise CityJSONSyntaxError(f"{self.path}:1:1: not UTF-8 text ({err.reason})") from None
        except json.JSONDecodeError as err:
            if err.msg == "Extra data":  # a CityJSONSeq under a .json name
                del data
                yield from self._read_sequence(report=False)
                return
            self._syntax_error(err)
        del data
        if type(doc) is not dict:
            self._fail("(root)", f"expected a JSON object, got {_short(doc)}")
        kind = doc.get("type")
        if kind == "CityJSONFeature":
            yield from self._headless(doc)
            return
        if kind != "CityJSON":
            raise CityImportError(
                f'{self.path}: not a CityJSON file: its "type" is {_short(kind)}, expected '
                '"CityJSON" (or "CityJSONFeature")'
            )
        self._header(doc)
        assert self.model is not None
        yield FeatureBatch(objects=[self.model])
        if "vertices" not in doc:
            self._fail("vertices", "missing")
        if "CityObjects" not in doc:
            self._fail("CityObjects", "missing")
        self._vertices = self._vertex_array(doc["vertices"], self._transform, "vertices")
        self._appearance = self._header_appearance
        for tree in self._trees(doc["CityObjects"]):
            yield FeatureBatch(objects=tree)
        appearances = self._appearance_records()
        if appearances:
            yield FeatureBatch(appearances=appearances)

    def _read_sequence(self, report: bool) -> Iterator[FeatureBatch]:
        with self.path.open("rb") as raw:
            values = self._sequence_values(raw, report)
            first = next(values, None)
            if first is None:
                raise CityJSONSyntaxError(f"{self.path}:1:1: the file is empty")
            self._line, doc = first
            if type(doc) is not dict:
                self._fail("(root)", f"expected a JSON object, got {_short(doc)}")
            kind = doc.get("type")
            if kind == "CityJSONFeature":
                yield from self._headless(doc)
            elif kind == "CityJSON":
                self._header_line = self._line
                self._header(doc)
                assert self.model is not None
                yield FeatureBatch(objects=[self.model])
                if doc.get("CityObjects"):  # empty in a CityJSONSeq header, but if not
                    yield self._feature(doc)
            else:
                raise CityImportError(
                    f"{self.path}:{self._line}: not a CityJSONSeq file: the first line's "
                    f'"type" is {_short(kind)}, expected "CityJSON"'
                )
            for self._line, doc in values:
                if type(doc) is not dict or doc.get("type") != "CityJSONFeature":
                    got = doc.get("type") if type(doc) is dict else doc
                    self._fail("(root)", f"expected a CityJSONFeature, got {_short(got)}")
                yield self._feature(doc)

    def _sequence_values(self, raw: BinaryIO, report: bool) -> Iterator[tuple[int, object]]:
        """(first line, value) of each JSON value of a CityJSONSeq file, one a line, or spread
        over lines where a line leaves brackets open."""
        pending: list[bytes] = []
        start = 0
        depth = 0
        for lineno, line in enumerate(raw, start=1):
            if report and self._on_chunk is not None:
                self._on_chunk(line)
            if pending:
                if line.lstrip().startswith(b"{") and self._complete_value(line):
                    raise CityJSONSyntaxError(
                        f"{self.path}:{start}: the JSON value starting on this line is not "
                        f"complete where line {lineno} starts a new one (truncated line?)"
                    )
                pending.append(line)
                depth += _depth(line)
                if depth > 0:
                    continue
                text = b"".join(pending)
                pending = []
                yield start, self._loads(text, start)
                continue
            if not line.strip():
                continue
            try:
                value = json.loads(line)
            except UnicodeDecodeError as err:
                raise CityJSONSyntaxError(
                    f"{self.path}:{lineno}: not UTF-8 text ({err.reason})"
                ) from None
            except json.JSONDecodeError as err:
                depth = _depth(line)
                if err.pos < len(err.doc.rstrip()) or depth <= 0:
                    self._syntax_error(err, lineno)
                pending, start = [line], lineno  # a value spread over several lines
                continue
            yield lineno, value
        if pending:
            raise CityJSONSyntaxError(
                f"{self.path}:{start}: the JSON value starting on this line is not closed at "
                "the end of the file (truncated?)"
            )

    @staticmethod
    def _complete_value(line: bytes) -> bool:
        try:
            value = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            return False
        return type(value) is dict and value.get("type") in ("CityJSON", "CityJSONFeature")

    def _loads(self, text: bytes, first_line: int) -> object:
        try:
            return json.loads(text)
        except UnicodeDecodeError as err:
            raise CityJSONSyntaxError(
                f"{self.path}:{first_line}: not UTF-8 text ({err.reason})"
            ) from None
        except json.JSONDecodeError as err:
            self._syntax_error(err, first_line)

    def _headless(self, doc: dict[str, object]) -> Iterator[FeatureBatch]:
        """A CityJSONFeature without the header line before it."""
        self.skipped[_NO_HEADER] += 1
        self.version = "CityJSON"
        self.model = CityObjectRecord(cls="CityModel", gml_id=None, parent=None)
        yield FeatureBatch(objects=[self.model])
        yield self._feature(doc)

    # -- header ---------------------------------------------------------------------------------

    def _header(self, doc: dict[str, object]) -> None:
        """Version, transform, CRS, templates, appearance and the CityModel of a CityJSON
        object (a file, or a CityJSONSeq's first line)."""
        version = doc.get("version")
        if version is None:
            self._fail("version", "missing")
        if version not in _SUPPORTED_VERSIONS:
            raise CityImportError(
                f"{self.path}: CityJSON version {_short(version)} is not supported "
                '("1.1" and "2.0" are, "1.0" is read as "1.1")'
            )
        self.version = f"CityJSON {version}"
        self._transform = self._parse_transform(doc.get("transform"))
        self._templates_raw = doc.get("geometry-templates")
        self._header_appearance = self._parse_appearance(doc.get("appearance"))
        metadata = doc.get("metadata", {})
        if type(metadata) is not dict:
            self._fail("metadata", "expected a JSON object")
        identifier = metadata.get("identifier")
        model = CityObjectRecord(
            cls="CityModel", gml_id=identifier if type(identifier) is str else None, parent=None
        )
        title = metadata.get("title")
        if type(title) is str:
            model.names.append(title)
        if "geographicalExtent" in metadata:
            model.envelope = self._envelope(metadata["geographicalExtent"])
        crs = metadata.get("referenceSystem")
        if type(crs) is str and crs.strip():
            self._srs[crs.strip()] += 1
        elif crs is not None:
            self._fail("metadata.referenceSystem", f"expected a CRS name, got {_short(crs)}")
        for key, value in metadata.items():
            if key not in ("identifier", "title", "geographicalExtent"):
                model.attributes[key] = [value]
        for key, value in doc.items():
            if key not in _ROOT_KEYS:
                model.generic_attributes[key] = value
        self.model = model

    def _parse_transform(self, raw: object) -> tuple[np.ndarray, np.ndarray] | None:
        if raw is None:
            return None
        if type(raw) is not dict:
            self._fail("transform", "expected a JSON object with scale and translate")
        parts = []
        for key in ("scale", "translate"):
            value = raw.get(key)
            if type(value) is not list or len(value) != 3 or not all(map(_is_number, value)):
                self._fail(f"transform.{key}", f"expected 3 numbers, got {_short(value)}")
            parts.append(np.array(value, dtype=np.float64))
        return parts[0], parts[1]

    def _envelope(self, raw: object) -> tuple[float, float, float, float, float, float] | None:
        envelope = _extent(raw)
        if envelope is None:
            self.skipped["geographicalExtent (not 6 finite numbers)"] += 1
        return envelope

    def _parse_appearance(self, raw: object) -> _Appearance | None:
        if raw is None:
            return None
        if type(raw) is not dict:
            self.skipped["appearance (not a JSON object)"] += 1
            return None
        lists = []
        for key in ("materials", "textures"):
            value = raw.get(key, [])
            if type(value) is not list or not all(type(v) is dict for v in value):
                self.skipped[f"appearance {key} (not a list of objects)"] += 1
                value = []
            lists.append(value)
        uv = np.zeros((0, 2), np.float32)
        raw_uv = raw.get("vertices-texture", [])
        if raw_uv:
            try:
                uv = np.array(raw_uv, dtype=np.float32).reshape(-1, 2)
            except (ValueError, TypeError):
                self.skipped["appearance vertices-texture (not [u, v] pairs)"] += 1
        defaults = [raw.get(key) for key in ("default-theme-material", "default-theme-texture")]
        return _Appearance(
            lists[0],
            lists[1],
            uv,
            *(d if type(d) is str else None for d in defaults),
        )

    # -- features -------------------------------------------------------------------------------

    def _feature(self, doc: dict[str, object]) -> FeatureBatch:
        """One CityJSONFeature (its own vertices and CityObjects) -> one FeatureBatch."""
        if "CityObjects" not in doc:
            self._fail("CityObjects", "missing")
        self._vertices = self._vertex_array(doc.get("vertices", []), self._transform, "vertices")
        own = self._parse_appearance(doc.get("appearance"))
        header = self._header_appearance
        if own is None and header is not None:
            own = _Appearance(
                header.materials,
                header.textures,
                header.uv,
                header.default_material,
                header.default_texture,
            )
        self._appearance = own
        batch = FeatureBatch()
        for tree in self._trees(doc["CityObjects"]):
            batch.objects.extend(tree)
        batch.appearances = self._appearance_records()
        return batch

    def _vertex_array(
        self, raw: object, transform: tuple[np.ndarray, np.ndarray] | None, where: str
    ) -> np.ndarray:
        if type(raw) is not list:
            self._fail(where, f"expected a list of [x, y, z] vertices, got {_short(raw)}")
        if not raw:
            return np.zeros((0, 3))
        try:
            array = np.array(raw)
        except (ValueError, OverflowError):
            array = None
        if array is None or array.ndim != 2 or array.shape[1] != 3 or array.dtype.kind not in "iuf":
            for k, vertex in enumerate(raw):
                if type(vertex) is not list or len(vertex) != 3 or not all(map(_is_number, vertex)):
                    self._fail(f"{where}[{k}]", f"a vertex is 3 numbers, got {_short(vertex)}")
            self._fail(where, "expected a list of [x, y, z] vertices")
        points = array.astype(np.float64)
        if transform is not None:
            points = points * transform[0] + transform[1]
        return points

    def _trees(self, objects: object) -> Iterator[list[CityObjectRecord]]:
        """The records of each root's tree, parents before children."""
        if type(objects) is not dict:
            self._fail("CityObjects", "expected a JSON object of CityObjects by id")
        for oid, obj in objects.items():
            where = _object_path(oid)
            if type(obj) is not dict:
                self._fail(where, f"a CityObject is a JSON object, got {_short(obj)}")
            if type(obj.get("type")) is not str:
                self._fail(f"{where}.type", f"expected a type name, got {_short(obj.get('type'))}")
            for key in ("parents", "children"):
                ids = obj.get(key)
                if ids is not None and (
                    type(ids) is not list or any(type(i) is not str for i in ids)
                ):
                    self._fail(
                        f"{where}.{key}", f"expected a list of CityObject ids, got {_short(ids)}"
                    )
        groups = {oid for oid, obj in objects.items() if obj["type"] == "CityObjectGroup"}
        parent_of: dict[str, str] = {}
        for oid, obj in objects.items():
            for parent in obj.get("parents") or ():
                if parent != oid and parent in objects and parent not in groups:
                    parent_of[oid] = parent
                    break
        for oid, obj in objects.items():
            if oid in groups:
                continue
            for child in obj.get("children") or ():
                if child != oid and child in objects and child not in parent_of:
                    parent_of[child] = oid
        children: dict[str, list[str]] = {}
        for oid in objects:
            parent = parent_of.get(oid)
            if parent is not None:
                children.setdefault(parent, []).append(oid)
        visited: set[str] = set()
        for root in objects:
            if root in parent_of:
                continue
            tree: list[CityObjectRecord] = []
            assert self.model is not None
            stack: list[tuple[str, CityObjectRecord]] = [(root, self.model)]
            while stack:
                oid, holder = stack.pop()
                if oid in visited:
                    continue
                visited.add(oid)
                obj = objects[oid]
                kind = obj["type"]
                cls = _RENAMED.get(kind, kind)
                if TABLE_OF_CLASS.get(cls) in _OBJECT_TABLES:
                    holder = self._object(oid, obj, cls, holder, tree)
                else:
                    self.skipped[kind] += 1
                stack.extend((child, holder) for child in reversed(children.get(oid, ())))
            if tree:
                yield tree
        if len(visited) < len(objects):
            self.skipped["CityObject in a parents cycle (no root)"] += len(objects) - len(visited)

    def _object(
        self,
        oid: str,
        obj: dict[str, object],
        cls: str,
        parent: CityObjectRecord,
        out: list[CityObjectRecord],
    ) -> CityObjectRecord:
        where = _object_path(oid)
        record = CityObjectRecord(cls=cls, gml_id=oid, parent=parent)
        out.append(record)
        attributes = obj.get("attributes")
        if attributes is not None:
            if type(attributes) is not dict:
                self._fail(
                    f"{where}.attributes", f"expected a JSON object, got {_short(attributes)}"
                )
            _attributes(attributes, record)
        for key, value in obj.items():
            if key not in _OBJECT_KEYS:
                record.generic_attributes[key] = value
        if "geographicalExtent" in obj:
            record.envelope = self._envelope(obj["geographicalExtent"])
        geometry = obj.get("geometry", [])
        if type(geometry) is not list:
            self._fail(
                f"{where}.geometry", f"expected a list of geometries, got {_short(geometry)}"
            )
        for gi, geom in enumerate(geometry):
            self._geometry(geom, record, oid, gi, out)
        if "address" in obj:
            self._addresses(obj["address"], record, oid, out)
        if cls == "CityObjectGroup":
            # CityJSON 2.0 lists a group's members as its children, 1.x as its members.
            members = obj.get("children") or obj.get("members") or []
            roles = obj.get("children_roles")
            if type(members) is not list or any(type(m) is not str for m in members):
                self._fail(f"{where}.children", f"expected CityObject ids, got {_short(members)}")
            for k, member in enumerate(members):
                role = roles[k] if type(roles) is list and k < len(roles) else None
                record.members.append((member, role if type(role) is str else None))
        return record

    def _addresses(
        self, raw: object, record: CityObjectRecord, oid: str, out: list[CityObjectRecord]
    ) -> None:
        items = raw if type(raw) is list else [raw]
        for j, item in enumerate(items):
            if type(item) is not dict:
                self._fail(
                    f"{_object_path(oid)}.address[{j}]",
                    f"expected a JSON object, got {_short(item)}",
                )
            address = CityObjectRecord(cls="Address", gml_id=f"{oid}.address[{j}]", parent=record)
            for column, keys in _ADDRESS_KEYS.items():
                found = next((item[k] for k in keys if type(item.get(k)) in (str, int)), "")
                address.address[column] = str(found)
            address.attributes = {k: [v] for k, v in item.items() if k != "location"}
            if "location" in item:
                self.skipped["location of Address"] += 1
            out.append(address)

    # -- geometry -------------------------------------------------------------------------------

    def _geometry(
        self,
        geom: object,
        record: CityObjectRecord,
        oid: str,
        gi: int,
        out: list[CityObjectRecord],
    ) -> None:
        where = f"{_object_path(oid)}.geometry[{gi}]"
        if type(geom) is not dict:
            self._fail(where, f"a geometry is a JSON object, got {_short(geom)}")
        kind = geom.get("type")
        if type(kind) is not str:
            self._fail(f"{where}.type", f"expected a geometry type, got {_short(kind)}")
        if kind == "GeometryInstance":
            instance = self._instance(geom, where)
            if instance is not None:
                lod_text, lod, surfaces, semantics, template_where = instance
                prop = f"lod{lod_text}GeometryInstance" if lod_text else "GeometryInstance"
                self._attach(
                    record, oid, gi, prop, lod, surfaces, semantics, None, template_where, out
                )
            return
        levels = _SURFACE_LEVELS.get(kind)
        if levels is None:
            name = "non-surface geometry" if kind in _NON_SURFACES else "geometry type"
            self.skipped[f"{name} {kind}"] += 1
            return
        if "boundaries" not in geom:
            self._fail(f"{where}.boundaries", "missing")
        lod_text, lod = _lod(geom.get("lod"))
        surfaces = self._surfaces(geom["boundaries"], levels, self._vertices, f"{where}.boundaries")
        prop = f"lod{lod_text}{kind}" if lod_text else kind
        self._attach(record, oid, gi, prop, lod, surfaces, geom.get("semantics"), geom, where, out)

    def _surfaces(
        self, boundaries: object, levels: int, vertices: np.ndarray, where: str
    ) -> list[_Surface]:
        """The surfaces of ``boundaries`` (``levels`` lists above the surfaces), their vertex
        indices resolved (checked at once: a surface's rings are small)."""
        found: list[tuple[tuple[int, ...], list[list[object]]]] = []

        def walk(node: object, level: int, path: tuple[int, ...]) -> None:
            if type(node) is not list:
                self._fail(f"{where}{_index(path)}", f"expected a list, got {_short(node)}")
            if level == 0:
                for r, ring in enumerate(node):
                    if type(ring) is not list:
                        self._fail(
                            f"{where}{_index((*path, r))}",
                            f"a ring is a list of vertex indices, got {_short(ring)}",
                        )
                found.append((path, node))
                return
            for i, child in enumerate(node):
                walk(child, level - 1, (*path, i))

        walk(boundaries, levels, ())
        rings = [ring for _, surface in found for ring in surface]
        flat = list(chain.from_iterable(rings))
        n = len(vertices)
        points = np.zeros((0, 3))
        if flat:
            try:
                index = np.array(flat)
            except (ValueError, OverflowError):
                index = None
            if index is None or index.ndim != 1 or index.dtype.kind not in "iu":
                for path, surface in found:
                    for r, ring in enumerate(surface):
                        for k, v in enumerate(ring):
                            if type(v) is not int:
                                self._fail(
                                    f"{where}{_index((*path, r, k))}",
                                    f"a vertex index is an integer, got {_short(v)}",
                                )
                self._fail(where, "vertex indices beyond the integer range")
            bad = (index < 0) | (index >= n)
            if bad.any():
                k = int(np.argmax(bad))
                for path, surface in found:
                    for r, ring in enumerate(surface):
                        if k < len(ring):
                            self._fail(
                                f"{where}{_index((*path, r, k))}",
                                f"vertex index {ring[k]} out of range ({n} vertices)",
                            )
                        k -= len(ring)
            points = vertices[index]
        out: list[_Surface] = []
        start = 0
        for path, surface in found:
            own = []
            for ring in surface:
                own.append(points[start : start + len(ring)])
                start += len(ring)
            out.append(_Surface(path, own))
        return out

    def _instance(
        self, geom: dict[str, object], where: str
    ) -> tuple[str | None, int | None, list[_Surface], object, str] | None:
        """A GeometryInstance -> its template's surfaces moved into place, or None (a template
        of points or lines)."""
        templates, template_vertices, parsed = self._template_store()
        t = geom.get("template")
        if type(t) is not int or not 0 <= t < len(templates):
            self._fail(
                f"{where}.template",
                f"template {_short(t)} does not exist ({len(templates)} templates)",
            )
        ref = geom.get("boundaries")
        n = len(self._vertices)
        if type(ref) is not list or len(ref) != 1 or type(ref[0]) is not int or not 0 <= ref[0] < n:
            self._fail(
                f"{where}.boundaries",
                f"expected [the reference point's vertex index] ({n} vertices), got {_short(ref)}",
            )
        matrix = geom.get("transformationMatrix", [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1])
        if type(matrix) is not list or len(matrix) != 16 or not all(map(_is_number, matrix)):
            self._fail(
                f"{where}.transformationMatrix", f"expected 16 numbers, got {_short(matrix)}"
            )
        if t not in parsed:
            parsed[t] = self._template(templates[t], t, template_vertices)
        template = parsed[t]
        if template is None:
            self.skipped["non-surface geometry template of a GeometryInstance"] += 1
            return None
        lod_text, lod, surfaces, semantics, template_where = template
        m = np.array(matrix, dtype=np.float64).reshape(4, 4)
        reference = self._vertices[ref[0]]
        moved = [
            _Surface(
                s.path,
                [(np.column_stack([r, np.ones(len(r))]) @ m.T)[:, :3] + reference for r in s.rings],
            )
            for s in surfaces
        ]
        return lod_text, lod, moved, semantics, template_where

    def _template_store(self) -> tuple[list[object], np.ndarray, dict[int, tuple | None]]:
        if self._templates is None:
            line, self._line = self._line, self._header_line
            raw = self._templates_raw
            templates: list[object] = []
            vertices = np.zeros((0, 3))
            if raw is not None:
                if type(raw) is not dict:
                    self._fail("geometry-templates", f"expected a JSON object, got {_short(raw)}")
                templates = raw.get("templates", [])  # type: ignore[assignment]
                if type(templates) is not list:
                    self._fail("geometry-templates.templates", "expected a list of geometries")
                vertices = self._vertex_array(
                    raw.get("vertices-templates", []), None, "geometry-templates.vertices-templates"
                )
            self._templates = (templates, vertices, {})
            self._line = line
        return self._templates

    def _template(
        self, geom: object, t: int, vertices: np.ndarray
    ) -> tuple[str | None, int | None, list[_Surface], object, str] | None:
        line, self._line = self._line, self._header_line
        where = f"geometry-templates.templates[{t}]"
        if type(geom) is not dict:
            self._fail(where, f"a geometry is a JSON object, got {_short(geom)}")
        levels = _SURFACE_LEVELS.get(geom.get("type"))  # type: ignore[arg-type]
        if levels is None:
            self._line = line
            return None
        lod_text, lod = _lod(geom.get("lod"))
        surfaces = self._surfaces(geom.get("boundaries"), levels, vertices, f"{where}.boundaries")
        self._line = line
        return lod_text, lod, surfaces, geom.get("semantics"), where

    def _attach(
        self,
        record: CityObjectRecord,
        oid: str,
        gi: int,
        prop: str,
        lod: int | None,
        surfaces: list[_Surface],
        semantics: object,
        geom: dict[str, object] | None,
        where: str,
        out: list[CityObjectRecord],
    ) -> None:
        """The surfaces' polygons on their owners: the semantic surface objects their
        ``semantics.values`` name, else the object itself."""
        owners, values = self._semantic_owners(record, oid, gi, lod, semantics, where, out)
        appearance = self._appearance
        named = (
            geom is not None
            and appearance is not None
            and ("material" in geom or "texture" in geom)
        )
        tin = record.cls == "TINRelief"
        for surface in surfaces:
            owner = record
            if owners:
                try:
                    k = _value_at(values, surface.path)
                except _NestingError:
                    self._fail(
                        f"{where}.semantics.values", "its nesting does not follow the boundaries'"
                    )
                if k is not None:
                    if type(k) is not int or not 0 <= k < len(owners):
                        self._fail(
                            f"{where}.semantics.values{_index(surface.path)}",
                            f"semantic surface {_short(k)} out of range ({len(owners)} surfaces)",
                        )
                    owner = owners[k]
            rings = surface.rings
            error = None
            if not rings:
                rings, error = [np.zeros((0, 3))], "no exterior ring"
            kind = "Triangle" if tin and len(rings) == 1 and len(rings[0]) == 3 else "Polygon"
            gml_id = f"{oid}.geometry[{gi}].boundaries{_index(surface.path)}" if named else None
            owner.polygons.append(PolygonRecord(rings, gml_id, kind, lod, prop, False, (), error))
            if lod is not None:
                owner.lod = lod if owner.lod is None else max(owner.lod, lod)
            if named:
                assert geom is not None and appearance is not None and gml_id is not None
                self._appearance_targets(geom, surface, gml_id, appearance)

    def _semantic_owners(
        self,
        record: CityObjectRecord,
        oid: str,
        gi: int,
        lod: int | None,
        semantics: object,
        where: str,
        out: list[CityObjectRecord],
    ) -> tuple[list[CityObjectRecord], object]:
        """The record each ``semantics.surfaces`` entry's polygons go to (a new child object
        for a stored class), and the ``values``."""
        if semantics is None:
            return [], None
        if type(semantics) is not dict:
            self._fail(f"{where}.semantics", f"expected a JSON object, got {_short(semantics)}")
        surfaces = semantics.get("surfaces", [])
        if type(surfaces) is not list:
            self._fail(f"{where}.semantics.surfaces", "expected a list of semantic surfaces")
        for k, s in enumerate(surfaces):
            if type(s) is not dict or type(s.get("type")) is not str:
                self._fail(
                    f"{where}.semantics.surfaces[{k}]",
                    f"a semantic surface is a JSON object with a type, got {_short(s)}",
                )
        owners: list[CityObjectRecord | None] = [None] * len(surfaces)
        for first in range(len(surfaces)):
            # Walk up to the first surface already placed (or the top), then place down.
            chain_: list[int] = []
            k: int | None = first
            while k is not None and owners[k] is None and k not in chain_:
                chain_.append(k)
                parent = surfaces[k].get("parent")
                k = parent if type(parent) is int and 0 <= parent < len(surfaces) else None
            above = owners[k] if k is not None and owners[k] is not None else record
            for k in reversed(chain_):
                s = surfaces[k]
                cls = _RENAMED.get(s["type"], s["type"])
                if TABLE_OF_CLASS.get(cls) in _SEMANTIC_TABLES:
                    child = CityObjectRecord(
                        cls=cls,
                        gml_id=f"{oid}.geometry[{gi}].semantics.surfaces[{k}]",
                        parent=above,
                    )
                    _attributes(
                        {n: v for n, v in s.items() if n not in ("type", "parent", "children")},
                        child,
                    )
                    if lod is not None:
                        child.lod = lod
                    out.append(child)
                    above = child
                else:
                    self.skipped[f"semantic surface {cls} (its polygons kept on its parent)"] += 1
                owners[k] = above
        return [o if o is not None else record for o in owners], semantics.get("values")

    # -- appearance -----------------------------------------------------------------------------

    def _appearance_targets(
        self, geom: dict[str, object], surface: _Surface, gml_id: str, appearance: _Appearance
    ) -> None:
        material = geom.get("material")
        if type(material) is dict:
            for theme, spec in material.items():
                if type(spec) is not dict:
                    self.skipped["material of a geometry (not a JSON object)"] += 1
                    continue
                if "value" in spec:
                    m = spec["value"]
                else:
                    try:
                        m = _value_at(spec.get("values"), surface.path)
                    except _NestingError:
                        m = -1
                if m is None:
                    continue
                if type(m) is not int or not 0 <= m < len(appearance.materials):
                    self.skipped["material reference out of range"] += 1
                    continue
                appearance.material_targets.setdefault((theme, m), []).append(gml_id)
        texture = geom.get("texture")
        if type(texture) is not dict:
            return
        for theme, spec in texture.items():
            try:
                rings = _value_at(spec.get("values"), surface.path) if type(spec) is dict else -1
            except _NestingError:
                rings = -1
            if rings is None:
                continue
            if type(rings) is not list:
                self.skipped["texture of a geometry (values not per ring)"] += 1
                continue
            for r, entry in enumerate(rings[: len(surface.rings)]):
                if type(entry) is not list or not entry or entry[0] is None:
                    continue
                t, uv = entry[0], entry[1:]
                if (
                    type(t) is not int
                    or not 0 <= t < len(appearance.textures)
                    or len(uv) != len(surface.rings[r])
                    or not all(type(i) is int and 0 <= i < len(appearance.uv) for i in uv)
                ):
                    self.skipped["texture reference out of range"] += 1
                    continue
                st = appearance.uv[np.array(uv, dtype=np.intp)]
                appearance.texture_targets.setdefault((theme, t), []).append(
                    (gml_id, f"{gml_id}[{r}]", st)
                )

    def _appearance_records(self) -> list[AppearanceRecord]:
        """The materials and textures used since the last call (default themes first)."""
        appearance = self._appearance
        if appearance is None:
            return []
        records = []
        for theme, m in _themes_first(
            list(appearance.material_targets), appearance.default_material
        ):
            records.append(
                AppearanceRecord(
                    cls="X3DMaterial",
                    gml_id=None,
                    theme=theme,
                    owner=None,
                    fields=_material_fields(appearance.materials[m]),
                    targets=[(t, None, None) for t in appearance.material_targets[(theme, m)]],
                )
            )
        for theme, t in _themes_first(list(appearance.texture_targets), appearance.default_texture):
            records.append(
                AppearanceRecord(
                    cls="ParameterizedTexture",
                    gml_id=None,
                    theme=theme,
                    owner=None,
                    fields=_texture_fields(appearance.textures[t]),
                    targets=appearance.texture_targets[(theme, t)],
                )
            )
        appearance.material_targets = {}
        appearance.texture_targets = {}
        return records
