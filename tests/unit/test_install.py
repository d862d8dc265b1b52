"""`make` and pyproject.toml as a fresh clone meets them (issue 13): a stale .venv is recreated
with one line saying so, and the license is the SPDX string setuptools >= 77 takes silently."""

from __future__ import annotations

import shutil
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")


def _project(tmp_path: Path, venv_python: str | None) -> Path:
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(ROOT / name, tmp_path / name)
    if venv_python is not None:
        (tmp_path / ".venv" / "bin").mkdir(parents=True)
        (tmp_path / ".venv" / ".installed").touch()
        py = tmp_path / ".venv" / "bin" / "python"
        if venv_python == "symlink":
            py.symlink_to(sys.executable)
        else:
            py.write_text(venv_python)
            py.chmod(0o755)
    return tmp_path


def _make_dry_run(folder: Path) -> subprocess.CompletedProcess:
    # As a user runs it: not as a sub-make of the `make test` that runs this suite (its
    # MAKEFLAGS/MAKELEVEL would add "Entering directory" lines and pass its flags down).
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS", "MAKEOVERRIDES")}
    return subprocess.run(["make", "-n", "demo", f"PY={sys.executable}"], cwd=folder, capture_output=True,
                          text=True, timeout=60, env=env)


@pytest.mark.parametrize("venv_python, says", [
    ("#!/bin/sh\necho 2.7\n", "its python: 2.7"),  # made by another Python
    ("#!/bin/sh\nexit 1\n", "its python: missing or broken"),
    (None, None),  # .venv without bin/python at all: handled below
])
def test_make_recreates_a_venv_made_by_another_or_a_broken_python(tmp_path, venv_python, says):
    folder = _project(tmp_path, venv_python)
    if venv_python is None:
        (folder / ".venv").mkdir()
        says = "its python: missing or broken"
    res = _make_dry_run(folder)
    assert f".venv is stale ({says}; {sys.executable}: {sys.version_info[0]}.{sys.version_info[1]}): recreating it" \
        in res.stdout.splitlines()[0], res.stdout + res.stderr
    assert not (folder / ".venv").exists()
    assert f"{sys.executable} -m venv .venv" in res.stdout  # and the dry run would make it again


def test_make_keeps_a_working_venv_of_the_same_python(tmp_path):
    folder = _project(tmp_path, "symlink")
    res = _make_dry_run(folder)
    assert "stale" not in res.stdout and (folder / ".venv" / "bin" / "python").exists()


@pytest.mark.parametrize("target", ["demo", "bench"])
def test_make_creates_the_parent_of_every_out_folder_it_names(tmp_path, target):
    # `chase sim/bench --out` refuses a missing parent (issue 13); the Makefile must create it.
    folder = _project(tmp_path, "symlink")
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS", "MAKEOVERRIDES")}
    res = subprocess.run(["make", "-n", target, f"PY={sys.executable}"], cwd=folder, capture_output=True, text=True,
                         timeout=60, env=env)
    lines = res.stdout.splitlines()
    runs = [i for i, ln in enumerate(lines) if "--out " in ln]
    assert runs, res.stdout + res.stderr
    for i in runs:
        parent = os.path.dirname(lines[i].split("--out ", 1)[1].split()[0])
        assert any(ln.strip() == f"mkdir -p {parent}" for ln in lines[:i]), res.stdout


def test_pyproject_license_is_an_spdx_string_with_the_setuptools_that_reads_it():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert data["project"]["license"] == "MIT"
    assert "setuptools>=77" in data["build-system"]["requires"]
