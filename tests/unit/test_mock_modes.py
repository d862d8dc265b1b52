"""sitl_mock.modes: the real stacks' custom_mode encodings and DO_SET_MODE decoding."""

import math

import pytest

from sitl_mock import modes
from sitl_mock.modes import ARDUPILOT, PX4, Behaviour, ModeError


def test_px4_custom_mode_packs_main_mode_in_bits_16_to_23_and_sub_mode_in_bits_24_to_31():
    assert modes.px4_custom_mode(6) == 0x0006_0000  # OFFBOARD
    assert PX4.spec("OFFBOARD").custom_mode == 0x0006_0000
    assert PX4.spec("AUTO.LOITER").custom_mode == 0x0304_0000
    assert PX4.spec("AUTO.LAND").custom_mode == 0x0604_0000
    assert PX4.spec("AUTO.TAKEOFF").custom_mode == 0x0204_0000
    assert PX4.spec("POSCTL").custom_mode == 0x0003_0000


def test_ardupilot_copter_mode_numbers_are_the_real_ones():
    expected = {"STABILIZE": 0, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
    for name, number in expected.items():
        assert ARDUPILOT.spec(name).custom_mode == number


@pytest.mark.parametrize("flavour", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])
def test_every_mode_round_trips_through_its_custom_mode(flavour):
    values = [s.custom_mode for s in flavour.modes.values()]
    assert len(set(values)) == len(values)
    for spec in flavour.modes.values():
        assert flavour.from_custom_mode(spec.custom_mode) is spec


def test_do_set_mode_accepts_base_mode_with_extra_bits_as_mavsdk_sends_it():
    # MAVSDK sends base mode 129 (custom | armed) and PX4 main/sub modes in param2/param3.
    assert PX4.from_do_set_mode(129.0, 6.0, 0.0).name == "OFFBOARD"
    assert PX4.from_do_set_mode(1.0, 4.0, 3.0).name == "AUTO.LOITER"
    assert PX4.from_do_set_mode(1.0, 4.0, 0.0).name == "AUTO.LOITER"  # AUTO without sub mode
    assert ARDUPILOT.from_do_set_mode(1.0, 4.0, 0.0).name == "GUIDED"
    assert ARDUPILOT.from_do_set_mode(217.0, 17.0, math.nan).name == "BRAKE"


def test_do_set_mode_without_the_custom_mode_flag_or_with_nan_is_refused():
    with pytest.raises(ModeError):
        PX4.from_do_set_mode(128.0, 6.0, 0.0)
    with pytest.raises(ModeError):
        PX4.from_do_set_mode(math.nan, 6.0, 0.0)
    with pytest.raises(ModeError):
        ARDUPILOT.from_do_set_mode(1.0, math.nan, 0.0)


def test_unknown_modes_flavours_and_custom_modes_raise_mode_error_naming_them():
    with pytest.raises(ModeError, match="BOGUS"):
        PX4.spec("BOGUS")
    with pytest.raises(ModeError, match="0x63"):
        ARDUPILOT.from_custom_mode(99)
    with pytest.raises(ModeError, match="inav"):
        modes.flavour("inav")


def test_offboard_behaviour_is_px4_offboard_and_ardupilot_guided():
    assert PX4.spec(PX4.offboard_mode).behaviour is Behaviour.OFFBOARD
    assert ARDUPILOT.spec(ARDUPILOT.offboard_mode).name == "GUIDED"
    assert modes.flavour("PX4") is PX4
    assert PX4.mav_autopilot == 12 and ARDUPILOT.mav_autopilot == 3
