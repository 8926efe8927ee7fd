"""A hostile corpus: each file gives a clear message (exit 1, DB unchanged) or a clean import."""

from __future__ import annotations

import hashlib
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from cityar_import.database_info import database_info, database_messages
from cityar_import.importer import import_files
from cityar_import.spatialite import connect_spatialite
from cityar_tracker.cli import main

HEAD = """<?xml version="1.0" encoding="UTF-8"?>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"
  xmlns:bldg="http://www.opengis.net/citygml/building/2.0" xmlns:gml="http://www.opengis.net/gml"
  xmlns:xlink="http://www.w3.org/1999/xlink">
"""
TAIL = "</core:CityModel>\n"


def building(gml_id: str, ring: str, extra: str = "") -> str:
    return f"""<core:cityObjectMember><bldg:Building gml:id="{gml_id}">
  <bldg:boundedBy><bldg:WallSurface gml:id="{gml_id}-w"><bldg:lod2MultiSurface><gml:MultiSurface>
    <gml:surfaceMember><gml:Polygon gml:id="{gml_id}-p"><gml:exterior><gml:LinearRing>
      <gml:posList srsDimension="3">{ring}</gml:posList>
    </gml:LinearRing></gml:exterior></gml:Polygon></gml:surfaceMember>
  </gml:MultiSurface></bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy>{extra}
</bldg:Building></core:cityObjectMember>
"""


SQUARE = "500000 5600000 10 500010 5600000 10 500010 5600000 20 500000 5600000 20 500000 5600000 10"
GOOD = HEAD.replace(">\n", ">\n", 1) + building("b1", SQUARE) + TAIL


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.err


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def existing_db(tmp_path: Path) -> Path:
    src = tmp_path / "good.gml"
    src.write_text(GOOD.replace("srsDimension", 'srsName="EPSG:25832" srsDimension'))
    db = tmp_path / "city.sqlite"
    assert main(["import", str(src), "--db", str(db), "--no-progress"]) == 0
    return db


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
]>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"><gml:name
 xmlns:gml="http://www.opengis.net/gml">&lol3;</gml:name></core:CityModel>
"""
XXE = """<?xml version="1.0"?>
<!DOCTYPE m [ <!ENTITY xxe SYSTEM "file:///etc/passwd"> ]>
<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0"><gml:name
 xmlns:gml="http://www.opengis.net/gml">&xxe;</gml:name></core:CityModel>
"""
KML = """<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"><Document/></kml>"""
# CityGML 3.0 is read (test_citygml3_reader.py); a version after it is not.
CITYGML4 = """<?xml version="1.0"?><core:CityModel
 xmlns:core="http://www.opengis.net/citygml/4.0"></core:CityModel>"""

FAILING = {
    "empty": (b"", "empty"),
    "binary": (bytes(range(256)) * 8, "expected"),
    "truncated": (GOOD[: len(GOOD) // 2].encode(), " "),
    "entity_bomb": (BILLION_LAUGHS.encode(), "entit"),
    "xxe": (XXE.encode(), "entit"),
    "wrong_namespace": (KML.encode(), "not a CityGML"),
    "unknown_citygml_version": (CITYGML4.encode(), "not supported"),
    "mismatched_tags": ((HEAD + "<core:cityObjectMember></bldg:Building>" + TAIL).encode(), "tag"),
}


@pytest.mark.parametrize("case", sorted(FAILING))
def test_bad_input_exits_1_with_position_and_leaves_db_unchanged(
    case: str, tmp_path: Path, existing_db: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, needle = FAILING[case]
    bad = tmp_path / f"{case}.gml"
    bad.write_bytes(data)
    before = _sha(existing_db)
    code, err = _run(capsys, "import", str(bad), "--db", str(existing_db), "--no-progress")
    assert code == 1
    assert "Traceback" not in err
    first = err.splitlines()[0]
    assert first.startswith(f"cityar import: {bad}:"), err
    parts = first.removeprefix(f"cityar import: {bad}:").split(":", 2)
    assert needle in parts[-1]
    assert parts[0].isdigit() and parts[1].isdigit(), "expected file:line:col"
    assert _sha(existing_db) == before
    assert not list(tmp_path.glob(".*importing")) and not list(tmp_path.glob(".*.rtree"))


def test_replace_failure_leaves_db_unchanged(
    tmp_path: Path, existing_db: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.gml"
    bad.write_bytes(GOOD[:300].encode())
    before = _sha(existing_db)
    code, _ = _run(capsys, "import", str(bad), "--db", str(existing_db), "--replace")
    assert code == 1 and _sha(existing_db) == before


def test_missing_file_is_a_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run(capsys, "import", str(tmp_path / "nope.gml"), "--db", str(tmp_path / "x.db"))
    assert code == 1 and "no such file" in err and not (tmp_path / "x.db").exists()


def test_nan_coordinates_import_cleanly_and_are_counted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    nan_ring = SQUARE.replace("500010 5600000 20", "NaN 5600000 20")
    src = tmp_path / "nan.gml"
    src.write_text(HEAD + building("b1", SQUARE) + building("b2", nan_ring) + TAIL)
    db = tmp_path / "nan.sqlite"
    code, err = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0, err
    info = database_info(db)
    assert info["counts"]["Polygon"] == 2 and info["invalid_polygons"] == 1
    reason = (
        sqlite3.connect(db)
        .execute("SELECT invalid_reason FROM geometries WHERE valid = 0")
        .fetchone()[0]
    )
    assert "NaN" in reason


def test_duplicate_gml_ids_are_renamed_and_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "dup.gml"
    src.write_text(HEAD + building("same", SQUARE) + building("same", SQUARE) + TAIL)
    db = tmp_path / "dup.sqlite"
    code, err = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0
    assert "duplicate gml:id" in err
    ids = [r[0] for r in sqlite3.connect(db).execute("SELECT gml_id FROM buildings ORDER BY id")]
    assert ids == ["same", "same~dup2"]
    assert database_info(db)["counts"]["Building"] == 2


def _xlinked_solid(*hrefs: str) -> str:
    """An lod2Solid whose surface members are these xlink:hrefs."""
    members = "".join(f'<gml:surfaceMember xlink:href="{h}"/>' for h in hrefs)
    return (
        "<bldg:lod2Solid><gml:Solid><gml:exterior><gml:CompositeSurface>"
        f"{members}</gml:CompositeSurface></gml:exterior></gml:Solid></bldg:lod2Solid>"
    )


def _ref_counts(db: Path) -> dict[str, int]:
    return dict(sqlite3.connect(db).execute("SELECT target_gml_id, n_polygons FROM geometry_refs"))


def test_dangling_xlink_is_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "dangling.gml"
    src.write_text(HEAD + building("b1", SQUARE, _xlinked_solid("#b1-p", "#nowhere")) + TAIL)
    db = tmp_path / "dangling.sqlite"
    code, err = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0
    assert "dangling xlink:href" in err and "nowhere" in err
    kinds = [k for k, _, _ in database_messages(db)]
    assert any("dangling" in k for k in kinds)
    assert _ref_counts(db) == {"b1-p": 1, "nowhere": 0}


def test_empty_xlink_is_counted_dangling(tmp_path: Path) -> None:
    src = tmp_path / "empty_href.gml"
    src.write_text(HEAD + building("b1", SQUARE, _xlinked_solid("#", "#b1-p")) + TAIL)
    db = tmp_path / "empty_href.sqlite"
    import_files([src], db, progress=False)
    assert _ref_counts(db) == {"": 0, "b1-p": 1}


def test_unknown_elements_are_skipped_and_counted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    odd = "<core:cityObjectMember><core:NoSuchFeature gml:id='t'/></core:cityObjectMember>"
    src = tmp_path / "odd.gml"
    src.write_text(HEAD + odd + building("b1", SQUARE) + TAIL)
    db = tmp_path / "odd.sqlite"
    code, _ = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0
    assert ("skipped NoSuchFeature", 1, None) in database_messages(db)


def test_command_line_reports_position_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "truncated.gml"
    bad.write_text(GOOD[: len(GOOD) - 40])
    proc = subprocess.run(
        [sys.executable, "-m", "cityar_tracker.cli", "import", str(bad), "--db",
         str(tmp_path / "t.sqlite"), "--no-progress"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert f"{bad}:" in proc.stderr
    assert not (tmp_path / "t.sqlite").exists()


def test_unknown_crs_is_kept_verbatim_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "local.gml"
    src.write_text(GOOD.replace("srsDimension", 'srsName="urn:x-local:site-grid" srsDimension'))
    db = tmp_path / "local.sqlite"
    code, err = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0
    assert "unknown CRS 'urn:x-local:site-grid'" in err
    assert database_info(db)["srid"] == 0
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT value FROM metadata WHERE key = 'srs_name'").fetchone() == (
        '"urn:x-local:site-grid"',
    )


IDENTITY = "1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1"


def furniture(matrix: str, reference: str) -> str:
    """A Building whose Room holds a BuildingFurniture given by an ImplicitGeometry."""
    return f"""<core:cityObjectMember><bldg:Building gml:id="b9">
  <bldg:interiorRoom><bldg:Room gml:id="r9">
   <bldg:interiorFurniture><bldg:BuildingFurniture gml:id="f9">
    <bldg:lod4ImplicitRepresentation><core:ImplicitGeometry>
     <core:transformationMatrix>{matrix}</core:transformationMatrix>
     <core:relativeGMLGeometry><gml:MultiSurface gml:id="f9-template"><gml:surfaceMember>
      <gml:Polygon><gml:exterior><gml:LinearRing>
       <gml:posList srsDimension="3">0 0 0 1 0 0 1 1 0 0 1 0 0 0 0</gml:posList>
      </gml:LinearRing></gml:exterior></gml:Polygon>
     </gml:surfaceMember></gml:MultiSurface></core:relativeGMLGeometry>
     <core:referencePoint><gml:Point><gml:pos>{reference}</gml:pos></gml:Point></core:referencePoint>
    </core:ImplicitGeometry></bldg:lod4ImplicitRepresentation>
   </bldg:BuildingFurniture></bldg:interiorFurniture>
  </bldg:Room></bldg:interiorRoom>
</bldg:Building></core:cityObjectMember>
"""


BAD_IMPLICIT = {
    "matrix with a word": (
        "1 0 0 x  0 1 0 0  0 0 1 0  0 0 0 1",
        "500003 5600003 10",
        "transformationMatrix",
    ),
    "matrix of 12 values": (
        "1 0 0 0  0 1 0 0  0 0 1 0",
        "500003 5600003 10",
        "transformationMatrix",
    ),
    "empty matrix": ("", "500003 5600003 10", "transformationMatrix"),
    "reference point with a word": (IDENTITY, "500003 north 10", "<gml:pos>"),
    "reference point of 4 values": (IDENTITY, "500003 5600003 10 1", "<gml:pos>"),
    "reference point of 1 value": (IDENTITY, "500003", "<gml:pos>"),
}


@pytest.mark.parametrize("case", sorted(BAD_IMPLICIT))
def test_malformed_implicit_geometry_names_file_and_line(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    matrix, reference, tag = BAD_IMPLICIT[case]
    text = HEAD + building("b1", SQUARE) + furniture(matrix, reference) + TAIL
    line = next(i for i, row in enumerate(text.splitlines(), 1) if tag in row)
    bad = tmp_path / "implicit.gml"
    bad.write_text(text)
    db = tmp_path / "implicit.sqlite"
    code, err = _run(capsys, "import", str(bad), "--db", str(db), "--no-progress")
    assert code == 1 and "Traceback" not in err
    first = err.splitlines()[0]
    assert first.startswith(f"cityar import: {bad}:{line}: "), err
    assert "ImplicitGeometry" in first
    assert ("transformationMatrix" if tag == "transformationMatrix" else "referencePoint") in first
    # No database behind, nor the import's temporary files.
    assert not db.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["implicit.gml"]


def test_well_formed_implicit_geometry_imports(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A 2D reference point is placed at height 0 (as before); the matrix scales by 2.
    text = HEAD + furniture(IDENTITY.replace("1", "2", 3), "500003 5600003") + TAIL
    src = tmp_path / "implicit.gml"
    src.write_text(text)
    db = tmp_path / "implicit.sqlite"
    code, err = _run(capsys, "import", str(src), "--db", str(db), "--no-progress")
    assert code == 0, err
    conn = connect_spatialite(db, read_only=True)
    got = conn.execute(
        "SELECT area_m2, MbrMinX(geom), ST_MinZ(geom), ST_MaxZ(geom) FROM geometries "
        "WHERE object_gml_id = 'f9'"
    ).fetchone()
    conn.close()
    assert got == (pytest.approx(4.0), 500003.0, 0.0, 0.0)
