"""The README's figures are the ones docs/RESULTS.md records for the path `make demo` takes (issue 13)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_make_demo_flies_the_readme_circle_row_over_mavlink():
    makefile = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^demo:.*\n((?:\t.*\n)+)", makefile, re.M).group(1)
    (demo,) = [line for line in recipe.splitlines() if "chase " in line]
    assert "chase sim --scenario circle" in demo and "--transport" not in demo  # the default: mavlink


def test_readme_circle_row_is_the_mavlink_px4_row_of_results():
    readme = (ROOT / "README.md").read_text()
    results = (ROOT / "docs" / "RESULTS.md").read_text()
    row = re.search(r"^\| circle \(r 2 m, 1 m/s\) \| ([\d.]+) m \| ([\d.]+) m \| ([\d.]+) m \|$", readme, re.M)
    mav = re.search(r"^\| circle \| ([\d.]+) / ([\d.]+) / \*\*([\d.]+)\*\* \|", results, re.M)
    assert row and mav, "README circle row or the RESULTS.md MAVLink table is missing"
    assert row.groups() == mav.groups()


def test_readme_random_and_rc_driver_rows_name_the_mavlink_path():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## What it reaches"):readme.index("| scenario | RMS")]
    assert "over MAVLink" in section and "chase sim --scenario NAME --seed N" in section
    rc = re.search(r"^\| rc-driver .*\| ([\d.]+) m \| ([\d.]+) m \| ([\d.]+) m \|$", readme, re.M)
    results = (ROOT / "docs" / "RESULTS.md").read_text()
    mav = re.search(r"^\| rc-driver \| ([\d.]+) / ([\d.]+) / ([\d.]+) \|", results, re.M)
    assert rc and mav and rc.groups() == mav.groups()
