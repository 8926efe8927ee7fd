"""A one-wall CityGML model with a checkerboard ParameterizedTexture, for the texture tests that
go through the store (the service response, the ROS graph).

The wall is 4 m × 4 m in EPSG:25832, facing south, s along +x and t up; the image's four quadrants
have distinct colours, so which part of the image lands where on the wall can be checked.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cityar_import.importer import import_files

# The wall's lower west corner (model CRS, m) and its side (m).
X, Y, Z = 280100.0, 5657100.0, 50.0
SIDE_M = 4.0
NS = (
    'xmlns:core="http://www.opengis.net/citygml/2.0" '
    'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" '
    'xmlns:app="http://www.opengis.net/citygml/appearance/2.0" '
    'xmlns:gml="http://www.opengis.net/gml"'
)
# The image's quadrants as they show on the wall seen from the south (t runs up from the image's
# bottom row, so the image's top half is the wall's upper half): RGB.
QUADRANTS: dict[str, tuple[int, int, int]] = {
    "top_left": (255, 0, 0),
    "top_right": (0, 255, 0),
    "bottom_left": (0, 0, 255),
    "bottom_right": (255, 255, 255),
}
# Each quadrant's centre on the wall: (east, up) offsets from the wall's centre (m).
QUADRANT_OFFSETS_M: dict[str, tuple[float, float]] = {
    "top_left": (-1.0, 1.0),
    "top_right": (1.0, 1.0),
    "bottom_left": (-1.0, -1.0),
    "bottom_right": (1.0, -1.0),
}
_RING = [(0, 0), (SIDE_M, 0), (SIDE_M, SIDE_M), (0, SIDE_M), (0, 0)]


def write_checkerboard(path: Path) -> None:
    """The 64×64 quadrant image at ``path`` (PNG or JPEG by its suffix)."""
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[:32, :32], rgb[:32, 32:] = QUADRANTS["top_left"], QUADRANTS["top_right"]
    rgb[32:, :32], rgb[32:, 32:] = QUADRANTS["bottom_left"], QUADRANTS["bottom_right"]
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def wall_citygml(image_uri: str) -> str:
    """The model as CityGML 2.0 text, its wall textured with ``image_uri``."""
    ring = " ".join(f"{X + dx} {Y + SIDE_M} {Z + dz}" for dx, dz in _RING)
    st = " ".join(f"{dx / SIDE_M} {dz / SIDE_M}" for dx, dz in _RING)
    return (
        f'<?xml version="1.0"?><core:CityModel {NS}><core:cityObjectMember>'
        '<bldg:Building gml:id="b"><bldg:boundedBy><bldg:WallSurface gml:id="w">'
        '<bldg:lod2MultiSurface><gml:MultiSurface srsName="EPSG:25832"><gml:surfaceMember>'
        '<gml:Polygon gml:id="wall"><gml:exterior><gml:LinearRing gml:id="wall_r">'
        f"<gml:posList>{ring}</gml:posList></gml:LinearRing></gml:exterior></gml:Polygon>"
        "</gml:surfaceMember></gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface>"
        "</bldg:boundedBy></bldg:Building></core:cityObjectMember><app:appearanceMember>"
        "<app:Appearance><app:theme>photo</app:theme><app:surfaceDataMember>"
        f"<app:ParameterizedTexture><app:imageURI>{image_uri}</app:imageURI>"
        '<app:target uri="#wall"><app:TexCoordList><app:textureCoordinates ring="#wall_r">'
        f"{st}</app:textureCoordinates></app:TexCoordList></app:target>"
        "</app:ParameterizedTexture></app:surfaceDataMember></app:Appearance>"
        "</app:appearanceMember></core:CityModel>"
    )


def import_textured_wall(folder: Path, image_uri: str = "tex/checker.png") -> Path:
    """The wall model written under ``folder/city`` (with the checkerboard at ``image_uri``
    when that is a relative path) and imported into ``folder/city.sqlite``; returns the db."""
    src = folder / "city" / "wall.gml"
    src.parent.mkdir(parents=True, exist_ok=True)
    if "://" not in image_uri and not Path(image_uri).is_absolute():
        write_checkerboard(src.parent / image_uri)
    src.write_text(wall_citygml(image_uri))
    db = folder / "city.sqlite"
    import_files([src], db, progress=False)
    return db


def wall_centre_model_m() -> tuple[float, float, float]:
    """The wall's centre (model CRS, m)."""
    return (X + SIDE_M / 2, Y + SIDE_M, Z + SIDE_M / 2)
