"""Reading in a worker process (row_stream.worker_rows) writes the same database and fails alike;
so does parsing the coordinates in the importer rather than the reader."""

from __future__ import annotations

import hashlib
import os
import pickle
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cityar_import import gml_geometry
from cityar_import.database_writer import FirstIds
from cityar_import.errors import CityGMLSyntaxError, CityImportError
from cityar_import.importer import import_files
from cityar_import.polygon_rows import PolygonBatch, PolygonWriter
from cityar_import.row_stream import AwaitingStart, Done, WriterStart, citygml_rows
from cityar_import.spatialite import connect_spatialite

# Appearances, xlink copies, rooms and openings; a large LoD2 tile; CityGML 1.0 and 2.0.
SAMPLES = ("lod4_building_v2.gml", "LoD2_32_280_5657_1_NW.gml", "Building_LOD3-EPSG25832.gml")


def table_contents(db: Path) -> dict[str, list[tuple]]:
    """Every table's rows in rowid order (R*Tree indices included), timestamps left out."""
    conn = connect_spatialite(db, read_only=True)
    names = [
        r[0]
        for r in conn.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' "
            "AND (sql NOT LIKE 'CREATE VIRTUAL%' OR sql LIKE '%rtree%') ORDER BY name"
        )
    ]
    out = {}
    for name in names:
        if name in ("geometry_columns_time", "sql_statements_log", "spatialite_history"):
            continue
        rows = conn.execute(f'SELECT * FROM "{name}"').fetchall()
        if name == "source_files":
            rows = [r[:7] + r[8:] for r in rows]  # without imported_at
        out[name] = rows
    out["schema"] = sorted(conn.execute("SELECT type, name, sql FROM sqlite_master").fetchall())
    conn.close()
    return out


@pytest.mark.parametrize("name", SAMPLES)
def test_worker_writes_the_same_database(name: str, sample_citygml: Path, tmp_path: Path) -> None:
    here, there = tmp_path / "here.sqlite", tmp_path / "worker.sqlite"
    a = import_files([sample_citygml / name], here, progress=False, worker=False)
    b = import_files([sample_citygml / name], there, progress=False, worker=True)
    assert a.files[0].classes == b.files[0].classes and a.warnings == b.warnings
    assert a.files[0].skipped == b.files[0].skipped
    assert table_contents(here) == table_contents(there)
    assert table_contents(here)["geometries"], "nothing imported"


def test_worker_appends_like_in_process(sample_citygml: Path, tmp_path: Path) -> None:
    first, second = (
        sample_citygml / "Building_LOD2-EPSG25832.gml",
        sample_citygml / ("Building_and_garage_LOD2-EPSG25832.gml"),
    )
    dbs = {}
    for worker in (False, True):
        db = tmp_path / f"append_{worker}.sqlite"
        import_files([first], db, progress=False, worker=worker)
        import_files([second, first], db, progress=False, worker=worker)
        dbs[worker] = table_contents(db)
    assert dbs[False] == dbs[True]


def _rows(
    path: Path, triangulate_in_stream: bool, late: int | None = None
) -> list[tuple[str, list[tuple]]]:
    """Every statement of ``path``, its polygons triangulated in the row stream or after it.

    ``late``: the Header is answered with None and so are up to ``late`` AwaitingStart (as a
    worker does while the importer prepares the database), the WriterStart comes after them.
    """
    stream = citygml_rows(path, triangulate_here=lambda: triangulate_in_stream)
    next(stream)
    origin = np.array([280000.0, 5657000.0, 0.0])
    out: list[tuple[str, list[tuple]]] = []
    writer = PolygonWriter(
        lambda sql, rows: out.append((sql, rows)),
        lambda ids, mbr: out.append(("geometries R*Tree", [ids.tolist(), mbr.tolist()])),
        srid=25832, origin=origin, source_file_id=1, first_geometry_id=1,
    )  # fmt: skip
    start = WriterStart(25832, origin, 1, FirstIds(2, 1, 1))
    if late is None:
        message = stream.send(start)
    else:
        message = stream.send(None)
        while isinstance(message, AwaitingStart) and not message.block and late > 0:
            late -= 1
            message = stream.send(None)
        assert isinstance(message, AwaitingStart)
        message = stream.send(start)
    while not isinstance(message, Done):
        for statement in message.statements:
            if isinstance(statement, PolygonBatch):
                statement = pickle.loads(pickle.dumps(statement))  # as over the pipe
                assert (statement.triangulation is not None) == triangulate_in_stream
                writer.write(statement)
            else:
                out.append(statement)
        message = next(stream)
    return out


@pytest.mark.parametrize("name", SAMPLES)
def test_rows_are_the_same_wherever_the_polygons_are_triangulated(
    name: str, sample_citygml: Path
) -> None:
    there, here = _rows(sample_citygml / name, True), _rows(sample_citygml / name, False)
    assert there == here and any("geometries" in sql for sql, _ in here)


@pytest.mark.parametrize("late", [0, 5, 10**6])
def test_rows_are_the_same_however_late_the_writer_start_comes(
    late: int, sample_citygml: Path
) -> None:
    # 10**6: the file ends first, and the stream then asks with block=True.
    path = sample_citygml / "LoD2_32_280_5657_1_NW.gml"
    assert _rows(path, False, late) == _rows(path, False)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ('<?xml version="1.0"?>\n<core:CityModel xmlns:core="x"><a></b>', CityGMLSyntaxError),
        ('<?xml version="1.0"?><kml xmlns="http://www.opengis.net/kml/2.2"/>', CityImportError),
    ],
)
def test_worker_failure_is_the_same_error_and_leaves_the_db(
    text: str, error: type[Exception], sample_citygml: Path, tmp_path: Path
) -> None:
    db = tmp_path / "city.sqlite"
    import_files([sample_citygml / "Building_LOD2-EPSG25832.gml"], db, progress=False)
    before = _sha(db)
    bad = tmp_path / "bad.gml"
    bad.write_text(text)
    messages = []
    for worker in (False, True):
        with pytest.raises(CityImportError) as caught:
            import_files([bad], db, progress=False, worker=worker)
        assert type(caught.value) is error
        messages.append(str(caught.value))
    assert messages[0] == messages[1] and messages[0].startswith(f"{bad}:")
    assert _sha(db) == before
    assert not list(tmp_path.glob(".*importing")) and not list(tmp_path.glob(".*.rtree"))


def test_worker_crs_mismatch_stops_the_worker(sample_citygml: Path, tmp_path: Path) -> None:
    db = tmp_path / "city.sqlite"
    import_files([sample_citygml / "Building_LOD2-EPSG25832.gml"], db, progress=False)
    before = _sha(db)
    other = sample_citygml / "berlin_open_data_sample_data.citygml"
    with pytest.raises(CityImportError, match="differs from the database"):
        import_files([other], db, progress=False, worker=True)
    assert _sha(db) == before
    assert sqlite3.connect(db).execute("SELECT count(*) FROM source_files").fetchone()[0] == 1


_ABANDON = """
import multiprocessing, os, sys
from pathlib import Path
from cityar_import.row_stream import worker_rows
rows = worker_rows(Path(sys.argv[1]))
next(rows)  # the header: the worker now waits for the answer that never comes
print(multiprocessing.active_children()[0].pid, flush=True)
os._exit(0)  # the importer dies without any cleanup
"""


def test_worker_exits_when_the_importer_dies(sample_citygml: Path) -> None:
    importer = subprocess.Popen(
        [sys.executable, "-c", _ABANDON, str(sample_citygml / "lod4_building_v2.gml")],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert importer.stdout is not None
    pid = int(importer.stdout.readline())
    importer.stdout.close()
    importer.wait(timeout=30)
    deadline = time.monotonic() + 10
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = Path(f"/proc/{pid}").exists()
    if alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive, "the worker outlived its importer"


_GML = 'xmlns:gml="http://www.opengis.net/gml"'


def _ring(coords: str, tag: str = "exterior", dim: str = "") -> str:
    return (
        f"<gml:{tag}><gml:LinearRing><gml:posList{dim}>{coords}</gml:posList>"
        f"</gml:LinearRing></gml:{tag}>"
    )


SQUARE = "0 0 5 4 0 5 4 4 5 0 4 5 0 0 5"
HOLE = "1 1 5 1 2 5 2 2 5 2 1 5 1 1 5"
# Polygons the reader leaves as posList texts (plain, holed, reversed, unreadable, odd count, NaN)
# and ones it parses itself (2D, gml:pos, exterior after interior), in one building.
POLYGONS = [
    _ring(SQUARE),
    _ring(SQUARE) + _ring(HOLE, "interior"),
    _ring(SQUARE) + _ring("1 1 5 1 2 5 x 2 5 1 1 5", "interior"),
    _ring("0 0 5 4 0 5 4 4"),
    _ring("0 0 5 4 0 nan 4 4 5 0 0 5"),
    _ring("0 0 4 0 4 4 0 0", dim=' srsDimension="2"'),
    "<gml:exterior><gml:LinearRing><gml:pos>0 0 1</gml:pos><gml:pos>3 0 1</gml:pos>"
    "<gml:pos>3 3 1</gml:pos><gml:pos>0 0 1</gml:pos></gml:LinearRing></gml:exterior>",
    _ring(HOLE, "interior") + _ring(SQUARE),
]


def _mixed_document() -> str:
    members = "".join(
        f'<gml:surfaceMember><gml:Polygon gml:id="p{k}">{rings}</gml:Polygon></gml:surfaceMember>'
        for k, rings in enumerate(POLYGONS)
    )
    reversed_ = (
        '<gml:surfaceMember><gml:OrientableSurface orientation="-"><gml:baseSurface>'
        f'<gml:Polygon gml:id="rev">{_ring(SQUARE)}{_ring(HOLE, "interior")}</gml:Polygon>'
        "</gml:baseSurface></gml:OrientableSurface></gml:surfaceMember>"
    )
    return (
        '<core:CityModel xmlns:core="http://www.opengis.net/citygml/2.0" '
        f'xmlns:bldg="http://www.opengis.net/citygml/building/2.0" {_GML}>'
        '<core:cityObjectMember><bldg:Building gml:id="b"><bldg:boundedBy>'
        '<bldg:WallSurface gml:id="w"><bldg:lod2MultiSurface>'
        f'<gml:MultiSurface srsName="EPSG:25832">{members}{reversed_}</gml:MultiSurface>'
        "</bldg:lod2MultiSurface></bldg:WallSurface></bldg:boundedBy>"
        "</bldg:Building></core:cityObjectMember></core:CityModel>"
    )


@pytest.mark.parametrize("worker", [False, True])
def test_coordinates_parsed_in_the_importer_write_what_the_reader_would(
    worker: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gml = tmp_path / "mixed.gml"
    gml.write_text(_mixed_document())
    deferred, eager = tmp_path / "deferred.sqlite", tmp_path / "eager.sqlite"
    a = import_files([gml], deferred, progress=False, worker=worker)
    monkeypatch.setattr(gml_geometry, "_pos_list_texts", lambda *_: None)
    b = import_files([gml], eager, progress=False, worker=worker)
    assert a.files[0].invalid_reasons == b.files[0].invalid_reasons
    assert set(a.files[0].invalid_reasons) == {
        "unreadable coordinates: could not convert string to float: 'x'",
        "unreadable coordinates: 8 numbers do not form points of dimension 3",
        "NaN or infinite coordinate",
    }
    assert table_contents(deferred) == table_contents(eager)
    assert len(table_contents(deferred)["geometries"]) == len(POLYGONS) + 1
