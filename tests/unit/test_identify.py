"""`chase identify`: per-axis closed-loop fits recover known responses (companion/identify.py)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import load_config
from companion.errors import UsageError


# companion.identify loads scipy.signal and scipy.optimize (~0.9 s of CPU): imported by the tests
# that fit, not by every xdist worker that collects this module; the two modules that fit share
# one xdist group, so one worker pays for it.
pytestmark = pytest.mark.xdist_group("identify")


def config_yaml(*args, **kwargs):
    from companion.identify import config_yaml
    return config_yaml(*args, **kwargs)


def fit_axis(*args, **kwargs):
    from companion.identify import fit_axis
    return fit_axis(*args, **kwargs)


def identify_run(*args, **kwargs):
    from companion.identify import identify_run
    return identify_run(*args, **kwargs)


def simulate_first(*args, **kwargs):
    from companion.identify import simulate_first
    return simulate_first(*args, **kwargs)


def simulate_second(*args, **kwargs):
    from companion.identify import simulate_second
    return simulate_second(*args, **kwargs)



def _command(seed: int, n: int = 900, dt: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random acceleration command (m/s^2), like a chase's."""
    rng = np.random.default_rng(seed)
    t = dt * np.arange(n)
    raw = rng.normal(size=n)
    kernel = np.exp(-0.5 * (np.arange(-12, 13) / 4.0) ** 2)
    u = np.convolve(raw, kernel / kernel.sum(), mode="same") * 3.0
    return t, u


def test_first_order_with_delay_is_recovered_within_ten_percent_and_ten_ms():
    t, u = _command(1)
    y = simulate_first(t, u, 0.0, 0.07, 0.12) + np.random.default_rng(2).normal(0.0, 0.02, t.size)
    fit = fit_axis(t, u, y)
    assert abs(fit.delay1_s - 0.07) <= 0.01
    assert abs(fit.time_constant_s - 0.12) <= 0.012
    assert fit.order == 1  # a second order is not 10 % better on a first-order response


def test_second_order_with_delay_is_recovered():
    t, u = _command(3)
    y = simulate_second(t, u, 0.0, 0.05, 8.0, 0.6) + np.random.default_rng(4).normal(0.0, 0.02, t.size)
    fit = fit_axis(t, u, y)
    assert fit.order == 2
    assert abs(fit.delay_s - 0.05) <= 0.01
    assert abs(fit.wn_rad_s - 8.0) <= 0.8
    assert abs(fit.zeta - 0.6) <= 0.08


def test_a_lightly_damped_loop_is_fitted_below_nyquist_not_as_its_alias():
    # The stiff world's response (wn 15.8, zeta 0.45) on a 25 Hz log: unbounded, the fit found an
    # alias at wn 144 rad/s, zeta 0.05 (above Nyquist, 78.5 rad/s) with the same residual.
    t, u = _command(3, n=950)
    y = simulate_second(t, u, 0.0, 0.0, 15.8, 0.45) + np.random.default_rng(5).normal(0.0, 0.05, t.size)
    fit = fit_axis(t, u, y)
    assert fit.order == 2
    assert fit.wn_rad_s == pytest.approx(15.8, rel=0.05)
    assert fit.zeta == pytest.approx(0.45, abs=0.05)


def _write_cycles(path, t, ax, vx, ay, vy):
    cols = ["t", "mission", "sp_ax", "sp_ay", "sp_az", "quad_vx", "quad_vy", "quad_vz"]
    with open(path, "w") as fh:
        fh.write(",".join(cols) + "\n")
        for k in range(t.size):
            fh.write(f"{t[k]},chasing,{ax[k]},{ay[k]},0.0,{vx[k]},{vy[k]},0.0\n")


def test_a_run_folder_fits_to_planner_model_yaml_that_the_config_loader_accepts(tmp_path):
    t, ux = _command(5)
    _, uy = _command(6)
    dt = t[1] - t[0]
    ax = simulate_first(t, ux, 0.0, 0.06, 0.1)
    ay = simulate_first(t, uy, 0.0, 0.06, 0.1)
    def integrate(a):  # trapezoid: its central difference is centred on the sample
        return np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * dt)])

    _write_cycles(tmp_path / "cycles.csv", t, ux, integrate(ax), uy, integrate(ay))
    fits = identify_run(tmp_path)
    assert [f.axis for f in fits] == ["x", "y"]  # z never commanded: not fitted
    for f in fits:
        assert abs(f.delay1_s - 0.06) <= 0.01
    text = config_yaml(fits, str(tmp_path))
    (tmp_path / "id.yaml").write_text(text)
    cfg = load_config(str(tmp_path / "id.yaml"))
    wn, zeta = fits[0].loop
    assert cfg.planner.model.pitch.b0 == pytest.approx(wn * wn, rel=1e-3)
    assert cfg.planner.model.pitch.b1 == pytest.approx(2.0 * zeta * wn, rel=1e-2)
    if fits[0].order == 1:  # the mean lag, delay included: 0.06 + 0.1 s
        assert 2.0 / wn == pytest.approx(0.16, abs=0.015)


def test_a_log_without_chasing_rows_is_a_usage_error(tmp_path):
    (tmp_path / "cycles.csv").write_text("t,mission,sp_ax,sp_ay,sp_az,quad_vx,quad_vy,quad_vz\n0,idle,,,,,,\n")
    with pytest.raises(UsageError, match="no chasing rows"):
        identify_run(tmp_path)
