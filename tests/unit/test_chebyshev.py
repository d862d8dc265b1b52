"""C_f and its Chebyshev centre (DESIGN.md §3): closed form vs LP, Lemma 1, the Proposition."""

import math

import numpy as np
import pytest

from planner.chebyshev import PredictedSet, chebyshev_centre, contains, polygon, predicted_set
from planner.errors import PlanningError

ALPHAS = [0.05, 0.3, 0.8, 1.2, math.pi / 2.0, 1.9, 2.4, 2.9, math.pi - 0.02]


def lp_chebyshev(vertices):
    """max r s.t. a_i^T c + r ||a_i|| <= b_i over the edges of a counter-clockwise polygon."""
    from scipy.optimize import linprog  # at use: not loaded by every xdist worker's collection
    nxt = np.roll(vertices, -1, axis=0)
    edge = nxt - vertices
    normal = np.column_stack([edge[:, 1], -edge[:, 0]])  # outward for counter-clockwise order
    keep = np.linalg.norm(normal, axis=1) > 1e-12
    normal, start = normal[keep], vertices[keep]
    a_ub = np.column_stack([normal, np.linalg.norm(normal, axis=1)])
    b_ub = np.einsum("ij,ij->i", normal, start)
    res = linprog([0.0, 0.0, -1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 2 + [(0, None)])
    assert res.status == 0
    return res.x[:2], res.x[2]


@pytest.mark.parametrize("alpha", ALPHAS)
def test_closed_form_centre_matches_the_lp_on_a_fine_polygon(alpha):
    rng = np.random.default_rng(int(alpha * 1000))
    apex = rng.uniform(-5.0, 5.0, 2)
    bisector = rng.uniform(-math.pi, math.pi)
    s = predicted_set(apex, bisector - alpha, bisector + alpha, 3.0)
    centre, radius = chebyshev_centre(s)
    lp_centre, lp_radius = lp_chebyshev(polygon(s, 720))
    assert radius == pytest.approx(lp_radius, rel=1e-3)
    axis = np.array([math.cos(bisector), math.sin(bisector)])
    across = np.array([-axis[1], axis[0]])
    assert abs(axis @ (centre - lp_centre)) <= 1e-3 * 3.0
    # For a > pi/2 the ball touches only the arc and the chord: sliding it sideways by e costs
    # only e^2/(2d) of room, so the polygon's ~1e-5 m shortfall lets the LP drift ~1e-3 m.
    assert abs(across @ (centre - lp_centre)) <= 1e-2 * 3.0


def test_closed_form_is_continuous_at_a_right_half_angle():
    below = chebyshev_centre(predicted_set([0, 0], -(math.pi / 2 - 1e-9), math.pi / 2 - 1e-9, 2.0))
    above = chebyshev_centre(predicted_set([0, 0], -(math.pi / 2 + 1e-9), math.pi / 2 + 1e-9, 2.0))
    assert below[1] == pytest.approx(1.0, abs=1e-8)
    assert above[1] == pytest.approx(1.0, abs=1e-8)
    np.testing.assert_allclose(below[0], [1.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(above[0], [1.0, 0.0], atol=1e-8)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_chebyshev_ball_lies_inside_the_set(alpha):
    s = predicted_set([1.0, -2.0], 0.7 - alpha, 0.7 + alpha, 2.5)
    centre, radius = chebyshev_centre(s)
    assert contains(s, centre)
    angles = np.linspace(-math.pi, math.pi, 361)
    ring = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    assert all(contains(s, q, tol=1e-9) for q in ring)
    # A slightly larger ball no longer fits: the radius is the largest.
    bigger = centre + (radius + 1e-3) * np.column_stack([np.cos(angles), np.sin(angles)])
    assert not all(contains(s, q, tol=1e-9) for q in bigger)


def test_lemma_1_cars_obeying_the_bounds_stay_in_b_f():
    """Lemma 1: speed <= V and any heading/slip history keep the car within V*N*dt for k <= N."""
    rng = np.random.default_rng(1)
    v_max, n, dt = 2.5, 20, 0.1
    theta_lo, theta_hi = -math.pi / 6, math.pi / 6
    cars = 1000
    # Speeds crowd the top speed and turn rates range from none to wild, so some cars run
    # nearly straight at V and test the rim of B_f, others weave.
    speed = v_max * rng.beta(8.0, 1.0, (cars, n))
    slip = rng.uniform(theta_lo, theta_hi, (cars, n))
    turn = rng.uniform(0.0, 1.5, (cars, 1)) * rng.uniform(-1.0, 1.0, (cars, n))
    heading = np.cumsum(turn, axis=1) + rng.uniform(-4.0, 4.0, (cars, 1))
    direction = heading + slip
    steps = dt * speed[..., None] * np.stack([np.cos(direction), np.sin(direction)], axis=-1)
    offsets = np.cumsum(steps, axis=1)  # p_k - p_0 for k = 1..N
    k = np.arange(1, n + 1)
    dist = np.linalg.norm(offsets, axis=-1)
    assert np.all(dist <= v_max * k * dt + 1e-12)
    worst = dist.max()
    assert worst <= v_max * n * dt
    # The bound is not vacuous: some car gets well out towards the rim.
    assert worst > 0.85 * v_max * n * dt


@pytest.mark.parametrize("alpha", [0.2, 1.0, 2.2])
def test_cars_at_constant_heading_within_the_learned_bounds_end_in_c_f(alpha):
    """Speed <= v_bar, slip in [delta_lo, delta_hi] and a constant heading: p_N is in C_f."""
    rng = np.random.default_rng(7)
    v_bar, n, dt, psi = 1.3, 20, 0.1, 2.5
    s = predicted_set([0.0, 0.0], psi - alpha, psi + alpha, v_bar * n * dt)
    for _ in range(300):
        speed = rng.uniform(0.0, v_bar, n)
        direction = psi + rng.uniform(-alpha, alpha, n)
        steps = speed[:, None] * np.column_stack([np.cos(direction), np.sin(direction)])
        end = dt * steps.sum(axis=0)
        assert contains(s, end, tol=1e-9)


def test_zero_half_angle_puts_a_zero_ball_at_the_end_of_the_ray():
    s = predicted_set([1.0, 1.0], 0.5, 0.5, 2.0)
    centre, radius = chebyshev_centre(s)
    assert s.half_angle_rad == 0.0
    assert radius == 0.0
    np.testing.assert_allclose(centre, [1.0 + 2.0 * math.cos(0.5), 1.0 + 2.0 * math.sin(0.5)])
    assert contains(s, centre)
    assert contains(s, [1.0 + math.cos(0.5), 1.0 + math.sin(0.5)])
    assert not contains(s, [1.0 - math.cos(0.5), 1.0 - math.sin(0.5)])  # behind the apex


def test_full_turn_is_the_whole_disk_centred_on_the_apex():
    s = predicted_set([3.0, -1.0], 0.0, 2.0 * math.pi, 2.0)
    centre, radius = chebyshev_centre(s)
    assert s.half_angle_rad == pytest.approx(math.pi)
    np.testing.assert_allclose(centre, [3.0, -1.0], atol=1e-12)
    assert radius == pytest.approx(2.0)


@pytest.mark.parametrize("lo", [-3.0, -1.0, 0.3, 2.9, 3.1])
def test_a_full_turn_from_any_start_is_the_whole_disk(lo):
    s = predicted_set([0.0, 0.0], lo, lo + 2.0 * math.pi, 1.0)
    assert s.half_angle_rad == pytest.approx(math.pi)
    assert contains(s, [-0.9 * math.cos(lo + math.pi), -0.9 * math.sin(lo + math.pi)])


def test_wrapped_directions_span_counter_clockwise_from_lo_to_hi():
    s = predicted_set([0.0, 0.0], 3.0, -3.0, 1.0)  # across +-pi: the short way, 2*pi - 6
    assert s.half_angle_rad == pytest.approx(math.pi - 3.0)
    assert abs(s.bisector_rad) == pytest.approx(math.pi)
    assert contains(s, [-0.5, 0.0])
    assert not contains(s, [0.5, 0.0])


def test_points_outside_are_rejected():
    narrow = predicted_set([0.0, 0.0], -0.3, 0.3, 1.0)
    assert not contains(narrow, [1.01, 0.0])  # beyond the arc
    assert not contains(narrow, [0.5, 0.5])  # outside the edge
    wide = predicted_set([0.0, 0.0], -2.5, 2.5, 1.0)
    chord = math.cos(2.5)
    assert contains(wide, [chord + 0.01, 0.0])
    assert not contains(wide, [chord - 0.01, 0.0])  # behind the chord


@pytest.mark.parametrize("alpha", [0.4, 2.0])
def test_polygon_has_n_vertices_all_on_the_set(alpha):
    s = predicted_set([0.5, 0.5], 1.0 - alpha, 1.0 + alpha, 2.0)
    vertices = polygon(s, 100)
    assert vertices.shape == (100, 2)
    assert all(contains(s, q, tol=1e-9) for q in vertices)


@pytest.mark.parametrize(
    "args",
    [
        ([0.0, math.nan], 0.0, 1.0, 1.0),
        ([0.0, 0.0, 0.0], 0.0, 1.0, 1.0),
        ([0.0, 0.0], math.inf, 1.0, 1.0),
        ([0.0, 0.0], 0.0, 1.0, -1.0),
    ],
)
def test_bad_predicted_set_input_is_rejected(args):
    with pytest.raises(PlanningError):
        predicted_set(*args)


@pytest.mark.parametrize(
    "args",
    [([0.0, 0.0], 1.0, 0.5, 1.0), ([0.0, 0.0], 0.0, 7.0, 1.0), ([0.0, 0.0], 0.0, 1.0, math.nan)],
)
def test_a_predicted_set_built_directly_is_validated_too(args):
    with pytest.raises(PlanningError):
        PredictedSet(np.array(args[0]), *args[1:])


def test_polygon_rejects_too_few_vertices():
    with pytest.raises(PlanningError):
        polygon(PredictedSet(np.zeros(2), 0.0, 1.0, 1.0), 2)
