"""`chase bench --part baselines`: each world flies its own identified model; the table names it."""

from __future__ import annotations

import dataclasses

from companion.baselines_bench import markdown, with_ratios, world_config
from companion.config import ChaseConfig


def test_the_stiff_world_flies_the_stiff_preset_and_stock_the_flavours():
    cfg = ChaseConfig()
    assert world_config(cfg, "stiff").planner.model_preset == "stiff"
    assert world_config(cfg, "stock") is cfg  # auto: the flavour's preset at connect


def test_a_config_with_its_own_model_keeps_it_in_every_world():
    cfg = dataclasses.replace(ChaseConfig(), planner=dataclasses.replace(ChaseConfig().planner, model_preset="none"))
    assert world_config(cfg, "stiff") is cfg


def _row(world: str, controller: str, p95: float, preset: str | None) -> dict:
    row = {"scenario": "circle", "seed": 0, "world": world, "controller": controller,
           "rms_m": p95 / 2, "p95_m": p95, "max_m": p95 * 1.5}
    return row if preset is None else {**row, "model_preset": preset}


def test_the_table_names_each_worlds_model_and_the_ratio_to_the_mpc():
    rows = [_row("stock", "mpc", 0.02, None), _row("stock", "follow", 0.04, None),  # rows from before: auto
            _row("stiff", "mpc", 0.01, "stiff"), _row("stiff", "follow", 0.02, "stiff")]
    text = markdown(with_ratios(rows), "chase bench --part baselines")
    assert "per world: stock `auto`; stiff `stiff`." in text
    assert "| circle | stiff | follow | 1 | 0.010 | 0.020 | 0.030 | 2.00 |" in text
