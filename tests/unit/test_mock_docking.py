"""sitl_mock's roof platform and contact model (sitl_mock/docking.py; issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.car import CarTruth
from sitl_mock.docking import PlatformError, RoofContact, RoofPlatform, car_frame, classify_contact, ground_crash
from sitl_mock.params import QUAD_PRESETS
from sitl_mock.vehicle import LocalSetpoint, VehicleSim

ROOF = RoofPlatform(height_m=1.5, length_m=1.2, width_m=1.0, quad_half_span_m=0.2)


class StraightCar:
    """A car driving East at ``speed`` m/s from the origin (ENU)."""

    def __init__(self, speed: float) -> None:
        self.speed = speed

    def state(self, t_s: float) -> CarTruth:
        return CarTruth(t_s, np.array([self.speed * t_s, 0.0]), np.array([self.speed, 0.0]), np.zeros(2), 0.0, 0.0)


def test_a_slow_contact_inside_the_footprint_attaches():
    e = classify_contact(ROOF, 1.0, 0.1, -0.1, 0.3, 0.1)
    assert e.kind == "attach" and not e.crash
    assert e.offset_m == pytest.approx(math.hypot(0.1, 0.1))


@pytest.mark.parametrize("along, across", [(0.45, 0.0), (0.0, 0.35), (-0.7, 0.0), (0.0, -0.65)])
def test_a_foot_over_the_roof_edge_is_a_crash(along, across):
    assert classify_contact(ROOF, 1.0, along, across, 0.2, 0.0).kind == "crash_edge"


def test_beside_the_car_is_no_roof_contact():
    assert classify_contact(ROOF, 1.0, 0.0, 0.9, 0.2, 0.0) is None


def test_too_fast_down_or_across_is_a_crash_named_by_its_axis():
    assert classify_contact(ROOF, 1.0, 0.0, 0.0, 1.2, 0.0).kind == "crash_vertical"
    assert classify_contact(ROOF, 1.0, 0.0, 0.0, 0.3, 0.9).kind == "crash_horizontal"


def test_a_gentle_ground_touchdown_is_a_landing_a_hard_one_a_crash():
    assert ground_crash(ROOF, 1.0, 0.7, 0.0) is None
    assert ground_crash(ROOF, 1.0, 3.0, 0.0).kind == "crash_ground"


def test_car_frame_follows_the_heading():
    along, across = car_frame(0.0, 1.0, math.pi / 2)  # 1 m North of a car heading North
    assert along == pytest.approx(1.0) and across == pytest.approx(0.0, abs=1e-12)


def test_a_platform_the_quad_cannot_stand_on_is_refused():
    with pytest.raises(PlatformError, match="does not fit"):
        RoofPlatform(length_m=0.3, width_m=0.3, quad_half_span_m=0.2)
    with pytest.raises(PlatformError, match="height_m"):
        RoofPlatform(height_m=0.0)


def _descend_onto(car, start_enu, vz_down: float, until_s: float, disarm_at_s: float | None = None,
                  estimate: str = "truth"):
    """A quad above the car descending at ``vz_down`` (velocity setpoint, xy following the car)."""
    params = QUAD_PRESETS["px4"]
    v = VehicleSim(params, seed=0, estimate=estimate)
    contact = RoofContact(ROOF, car, params.mass_kg)
    v.contact = contact
    e, n, u = start_enu
    v.reset(0.0, [n, e, -u], airborne=True)
    t, dt = 0.0, 0.01
    while t < until_s - 1e-9:
        c = car.state(t)
        z_sp = -u + vz_down * t
        v.set_setpoint(LocalSetpoint(position_ned_m=[c.p_enu_m[1] + n, c.p_enu_m[0] + e, z_sp],
                                     velocity_ned_m_s=[c.v_enu_m_s[1], c.v_enu_m_s[0], vz_down]))
        if disarm_at_s is not None and t >= disarm_at_s:
            v.disarm()
        t += dt
        v.advance(t)
    return v, contact


def test_a_quad_that_lands_on_the_roof_moves_with_the_car_and_stays_when_disarmed():
    car = StraightCar(1.0)
    v, contact = _descend_onto(car, (0.0, 0.0, 2.5), 0.4, 8.0, disarm_at_s=5.0)
    first = contact.touchdown
    assert first is not None and first.kind == "attach", contact.events
    assert first.vz_m_s < 0.6 and first.offset_m < 0.15
    assert contact.attached and not contact.crashed
    tr = v.truth()
    assert tr.on_ground  # the land detector sees the roof as ground
    assert -tr.p_ned_m[2] == pytest.approx(ROOF.height_m)
    car_now = car.state(tr.t_s)
    assert tr.p_ned_m[1] == pytest.approx(car_now.p_enu_m[0] + first.along_m, abs=1e-9)
    assert tr.v_ned_m_s[1] == pytest.approx(1.0)


@pytest.mark.parametrize("estimate", ["mocap", "rtk"])
def test_the_autopilots_estimate_of_a_quad_on_the_roof_is_the_roof_not_the_ground(estimate):
    # Issue 12: the estimate was updated between the physics step (which rests a landed body on the
    # ground plane) and the contact model (which puts it back on the roof): the stock world's PX4
    # reported ground level under a quad sitting on the roof, and the companion never disarmed.
    car = StraightCar(2.0)
    v, contact = _descend_onto(car, (0.0, 0.0, 2.5), 0.4, 5.0, estimate=estimate)
    assert contact.attached
    heights = []
    t = 5.0
    for _ in range(200):  # 2 s on the roof: every reported height is the roof's, within the estimate's noise
        t += 0.01
        v.advance(t)
        heights.append(-float(v.reported().p_ned_m[2]))
    assert min(heights) > ROOF.height_m - 0.2 and max(heights) < ROOF.height_m + 0.2


def test_a_quad_that_comes_down_beside_the_roof_edge_crashes_and_its_motors_stop():
    _, contact = _descend_onto(StraightCar(1.0), (0.0, 0.45, 2.5), 0.4, 6.0)
    assert contact.touchdown.kind == "crash_edge"
    assert contact.crashed and not contact.attached


def test_a_fall_to_the_ground_is_a_crash_and_the_world_hook_hears_it():
    car = StraightCar(1.0)
    heard = []
    params = QUAD_PRESETS["px4"]
    v = VehicleSim(params, seed=0)
    v.contact = RoofContact(ROOF, car, params.mass_kg, on_crash=heard.append)
    v.reset(0.0, [20.0, 0.0, -5.0], airborne=True)  # far from the car
    v.disarm()
    v.advance(3.0)
    assert [e.kind for e in heard] == ["crash_ground"] and heard[0].vz_m_s > 5.0


def test_thrust_that_lifts_the_weight_detaches_the_quad_from_the_roof():
    car = StraightCar(1.0)
    v, contact = _descend_onto(car, (0.0, 0.0, 2.5), 0.4, 6.0)
    assert contact.attached
    c = car.state(v.t_s)
    v.set_setpoint(LocalSetpoint(position_ned_m=[0.0, c.p_enu_m[0], -3.0]))  # climb
    v.advance(v.t_s + 2.0)
    assert not contact.attached and [e.kind for e in contact.events] == ["attach", "detach"]
    assert -v.truth().p_ned_m[2] > ROOF.height_m + 0.3


class _Body:
    """The few fields of sitl_mock.quadrotor.QuadrotorBody that RoofContact reads and writes (NED)."""

    def __init__(self, n: float, e: float, height: float, vn: float, ve: float, vd: float) -> None:
        self.px, self.py, self.pz = n, e, -height
        self.vx, self.vy, self.vz = vn, ve, vd
        self.on_ground = False

    def yaw_rad(self) -> float:
        return 0.0

    def thrust_n(self) -> float:
        return 0.0


@pytest.mark.parametrize("heading", [0.0, 0.7])
def test_the_touchdown_figure_is_measured_from_the_true_roof_centre_at_the_contact_time(heading):
    # Issue 12's "touchdown within 0.15 m of the roof centre" is the mock's contact event: the body
    # where it crossed the roof's plane minus the TRUE car at that same instant, in the car's frame.
    # A car at 3 m/s moves 3 cm per 10 ms step: a car state one step old would show here.
    speed, dt = 3.0, 0.01
    c, s = math.cos(heading), math.sin(heading)

    class Car:
        def state(self, t_s: float) -> CarTruth:
            return CarTruth(t_s, np.array([speed * c * t_s, speed * s * t_s]), np.array([speed * c, speed * s]),
                            np.zeros(2), heading, 0.0)

    along, across = 0.05, -0.03  # where the quad comes down, from the roof centre
    contact = RoofContact(ROOF, Car(), 1.0)

    def body_at(t_s: float, height: float) -> _Body:
        car = Car().state(t_s)
        e = car.p_enu_m[0] + c * along - s * across
        n = car.p_enu_m[1] + s * along + c * across
        return _Body(n, e, height, speed * s + 0.02, speed * c, 0.3)  # 0.02 m/s North relative to the car

    contact.step(1.0, body_at(1.0, ROOF.height_m + 0.002))
    contact.step(1.0 + dt, body_at(1.0 + dt, ROOF.height_m - 0.001))
    first = contact.touchdown
    assert first is not None and first.kind == "attach"
    assert first.along_m == pytest.approx(along, abs=1e-9) and first.across_m == pytest.approx(across, abs=1e-9)
    assert first.offset_m == pytest.approx(math.hypot(along, across), abs=1e-9)
    assert first.vz_m_s == pytest.approx(0.3) and first.vxy_rel_m_s == pytest.approx(0.02, abs=1e-9)
