"""The architecture of DESIGN.md §1, checked by walking every import (ast)."""

import ast
import sys
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "link", "estimation", "planner", "sitl_mock")
PURE_ALLOWED = {"numpy", "scipy", "piqp", "filterpy"}
# Standard-library modules that would give a pure package I/O, a clock of its own or threads.
PURE_FORBIDDEN_STDLIB = {"socket", "subprocess", "asyncio", "threading", "urllib", "http", "select", "os", "io", "pathlib"}
# Each third-party library is imported in one module (per package where two packages need it).
ONE_MODULE = {
    "piqp": {"planner/mpc.py"},
    "mavsdk": {"link/mavsdk_autopilot.py"},
    "matplotlib": {"companion/plotting.py"},
    "yaml": {"companion/config.py"},
    "pymap3d": {"link/geodetic.py"},
    "pymavlink": {"link/codec.py", "sitl_mock/codec.py"},
    "osqp": {"companion/bench.py"},
    "tqdm": {"companion/commands/conventions.py"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _modules(package: str):
    return sorted((ROOT / package).rglob("*.py"))


def _imports_of(package: str) -> dict[Path, set[str]]:
    return {p: _imports(p) for p in _modules(package)}


@pytest.mark.parametrize("package", ["planner", "estimation"])
def test_pure_packages_import_only_numerics_and_themselves(package):
    other_pure = {"planner", "estimation"} - {package}
    for path, names in _imports_of(package).items():
        for name in names:
            if name == package or name in PURE_ALLOWED:
                continue
            assert name not in PACKAGES and name not in other_pure, f"{path.relative_to(ROOT)} imports {name}"
            assert name in sys.stdlib_module_names, f"{path.relative_to(ROOT)} imports third-party {name}"
            assert name not in PURE_FORBIDDEN_STDLIB, f"{path.relative_to(ROOT)} imports {name} (I/O or clock)"


def test_sitl_mock_never_imports_the_controller_side():
    for path, names in _imports_of("sitl_mock").items():
        assert not names & {"planner", "estimation", "companion"}, f"{path.relative_to(ROOT)} imports {names}"


def test_link_does_not_import_the_planner_the_filters_or_the_companion():
    for path, names in _imports_of("link").items():
        assert not names & {"planner", "estimation", "companion", "sitl_mock"}, f"{path.relative_to(ROOT)}: {names}"


def test_each_third_party_library_is_imported_in_one_module():
    where = defaultdict(set)
    for package in PACKAGES:
        for path, names in _imports_of(package).items():
            for name in names & set(ONE_MODULE):
                where[name].add(str(path.relative_to(ROOT)))
    for name, allowed in ONE_MODULE.items():
        assert where[name] <= allowed, f"{name} imported in {sorted(where[name] - allowed)}"


def test_the_walk_sees_the_packages():
    assert len(_modules("planner")) >= 5 and "piqp" in _imports(ROOT / "planner" / "mpc.py")
