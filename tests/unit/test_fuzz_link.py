"""Fuzzing the MAVLink receive path, seeded and short (the long run: benchmarks/fuzz_link.py; issue 8).

The harness drives a real loopback udpin socket, the codec, the Decoder, the MavlinkAutopilot
telemetry reducer and the MAVLink car source (and the same bytes as a stream). hypothesis adds
arbitrary bytes and arbitrary split points on top.
"""

import importlib.util
import math
import sys
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from link.codec import Codec
from link.messages import DECODED_TYPES, Decoder

# hypothesis's first draws in a process scan every loaded source module for constants (cached in
# .hypothesis/constants, ~2.5 s of CPU when cold) and build its character tables: the modules that
# draw share one xdist group, so one worker pays for that.
pytestmark = pytest.mark.xdist_group("hypothesis")

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_link.py"
_spec = importlib.util.spec_from_file_location("fuzz_link", _PATH)
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_link"] = fuzz  # dataclasses look their module up
_spec.loader.exec_module(fuzz)


@pytest.mark.parametrize("signed", [False, True])
def test_seeded_fuzz_of_the_receive_path_never_crashes_and_counts_every_rejection(signed):
    report = fuzz.run(frames=1000, seed=7, signed=signed)
    assert report.crashes == 0, report.crash_samples
    assert report.frames >= 1000 and set(report.mutations) == set(fuzz.MUTATIONS)
    assert report.accepted > 0  # the deep path (validation, reducers) was reached ...
    assert report.validation.total() > 0 and report.routing["foreign_address"] > 0
    # ... and every kind of bad frame was refused for its own reason
    expected = {"bad_crc", "truncated", "bad_prefix", "bad_flags", "unknown_message"}
    if signed:
        expected |= {"unsigned", "bad_signature"}
    assert expected <= set(report.framing)


def test_the_fuzz_generator_is_seeded():
    a, b = fuzz.Generator(3, signed=False), fuzz.Generator(3, signed=False)
    assert [a.datagram()[0] for _ in range(50)] == [b.datagram()[0] for _ in range(50)]


def test_random_field_values_include_the_extremes_for_every_message_type_we_read():
    rng = fuzz.random.Random(0)
    seen = Counter()
    for name in DECODED_TYPES:
        for _ in range(40):
            for v in fuzz.random_message(rng, name):
                for x in v if isinstance(v, list) else [v]:
                    if isinstance(x, float) and not math.isfinite(x):
                        seen["non_finite"] += 1
                    elif isinstance(x, int) and x in (2**32 - 1, 2**31 - 1, -2**31, 65535, 255):
                        seen["int_extreme"] += 1
    assert seen["non_finite"] > 0 and seen["int_extreme"] > 0


class _Msg:
    def get_srcSystem(self):
        return 1

    def get_srcComponent(self):
        return 1


@settings(max_examples=120, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_arbitrary_datagrams_never_raise_out_of_the_codec_or_the_decoder(datagrams):
    codec, decoder = Codec(1, 191), Decoder()
    for d in datagrams:
        for msg in codec.parse(d):
            decoder.decode(msg, 0.0)
    assert codec.stats.packets_in + codec.stats.rejected.total() >= 0


_VALID = [Codec(1, 1).encode("HEARTBEAT", 2, 12, 0, 0, 3)] + [
    Codec(1, 1).encode("LOCAL_POSITION_NED", i, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0) for i in range(3)]


@settings(max_examples=100, derandomize=True, deadline=None)
@given(junk=st.lists(st.binary(max_size=40), min_size=4, max_size=4),
       cuts=st.lists(st.integers(min_value=1, max_value=64), max_size=30))
def test_a_stream_of_valid_frames_with_junk_between_them_yields_every_valid_frame(junk, cuts):
    # Junk made only of markers and short runs may hide at most the frame it overlaps; here the
    # junk never contains a full valid frame, so resynchronisation must recover all four.
    stream = b"".join(j + f for j, f in zip(junk, _VALID))
    feed = Codec(9, 9).stream_parser()
    got, i = [], 0
    for c in cuts + [len(stream)]:
        got += feed(stream[i:i + c])
        i += c
        if i >= len(stream):
            break
    else:
        got += feed(stream[i:])
    assert [m.get_type() for m in got] == ["HEARTBEAT"] + ["LOCAL_POSITION_NED"] * 3
