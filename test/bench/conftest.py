"""Fixtures shared by the benchmarks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shipped_model_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The city database of the shipped bag's model: ``CITYAR_DB`` when set, else the shipped
    LOD4 sample imported here with `cityar import`."""
    if "CITYAR_DB" in os.environ:
        return Path(os.environ["CITYAR_DB"])
    path = tmp_path_factory.mktemp("model") / "lod4.sqlite"
    cityar = Path(sys.executable).parent / "cityar"
    model = REPO / "data" / "citygml" / "lod4_building_v2.gml"
    subprocess.run([str(cityar), "import", str(model), "--db", str(path)], check=True)
    return path
