import numpy as np
import pytest

from planner.errors import PlanningError
from planner.min_jerk import evaluate_quintic, min_jerk_reference, quintic_coefficients
from planner.types import IDTH, IPHI, ITH, IVX, IVY, IX, IY, IZ


def test_quintic_meets_both_boundary_states():
    c = quintic_coefficients([0.0, 1.0], [0.5, -1.0], [0.2, 0.0], [3.0, -2.0], [1.0, 0.3], [-0.4, 0.5], 2.0)
    p, v, a, _ = evaluate_quintic(c, np.array([0.0, 2.0]))
    assert np.allclose(p, [[0.0, 1.0], [3.0, -2.0]])
    assert np.allclose(v, [[0.5, -1.0], [1.0, 0.3]])
    assert np.allclose(a, [[0.2, 0.0], [-0.4, 0.5]])


def test_rest_to_rest_is_the_classic_10_15_6_profile():
    c = quintic_coefficients(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0)
    assert np.allclose(c[:, 0], [0, 0, 0, 10, -15, 6])


def test_reference_on_a_circle_follows_the_arc_when_both_ends_are_on_it():
    # Car on a 2 m circle at 1 m/s; quad on the car: the quintic between the two states
    # stays within a millimetre of the arc over a 2 s horizon.
    r, w, g = 2.0, 0.5, 9.81
    t = np.arange(21) * 0.1
    pos = np.stack([r * np.cos(w * t), r * np.sin(w * t)], 1)
    vel = np.stack([-r * w * np.sin(w * t), r * w * np.cos(w * t)], 1)
    acc = -w * w * pos
    x0 = np.zeros(10)
    x0[[IX, IY, IZ]] = [pos[0, 0], pos[0, 1], 2.0]
    x0[[IVX, IVY]] = vel[0]
    x0[ITH], x0[IPHI] = acc[0, 0] / g, -acc[0, 1] / g
    ref = min_jerk_reference(x0, np.r_[pos[-1], 2.0], np.r_[vel[-1], 0.0], np.r_[acc[-1], 0.0], 20, 0.1, g)
    assert np.max(np.hypot(ref[:, IX] - pos[:, 0], ref[:, IY] - pos[:, 1])) < 1e-3
    assert np.allclose(ref[:, ITH], acc[:, 0] / g, atol=1e-3)
    assert np.allclose(ref[:, IPHI], -acc[:, 1] / g, atol=1e-3)


def test_tilt_rate_reference_is_jerk_over_g():
    x0 = np.zeros(10)
    ref = min_jerk_reference(x0, np.array([1.0, 1.0, 0.0]), np.zeros(3), np.zeros(3), 10, 0.1, 9.81)
    c = quintic_coefficients(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0)
    _, _, _, j = evaluate_quintic(c, np.arange(11) * 0.1)
    assert np.allclose(ref[:, IDTH], j[:, 0] / 9.81)


def test_bad_input_is_rejected():
    with pytest.raises(PlanningError):
        min_jerk_reference(np.full(10, np.nan), np.zeros(3), np.zeros(3), np.zeros(3), 10, 0.1, 9.81)
    with pytest.raises(PlanningError):
        min_jerk_reference(np.zeros(10), np.zeros(3), np.zeros(3), np.zeros(3), 0, 0.1, 9.81)


def test_precomputed_basis_equals_the_direct_quintic():
    from planner.min_jerk import MinJerkBasis, quad_boundary_state, reference_from_samples

    rng = np.random.default_rng(4)
    x0 = rng.normal(size=10)
    end = rng.normal(size=(3, 3))
    basis = MinJerkBasis(20, 0.1)
    ref_fast = reference_from_samples(*basis.sample(quad_boundary_state(x0, 9.81), end), 9.81)
    ref = min_jerk_reference(x0, end[0], end[1], end[2], 20, 0.1, 9.81)
    assert np.allclose(ref_fast, ref, atol=1e-9)
