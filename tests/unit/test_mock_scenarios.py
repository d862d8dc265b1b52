"""Named scenarios (determinism, fields, speeds) and the recorded-path CSV scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from link.frames import wrap_angle
from sitl_mock.car_path import load_car_path
from sitl_mock.scenarios import SCENARIO_NAMES, ScenarioError, make_scenario


def _trace(name, seed, duration_s=None, dt=0.05):
    sc = make_scenario(name, seed=seed)
    ts = np.arange(0.0, duration_s or sc.duration_s, dt)
    return sc, sc.car.sample(ts)


def test_every_named_scenario_builds_and_starts_its_car_at_the_origin():
    assert set(SCENARIO_NAMES) == {"circle", "random", "rc-driver", "figure8", "outdoor"}
    for name in SCENARIO_NAMES:
        sc = make_scenario(name)
        assert sc.name == name and sc.duration_s > 0.0
        assert np.allclose(sc.car.state(0.0).p_enu_m, 0.0)
        assert np.allclose(sc.start_p_enu_m, 0.0)


def test_unknown_scenario_lists_the_valid_names():
    with pytest.raises(ScenarioError, match="unknown scenario 'square'.*circle.*random.*rc-driver"):
        make_scenario("square")
    with pytest.raises(ValueError):
        make_scenario("random", seed=-1)


@pytest.mark.parametrize("name", ["random", "rc-driver", "outdoor"])
def test_random_scenarios_are_deterministic_per_seed_and_differ_across_seeds(name):
    _, a = _trace(name, 5, 30.0)
    _, b = _trace(name, 5, 30.0)
    _, c = _trace(name, 6, 30.0)
    assert np.array_equal(a["p_enu_m"], b["p_enu_m"])
    assert np.max(np.abs(a["p_enu_m"] - c["p_enu_m"])) > 0.5


def test_circle_is_radius_two_at_one_metre_per_second_with_mocap_measurements():
    sc, tr = _trace("circle", 0)
    centre = np.array([0.0, 2.0])
    assert np.allclose(np.linalg.norm(tr["p_enu_m"] - centre, axis=1), 2.0, atol=1e-9)
    assert np.allclose(np.linalg.norm(tr["v_enu_m_s"], axis=1), 1.0, atol=1e-9)
    m = sc.measurement
    assert (m.rate_hz, m.pos_noise_m, m.latency_s, m.loss) == (10.0, 0.005, 0.0, 0.0)
    assert sc.car_speed_max_m_s == 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_car_stays_in_its_eight_metre_field_within_its_speed_range(seed):
    sc, tr = _trace("random", seed, 300.0)
    assert np.max(np.abs(tr["p_enu_m"])) < 4.0
    speed = np.linalg.norm(tr["v_enu_m_s"], axis=1)
    assert speed.min() >= 0.5 - 1e-9 and speed.max() <= 1.5 + 1e-9
    assert speed.max() - speed.min() > 0.6  # the speed really varies
    assert np.ptp(tr["p_enu_m"][:, 0]) > 4.0 and np.ptp(tr["p_enu_m"][:, 1]) > 4.0  # it uses the field
    assert sc.car_speed_max_m_s == 1.5


def test_rc_driver_stops_bursts_to_two_metres_per_second_and_turns_sharply():
    sc, tr = _trace("rc-driver", 0, 120.0, dt=0.01)
    speed = np.linalg.norm(tr["v_enu_m_s"], axis=1)
    rates = np.array([sc.car.state(t).yaw_rate_rad_s for t in tr["t_s"][::5]])
    assert speed.max() <= 2.0 + 1e-9 and speed.max() > 1.95
    assert speed.min() < 0.01
    assert np.abs(rates).max() > 1.5
    assert np.max(np.abs(tr["p_enu_m"])) < 4.0
    m = sc.measurement
    assert (m.latency_s, m.jitter_s, m.loss, m.pos_noise_m) == (0.05, 0.01, 0.05, 0.005)
    assert sc.car_speed_max_m_s == 2.0


def test_figure8_peaks_at_one_metre_per_second_and_crosses_itself():
    sc, tr = _trace("figure8", 0)
    speed = np.linalg.norm(tr["v_enu_m_s"], axis=1)
    assert speed.max() == pytest.approx(1.0, abs=0.01)
    assert speed.min() > 0.4
    p = tr["p_enu_m"]
    assert p[:, 0].min() < -2.9 and p[:, 0].max() > 2.9
    # Back through the origin after half a period (26.7 s / 2).
    t_half = math.pi / (1.0 / (3.0 * math.sqrt(2.0)))
    assert np.linalg.norm(sc.car.state(t_half).p_enu_m) < 0.01


def test_outdoor_drives_five_to_ten_metres_per_second_with_turns_and_gps_noise():
    sc, tr = _trace("outdoor", 0, 300.0, dt=0.1)
    speed = np.linalg.norm(tr["v_enu_m_s"], axis=1)
    assert speed.min() >= 5.0 - 1e-9 and speed.max() <= 10.0 + 1e-9
    heading_change = np.abs(np.diff(np.unwrap(tr["heading_rad"]))).sum()
    assert heading_change > math.pi
    assert np.max(np.abs(tr["p_enu_m"])) < 150.0
    m = sc.measurement
    assert m.pos_noise_m == 0.5 and m.rate_hz == 5.0 and m.latency_s == 0.1
    assert sc.car_speed_max_m_s == 10.0


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_stated_top_speed_is_never_exceeded(name):
    sc, tr = _trace(name, 0, 60.0)
    assert np.linalg.norm(tr["v_enu_m_s"], axis=1).max() <= sc.car_speed_max_m_s + 1e-6


# ----------------------------------------------------------------------------- car path
def _write(tmp_path, text, name="path.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_circle_csv_replays_the_circle_within_a_centimetre(tmp_path):
    circle = make_scenario("circle")
    ts = np.arange(0.0, 30.0 + 1e-9, 0.1)
    lines = ["t,x,y"] + [f"{100.0 + t:.3f},{circle.car.state(t).p_enu_m[0]:.6f},{circle.car.state(t).p_enu_m[1]:.6f}"
                         for t in ts]
    f = _write(tmp_path, "\n".join(lines) + "\n")
    sc = make_scenario("circle", car_path=f)
    assert sc.duration_s == pytest.approx(30.0)
    assert sc.measurement == circle.measurement
    assert sc.car_speed_max_m_s == pytest.approx(1.0, abs=0.02)
    for t in np.arange(1.0, 29.0, 0.037):  # between samples, away from the spline's free ends
        got, want = sc.car.state(t), circle.car.state(t)
        assert np.linalg.norm(got.p_enu_m - want.p_enu_m) < 0.01
        assert np.linalg.norm(got.v_enu_m_s - want.v_enu_m_s) < 0.01
        assert np.linalg.norm(got.a_enu_m_s2 - want.a_enu_m_s2) < 0.02
        assert abs(wrap_angle(got.heading_rad - want.heading_rad)) < 0.01
        assert got.yaw_rate_rad_s == pytest.approx(0.5, abs=0.02)


def test_recorded_car_stands_still_after_the_last_sample_and_keeps_its_heading(tmp_path):
    f = _write(tmp_path, "t,x,y\n0,0,0\n1,1,0\n2,2,0\n3,2,1\n4,2,2\n")
    path = load_car_path(f)
    end = path.state(10.0)
    assert np.array_equal(end.p_enu_m, [2.0, 2.0])
    assert np.array_equal(end.v_enu_m_s, [0.0, 0.0])
    assert end.heading_rad == pytest.approx(path.state(3.999).heading_rad, abs=0.05)


def test_extra_columns_and_column_order_are_accepted(tmp_path):
    f = _write(tmp_path, "speed, y ,x,t\n9,0,0,0\n9,1,1,1\n9,2,2,2\n")
    path = load_car_path(f)
    assert np.allclose(path.state(1.0).p_enu_m, [1.0, 1.0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("time,x,y\n0,0,0\n1,1,1\n2,2,2\n", "lacks column.*t"),
        ("t,x,y\n0,0,0\n1,abc,1\n2,2,2\n", "line 3.*numbers"),
        ("t,x,y\n0,0,0\n1,1\n2,2,2\n", "line 3.*numbers"),
        ("t,x,y\n0,0,0\n1,1,1\n1,2,2\n", "line 4.*increase strictly"),
        ("t,x,y\n0,0,0\n2,1,1\n1,2,2\n", "increase strictly"),
        ("t,x,y\n0,0,0\n1,1,1\n", "at least 3"),
        ("t,x,y\n0,0,0\n1,nan,1\n2,2,2\n", "finite"),
        ("", "empty"),
    ],
)
def test_bad_car_path_files_are_clear_errors(tmp_path, text, match):
    with pytest.raises(ScenarioError, match=match):
        make_scenario("circle", car_path=_write(tmp_path, text))


def test_missing_car_path_file_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        make_scenario("random", car_path=tmp_path / "nope.csv")


# ----------------------------------------------------------------------------- truth recorder
def test_truth_recorder_keeps_quad_and_car_in_enu_with_their_horizontal_distance():
    from sitl_mock.params import QUAD_PRESETS
    from sitl_mock.truth import TruthRecorder
    from sitl_mock.vehicle import VehicleSim, VehicleSimError

    sc = make_scenario("circle")
    sim = VehicleSim(QUAD_PRESETS["px4"])
    sim.reset(0.0, [1.0, -3.0, -2.0], airborne=True)  # NED: 1 m North, 3 m West, 2 m up
    rec = TruthRecorder(sim, sc.car)
    for k in range(11):
        sim.advance(0.1 * k)
        rec.record(0.1 * k)
    out = rec.arrays()
    assert len(rec) == 11 and out.t_s.shape == (11,)
    assert np.allclose(out.quad_p_enu_m[0], [-3.0, 1.0, 2.0])
    assert np.allclose(out.car_p_enu_m[5], sc.car.state(0.5).p_enu_m)
    assert out.horizontal_error_m[0] == pytest.approx(math.hypot(3.0, 1.0))
    with pytest.raises(VehicleSimError, match="advance the vehicle first"):
        rec.record(2.0)
    assert len(rec) == 11
