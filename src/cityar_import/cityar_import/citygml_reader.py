"""Streaming CityGML 1.0/2.0/3.0 reader: lxml iterparse over the top-level members, cleared as it
goes.

Each ``cityObjectMember`` / ``featureMember`` / ``appearanceMember`` is parsed into plain records
when its end tag arrives and then removed from the tree, so memory is bounded by the largest single
feature, not the file. Elements are matched by local name (CityGML 1.0 and 2.0 differ only in
namespace URIs); the version is read from the namespaces. CityGML 3.0 (GML 3.2) is read by the
same walk: the names it adds or renames are in citygml3_names.py, its gml:id is GML 3.2's, and a
ring whose coordinates cannot be read is an error naming its line (in 1.0/2.0 an invalid polygon).
The XML is parsed with entity resolution, DTD loading and network access off, and a DOCTYPE
declaring entities (XXE, entity bombs) is rejected before parsing starts.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
from lxml import etree

from cityar_import import citygml3_names as citygml3
from cityar_import.citygml_model import (
    SURFACE_DATA_REFERENCE,
    AppearanceRecord,
    CityObjectRecord,
    GeometryRef,
    PolygonRecord,
)
from cityar_import.errors import CityGMLSyntaxError, CityImportError
from cityar_import.gml_geometry import (
    GML31,
    GML32,
    XLINK_HREF,
    CoordinateError,
    GeometryCollector,
    href_id,
    local_name,
    parse_coordinates,
    parse_geometry,
    parse_geometry_property,
    transform_polygons,
)
from cityar_import.schema import TABLE_OF_CLASS

_FEATURE_PROPERTIES = {
    "boundedBy",
    "consistsOfBuildingPart",
    "outerBuildingInstallation",
    "interiorBuildingInstallation",
    "interiorRoom",
    "interiorFurniture",
    "roomInstallation",
    "opening",
    "address",
    "reliefComponent",
    # Bridges, tunnels, transportation (CityGML 1.0/2.0 names).
    "consistsOfBridgePart",
    "outerBridgeConstruction",
    "outerBridgeInstallation",
    "interiorBridgeInstallation",
    "interiorBridgeRoom",
    "bridgeRoomInstallation",
    "consistsOfTunnelPart",
    "outerTunnelInstallation",
    "interiorTunnelInstallation",
    "interiorHollowSpace",
    "hollowSpaceInstallation",
    "trafficArea",
    "auxiliaryTrafficArea",
}
_CURVE_PROPERTIES = {"MultiCurve", "TerrainIntersection", "Network"}
# Relief components that are points, lines or a grid: the component is stored, these counted.
_NON_SURFACE_RELIEF = frozenset({"reliefPoints", "ridgeOrValleyLines", "breaklines", "grid"})
_LOD_PROPERTY = re.compile(r"^lod([0-4])(\w+)$")
_MEMBER_TAGS = (
    "{*}cityObjectMember",
    "{*}featureMember",
    "{*}featureMembers",
    "{*}appearanceMember",
    "{*}versionMember",  # CityGML 3.0 versioning: skipped and counted
    "{*}versionTransitionMember",
)
SUPPORTED_VERSIONS = ("1.0", "2.0", citygml3.VERSION)
# CityGML 1.0/2.0: the features stored are the schema's classes, by their own names.
_CLASSES: dict[str, str] = {c: c for c in TABLE_OF_CLASS if c != "CityModel"}
_SURFACE_DATA = {"X3DMaterial", "ParameterizedTexture", "GeoreferencedTexture"}
_SCALAR_FIELDS = {
    "ambientIntensity",
    "shininess",
    "transparency",
    "isSmooth",
    "isFront",
    "imageURI",
    "mimeType",
    "textureType",
    "wrapMode",
    "borderColor",
    "diffuseColor",
    "emissiveColor",
    "specularColor",
}
_PROLOG_LIMIT_BYTES = 1 << 20
# Generic attribute kinds with a number for a value (CityGML 1.0/2.0 spelling, then 3.0's).
_INT_ATTRIBUTES = frozenset({"intAttribute", "IntAttribute"})
_FLOAT_ATTRIBUTES = frozenset(
    {"doubleAttribute", "measureAttribute", "DoubleAttribute", "MeasureAttribute"}
)
_ATTRIBUTE_SETS = frozenset({"genericAttributeSet", "GenericAttributeSet"})
_XAL3 = f"{{{citygml3.XAL3_NAMESPACE}}}"

# What a child element of a city object is, decided once per distinct tag.
_GML, _GEOMETRY, _FEATURES, _APPEARANCE, _GENERIC, _XAL, _TIN, _SKIP, _ATTRIBUTE, _GROUP = range(10)
_TAG_KINDS: dict[str, tuple[int, str, int | None]] = {}


def _classify(tag: str) -> tuple[int, str, int | None]:
    ns, _, name = tag[1:].partition("}")
    lod_match = _LOD_PROPERTY.match(name)
    v3 = citygml3.is_citygml3(ns)
    kind: tuple[int, str, int | None]
    if ns.startswith("http://www.opengis.net/gml"):
        kind = (_GML, name, None)
    elif lod_match:
        kind = (_GEOMETRY, name, int(lod_match.group(1)))
    elif name in _FEATURE_PROPERTIES or (v3 and name in citygml3.FEATURE_PROPERTIES):
        kind = (_FEATURES, name, None)
    elif name == "appearance":
        kind = (_APPEARANCE, name, None)
    elif "/generics/" in ns or (v3 and name == "genericAttribute"):
        kind = (_GENERIC, name, None)
    elif name == "xalAddress":
        kind = (_XAL, name, None)
    elif name == "tin":
        kind = (_TIN, name, None)
    elif name == "groupMember" and "/cityobjectgroup/" in ns:
        kind = (_GROUP, name, None)
    elif (
        name in ("multiPoint", "extent")
        or name in _NON_SURFACE_RELIEF
        or (v3 and name in citygml3.SKIPPED_PROPERTIES)
    ):
        kind = (_SKIP, name, None)
    else:
        kind = (_ATTRIBUTE, name, None)
    if len(_TAG_KINDS) < 10_000:
        _TAG_KINDS[tag] = kind
    return kind


# What a geometry property (``lod2MultiSurface``, ``lod1TerrainIntersection``, ``tin``, …) holds,
# decided once per name.
_SURFACES, _CURVES, _IMPLICIT = range(3)
_GEOMETRY_PROPERTY_KINDS: dict[str, int] = {}


def _geometry_property_kind(name: str) -> int:
    kind = name[4:] if name.startswith("lod") else name
    if kind in _CURVE_PROPERTIES or kind.endswith("Curve"):
        found = _CURVES
    elif kind == "ImplicitRepresentation":
        found = _IMPLICIT
    else:
        found = _SURFACES
    if len(_GEOMETRY_PROPERTY_KINDS) < 10_000:
        _GEOMETRY_PROPERTY_KINDS[name] = found
    return found


@dataclass
class FeatureBatch:
    """Records of one top-level member (a feature tree, or CityModel-level appearances)."""

    objects: list[CityObjectRecord] = field(default_factory=list)
    appearances: list[AppearanceRecord] = field(default_factory=list)


class _ProgressReader:
    """A binary file whose reads hand each chunk on (progress bar, checksum)."""

    def __init__(self, raw: BinaryIO, on_chunk: Callable[[bytes], None] | None) -> None:
        self._raw = raw
        self._on_chunk = on_chunk

    def read(self, size: int = -1) -> bytes:
        data = self._raw.read(size)
        if self._on_chunk is not None and data:
            self._on_chunk(data)
        return data


def _position(text: str, index: int) -> tuple[int, int]:
    line = text.count("\n", 0, index) + 1
    col = index - (text.rfind("\n", 0, index) + 1) + 1
    return line, col


def check_prolog(path: Path) -> None:
    """Reject a DOCTYPE that declares entities (XXE, billion laughs) before lxml sees the file."""
    with path.open("rb") as f:
        head = f.read(_PROLOG_LIMIT_BYTES)
    if not head.strip():
        raise CityGMLSyntaxError(f"{path}:1:1: the file is empty")
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        text = head.decode("utf-16", errors="replace")
    else:
        text = head.decode("utf-8", errors="replace")
    doctype = text.find("<!DOCTYPE")
    if doctype < 0:
        return
    entity = text.find("<!ENTITY", doctype)
    if entity >= 0:
        line, col = _position(text, entity)
        raise CityGMLSyntaxError(
            f"{path}:{line}:{col}: the DOCTYPE declares entities; entity declarations are "
            "rejected (external entities and entity expansion are never processed)"
        )


def _citygml_version(nsmap: dict[str | None, str], root_ns: str) -> str | None:
    uris = [root_ns, *nsmap.values()]
    for uri in uris:
        m = re.match(r"http://www\.opengis\.net/citygml/(?:[a-z]+/)?([0-9.]+)$", uri or "")
        if m:
            return m.group(1)
    return None


def _root_info(path: Path) -> tuple[str, str, dict[str | None, str]]:
    try:
        for _, el in etree.iterparse(
            str(path),
            events=("start",),
            resolve_entities=False,
            no_network=True,
            load_dtd=False,
            huge_tree=False,
        ):
            tag = el.tag
            ns = tag[1:].partition("}")[0] if tag.startswith("{") else ""
            return local_name(tag), ns, dict(el.nsmap)
    except etree.XMLSyntaxError as err:
        raise _syntax_error(path, err) from None
    raise CityGMLSyntaxError(f"{path}:1:1: no XML element in the file")


def _syntax_error(path: Path, err: etree.XMLSyntaxError) -> CityGMLSyntaxError:
    line, col = err.position if err.position else (1, 1)
    msg = re.sub(r", line \d+, column \d+$", "", (err.msg or str(err)).strip())
    return CityGMLSyntaxError(f"{path}:{max(line, 1)}:{max(col, 1)}: {msg}")


def _text(el: etree._Element) -> str:
    return (el.text or "").strip()


def _value(el: etree._Element) -> object:
    text = _text(el)
    items = el.items()
    if not items:
        return text
    extra = {local_name(k): v for k, v in items if not k.startswith("{http://www.w")}
    if extra:
        return {"value": text, **extra}
    return text


def _flatten(el: etree._Element) -> dict[str, str]:
    out: dict[str, str] = {}
    for sub in el.iter():
        if sub is el or type(sub.tag) is not str:
            continue
        text = _text(sub)
        if text:
            out[local_name(sub.tag)] = text
        href = sub.get(XLINK_HREF)
        if href:
            out[local_name(sub.tag)] = href
    return out


def _envelope(el: etree._Element, srs_names: Counter[str]) -> tuple[float, ...] | None:
    for env in el:
        if type(env.tag) is not str or local_name(env.tag) != "Envelope":
            continue
        srs = env.get("srsName")
        if srs:
            srs_names[srs] += 1
        corners: dict[str, np.ndarray] = {}
        for c in env:
            if type(c.tag) is not str:
                continue
            name = local_name(c.tag)
            try:
                if name in ("lowerCorner", "upperCorner"):
                    corners[name] = parse_coordinates(_text(c), len(_text(c).split()))[0]
                elif name in ("pos", "coord"):
                    key = "lowerCorner" if "lowerCorner" not in corners else "upperCorner"
                    text = _text(c) or " ".join(_text(x) for x in c if type(x.tag) is str)
                    corners[key] = parse_coordinates(text, len(text.split()))[0]
            except (ValueError, IndexError):
                return None
        if len(corners) == 2:
            lo, hi = corners["lowerCorner"], corners["upperCorner"]
            if np.isfinite(lo).all() and np.isfinite(hi).all():
                return (*np.minimum(lo, hi).tolist(), *np.maximum(lo, hi).tolist())
    return None


def _implicit_numbers(
    el: etree._Element, text: str, sizes: tuple[int, ...], what: str
) -> np.ndarray:
    """The numbers of an ImplicitGeometry's ``what`` (its transformationMatrix, a referencePoint's
    position), ``sizes`` of them. Anything else is a CoordinateError naming ``el``'s line: a
    matrix that cannot be read places the template nowhere sensible, so it is no invalid polygon
    to keep but an error in the file, reported like unreadable ring coordinates (file:line)."""
    values = text.split()
    shown = text if len(text) <= 80 else text[:77] + "..."
    try:
        numbers = np.array(values, dtype=np.float64)
    except ValueError:
        raise CoordinateError(
            f"unreadable {what} of an ImplicitGeometry: {shown!r} is not a list of numbers",
            el.sourceline,
        ) from None
    if numbers.size not in sizes:
        expected = " or ".join(map(str, sizes))
        raise CoordinateError(
            f"{what} of an ImplicitGeometry has {numbers.size} values ({shown!r}), "
            f"expected {expected}",
            el.sourceline,
        )
    return numbers


class CityGMLReader:
    """Streams one CityGML 1.0/2.0/3.0 file into FeatureBatches.

    After iteration: ``version`` (e.g. ``"2.0"``), ``srs_names`` (srsName spellings seen, with
    counts), ``skipped`` (unknown or unsupported elements by name, with counts).
    """

    def __init__(self, path: Path, on_chunk: Callable[[bytes], None] | None = None) -> None:
        self.path = Path(path)
        self._on_chunk = on_chunk
        self.version: str | None = None
        self._envelope_srs: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()
        self.model: CityObjectRecord | None = None
        self._templates: dict[str, list[PolygonRecord]] = {}
        # srsName spellings on geometry elements (counted once each, not per element).
        self._srs_seen: set[str] = set()
        # Set from the version: feature local name -> stored class ("": not stored, its children
        # kept), the GML names, strict coordinates, CityGML 3.0's derived attributes.
        self._class_of = _CLASSES
        self._gml = GML31
        self._strict = False
        self._v3 = False

    @property
    def srs_names(self) -> Counter[str]:
        """srsName spellings seen: envelopes by count, geometry elements once each."""
        names = Counter(dict(self._envelope_srs))  # copies: the reader may run in another thread
        names.update(n for n in set(self._srs_seen) if n not in names)
        return names

    def __iter__(self) -> Iterator[FeatureBatch]:
        check_prolog(self.path)
        root_name, root_ns, nsmap = _root_info(self.path)
        self.version = _citygml_version(nsmap, root_ns)
        if root_name != "CityModel" or "citygml" not in root_ns:
            raise CityImportError(
                f"{self.path}:1:1: not a CityGML file: the root element is "
                f"{{{root_ns}}}{root_name}, expected CityModel in a CityGML namespace"
            )
        if self.version not in SUPPORTED_VERSIONS:
            raise CityImportError(
                f"{self.path}:1:1: CityGML {self.version} is not supported (1.0, 2.0 and 3.0 are)"
            )
        if self.version == citygml3.VERSION:
            self._class_of = citygml3.stored_classes()
            self._gml = GML32
            self._strict = True
            self._v3 = True
        with self.path.open("rb") as raw:
            events = etree.iterparse(
                _ProgressReader(raw, self._on_chunk),
                events=("end",),
                tag=_MEMBER_TAGS,
                resolve_entities=False,
                no_network=True,
                load_dtd=False,
                huge_tree=False,
                remove_comments=True,
                remove_pis=True,
                remove_blank_text=True,
            )
            try:
                for _, member in events:
                    root = member.getparent()
                    if self.model is None:
                        self.model = self._city_model(root)
                        yield FeatureBatch(objects=[self.model])
                    try:
                        batch = self._member(member)
                    except CoordinateError as err:
                        line = f":{err.line}" if err.line else ""
                        raise CityGMLSyntaxError(f"{self.path}{line}: {err}") from None
                    yield batch
                    member.clear()
                    while member.getprevious() is not None:
                        del root[0]
                if self.model is None:
                    self.model = self._city_model(events.root)
                    yield FeatureBatch(objects=[self.model])
            except etree.XMLSyntaxError as err:
                raise _syntax_error(self.path, err) from None

    def _collector(
        self, polygons: list[PolygonRecord], refs: list[GeometryRef]
    ) -> GeometryCollector:
        return GeometryCollector(
            polygons, refs, self.skipped, self._srs_seen, self._gml, self._strict
        )

    def _city_model(self, root: etree._Element) -> CityObjectRecord:
        model = CityObjectRecord(cls="CityModel", gml_id=root.get(self._gml.id), parent=None)
        for child in root:
            tag = child.tag
            if type(tag) is not str:
                continue
            name = local_name(tag)
            if name == "name":
                model.names.append(_text(child))
            elif name == "description":
                model.description = _text(child)
            elif name == "boundedBy":
                model.envelope = _envelope(child, self._envelope_srs)  # type: ignore[assignment]
            elif name == "engineeringCRS":  # CityGML 3.0: a local CRS, not applied
                crs = citygml3.engineering_crs(child, self._gml.id)
                model.attributes.setdefault(name, []).append(crs)
                label = crs.get("gml_id") or crs.get("identifier") or "without gml:id"
                self.skipped[
                    f"the local engineering CRS {label}: not applied (coordinates kept as they "
                    "are; its anchor point is in the CityModel's attributes)"
                ] += 1
        return model

    def _member(self, member: etree._Element) -> FeatureBatch:
        batch = FeatureBatch()
        for el in member:
            tag = el.tag
            if type(tag) is not str:
                continue
            name = local_name(tag)
            if name == "Appearance":
                self._appearance(el, None, batch)
            else:
                self._child_feature(el, name, self.model, batch)
        return batch

    def _child_feature(
        self,
        el: etree._Element,
        name: str,
        parent: CityObjectRecord | None,
        batch: FeatureBatch,
    ) -> None:
        """Feature ``el`` (local name ``name``) under ``parent``: stored as its class, passed
        through to its children (CityGML 3.0 Storey, BuildingUnit), or skipped and counted."""
        cls = self._class_of.get(name)
        if cls is None:
            self.skipped[name] += 1
        elif not cls:
            self.skipped[f"{name} (not stored; its stored children kept on its parent)"] += 1
            self._pass_through(el, name, parent, batch)
        elif (
            self._v3
            and parent is not None
            and parent.cls in citygml3.OPENINGS
            and cls in citygml3.OPENINGS
        ):
            # A 3.0 Door's or Window's DoorSurface / WindowSurface: the opening itself.
            self.skipped[f"{name} of {parent.cls} (its polygons kept on the {parent.cls})"] += 1
            self._feature(el, cls, parent.parent, batch, into=parent)
        else:
            self._feature(el, cls, parent, batch)

    def _pass_through(
        self,
        el: etree._Element,
        name: str,
        parent: CityObjectRecord | None,
        batch: FeatureBatch,
    ) -> None:
        for child in el:
            tag = child.tag
            if type(tag) is not str:
                continue
            kind, prop, _ = _TAG_KINDS.get(tag) or _classify(tag)
            if kind == _FEATURES:
                self._children(child, parent, batch)
            elif kind in (_GEOMETRY, _TIN):
                self.skipped[f"{prop} of {name}"] += 1

    def _feature(
        self,
        el: etree._Element,
        cls: str,
        parent: CityObjectRecord | None,
        batch: FeatureBatch,
        into: CityObjectRecord | None = None,
    ) -> None:
        """A feature's record (or, with ``into``, that record's content) from its element."""
        if into is None:
            obj = CityObjectRecord(cls=cls, gml_id=el.get(self._gml.id), parent=parent)
            batch.objects.append(obj)
        else:
            obj = into
        for child in el:
            tag = child.tag
            known = _TAG_KINDS.get(tag)
            if known is None:
                if type(tag) is not str:
                    continue
                known = _classify(tag)
            kind, name, lod = known
            if kind == _GEOMETRY:
                self._geometry_property(child, obj, lod, name)
            elif kind == _ATTRIBUTE:
                if len(child):
                    obj.attributes.setdefault(name, []).append(_flatten(child))
                else:
                    value = _value(child)
                    obj.attributes.setdefault(name, []).append(value)
                    if name == "lod" and isinstance(value, str) and value.isdigit():
                        obj.lod = int(value)
                if self._v3:
                    derived = citygml3.derived_attribute(name, child)
                    if derived is not None:
                        obj.attributes.setdefault(derived[0], []).append(derived[1])
            elif kind == _FEATURES:
                self._children(child, obj, batch)
            elif kind == _GML:
                if name == "name":
                    obj.names.append(_text(child))
                elif name == "description":
                    obj.description = _text(child)
                elif name == "boundedBy":
                    if into is None:  # a merged surface's envelope is not the opening's
                        obj.envelope = _envelope(child, self._envelope_srs)  # type: ignore[assignment]
                else:
                    obj.attributes.setdefault(name, []).append(_value(child))
            elif kind == _GENERIC:
                self._generic(child, obj.generic_attributes, "")
            elif kind == _APPEARANCE:
                for app in child:
                    if type(app.tag) is str and local_name(app.tag) == "Appearance":
                        self._appearance(app, obj, batch)
            elif kind == _XAL:
                self._xal(child, obj)
            elif kind == _TIN:
                self._geometry_property(child, obj, obj.lod, "tin")
            elif kind == _GROUP:
                self._group_member(child, obj, batch)
            else:
                self.skipped[f"{name} of {cls}"] += 1

    def _group_member(
        self, prop: etree._Element, group: CityObjectRecord, batch: FeatureBatch
    ) -> None:
        """A CityObjectGroup's ``grp:groupMember``: an xlink:href (2.0, its role the ``role``
        attribute), a 3.0 ``grp:Role`` (``grp:role`` and a ``grp:groupMember`` xlink:href), or
        the member feature inline (stored under the group as well)."""
        href = prop.get(XLINK_HREF)
        if href is not None:
            group.members.append((href_id(href), prop.get("role")))
            return
        for sub in prop:
            if type(sub.tag) is not str:
                continue
            if local_name(sub.tag) != "Role":
                before = len(batch.objects)
                self._child_feature(sub, local_name(sub.tag), group, batch)
                if len(batch.objects) > before:
                    member = batch.objects[before]
                    if member.gml_id:
                        group.members.append((member.gml_id, prop.get("role")))
                continue
            role: str | None = None
            targets: list[str] = []
            for part in sub:
                if type(part.tag) is not str:
                    continue
                if local_name(part.tag) == "role":
                    role = _text(part) or None
                elif part.get(XLINK_HREF) is not None:
                    targets.append(href_id(part.get(XLINK_HREF, "")))
            group.members.extend((target, role) for target in targets)

    def _children(
        self, prop: etree._Element, obj: CityObjectRecord | None, batch: FeatureBatch
    ) -> None:
        if prop.get(XLINK_HREF) is not None and not len(prop):
            self.skipped[f"xlink feature reference in {local_name(prop.tag)}"] += 1
            return
        for sub in prop:
            tag = sub.tag
            if type(tag) is not str:
                continue
            self._child_feature(sub, local_name(tag), obj, batch)

    def _geometry_property(
        self, prop: etree._Element, obj: CityObjectRecord, lod: int | None, name: str
    ) -> None:
        kind = _GEOMETRY_PROPERTY_KINDS.get(name)
        if kind is None:
            kind = _geometry_property_kind(name)
        if kind == _CURVES:
            self.skipped[f"curve geometry {name}"] += 1
            return
        out = self._collector(obj.polygons, obj.refs)
        before = len(obj.polygons) + len(obj.refs)
        if kind == _IMPLICIT:
            self._implicit(prop, lod, name, out)
        else:
            parse_geometry_property(prop, lod, name, out)
        if len(obj.polygons) + len(obj.refs) > before and lod is not None:
            obj.lod = lod if obj.lod is None else max(obj.lod, lod)

    def _implicit(
        self, prop: etree._Element, lod: int | None, name: str, out: GeometryCollector
    ) -> None:
        for implicit in prop:
            if type(implicit.tag) is not str or local_name(implicit.tag) != "ImplicitGeometry":
                continue
            matrix = np.eye(4)
            reference = np.zeros(3)
            template: list[PolygonRecord] | None = None
            for part in implicit:
                if type(part.tag) is not str:
                    continue
                pname = local_name(part.tag)
                if pname == "transformationMatrix":
                    matrix = _implicit_numbers(part, _text(part), (16,), pname).reshape(4, 4)
                elif pname == "referencePoint":
                    for pos in part.iter("{*}pos", "{*}coordinates"):
                        # gml:coordinates separates a point's values by commas.
                        text = _text(pos).replace(",", " ")
                        point = _implicit_numbers(pos, text, (2, 3), pname)
                        reference = np.append(point, 0.0) if point.size == 2 else point
                elif pname in ("relativeGMLGeometry", "relativeGeometry"):  # 2.0, 3.0
                    href = part.get(XLINK_HREF)
                    if href:
                        template = self._templates.get(href_id(href))
                        if template is None:
                            self.skipped["dangling ImplicitGeometry template"] += 1
                    else:
                        collected = self._collector([], [])
                        for geom in part:
                            parse_geometry(geom, lod, name, collected)
                            gid = geom.get(self._gml.id) if type(geom.tag) is str else None
                            if gid and len(self._templates) < 10_000:
                                self._templates[gid] = collected.polygons
                        template = collected.polygons
            if template:
                out.polygons.extend(transform_polygons(template, matrix, reference))

    def _generic(self, el: etree._Element, into: dict[str, object], prefix: str) -> None:
        """A generic attribute: 1.0/2.0 ``gen:stringAttribute name="n"`` (…, sets), 3.0
        ``genericAttribute`` around ``gen:StringAttribute`` with ``gen:name`` (…, sets)."""
        kind = local_name(el.tag)
        if kind == "genericAttribute":  # 3.0: the property holding one attribute
            for sub in el:
                if type(sub.tag) is str:
                    self._generic(sub, into, prefix)
            return
        name = el.get("name")
        raw: str | None = None
        uom: str | None = None
        for sub in el:
            if type(sub.tag) is not str:
                continue
            sub_name = local_name(sub.tag)
            if sub_name == "value":
                raw = _text(sub)
                uom = sub.get("uom")
            elif sub_name == "name" and name is None:
                name = _text(sub)
        key = prefix + (name or kind)
        if kind in _ATTRIBUTE_SETS:
            for sub in el:
                if type(sub.tag) is str and local_name(sub.tag) not in ("name", "codeSpace"):
                    self._generic(sub, into, key + "/")
            return
        if raw is None:
            raw = _text(el)
        value: object = raw
        try:
            if kind in _INT_ATTRIBUTES:
                value = int(raw)
            elif kind in _FLOAT_ATTRIBUTES:
                value = float(raw)
        except ValueError:
            value = raw
        if uom is not None:
            value = {"value": value, "uom": uom}
        if key in into:
            existing = into[key]
            into[key] = [*existing, value] if isinstance(existing, list) else [existing, value]
        else:
            into[key] = value

    def _xal(self, el: etree._Element, obj: CityObjectRecord) -> None:
        parts: dict[str, list[str]] = {}
        for sub in el.iter():
            if type(sub.tag) is not str:
                continue
            text = _text(sub)
            if text:
                parts.setdefault(local_name(sub.tag), []).append(text)
        obj.attributes["xalAddress"] = [parts]  # type: ignore[list-item]
        for address in el:
            if type(address.tag) is str and address.tag.startswith(_XAL3):
                obj.address = citygml3.xal3_address(address)  # CityGML 3.0: xAL 3
                return
        first = {k: v[0] for k, v in parts.items()}
        obj.address = {
            "country": first.get("CountryName", ""),
            "locality": first.get("LocalityName", ""),
            "thoroughfare": first.get("ThoroughfareName", ""),
            "house_number": first.get("ThoroughfareNumber", first.get("PremiseNumber", "")),
            "postal_code": first.get("PostalCodeNumber", ""),
        }

    def _appearance(
        self, el: etree._Element, owner: CityObjectRecord | None, batch: FeatureBatch
    ) -> None:
        theme: str | None = None
        for child in el:
            if type(child.tag) is not str:
                continue
            name = local_name(child.tag)
            if name == "theme":
                theme = _text(child)
            elif name in ("surfaceDataMember", "surfaceData"):  # 2.0, 3.0
                href = child.get(XLINK_HREF)
                if href:
                    # Resolved at the finish: the surface data may come later in the file.
                    batch.appearances.append(
                        AppearanceRecord(SURFACE_DATA_REFERENCE, href_id(href), theme, owner, {})
                    )
                for data in child:
                    if type(data.tag) is str and local_name(data.tag) in _SURFACE_DATA:
                        batch.appearances.append(self._surface_data(data, theme, owner))

    def _surface_data(
        self, el: etree._Element, theme: str | None, owner: CityObjectRecord | None
    ) -> AppearanceRecord:
        cls = local_name(el.tag)
        record = AppearanceRecord(
            cls=cls, gml_id=el.get(self._gml.id), theme=theme, owner=owner, fields={}
        )
        for child in el:
            if type(child.tag) is not str:
                continue
            name = local_name(child.tag)
            if name in _SCALAR_FIELDS:
                record.fields[name] = _text(child)
            elif name == "target":
                uri = child.get("uri")
                if uri is None:
                    record.targets.append((href_id(_text(child)), None, None))
                    continue
                found = False
                for coord_list in child.iter("{*}textureCoordinates"):
                    ring = coord_list.get("ring")
                    try:
                        st = np.array(_text(coord_list).split(), np.float32).reshape(-1, 2)
                    except ValueError:
                        st = None
                    record.targets.append((href_id(uri), href_id(ring) if ring else None, st))
                    found = True
                if not found:
                    self._texture_generator(child, href_id(uri), record)
                    record.targets.append((href_id(uri), None, None))
            elif name == "textureParameterization":  # 3.0: target and coordinates together
                self._texture_association(child, record)
            elif name in ("referencePoint", "orientation", "preferWorldFile"):
                record.fields[name] = _text(child) or " ".join(_flatten(child).values())
        return record

    def _texture_association(self, prop: etree._Element, record: AppearanceRecord) -> None:
        """A 3.0 ``app:TextureAssociation``: its ``app:target`` and the ``app:TexCoordList``'s
        ``app:textureCoordinates`` with the ``app:ring`` each is for (paired in order)."""
        if prop.get(XLINK_HREF) is not None and not len(prop):
            self.skipped["xlink textureParameterization"] += 1
        for association in prop:
            if type(association.tag) is not str:
                continue
            target: str | None = None
            coordinates: list[etree._Element] = []
            rings: list[str] = []
            for part in association.iter():
                if type(part.tag) is not str:
                    continue
                name = local_name(part.tag)
                if name == "target":
                    target = href_id(_text(part))
                elif name == "textureCoordinates":
                    coordinates.append(part)
                elif name == "ring":
                    rings.append(href_id(_text(part)))
            if target is None:
                continue
            for k, coord_list in enumerate(coordinates):
                try:
                    st = np.array(_text(coord_list).split(), np.float32).reshape(-1, 2)
                except ValueError:
                    st = None
                record.targets.append((target, rings[k] if k < len(rings) else None, st))
            if not coordinates:
                self._texture_generator(association, target, record)
                record.targets.append((target, None, None))

    def _texture_generator(
        self, target_el: etree._Element, target: str, record: AppearanceRecord
    ) -> None:
        """A ``app:TexCoordGen``'s ``app:worldToTexture`` (3×4, row by row, model CRS to
        homogeneous (s, t, q)) under ``target_el``; the finish generates the coordinates."""
        for matrix_el in target_el.iter("{*}worldToTexture"):
            try:
                matrix = np.array(_text(matrix_el).split(), np.float64).reshape(3, 4)
            except ValueError:
                self.skipped["app:worldToTexture (not 12 numbers)"] += 1
                continue
            if not np.all(np.isfinite(matrix)):
                self.skipped["app:worldToTexture (not 12 numbers)"] += 1
                continue
            record.generators.append((target, matrix))
