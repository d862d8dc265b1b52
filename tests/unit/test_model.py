import numpy as np
import pytest

from planner.config import AxisLoop, QuadModelConfig
from planner.errors import PlanningError
from planner.model import continuous_model, discrete_model, discretize
from planner.types import IDTH, IPHI, ITH, IVX, IVY, IVZ


def test_exact_zoh_matches_a_fine_ode_integration_to_1e_minus_9():
    from scipy.integrate import solve_ivp  # at use: not loaded by every xdist worker's collection
    cfg = QuadModelConfig(pitch=AxisLoop(a=50.0, b0=55.0, b1=12.0), roll=AxisLoop(a=40.0, b0=45.0, b1=9.0))
    a, b, g = continuous_model(cfg)
    ad, bd, gd = discretize(a, b, g, 0.1)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x0 = rng.normal(size=10)
        u = rng.normal(size=3)
        sol = solve_ivp(lambda t, x, u=u: a @ x + b @ u + g, (0.0, 0.1), x0, method="DOP853", rtol=1e-13, atol=1e-13)
        assert np.max(np.abs(sol.y[:, -1] - (ad @ x0 + bd @ u + gd))) < 1e-9


def test_positive_tilt_command_gives_positive_tilt_and_plus_x_acceleration_at_steady_state():
    m = discrete_model(QuadModelConfig(), 0.05)
    x = np.zeros(10)
    x[8] = 2.0
    u = np.array([0.1, 0.0, m.u_hover[2]])
    for _ in range(200):
        x = m.step(x, u)
    assert x[ITH] == pytest.approx(0.1, rel=1e-6)  # unit DC gain, a = b0
    assert x[IVX] > 0.0


def test_positive_phi_accelerates_minus_y_as_the_paper_writes():
    m = discrete_model(QuadModelConfig(), 0.05)
    x = np.zeros(10)
    for _ in range(40):
        x = m.step(x, np.array([0.0, 0.1, m.u_hover[2]]))
    assert x[IPHI] > 0.0 and x[IVY] < 0.0


def test_hover_thrust_keeps_altitude_and_zero_thrust_falls():
    m = discrete_model(QuadModelConfig(), 0.1)
    x = np.zeros(10)
    assert np.allclose(m.step(x, m.u_hover), x, atol=1e-12)
    assert m.step(x, np.zeros(3))[IVZ] == pytest.approx(-9.81 * 0.1)


def test_invalid_parameters_are_rejected():
    with pytest.raises(PlanningError):
        continuous_model(QuadModelConfig(mass_kg=0.0))
    with pytest.raises(PlanningError):
        continuous_model(QuadModelConfig(pitch=AxisLoop(a=-1.0)))
    a, b, g = continuous_model(QuadModelConfig())
    with pytest.raises(PlanningError):
        discretize(a, b, g, 0.0)


def test_tilt_rate_state_follows_the_attitude_loop():
    a, _, _ = continuous_model(QuadModelConfig())
    assert a[IDTH, ITH] == -64.0 and a[IDTH, IDTH] == -11.2
