"""link/params.py: PARAM_VALUE decoding (C-cast and bytewise) and the read's retries and bounded wait."""

import math
import struct

import pytest

from link.params import (MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_INT64, MAV_PARAM_TYPE_REAL32,
                         MAV_PARAM_TYPE_UINT8, ParamError, ParamReader, ParamValue, check_param_id, decode_value,
                         encode_value, param_id_text)


def _bits_as_float(fmt: str, n: int) -> float:
    return struct.unpack("<f", struct.pack(fmt, n).ljust(4, b"\x00"))[0]


def test_real32_values_pass_through_and_non_finite_ones_are_refused():
    assert decode_value(500.0, MAV_PARAM_TYPE_REAL32, bytewise=False) == 500.0
    assert decode_value(2.5, MAV_PARAM_TYPE_REAL32, bytewise=True) == 2.5
    for bad in (math.nan, math.inf):
        with pytest.raises(ParamError):
            decode_value(bad, MAV_PARAM_TYPE_REAL32, bytewise=False)


def test_c_cast_integers_read_as_their_float_and_must_be_integers_in_range():
    assert decode_value(3000.0, MAV_PARAM_TYPE_INT16, bytewise=False) == 3000.0  # ArduPilot ANGLE_MAX
    for bad in (3000.5, 40000.0, math.nan):
        with pytest.raises(ParamError):
            decode_value(bad, MAV_PARAM_TYPE_INT16, bytewise=False)


def test_bytewise_integers_are_read_from_the_floats_bytes():
    # PX4 packs an INT32 of 3 into the float's bytes: as a float it reads 4.2e-45.
    raw = _bits_as_float("<i", 3)
    assert raw != 3.0 and decode_value(raw, MAV_PARAM_TYPE_INT32, bytewise=True) == 3.0
    assert decode_value(_bits_as_float("<i", -7), MAV_PARAM_TYPE_INT32, bytewise=True) == -7.0
    assert decode_value(_bits_as_float("<B", 200), MAV_PARAM_TYPE_UINT8, bytewise=True) == 200.0
    # The same float read C-cast would be garbage: the encoding matters.
    with pytest.raises(ParamError):
        decode_value(raw, MAV_PARAM_TYPE_INT32, bytewise=False)


def test_encode_then_decode_round_trips_each_encoding():
    for bytewise in (False, True):
        for ptype, value in ((MAV_PARAM_TYPE_INT16, -1234.0), (MAV_PARAM_TYPE_INT32, 123456.0),
                             (MAV_PARAM_TYPE_REAL32, 0.25)):
            assert decode_value(encode_value(value, ptype, bytewise), ptype, bytewise) == value


def test_64_bit_types_cannot_travel_in_param_value():
    with pytest.raises(ParamError):
        decode_value(1.0, MAV_PARAM_TYPE_INT64, bytewise=True)


def test_param_ids_are_checked_and_received_ids_lose_their_padding():
    assert check_param_id("WPNAV_SPEED") == "WPNAV_SPEED"
    for bad in ("", "X" * 17, "ÄNGLE", 5):
        with pytest.raises(ParamError):
            check_param_id(bad)
    assert param_id_text(b"ANGLE_MAX\x00\x00\x00") == "ANGLE_MAX"
    assert param_id_text("MPC_XY_VEL_MAX\x00") == "MPC_XY_VEL_MAX"
    assert param_id_text(b"ABCDEFGHIJKLMNOP") == "ABCDEFGHIJKLMNOP"  # exactly 16: no terminator


def _pv(name, value, ptype=MAV_PARAM_TYPE_REAL32):
    return ParamValue(0.0, name, value, ptype, 0, 1)


def test_a_read_sends_each_name_once_then_retries_the_unanswered_ones():
    r = ParamReader(["A", "B"], bytewise=False, retry_s=0.5, retries=2, timeout_s=10.0)
    assert r.due(0.0) == ["A", "B"]
    assert r.due(0.2) == []
    assert r.handle(_pv("A", 1.0)) and not r.handle(_pv("C", 1.0))
    assert r.due(0.5) == ["B"]  # A answered: only B again
    assert r.due(1.0) == ["B"]
    assert r.due(1.5) == []  # two retries used
    assert not r.finished(1.4) and r.finished(1.5)
    res = r.finish()
    assert res.values == {"A": 1.0} and res.missing == ("B",) and res.requests == 4


def test_a_read_never_waits_beyond_its_timeout():
    r = ParamReader(["A"], bytewise=False, retry_s=0.5, retries=100, timeout_s=1.2)
    r.start(0.0)
    r.due(0.0)
    assert not r.finished(1.0) and r.finished(1.2)


def test_an_undecodable_answer_is_refused_not_used():
    r = ParamReader(["ANGLE_MAX"], bytewise=False)
    r.due(0.0)
    r.handle(_pv("ANGLE_MAX", 3000.5, MAV_PARAM_TYPE_INT16))
    assert r.finished(0.0)
    res = r.finish()
    assert res.values == {} and "ANGLE_MAX" in res.refused and res.missing == ()
