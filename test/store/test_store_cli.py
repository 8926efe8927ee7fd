"""`cityar select | query | object` through the real command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

CITYAR = str(Path(sys.executable).parent / "cityar")
BUILDING = "GML_7b1a5a6f-ddad-4c3d-a507-3eb9ee0a8e68"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CITYAR, *args], capture_output=True, text=True, timeout=60)


def test_select_json_contract(lod4_db: Path) -> None:
    done = _run("select", str(lod4_db), "--at", "458880", "5438352.5", "113.6", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == {
        "case", "city_model", "building", "room", "objects", "polygons", "triangles",
        "materials", "features", "lod", "lods_drawn", "ms",
    }  # fmt: skip
    assert out["lod"] == "highest" and out["lods_drawn"] == [4, 4]
    assert out["case"] == "in_room" and out["building"] == BUILDING and out["room"]
    assert out["polygons"] == 977 and out["triangles"] > out["polygons"]


def test_select_far_away_is_outside_with_a_note(lod4_db: Path) -> None:
    done = _run("select", str(lod4_db), "--at", "0", "0", "0", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert (out["case"], out["city_model"], out["building"], out["room"]) == (
        "outside",
        "",
        None,
        None,
    )
    assert (out["objects"], out["polygons"], out["triangles"]) == (0, 0, 0)
    # Where the models are, for a map-frame position given without --map.
    assert "in no city model" in done.stderr and "--map" in done.stderr


def test_select_at_a_position_that_is_not_finite_fails_cleanly(lod4_db: Path) -> None:
    done = _run("select", str(lod4_db), "--at", "nan", "5438352.5", "113.6", "--json")
    assert done.returncode == 1
    assert "not a finite point" in done.stderr and "Traceback" not in done.stderr
    assert done.stdout == ""


def test_query_q3_and_bad_arguments(lod4_db: Path) -> None:
    done = _run("query", str(lod4_db), "Q3", "Example Building LOD4", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["query"] == "Q3" and out["n"] == 6
    assert sorted(r[1] for r in out["results"]) == ["Door"] * 2 + ["Window"] * 4
    wrong = _run("query", str(lod4_db), "Q5", "only-one-argument")
    assert wrong.returncode == 2 and "CITY_MODEL_NAME X Y RADIUS_M" in wrong.stderr
    missing = _run("query", str(lod4_db) + ".absent", "Q1")
    assert missing.returncode == 1 and "no city database" in missing.stderr


def test_object(lod4_db: Path) -> None:
    done = _run("object", str(lod4_db), BUILDING)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["class"] == "Building" and out["info"]["name"] == "Example Building LOD4"
    unknown = _run("object", str(lod4_db), "nope")
    assert unknown.returncode == 1 and "no object with gml:id 'nope'" in unknown.stderr
