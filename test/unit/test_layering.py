"""The packages' layering, checked statically: a package imports only the project packages its
pyproject.toml declares (anywhere in its code, inside functions too), the declared graph has no
cycle, and the importer stands alone. The order (docs/ARCHITECTURE.md): tracker → sim → render →
store → ros, the importer beside ros at the bottom."""

from __future__ import annotations

import ast
import tomllib
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src"
# The generated interface packages sit below every ROS-aware package.
INTERFACES = {"cityar_msgs", "tf2_msgs"}
EXPECTED_ORDER = ["cityar_ros", "cityar_store", "cityar_render", "cityar_sim", "cityar_tracker"]


def _packages() -> dict[str, set[str]]:
    """Each Python package under src/ with the project packages it declares as dependencies."""
    out = {}
    for toml in sorted(SRC.glob("cityar_*/pyproject.toml")):
        project = tomllib.loads(toml.read_text())["project"]
        out[project["name"]] = set(project.get("dependencies", []))
    return out


def project_imports(src: Path, package: str, known: set[str]) -> dict[str, set[str]]:
    """{imported project package: the files of ``src/package/package`` importing it}, by AST
    (every import statement, at any depth)."""
    found: dict[str, set[str]] = {}
    for path in sorted((src / package / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top in known and top != package:
                    found.setdefault(top, set()).add(str(path.relative_to(src)))
    return found


def test_every_package_imports_only_what_its_pyproject_declares() -> None:
    packages = _packages()
    known = set(packages) | INTERFACES
    violations = []
    for package, declared in packages.items():
        allowed = declared | (set() if package == "cityar_import" else INTERFACES)
        for target, files in project_imports(SRC, package, known).items():
            if target not in allowed:
                violations.append(f"{package} imports {target} in {', '.join(sorted(files))}")
    assert not violations, "imports against the layering:\n" + "\n".join(violations)


def test_the_declared_dependencies_are_a_layered_order_without_cycles() -> None:
    packages = _packages()
    try:
        order = list(TopologicalSorter(packages).static_order())
    except CycleError as err:
        pytest.fail(f"the packages' dependencies form a cycle: {err.args[1]}")
    assert [p for p in order if p in EXPECTED_ORDER] == EXPECTED_ORDER
    for package, declared in packages.items():
        assert declared <= set(packages), f"{package} declares unknown packages"


def test_the_importer_stands_alone() -> None:
    """The importer defines the database and its CRS handling; it uses no other project
    package (the store reads what it writes, with its connector and transformers)."""
    assert _packages()["cityar_import"] == set()


def test_the_check_sees_imports_inside_functions_and_of_sub_modules(tmp_path: Path) -> None:
    module = tmp_path / "cityar_low" / "cityar_low" / "sub" / "mod.py"
    module.parent.mkdir(parents=True)
    module.write_text(
        "import os\nimport cityar_high.cli\n\n\ndef f():\n"
        "    from cityar_mid.errors import MidError\n    from . import sibling\n"
    )
    known = {"cityar_low", "cityar_mid", "cityar_high"}
    found = project_imports(tmp_path, "cityar_low", known)
    assert found == {
        "cityar_high": {"cityar_low/cityar_low/sub/mod.py"},
        "cityar_mid": {"cityar_low/cityar_low/sub/mod.py"},
    }
