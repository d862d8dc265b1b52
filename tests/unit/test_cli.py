"""The `chase` command line behaves like the tools a user knows (issue 13), run in process.

`main([...])` as a user types it: exit codes, one-line messages on stderr, nothing written on
bad input, Ctrl-C (a KeyboardInterrupt where the command waits) ends with 130 and says what was
left behind.
"""

from __future__ import annotations

import argparse
import io
import os
import stat
from importlib.metadata import version
from pathlib import Path

import pytest

from companion import cli
from companion.commands import conventions
from companion.commands.conventions import Progress, positive_seconds
from companion.commands.sim import FILES_INPROC, FILES_MAVLINK
from sitl_mock.link_faults import PROFILES
from sitl_mock.scenarios import SCENARIO_NAMES


OPERATOR_COMMANDS = ("arm", "disarm", "takeoff", "land", "hold", "chase", "status")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action:
    return next(a for a in parser._actions if flag in a.option_strings)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# ------------------------------------------------------------------ conventions users expect
def test_version_prints_the_installed_version_and_exits_0(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip().startswith(f"chase {version('chase')} (Python ")


def test_verbose_and_quiet_are_counted_before_and_after_the_subcommand():
    assert cli.parse_args(["sim", "-v"]).verbose == 1
    assert cli.parse_args(["-v", "sim", "-vv"]).verbose == 3
    assert cli.parse_args(["config", "--print-defaults", "-q"]).quiet == 1
    assert cli.parse_args(["-q", "bench"]).quiet == 1
    assert cli.parse_args(["mock"]).verbose == 0 and cli.parse_args(["mock"]).quiet == 0


def test_verbose_with_quiet_is_one_line_and_exit_2(capsys):
    assert cli.main(["-v", "config", "--print-defaults", "-q"]) == 2
    assert "-v and -q" in _one_error_line(capsys)


def test_every_subcommand_takes_verbose_and_quiet_after_its_name():
    for name, parser in _subparsers().items():
        flags = {f for a in parser._actions for f in a.option_strings}
        assert {"-v", "-q"} <= flags, name


def test_every_option_has_help_and_no_list_of_choices_trails_off_in_an_ellipsis():
    for name, parser in _subparsers().items():
        for a in parser._actions:
            if a.option_strings and a.dest != "help":
                assert a.help, f"chase {name} {a.option_strings[0]} has no help"
                assert "| ..." not in a.help, f"chase {name} {a.option_strings[0]}: {a.help}"  # a list cut short


def test_every_seconds_option_is_spelled_S_and_takes_positive_finite_seconds_or_a_finite_offset():
    seconds_types = {conventions.positive_seconds, conventions.nonnegative_seconds, conventions.finite_seconds}
    seen = 0
    for name, parser in _subparsers().items():
        if name in OPERATOR_COMMANDS:  # companion/commands/operator_cmds.py is not part of this change
            continue
        for a in parser._actions:
            if a.dest in ("duration", "timeout") or a.metavar == "S":
                assert a.metavar == "S", f"chase {name} {a.option_strings}: metavar {a.metavar}"
                assert a.type in seconds_types, f"chase {name} {a.option_strings}: type {a.type}"
                seen += 1
    assert seen >= 6  # run --duration/--timeout, sim, mock (2), bench, replay


@pytest.mark.parametrize("command", ["sim", "mock", "run", "bench"])
@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "0", "-1", "abc"])
def test_duration_rejects_nan_inf_and_non_positive_on_every_subcommand(capsys, tmp_path, command, bad):
    assert cli.main([command, f"--duration={bad}"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("chase: error: argument --duration:") and repr(bad) in line
    assert list(tmp_path.iterdir()) == []


def test_positive_seconds_accepts_what_a_user_means():
    assert positive_seconds("2.5") == 2.5 and positive_seconds("1e3") == 1000.0


def test_mock_and_sim_scenario_help_lists_every_scenario_and_mock_lists_every_fault_profile():
    parsers = _subparsers()
    for command in ("mock", "sim"):
        text = _option(parsers[command], "--scenario").help
        assert all(n in text for n in SCENARIO_NAMES), text
    assert all(n in _option(parsers["mock"], "--faults").help for n in PROFILES)


def test_unknown_scenario_is_one_line_naming_the_choices(capsys):
    assert cli.main(["mock", "--scenario", "nope"]) == 2
    line = _one_error_line(capsys)
    assert "nope" in line and all(n in line for n in SCENARIO_NAMES)


@pytest.mark.parametrize("args, text", [
    (["--param", "COM_DISARM_PRFLT"], "NAME=VALUE"),
    (["--param", "COM_DISARM_PRFLT=nan"], "finite"),
    (["--param", "NO_SUCH_PARAM=1"], "NO_SUCH_PARAM"),
    (["--autopilot", "ardupilot", "--param", "COM_DISARM_PRFLT=30"], "COM_DISARM_PRFLT"),  # a PX4 name
])
def test_mock_param_is_a_known_parameter_with_a_finite_value_or_one_line_exit_2(capsys, args, text):
    assert cli.main(["mock", "--duration", "1", *args]) == 2
    assert text in _one_error_line(capsys)


def test_bench_part_help_names_each_part():
    text = _option(_subparsers()["bench"], "--part").help
    assert all(p in text for p in ("scenarios", "timing", "speed", "all"))


def test_sim_help_names_every_file_either_transport_writes():
    text = " ".join(_subparsers()["sim"].description.split())
    for name in set(FILES_INPROC) | set(FILES_MAVLINK):
        assert name in text, name


# It draws chase.png: with the other drawing modules (test_plot_replay's group), so one xdist worker loads matplotlib.
@pytest.mark.xdist_group("recorded_run")
def test_inprocess_sim_writes_exactly_the_files_its_help_names(tmp_path, capsys):
    out = tmp_path / "sim"
    assert cli.main(["sim", "--transport", "inproc", "--duration", "1", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES_INPROC)
    assert capsys.readouterr().out.strip().splitlines()[-1] == "wrote " + ", ".join(
        str(out / n) for n in ("run.csv", "summary.json", "chase.png"))


def test_quiet_sim_prints_the_result_line_only(tmp_path, capsys):
    assert cli.main(["sim", "-q", "--transport", "inproc", "--duration", "1", "--no-plot",
                     "--out", str(tmp_path / "q")]) == 0
    got = capsys.readouterr()
    assert len(got.out.strip().splitlines()) == 1 and "RMS" in got.out
    assert got.err == ""


# ------------------------------------------------------------------ --out errors
def _assert_nothing_written(capsys, argv, words, before):
    assert cli.main(argv) == 2
    line = _one_error_line(capsys)
    assert line.startswith("chase: error: --out") and words in line, line
    assert before() == set(), before()


def test_sim_out_naming_an_existing_file_is_one_line_exit_2_and_the_file_is_untouched(tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("keep me\n")
    _assert_nothing_written(capsys, ["sim", "--out", str(f)], "not a folder",
                            lambda: {p.name for p in tmp_path.iterdir()} - {"results.txt"})
    assert f.read_text() == "keep me\n"


def test_sim_out_under_a_file_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("")
    _assert_nothing_written(capsys, ["sim", "--out", str(f / "x")], "is a file",
                            lambda: {p.name for p in tmp_path.iterdir()} - {"afile"})


def test_sim_out_under_a_missing_parent_is_one_line_exit_2_and_creates_nothing(tmp_path, capsys):
    _assert_nothing_written(capsys, ["sim", "--out", str(tmp_path / "missing" / "x")], "does not exist",
                            lambda: set(tmp_path.iterdir()))


def test_sim_out_under_a_read_only_parent_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    if os.geteuid() == 0:  # root ignores permission bits: make access() answer as for any other user
        real = os.access
        monkeypatch.setattr(conventions.os, "access",
                            lambda p, mode: real(p, mode) and not (Path(p) == ro and mode & os.W_OK))
    try:
        _assert_nothing_written(capsys, ["sim", "--out", str(ro / "x")], "permission denied",
                                lambda: set(ro.iterdir()))
    finally:
        ro.chmod(stat.S_IRWXU)


def test_bench_out_checks_the_same_way(tmp_path, capsys):
    assert cli.main(["bench", "--part", "speed", "--out", str(tmp_path / "no" / "where")]) == 2
    assert "does not exist" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ Ctrl-C
def _interrupt_at(monkeypatch, at: float) -> None:
    """The real run, with a Ctrl-C arriving once its progress passes ``at``."""
    real = Progress.update

    def update(self, done):
        real(self, done)
        if done >= at:
            raise KeyboardInterrupt

    monkeypatch.setattr(Progress, "update", update)


def test_ctrl_c_in_an_inprocess_sim_exits_130_and_writes_nothing(tmp_path, capsys, monkeypatch):
    _interrupt_at(monkeypatch, 1.0)
    out = tmp_path / "sim"
    assert cli.main(["sim", "-q", "--transport", "inproc", "--duration", "5", "--out", str(out)]) == 130
    line = _one_error_line(capsys)
    assert line.startswith("chase: interrupted: sim circle stopped at t = 1.0 of 5 s") and "nothing written" in line
    assert not out.exists() or list(out.iterdir()) == []


def test_ctrl_c_in_a_mavlink_sim_exits_130_and_lists_the_partial_files(tmp_path, capsys, monkeypatch):
    _interrupt_at(monkeypatch, 0.5)
    out = tmp_path / "sim"
    assert cli.main(["sim", "-q", "--duration", "5", "--out", str(out)]) == 130
    line = _one_error_line(capsys)
    left = sorted(p.name for p in out.iterdir())
    assert left and set(left) <= set(FILES_MAVLINK) and "run.csv" not in left and "summary.json" not in left
    assert line.startswith("chase: interrupted: sim circle stopped at chase t = 0.5 of 5 s; left partial")
    assert all(str(out / n) in line for n in left), (line, left)


def test_ctrl_c_in_bench_exits_130_and_says_bench_json_was_not_written(tmp_path, capsys, monkeypatch):
    import companion.bench

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(companion.bench, "sim_speed", interrupted)
    assert cli.main(["bench", "-q", "--part", "speed", "--out", str(tmp_path / "b")]) == 130
    assert "bench.json not written" in _one_error_line(capsys)
    assert not (tmp_path / "b").exists()


def test_ctrl_c_anywhere_else_exits_130_with_one_line(tmp_path, capsys, monkeypatch):
    import companion.commands.config_cmd as config_cmd

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(config_cmd, "dump_yaml", interrupted)
    assert cli.main(["config", "--print-defaults"]) == 130
    assert _one_error_line(capsys).startswith("chase: interrupted: config stopped")


# ------------------------------------------------------------------ progress
def test_progress_off_a_terminal_prints_one_line_per_tenth_once_the_run_is_slow():
    stream = io.StringIO()
    now = [0.0]
    p = Progress(60.0, "sim circle", stream=stream, quiet_for_s=2.0, wall_clock=lambda: now[0])
    p.update(12.0)  # 20 % within the first 2 s of wall time: a short run stays quiet
    assert stream.getvalue() == ""
    now[0] = 3.0
    for t in (12.5, 30.0, 30.1, 60.0, 61.0):
        p.update(t)
    assert stream.getvalue().splitlines() == ["sim circle:  50 % (30/60 sim s)", "sim circle: 100 % (60/60 sim s)"]


def test_progress_disabled_prints_nothing_but_remembers_where_the_run_got():
    stream = io.StringIO()
    p = Progress(10.0, "x", enabled=False, stream=stream, quiet_for_s=0.0)
    p.update(7.5)
    assert stream.getvalue() == "" and p.done == 7.5
