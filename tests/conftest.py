"""Puts tests/ on sys.path (every test directory can ``import support``, i.e. tests/support.py) and
marks each test by its directory: ``integration`` (tests/integration) and ``e2e`` (tests/e2e), so
``pytest -m "not e2e"`` or ``make test-quick`` (tests/unit only) pick a part of the suite."""

from __future__ import annotations

import os
import sys
import tempfile

# One OpenBLAS thread in every test process and every process a test starts (xdist workers and
# `chase` subprocesses inherit the environment; this conftest loads before they start and before
# numpy). The suite's matrices are a few rows: OpenBLAS's thread pool only adds hand-offs, and on
# a loaded 2-core machine its spinning threads made a 3x3 expm cost 8 ms of CPU instead of 0.03 ms
# (test_identify.py: 16.5 s -> 1.5 s). The results are the same (no sum is split across threads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# With PYTHONDONTWRITEBYTECODE set (as on the shared machine), every xdist worker and every `chase`
# process a test starts compiled all its modules again, and pytest re-rewrote every test module:
# collecting tests/unit took 8.6 s of CPU per process, 3.7 s with cached bytecode. The cache goes
# outside the tree (a pycache prefix in the temp dir; Python checks each entry against its source's
# mtime), so nothing is written next to the sources; an explicit PYTHONPYCACHEPREFIX wins.
if sys.dont_write_bytecode and not os.environ.get("PYTHONPYCACHEPREFIX"):
    _PREFIX = os.path.join(tempfile.gettempdir(), f"chase-tests-pycache-{os.getuid()}")
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    os.environ["PYTHONPYCACHEPREFIX"] = _PREFIX
    sys.dont_write_bytecode = False
    sys.pycache_prefix = _PREFIX

import pytest  # noqa: E402

_TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
if _TESTS_DIR not in sys.path:
    sys.path.insert(0, _TESTS_DIR)

_MARK_BY_DIR = {"integration": pytest.mark.integration, "e2e": pytest.mark.e2e}

# `pytest -n auto` (make test): how many xdist workers. The e2e tests run `chase` processes in real
# time and mostly wait (for a process to start, the vehicle to be ready, a climb, a landing): their
# 42 tests took ~420 s of test time for ~110 s of CPU, serially on a loaded 2-core machine. With one
# worker per core each of them held a core while it waited; extra workers let the CPU-bound tests
# run beside them. A worker costs its collection (~5-9 s of CPU for the whole suite), so a run
# without e2e tests (make test-quick: tests/unit, all CPU-bound) keeps one worker per core.
# PYTEST_XDIST_AUTO_NUM_WORKERS overrides both, as for xdist itself.
E2E_EXTRA_WORKERS = 2
# The e2e tests that wait in real time (a `chase mock`, a `chase run`, a vehicle) go to this many
# xdist groups ("lanes"; --dist loadgroup runs a group's tests one after the other on one worker):
# at most this many real-time tests run at once, as with one worker per core before, while the other
# workers run CPU-bound tests. With every e2e test free to run at once (4 workers on 2 cores, machine
# load ~28) status commands missed their 25 s limit and a PX4 pre-flight auto-disarm beat the next
# operator command. The environment's E2E_LANES overrides it (measuring a third lane).
E2E_LANES = int(os.environ.get("E2E_LANES", "2"))
# e2e tests marked `cpu_only` wait for nothing in real time (a lock-step or in-process flight, a bad
# option's exit code, an unreachable address's short timeout): any worker runs them, as a unit test,
# and the lanes hold only the waits (issue 10: a lane's time bounds the suite's).
CPU_ONLY = "cpu_only"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{CPU_ONLY}: an e2e test with no real-time wait, run outside the e2e lanes")


def _selects_e2e(config: pytest.Config) -> bool:
    markexpr = config.getoption("markexpr", "") or ""
    if markexpr and ("e2e" not in markexpr or "not e2e" in markexpr):
        return False  # -m integration, -m "not e2e": a guess that errs towards one worker per core
    paths = [os.path.abspath(str(a).split("::", 1)[0]) for a in config.args] or [_TESTS_DIR]
    e2e_dir = os.path.join(_TESTS_DIR, "e2e")
    return any(e2e_dir == p or e2e_dir.startswith(p + os.sep) or p.startswith(e2e_dir + os.sep) for p in paths)


@pytest.hookimpl(optionalhook=True, tryfirst=True)  # optional: runs with -p no:xdist have no such hook
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None  # xdist's own reading of it
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores + E2E_EXTRA_WORKERS if _selects_e2e(config) else cores


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # Lanes alternate over the real-time e2e tests in collection order (the long operator and service
    # tests sit together in two files, and now alternate inside them as across them).
    lane = 0
    for item in items:
        rel = os.path.relpath(str(item.path), _TESTS_DIR)
        mark = _MARK_BY_DIR.get(rel.split(os.sep, 1)[0])
        if mark is not None:
            item.add_marker(mark)
        if (mark is _MARK_BY_DIR["e2e"] and item.get_closest_marker("xdist_group") is None
                and item.get_closest_marker(CPU_ONLY) is None):
            item.add_marker(pytest.mark.xdist_group(f"e2e-lane-{lane % E2E_LANES}"))
            lane += 1


@pytest.fixture(scope="session")
def recorded_run(tmp_path_factory: pytest.TempPathFactory):
    """A short chase through MAVLink in lock-step (flight.tlog, cycles.csv, config.yaml), flown once
    per session for the modules that plot and replay it (they copy it before changing anything)."""
    from companion.config import ChaseConfig
    from companion.mavlink_sim import MavlinkSimOptions, run_mavlink
    from sitl_mock.scenarios import make_scenario

    folder = tmp_path_factory.mktemp("run") / "20261213T120000Z"
    # The stock world (EKF-like estimate, link latency): replay is checked to reproduce every plan to
    # the tlog's microsecond stamps (it replays the live loop's own cycle times, companion.replay).
    run_mavlink(ChaseConfig(), make_scenario("circle", seed=0), MavlinkSimOptions(duration_s=2.0), out_dir=folder)
    return folder
