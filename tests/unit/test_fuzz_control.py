"""Fuzzing the control socket's receive path (issue 8): seeded, quick. The long run is
`benchmarks/fuzz_control.py --requests 100000 --seed 0` (docs/RELIABILITY.md)."""

from __future__ import annotations

import importlib.util
import json
import math
import random
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.control import (
    MAX_REQUEST_BYTES,
    MAX_REQUEST_DEPTH,
    REJECT_REASONS,
    BadRequest,
    decode_message,
    encode_message,
    handle_request,
)

# hypothesis's first draws in a process scan every loaded source module for constants (cached in
# .hypothesis/constants, ~2.5 s of CPU when cold) and build its character tables: the modules that
# draw share one xdist group, so one worker pays for that.
pytestmark = pytest.mark.xdist_group("hypothesis")

_spec = importlib.util.spec_from_file_location(
    "fuzz_control", Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_control.py")
fuzz = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("fuzz_control", fuzz)  # dataclasses look their module up there
_spec.loader.exec_module(fuzz)

_QUICK = settings(max_examples=300, derandomize=True, deadline=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _parse_and_answer(data: bytes) -> dict:
    """What the server does with one request line, without the socket."""
    app = fuzz.FuzzApp(random.Random(0))
    try:
        request = decode_message(data, MAX_REQUEST_BYTES, MAX_REQUEST_DEPTH)
    except BadRequest as exc:
        assert exc.reason in REJECT_REASONS
        return {"ok": False, "reason": exc.reason}
    answer = handle_request(app, request)
    encode_message(answer)  # always one encodable protocol message
    if not answer["ok"]:
        assert answer["reason"] in REJECT_REASONS and answer["exit_code"] in (1, 2)
    for call in app.calls:  # nothing out of range reaches the app
        assert call[0] != "takeoff" or (isinstance(call[1], float) and 0.5 <= call[1] <= 500.0)
    return answer


def test_a_seeded_fuzz_run_through_the_real_server_has_no_failures_and_counts_every_rejection():
    report = fuzz.run(1200, seed=0)
    assert report.requests == 1200
    assert report.crashes == 0, (report.failures, report.examples)
    assert set(report.server) <= set(REJECT_REASONS)
    # The mix reaches every kind of rejection a hostile client can cause, and valid requests still work.
    assert {"too_long", "too_deep", "bad_utf8", "bad_json", "not_object", "unknown_cmd", "bad_field",
            "idle_timeout"} <= set(report.server)
    assert report.answers["ok"] > 50


def test_the_same_seed_gives_the_same_counts():
    a, b = fuzz.run(200, seed=7), fuzz.run(200, seed=7)
    assert a.answers == b.answers and a.server == b.server


@_QUICK
@given(st.binary(max_size=MAX_REQUEST_BYTES + 64))
def test_any_bytes_are_answered_or_rejected_by_reason(data):
    _parse_and_answer(data)


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=8,
)


@settings(max_examples=150, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(["cmd", "alt_m", "force", ""]), _json, max_size=3),
       st.sampled_from(["ping", "status", "arm", "disarm", "takeoff", "land", "hold", "chase", None]))
def test_any_json_object_with_any_command_is_answered_and_never_reaches_the_app_out_of_range(obj, cmd):
    if cmd is not None:
        obj = {**obj, "cmd": cmd}
    answer = _parse_and_answer(json.dumps(obj).encode())
    if answer["ok"] and cmd == "takeoff":
        alt = obj.get("alt_m")
        assert isinstance(alt, (int, float)) and math.isfinite(alt)


@_QUICK
@given(st.integers(min_value=MAX_REQUEST_DEPTH + 1, max_value=3000), st.sampled_from(["[", "{\"a\":"]))
def test_nesting_past_the_limit_is_too_deep_never_a_recursion_error(depth, opener):
    closer = "]" if opener == "[" else "}"
    data = (opener * depth + "1" + closer * depth).encode()
    answer = _parse_and_answer(data)
    assert answer["reason"] == ("too_long" if len(data) > MAX_REQUEST_BYTES else "too_deep")
