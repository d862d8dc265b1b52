"""The architecture of DESIGN.md §1, checked by walking every import (ast): one allowlist per package.

Every ``import``, ``from ... import`` (relative ones resolved against the module's package) and
``importlib.import_module`` / ``__import__`` call with a literal name counts; a call with a
computed name is allowed only where `DYNAMIC_IMPORTS` names the module and what it may load.
"""

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "link", "estimation", "planner", "sitl_mock")

_PURE_STDLIB = {"__future__", "abc", "collections", "dataclasses", "enum", "functools", "logging", "math", "typing"}

# Per package: the standard-library modules, third-party libraries and first-party modules it may
# import (a first-party entry allows that module and everything under it), and first-party
# modules it may not import although their package is allowed ("deny").
ALLOW: dict[str, dict[str, set[str]]] = {
    "planner": {
        "stdlib": _PURE_STDLIB,  # no clock: the companion owns the solve budget (companion.plan_budget)
        "third": {"numpy", "scipy", "piqp"},
        "first": {"planner"},
    },
    "estimation": {
        "stdlib": _PURE_STDLIB,
        "third": {"numpy", "scipy"},  # filterpy is a test dependency (estimation/__init__.py)
        "first": {"estimation"},
    },
    "link": {
        "stdlib": _PURE_STDLIB | {"asyncio", "csv", "errno", "hashlib", "hmac", "pathlib", "re", "socket", "string",
                                  "struct", "threading"},
        "third": {"numpy", "pymavlink", "mavsdk", "pymap3d"},
        "first": {"link"},
    },
    "sitl_mock": {
        "stdlib": _PURE_STDLIB | {"array", "csv", "errno", "heapq", "itertools", "pathlib", "select", "socket", "struct",
                                  "threading", "time", "types"},
        "third": {"numpy", "scipy", "pymavlink"},
        "first": {"sitl_mock", "link.frames"},  # the one frame convention, nothing else of link/
    },
    "companion": {
        "stdlib": _PURE_STDLIB | {"argparse", "contextlib", "csv", "datetime", "difflib", "errno", "fcntl",
                                  "importlib", "io", "json", "os", "pathlib", "pwd", "re", "shutil", "signal",
                                  "socket", "stat", "struct", "sys", "tempfile", "time", "types"},
        "third": {"numpy", "scipy", "matplotlib", "yaml", "osqp", "tqdm"},
        "first": {"companion", "link", "planner", "estimation", "sitl_mock"},
        # MAVLink's bytes, messages and TIMESYNC are link's: the companion gets ports and values.
        "deny": {"link.codec", "link.messages", "link.framing", "link.timesync"},
    },
}
# `time` reads the machine's clock: only the clock modules may import it (the run's time is injected).
CLOCK_MODULES = {"companion/clock.py", "sitl_mock/realtime.py"}
# The simulator is loaded only by the simulator's entry points, never by the flight service.
SITL_MOCK_USERS = {"companion/sim.py", "companion/sim_ports.py", "companion/mavlink_sim.py", "companion/bench.py",
                   "companion/baselines_bench.py",
                   "companion/soak.py", "companion/commands/sim.py", "companion/commands/mock.py",
                   "companion/commands/soak.py", "companion/docking_sim.py"}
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
# Modules that import by a computed name, and the prefix every such name must have.
DYNAMIC_IMPORTS = {"companion/cli.py": "companion.commands."}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(path: Path, module: str | None, level: int) -> str:
    """The absolute module of ``from <level dots><module> import ...`` in ``path``."""
    if level == 0:
        return module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    base = package[: len(package) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def _imports(path: Path) -> list[tuple[str, int]]:
    """(absolute module name, line) of every import in ``path``; a computed importlib name is "<dynamic>"."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(path, node.module, node.level)
            # Each imported name may be a module (``from link import codec``): judged as base.name.
            out.extend((f"{base}.{a.name}" if base else a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__") and node.args:
                arg = node.args[0]
                literal = isinstance(arg, ast.Constant) and isinstance(arg.value, str)
                out.append((arg.value if literal else "<dynamic>", node.lineno))
    return out


def _violations(rel: str, package: str, module: str) -> list[str]:
    allow = ALLOW[package]
    top = module.split(".")[0]
    if module == "<dynamic>":
        return [] if rel in DYNAMIC_IMPORTS else ["a computed importlib name"]
    if top in PACKAGES:
        ok = any(module == f or module.startswith(f + ".") for f in allow["first"])
        ok = ok and not any(module == f or module.startswith(f + ".") for f in allow.get("deny", ()))
        if top == "sitl_mock" and package == "companion" and rel not in SITL_MOCK_USERS:
            ok = False
        return [] if ok else [module]
    if top in sys.stdlib_module_names:
        if top == "time" and rel not in CLOCK_MODULES:
            return ["time (only the clock modules read the machine's clock)"]
        return [] if top in allow["stdlib"] else [module]
    errors = [] if top in allow["third"] else [f"third-party {module}"]
    if top in ONE_MODULE and rel not in ONE_MODULE[top]:
        errors.append(f"{top} outside {sorted(ONE_MODULE[top])}")
    return errors


def test_every_package_imports_only_what_its_allowlist_names():
    found = defaultdict(list)
    seen = 0
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            for module, line in _imports(path):
                seen += 1
                for v in _violations(rel, package, module):
                    found[rel].append(f"line {line}: {v}")
    # The walk sees the code it guards (an empty walk would pass everything).
    assert seen > 500
    assert any(m.split(".")[0] == "piqp" for m, _ in _imports(ROOT / "planner" / "mpc.py"))
    assert any(m.startswith("link.frames.") for m, _ in _imports(ROOT / "sitl_mock" / "car_publisher.py"))
    assert not found, "imports outside the allowlist:\n" + "\n".join(f"{k}: {v}" for k, vs in found.items() for v in vs)
