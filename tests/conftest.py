"""Puts tests/ on sys.path (every test directory can ``import support``, i.e. tests/support.py) and
marks each test by its directory: ``integration`` (tests/integration) and ``e2e`` (tests/e2e), so
``pytest -m "not e2e"`` or ``make test-quick`` (tests/unit only) pick a part of the suite."""

from __future__ import annotations

import os
import sys

import pytest

_TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
if _TESTS_DIR not in sys.path:
    sys.path.insert(0, _TESTS_DIR)

_MARK_BY_DIR = {"integration": pytest.mark.integration, "e2e": pytest.mark.e2e}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        rel = os.path.relpath(str(item.path), _TESTS_DIR)
        mark = _MARK_BY_DIR.get(rel.split(os.sep, 1)[0])
        if mark is not None:
            item.add_marker(mark)
