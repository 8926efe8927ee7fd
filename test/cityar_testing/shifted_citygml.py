"""Another building from a CityGML sample: every coordinate moved east, every gml:id (and the
xlink:hrefs to them) prefixed, so a database holds it beside the original, not as a duplicate."""

from __future__ import annotations

from pathlib import Path

from lxml import etree

_COORDINATES = {"posList", "pos", "lowerCorner", "upperCorner"}
_GML_ID = "{http://www.opengis.net/gml}id"
_HREF = "{http://www.w3.org/1999/xlink}href"


def shifted_copy(source: Path, target: Path, shift_x_m: float, prefix: str = "far_") -> Path:
    """``source`` (3D coordinates throughout) moved ``shift_x_m`` (m) east into ``target``."""
    tree = etree.parse(str(source))
    for el in tree.iter():
        for attribute in (_GML_ID, _HREF):
            value = el.get(attribute)
            if value is not None:
                el.set(
                    attribute,
                    value.replace("#", f"#{prefix}") if value[0] == "#" else f"{prefix}{value}",
                )
        if isinstance(el.tag, str) and etree.QName(el).localname in _COORDINATES and el.text:
            values = el.text.split()
            if len(values) % 3:
                raise ValueError(f"{source}: {el.tag} is not 3D; shifted_copy needs x y z")
            values[0::3] = [repr(float(v) + shift_x_m) for v in values[0::3]]
            el.text = " ".join(values)
    tree.write(str(target))
    return target
