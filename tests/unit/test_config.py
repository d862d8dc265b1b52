"""The config loader: key paths in every error, overrides, round trips, the docs cover every key."""

from __future__ import annotations

import argparse
import dataclasses
import enum
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import pytest

from companion.commands import config_cmd
from companion.config import (
    check,
    parse_interval,
    ChaseConfig,
    ConfigKeyError,
    add_config_arguments,
    config_from_args,
    dump_yaml,
    format_value,
    from_dict,
    iter_keys,
    load_config,
    to_dict,
)
from companion.errors import ConfigError, UsageError

DOCS = Path(__file__).resolve().parents[2] / "docs"


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "chase.yaml"
    path.write_text(text)
    return str(path)


# --- The generic loader on a small schema of its own.


class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    gain: float = 1.0
    steps: int = 3

    def validate(self) -> None:
        if self.steps <= 0:
            raise ValueError(f"steps: must be > 0, got {self.steps}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    on: bool = False
    inner: Inner = field(default_factory=Inner)
    point_m: tuple[float, float] = (0.0, 0.0)
    weights: tuple[float, ...] = ()
    ids: list[int] = field(default_factory=list)
    limit_m: Optional[float] = None
    mode: Literal["a", "b"] = "a"
    colour: Colour = Colour.RED
    pairs: tuple = ()


@dataclass(frozen=True)
class Required:
    must: int


def test_missing_keys_keep_their_defaults_and_none_means_all_defaults():
    assert from_dict(Outer, {}) == Outer()
    assert from_dict(Outer, None) == Outer()
    assert from_dict(Outer, {"inner": None}) == Outer()


def test_every_supported_field_type_is_converted():
    data = {
        "name": "y",
        "on": True,
        "inner": {"gain": 2, "steps": 5},
        "point_m": [1, 2.5],
        "weights": [1, 2, 3],
        "ids": [4, 5],
        "limit_m": 3,
        "mode": "b",
        "colour": "blue",
        "pairs": [["A", 1.0], ["B", 2]],
    }
    out = from_dict(Outer, data)
    assert out == Outer("y", True, Inner(2.0, 5), (1.0, 2.5), (1.0, 2.0, 3.0), [4, 5], 3.0, "b", Colour.BLUE,
                        (("A", 1.0), ("B", 2)))
    assert type(out.inner.gain) is float and type(out.limit_m) is float
    assert from_dict(Outer, {"limit_m": None}).limit_m is None


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"inner": {"steps": "twenty"}}, "inner.steps: expected int, got 'twenty'"),
        ({"inner": {"steps": 20.0}}, "inner.steps: expected int, got 20.0"),
        ({"inner": {"steps": True}}, "inner.steps: expected int, got True"),
        ({"inner": {"gain": True}}, "inner.gain: expected float, got True"),
        ({"inner": {"gain": float("nan")}}, "inner.gain: expected a finite float, got nan"),
        ({"on": "yes please"}, "on: expected bool, got 'yes please'"),
        ({"name": False}, r"name: expected str, got False \(quote it"),
        ({"inner": 3}, "inner: expected a mapping, got 3"),
        ({"point_m": [1.0]}, "point_m: expected a list of 2 items, got 1"),
        ({"weights": [1.0, "x"]}, r"weights\[1\]: expected float, got 'x'"),
        ({"ids": 4}, "ids: expected a list, got 4"),
        ({"mode": "c"}, "mode: expected one of a, b, got 'c'"),
        ({"colour": "green"}, "colour: expected one of red, blue, got 'green'"),
        ({"inner": {"gian": 1.0}}, r"inner.gian: unknown key \(did you mean gain\?\)"),
        ({"zzz": 1}, r"zzz: unknown key \(known: name, on, inner"),
        ({"inner": {"steps": 0}}, "inner.steps: must be > 0, got 0"),
        ({1: 2}, "keys must be strings"),
    ],
)
def test_a_bad_value_is_an_error_naming_its_key_path(data, message):
    with pytest.raises(ConfigKeyError, match=f"^{message}"):
        from_dict(Outer, data)


def test_a_required_key_that_is_missing_is_named():
    with pytest.raises(ConfigKeyError, match="^must: missing required key$"):
        from_dict(Required, {})


def test_to_dict_inverts_from_dict():
    value = Outer("y", True, Inner(2.0, 5), (1.0, 2.5), (1.0,), [4], None, "b", Colour.BLUE, (("A", 1.0),))
    assert from_dict(Outer, to_dict(value)) == value


# --- The real config.


def test_no_file_and_no_overrides_gives_the_defaults():
    assert load_config(None, []) == ChaseConfig()


def test_the_file_error_names_the_file_and_the_key_path(tmp_path):
    path = _write(tmp_path, "planner:\n  mpc:\n    horizon: twenty\n")
    with pytest.raises(ConfigError) as info:
        load_config(path, [])
    assert str(info.value) == f"{path}: planner.mpc.horizon: expected int, got 'twenty'"
    assert info.value.exit_code == 2


def test_a_misspelt_key_suggests_the_right_one(tmp_path):
    path = _write(tmp_path, "planner:\n  mpc:\n    horzion: 30\n")
    with pytest.raises(ConfigError, match=r"planner\.mpc\.horzion: unknown key \(did you mean horizon\?\)"):
        load_config(path, [])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("planner:\n  predictor: kalman\n", "planner.predictor: expected one of paper, cv, ctrv, got 'kalman'"),
        ("planner:\n  reference_end: x\n", "planner.reference_end: expected one of car, paper"),
        ("planner:\n  x0_source: guess\n", "planner.x0_source: expected one of plan, measured"),
        ("planner:\n  x0_blend: 1.5\n", r"planner.x0_blend: must be in \[0, 1\]"),
        ("link:\n  autopilot: inav\n", "link.autopilot: expected one of"),
        ("link:\n  own_sysid: 300\n", r"link.own_sysid: must be in \[0, 255\], got 300"),
        ("estimation:\n  car:\n    model: ukf\n", "estimation.car.model: expected one of"),
        ("estimation:\n  vehicle:\n    g_m_s2: 9.8\n", "estimation.vehicle.g_m_s2: must equal planner.model.g_m_s2"),
        ("planner:\n  mpc:\n    horizon: 0\n", r"planner.mpc.horizon: must be in \[1, 200\], got 0"),
        ("planner:\n  mpc:\n    terminal_polygon_sides: 2\n", r"planner.mpc.terminal_polygon_sides: must be in \[3, 64\]"),
        ("planner:\n  bounds:\n    beta_v: 1.5\n", r"planner.bounds.beta_v: must be in \[0, 1\]"),
        ("planner:\n  mpc:\n    limits:\n      thrust_max_ratio: 0.9\n",
         r"planner.mpc.limits.thrust_max_ratio: must be in \(1, 10\]"),
        ("mission:\n  hold_s: 0.5\n", "mission.hold_s: need 0 < coast_s < hold_s < climb_s < land_s"),
        ("mission:\n  last_step: crash\n", "mission.last_step: expected one of land, return"),
        ("service:\n  on_sigterm: explode\n", "service.on_sigterm: expected one of land, hold, handback"),
        ("log:\n  flush_interval_s: 2\n", r"log.flush_interval_s: must be in \(0, 1\], got 2"),
    ],
)
def test_values_out_of_range_or_outside_their_choices_are_refused_with_the_key_path(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=f"^{re.escape(path)}: {message}"):
        load_config(path, [])


def test_overrides_are_applied_before_validation_so_they_can_fix_the_file(tmp_path):
    path = _write(tmp_path, "planner:\n  mpc:\n    horizon: 0\n    dt_s: 0.05\n")
    cfg = load_config(path, ["planner.mpc.horizon=30"])
    assert cfg.planner.mpc.horizon == 30
    assert cfg.planner.mpc.dt_s == 0.05  # the rest of the file still applies


def test_an_override_below_a_value_the_file_sets_is_refused(tmp_path):
    path = _write(tmp_path, "planner:\n  predictor: cv\n")
    with pytest.raises(ConfigError, match="^--set planner.predictor.name: planner.predictor is a value, not a section"):
        load_config(path, ["planner.predictor.name=x"])


def test_override_values_are_yaml_scalars():
    cfg = load_config(None, [
        "log.tlog=off",
        "planner.mpc.solver.eps_abs=1e-8",
        "planner.follow_height_m=3",
        "service.on_sigterm=hold",
        "log.runs_dir='/var/lib/chase/runs'",
    ])
    assert cfg.log.tlog is False
    assert cfg.planner.mpc.solver.eps_abs == 1e-8
    assert cfg.planner.follow_height_m == 3.0
    assert cfg.service.on_sigterm == "hold"
    assert cfg.log.runs_dir == "/var/lib/chase/runs"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("planner.mpc.horizon=twenty", "--set planner.mpc.horizon: expected int, got 'twenty'"),
        ("planner.mpc.horzion=3", r"--set planner.mpc.horzion: unknown key \(did you mean horizon\?\)"),
        ("planner.mpc.horizon", "--set planner.mpc.horizon: expected KEY=VALUE"),
        ("planner..horizon=3", "--set planner..horizon=3: expected KEY=VALUE"),
        ("=3", "--set =3: expected KEY=VALUE"),
        ("planner.predictor.name=x", "--set planner.predictor: expected one of paper, cv, ctrv, got a mapping"),
        ("planner.mpc={horizon: 3}", "--set planner.mpc: a value must be a scalar or a list"),
        ("planner.mpc.horizon=[1", "--set planner.mpc.horizon: invalid YAML"),
        ("mission.coast_s=5", "--set mission.coast_s=5: mission.hold_s: need 0 < coast_s"),
    ],
)
def test_a_bad_override_is_an_error_naming_it(override, message):
    with pytest.raises(ConfigError, match=f"^{message}"):
        load_config(None, [override])


def test_yaml_floats_without_a_dot_are_floats_not_strings(tmp_path):
    path = _write(tmp_path, "planner:\n  mpc:\n    solver:\n      eps_abs: 1e-6\n      eps_rel: 2E-7\n")
    solver = load_config(path, []).planner.mpc.solver
    assert (solver.eps_abs, solver.eps_rel) == (1e-6, 2e-7)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("planner:\n  predictor: cv\n  predictor: paper\n", "invalid YAML at line 3, column 3: duplicate key 'predictor'"),
        ("planner: [1, 2\n", "invalid YAML at line 2"),
        ("- planner\n", "expected a mapping of sections at the top level, got a list"),
    ],
)
def test_a_file_that_is_not_a_config_mapping_is_refused(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=f"^{re.escape(path)}: {message}"):
        load_config(path, [])


def test_an_empty_file_is_the_defaults(tmp_path):
    assert load_config(_write(tmp_path, "# nothing set\n"), []) == ChaseConfig()


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(str(tmp_path / "nope.yaml"), [])


def test_dump_yaml_reads_back_unchanged_with_defaults_and_with_changes(tmp_path):
    changed = load_config(None, ["planner.bounds.theta_lo_rad=-0.3", "mission.safe_altitude_m=25", "log.tlog=false"])
    for cfg in (ChaseConfig(), changed):
        path = _write(tmp_path, dump_yaml(cfg, header="a header\n\nsecond line"))
        assert load_config(path, []) == cfg


def test_config_arguments_give_the_same_config_as_load_config(tmp_path):
    path = _write(tmp_path, "mission:\n  last_step: return\n")
    parser = argparse.ArgumentParser()
    add_config_arguments(parser)
    args = parser.parse_args(["--config", path, "--set", "planner.mpc.horizon=25", "--set", "log.tlog=no"])
    cfg = config_from_args(args)
    assert (cfg.mission.last_step, cfg.planner.mpc.horizon, cfg.log.tlog) == ("return", 25, False)


# --- `chase config` and the documentation.


def _config_cmd(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    config_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["config", *argv])
    return args.func(args)


def test_print_defaults_prints_every_key_in_yaml_that_loads_back_as_the_defaults(tmp_path, capsys):
    assert _config_cmd(["--print-defaults"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# chase configuration")
    assert load_config(_write(tmp_path, out), []) == ChaseConfig()


def test_check_says_ok_for_a_good_file_and_dumps_the_result_on_request(tmp_path, capsys):
    path = _write(tmp_path, "planner:\n  predictor: cv\n")
    assert _config_cmd(["--check", path]) == 0
    assert capsys.readouterr().out == f"{path}: ok\n"
    assert _config_cmd(["--check", path, "--set", "planner.mpc.horizon=12", "--dump"]) == 0
    dumped = load_config(_write(tmp_path, capsys.readouterr().out), [])
    assert (dumped.planner.predictor, dumped.planner.mpc.horizon) == ("cv", 12)


def test_check_of_a_bad_file_raises_the_config_error_the_cli_turns_into_exit_2(tmp_path):
    path = _write(tmp_path, "planner:\n  horizon: 20\n")
    with pytest.raises(ConfigError, match=r"planner.horizon: unknown key") as info:
        _config_cmd(["--check", path])
    assert info.value.exit_code == 2


def test_print_defaults_refuses_overrides():
    with pytest.raises(UsageError, match="go with --check"):
        _config_cmd(["--print-defaults", "--set", "planner.mpc.horizon=3"])


def test_the_chase_cli_checks_a_config_with_exit_0_or_a_one_line_error_and_exit_2(tmp_path, capsys):
    from companion import cli

    good = _write(tmp_path, "planner:\n  predictor: cv\n")
    assert cli.main(["config", "--check", good]) == 0
    assert capsys.readouterr().out == f"{good}: ok\n"
    bad = tmp_path / "bad.yaml"
    bad.write_text("planner:\n  mpc:\n    horizon: twenty\n")
    assert cli.main(["config", "--check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err == f"chase: error: {bad}: planner.mpc.horizon: expected int, got 'twenty'\n"


def test_a_file_that_is_not_text_is_a_config_error(tmp_path):
    path = tmp_path / "chase.yaml"
    path.write_bytes(b"planner:\n  predictor: \xff\xfe\n")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_config(str(path), [])


def test_the_config_subcommand_is_registered_in_the_cli():
    from companion import cli

    assert "companion.commands.config_cmd" in cli.COMMAND_MODULES


def _documented_rows() -> dict[str, str]:
    rows = {}
    for line in (DOCS / "config.md").read_text().splitlines():
        m = re.match(r"^\| `([a-z0-9_.]+)` \| `(.*?)` \|", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_docs_config_md_documents_every_key_with_its_default_and_nothing_else():
    keys = dict(iter_keys(ChaseConfig()))
    rows = _documented_rows()
    missing = [k for k in keys if k not in rows]
    stale = [k for k in rows if k not in keys]
    assert not missing, f"docs/config.md lacks {missing}: add a row | `key` | `default` | unit | meaning |"
    assert not stale, f"docs/config.md documents keys that do not exist: {stale}"
    wrong = {k: (rows[k], format_value(v)) for k, v in keys.items() if rows[k] != format_value(v)}
    assert not wrong, f"docs/config.md defaults differ (doc, code): {wrong}"


def test_the_documented_example_config_loads_and_changes_something():
    cfg = load_config(str(DOCS / "chase.example.yaml"), [])
    assert cfg != ChaseConfig()
    # the example is what deploy.md installs: a real vehicle, the service settings spelled out
    assert cfg.service.on_sigterm in ("land", "hold", "handback")


def test_stream_rates_read_as_a_list_of_pairs_or_a_mapping(tmp_path):
    as_list = _write(tmp_path, "link:\n  stream_rates_hz:\n  - [ATTITUDE, 100]\n  - [HOME_POSITION, 0.5]\n")
    rates = load_config(as_list, []).link.stream_rates_hz
    assert rates == (("ATTITUDE", 100), ("HOME_POSITION", 0.5))
    as_map = _write(tmp_path, "link:\n  stream_rates_hz:\n    ATTITUDE: 100\n    HOME_POSITION: 0.5\n")
    assert load_config(as_map, []).link.stream_rates_hz == rates
    bad = _write(tmp_path, "link:\n  stream_rates_hz: [[ATTITUDE, -1]]\n")
    with pytest.raises(ConfigError, match=r"link.stream_rates_hz\[0\]: expected \(message name, 0..500 Hz\)"):
        load_config(bad, [])


# ---------------------------------------------------------------------------------------------
# Issue 8: every number has a physical range; bad values are one line naming the key, exit 2,
# through the same parser path an operator uses (`chase config --check`, `chase run --config`).

ISSUE_8_BAD_VALUES = [
    ("link:\n  setpoint_rate_hz: 1e9\n", "link.setpoint_rate_hz"),
    ("planner:\n  mpc:\n    dt_s: 1e-9\n", "planner.mpc.dt_s"),
    ("planner:\n  mpc:\n    horizon: 100000\n", "planner.mpc.horizon"),
    ("link:\n  connect: \"bogus::\"\n", "link.connect"),
    ("link:\n  target: \"udp:nowhere\"\n", "link.target"),
    ("link:\n  command_timeout_s: 1e9\n", "link.command_timeout_s"),
    ("link:\n  heartbeat_rate_hz: 1e-9\n", "link.heartbeat_rate_hz"),
    ("link:\n  stream_rates_hz: {ATTITUDE: 1e9}\n", "link.stream_rates_hz[0]"),
    ("planner:\n  mpc:\n    solver:\n      max_iter: 1000000000\n", "planner.mpc.solver.max_iter"),
    ("planner:\n  mpc:\n    solver:\n      time_budget_s: 1e6\n", "planner.mpc.solver.time_budget_s"),
    ("planner:\n  bounds:\n    window: 100000000\n", "planner.bounds.window"),
    ("planner:\n  model:\n    mass_kg: -1\n", "planner.model.mass_kg"),
    ("planner:\n  model:\n    pitch:\n      a: 0\n", "planner.model.pitch.a"),
    ("planner:\n  mpc:\n    limits:\n      v_xy_max_m_s: .inf\n", "planner.mpc.limits.v_xy_max_m_s"),
    ("mission:\n  land_s: 1e12\n", "mission.land_s"),
    ("estimation:\n  car:\n    lost_after_s: 1e9\n", "estimation.car.lost_after_s"),
    ("estimation:\n  latency_s: 100\n", "estimation.latency_s"),
]


def _cli(argv, capsys):
    from companion import cli

    code = cli.main(argv)
    return code, capsys.readouterr()


@pytest.mark.parametrize(("text", "key"), ISSUE_8_BAD_VALUES)
def test_chase_config_check_refuses_an_absurd_value_in_one_line_naming_the_key_with_exit_2(tmp_path, capsys, text, key):
    path = _write(tmp_path, text)
    code, out = _cli(["config", "--check", path], capsys)
    assert code == 2 and out.out == ""
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"chase: error: {path}: {key}: ")


@pytest.mark.parametrize(("text", "key"), ISSUE_8_BAD_VALUES[:5])
def test_chase_run_refuses_the_same_config_before_creating_or_opening_anything(tmp_path, capsys, text, key):
    runs = tmp_path / "runs"
    path = _write(tmp_path, f"log:\n  runs_dir: {runs}\n" + text)
    code, out = _cli(["run", "--config", path, "--timeout", "1"], capsys)
    assert code == 2
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and f"{key}: " in lines[0]
    assert not runs.exists()  # no run folder: nothing happened


def test_an_empty_file_is_the_defaults_through_the_cli_and_a_file_that_is_not_a_mapping_is_exit_2(tmp_path, capsys):
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert _cli(["config", "--check", str(empty)], capsys)[0] == 0
    assert load_config(str(empty), []) == ChaseConfig()
    for text in ("[]\n", "42\n", "just words\n"):
        path = tmp_path / "x.yaml"
        path.write_text(text)
        code, out = _cli(["config", "--check", str(path)], capsys)
        assert code == 2 and "expected a mapping of sections at the top level" in out.err
        assert len(out.err.strip().splitlines()) == 1


# Sections whose numbers this file vouches for; `safety`, `log` and `service` carry their own.
RANGED_SECTIONS = ("link", "estimation", "planner", "mission")


def _numeric_keys():
    from companion.config import iter_keys

    for key, value in iter_keys(ChaseConfig()):
        if key.split(".")[0] in RANGED_SECTIONS and isinstance(value, (int, float)) and not isinstance(value, bool):
            yield key, value


def test_every_numeric_key_has_a_range_absurd_values_either_way_are_refused_naming_the_key():
    keys = list(_numeric_keys())
    assert len(keys) > 80  # the walk found the sections
    for key, default in keys:
        for absurd in (10**12, -(10**12)):
            value = absurd if isinstance(default, int) else float(absurd)
            with pytest.raises(ConfigError) as info:
                load_config(None, [f"{key}={value}"])
            # The key itself, or (an ordered ladder such as mission.*_s) its section and the key's name.
            message = str(info.value)
            assert key in message or (key.rpartition(".")[0] in message and key.rpartition(".")[2] in message), message
            assert len(message.splitlines()) == 1
        if isinstance(default, float):
            with pytest.raises(ConfigError, match=f"{re.escape(key)}: expected a finite float, got inf"):
                load_config(None, [f"{key}=.inf"])


def test_docs_sitl_arducopter_snippet_loads_as_arducopter_stock_limits(tmp_path):
    """docs/sitl.md's ready-to-copy YAML is valid config and the stock numbers (issue 9)."""
    import re

    from companion.config import load_config
    from planner.config import ARDUCOPTER_STOCK_LIMITS

    text = (Path(__file__).resolve().parents[2] / "docs" / "sitl.md").read_text()
    (snippet,) = re.findall(r"```yaml\n(.*?)```", text, flags=re.S)
    path = tmp_path / "arducopter.yaml"
    path.write_text(snippet)
    assert load_config(str(path)).planner.autopilot == ARDUCOPTER_STOCK_LIMITS


# --- One way to validate (issue 10): RANGES, Literal choices, validate(); nothing else.


def _sections(cls=ChaseConfig, path=""):
    yield path, cls
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _sections(hints[f.name], f"{path}.{f.name}" if path else f.name)


def _numeric_fields():
    for path, cls in _sections():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if hints[f.name] in (int, float):
                yield f"{path}.{f.name}" if path else f.name, cls, f.name


def test_every_config_section_validates_one_way():
    for path, cls in _sections():
        assert "__post_init__" not in vars(cls), f"{path or 'root'}: checks itself in __post_init__"
        ranges = getattr(cls, "RANGES", {})
        names = {f.name for f in dataclasses.fields(cls)}
        assert set(ranges) <= names, f"{path}: RANGES names no field {set(ranges) - names}"
        for spec in ranges.values():
            parse_interval(spec)  # well formed
        for f in dataclasses.fields(cls):  # a choice is a Literal, never a bare str checked by hand
            assert not (f.name in ("model", "api", "autopilot", "predictor", "yaw_mode", "last_step", "on_sigterm",
                                   "reference_end", "x0_source") and typing.get_type_hints(cls)[f.name] is str), \
                f"{path}.{f.name}: a choice must be typed Literal"
    assert check(ChaseConfig()) == ChaseConfig()


@pytest.mark.parametrize("key, cls, name", list(_numeric_fields()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_number_has_a_range_and_a_value_past_it_is_refused_naming_the_key(key, cls, name):
    spec = getattr(cls, "RANGES", {}).get(name)
    assert spec is not None, f"{key}: no range (add it to {cls.__name__}.RANGES)"
    lo, hi, lo_open, _ = parse_interval(spec)
    is_int = typing.get_type_hints(cls)[name] is int
    below = lo if lo_open else lo - 1
    above = hi + 1 if is_int else hi * 2 + 1
    for bad in (below, above):
        value = int(bad) if is_int else float(bad)
        with pytest.raises(ConfigError, match=f"^--set {re.escape(key)}: must be in"):
            load_config(None, [f"{key}={value!r}"])
