"""Shared test fixtures."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from cityar_testing.postgres_cluster import PostgisCluster

REPO = Path(__file__).resolve().parents[1]
# The sample CityGML files the repository ships (data/SOURCES.md says where each comes from).
SAMPLE_CITYGML = REPO / "data" / "citygml"

# Each test run gets its own block of ROS domain ids (derived from the pid) so concurrent runs on
# one machine never see each other's graphs; tests in one run take the next id of the block.
# 22 blocks of ten ids in 10..229 (FastDDS's port formula stays below 65535 up to id 232).
_DOMAIN_BASE = 10 + (os.getpid() % 22) * 10
_domain_ids = itertools.count()


@pytest.fixture(scope="session")
def sample_citygml() -> Path:
    """The folder of sample CityGML files the repository ships (data/citygml)."""
    return SAMPLE_CITYGML


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for the ROS 2 processes a test starts: its own domain id, localhost only."""
    from cityar_ros.ros_env import node_env

    return node_env(domain_id=_DOMAIN_BASE + next(_domain_ids) % 10, localhost_only=True)


@pytest.fixture(scope="session")
def lod4_db(tmp_path_factory: pytest.TempPathFactory, sample_citygml: Path) -> Path:
    """The shared LOD4 building (1 Room, 2 Door, 4 Window) imported once per test session with
    `cityar import`; tests only read it."""
    db = tmp_path_factory.mktemp("lod4") / "lod4.sqlite"
    cityar = Path(sys.executable).parent / "cityar"
    done = subprocess.run(
        [str(cityar), "import", str(sample_citygml / "lod4_building_v2.gml"), "--db", str(db)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"cityar import failed:\n{done.stderr[-3000:]}"
    return db


@pytest.fixture(scope="session")
def postgis() -> Iterator[PostgisCluster]:
    """A PostgreSQL + PostGIS cluster of this test session (initdb in a temporary folder, a free
    loopback port), stopped and removed at the end; skipped where the server is not installed."""
    from cityar_testing.postgres_cluster import NO_SERVER_REASON, postgis_cluster, server_available

    if not server_available():
        pytest.skip(NO_SERVER_REASON)
    with postgis_cluster() as cluster:
        yield cluster
