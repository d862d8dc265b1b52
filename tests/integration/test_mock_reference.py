"""sitl_mock's ArduPilot flavour (stock tuning) against ArduCopter SITL's recorded GUIDED responses.

Every case of tests/data/arducopter_sitl is replayed into the mock exactly as recorded (the same
SET_POSITION_TARGET_LOCAL_NED messages at the same 20 ms ticks, 10 Hz and gaps included; see
tests/mock_reference.py) and the figures defined in docs/sitl_mock.md ("Reference tests") are
compared with the reference's: within 20 %, with no absolute floor, except the entries of
KNOWN_GAPS, which docs/sitl_mock.md lists with both figures and which are held to their looser
bound so that they cannot get worse unnoticed.
"""

from __future__ import annotations

import math

import pytest

import mock_reference as mr

REL = 0.20
# Figures the mock does not yet reproduce within 20 % (measured; docs/sitl_mock.md, "Reference
# tests", says why): metric -> allowed |mock - reference| instead, the measured gap plus ~0.01 m.
# 07 / 08: ArduCopter comes back from its catch-up overshoot about twice as fast as the mock (the
# same faster return as after the position steps), so at 7-10 s the mock is still 5 cm further
# ahead of the 3 m/s point (-0.170 m against -0.116 m) and 5 cm less behind on the circle
# (0.017 m against 0.068 m). 08 over the last 10 s (lag_late_m, the README's own circle figure):
# 0.036 m against 0.054 m; the 7-10 s window is a quarter lap, where the flight's fixed North/East
# EKF error projected on the turning track swings the mock's lag by +-0.03 m.
KNOWN_GAPS = {
    ("07_posvelacc_moving_3mps", "lag_m"): 0.065,
    ("08_posvelacc_circle_r2_1mps", "lag_m"): 0.062,
    ("08_posvelacc_circle_r2_1mps", "lag_late_m"): 0.028,
}


# The figures fixture replays all 16 cases (the module's cost): one xdist worker runs the module.
pytestmark = pytest.mark.xdist_group("mock_reference")


@pytest.fixture(scope="module")
def figures():
    out = {}
    for case in mr.CASES:
        truth = mr.metrics(case, mr.reference_response(case))
        ekf = mr.metrics(case, mr.reference_response(case, frame="ekf"))
        mock = mr.metrics(case, mr.replay(case))
        out[case] = (truth, ekf, mock)
    return out


def test_every_recorded_case_is_in_the_reference_set():
    assert len(mr.CASES) == 16


@pytest.mark.parametrize("case", mr.CASES)
def test_the_mock_responds_to_the_recorded_setpoints_as_arducopter_did(figures, case):
    truth, ekf, mock = figures[case]
    compared = 0
    for name in ("rise_s", "overshoot", "settle_s", "lag_m", "peak_speed_m_s", "lag_late_m"):
        # Truth against truth: the mock's loops fly on ArduCopter SITL's EKF lag (GuidedParams.ekf_lag_s)
        # as the reference's flew on its EKF, so the truths are what compare.
        want = getattr(truth, name)
        got = getattr(mock, name)
        if math.isnan(want):
            continue
        compared += 1
        assert not math.isnan(got), f"{case} {name}: the mock never settles (reference {want:.3f})"
        tol = KNOWN_GAPS.get((case, name), REL * abs(want))
        assert abs(got - want) <= tol, f"{case} {name}: mock {got:.3f}, reference {want:.3f} (tolerance {tol:.3f})"
    assert compared >= 2


def test_a_gap_longer_than_guid_timeout_brakes_and_a_shorter_one_does_not(figures):
    # 15: 1 s gap, the target keeps moving (lag as without a gap, case 06); 16: 4 s gap, braked,
    # behind on resume. Both on the truth, as the reference's.
    truth06, _, mock06 = figures["06_posvelacc_moving_1mps"]
    truth15, _, mock15 = figures["15_gap_1s_posvelacc_1mps"]
    truth16, _, mock16 = figures["16_gap_4s_posvelacc_1mps"]
    assert abs(mock15.lag_m - mock06.lag_m) < 0.02 and abs(truth15.lag_m - truth06.lag_m) < 0.02
    assert mock16.lag_m > 0.2 and truth16.lag_m > 0.2
