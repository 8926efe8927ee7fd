"""City databases imported from the shared sample files (once per test session), and an
independent reading of those files with lxml for the expected values."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from lxml import etree

from cityar_testing.citygml_reference import XmlBuilding, xml_buildings

LOD4 = "lod4_building_v2.gml"
NRW = "LoD2_32_280_5657_1_NW.gml"


def _import(files: list[Path], db: Path) -> Path:
    cityar = Path(sys.executable).parent / "cityar"
    done = subprocess.run(
        [str(cityar), "import", *map(str, files), "--db", str(db)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"cityar import failed:\n{done.stderr[-3000:]}"
    return db


@pytest.fixture(scope="session")
def nrw_db(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> Path:
    return _import([sample_citygml / NRW], tmp_path_factory.mktemp("store") / "nrw.sqlite")


@pytest.fixture(scope="session")
def nrw_xml(sample_citygml: Path) -> list[XmlBuilding]:
    return xml_buildings(sample_citygml / NRW)


@pytest.fixture(scope="session")
def lod4_tree(sample_citygml: Path) -> etree._ElementTree:
    return etree.parse(str(sample_citygml / LOD4))
