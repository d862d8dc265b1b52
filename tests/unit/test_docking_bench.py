"""benchmarks/docking.py's config (issue 12): ``--set`` overrides, the roof's heights on top."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from companion.config import ChaseConfig, ConfigError
from sitl_mock.docking import RoofPlatform

_SPEC = importlib.util.spec_from_file_location(
    "docking_bench", Path(__file__).resolve().parents[2] / "benchmarks" / "docking.py")
docking_bench = importlib.util.module_from_spec(_SPEC)
sys.modules["docking_bench"] = docking_bench
_SPEC.loader.exec_module(docking_bench)


def test_the_benchmark_flies_the_defaults_or_the_set_keys_with_the_roofs_heights():
    roof = RoofPlatform()
    plain = docking_bench.bench_config([], roof)
    assert plain.planner.flavour_tuning == "auto" == ChaseConfig().planner.flavour_tuning
    assert plain.planner.follow_height_m == pytest.approx(roof.height_m + 1.5)
    assert plain.docking.roof_height_m == roof.height_m
    tuned = docking_bench.bench_config(["planner.flavour_tuning=none", "planner.reference_path=car_relative"], roof)
    assert (tuned.planner.flavour_tuning, tuned.planner.reference_path) == ("none", "car_relative")
    assert tuned.planner.follow_height_m == plain.planner.follow_height_m  # the roof's, not the override's default
    with pytest.raises(ConfigError):
        docking_bench.bench_config(["planner.no_such_key=1"], roof)
