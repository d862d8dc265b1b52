"""sitl_mock's scheduled faults and setpoint audit (issue 8): each fault does what it says, only in its window."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl_mock.codec import Outgoing
from sitl_mock.faults import GARBAGE_DATAGRAMS, Fault, FaultError, FaultInjector, LapCar, ShiftedCar
from sitl_mock.link_faults import FaultProfile, FaultyChannel
from sitl_mock.scenarios import make_scenario
from sitl_mock.setpoint_audit import AuditError, AuditLimits, SetpointAudit
from sitl_mock.transport import close_pipe, open_pipe_peer
from sitl_mock.world import MockWorld, WorldError


@pytest.mark.parametrize("kw, what", [
    (dict(kind="nope", start_s=0.0), "unknown fault kind"),
    (dict(kind="loss", start_s=0.0, value=1.5), "fraction"),
    (dict(kind="loss", start_s=-1.0), ">= 0"),
    (dict(kind="latency", start_s=0.0, duration_s=1.0), "positive"),
    (dict(kind="link_loss", start_s=0.0, direction="sideways"), "direction"),
    (dict(kind="mode_switch", start_s=0.0), "needs the mode"),
    (dict(kind="loss", start_s=math.nan), "finite"),
])
def test_a_bad_fault_is_refused_with_its_reason(kw, what):
    with pytest.raises(FaultError, match=what):
        Fault(**kw)


def test_a_link_loss_window_drops_everything_in_it_and_nothing_outside():
    inj = FaultInjector()
    inj.add(Fault("link_loss", 1.0, 0.5, direction="up"))
    up, down = FaultyChannel(FaultProfile(), 1), FaultyChannel(FaultProfile(), 2)
    got = []
    for k in range(300):
        t = k * 0.01
        inj.advance(t)
        prof = inj.link_profiles(t)
        up.set_extra(prof["up"])
        down.set_extra(prof["down"])
        up.submit(t, b"u%d" % k)
        down.submit(t, b"d")
        got += [(t, d) for d in up.deliver(t)]
        down.deliver(t)
    times = [t for t, _ in got]
    assert not [t for t in times if 1.0 <= t < 1.5 - 1e-9]
    assert len(times) == 300 - 50 and down.counters().delivered == 300


def test_a_fault_window_on_a_lossy_link_is_the_worse_of_both():
    ch = FaultyChannel(FaultProfile(latency_s=0.05, loss=0.1), 0)
    ch.set_extra(FaultProfile(loss=0.5, duplicate=0.2))
    assert ch.extra == FaultProfile(latency_s=0.05, loss=0.5, duplicate=0.2)
    ch.set_extra(None)
    assert ch.extra is None


def test_the_injector_reports_each_start_and_end_once_and_forgets_ended_faults():
    inj = FaultInjector()
    inj.add(Fault("battery", 0.5, value=0.1))
    inj.add(Fault("target_silent", 0.2, 1.0))
    started, ended = inj.advance(0.3)
    assert [f.kind for f in started] == ["target_silent"] and ended == []
    started, ended = inj.advance(0.6)
    assert [f.kind for f in started] == ["battery"] and [f.kind for f in ended] == ["battery"]
    assert inj.advance(0.7) == ([], [])
    _, ended = inj.advance(1.3)
    assert [f.kind for f in ended] == ["target_silent"]
    assert inj.pending == 0 and inj.active(1.3, ("target_silent",)) == []
    assert inj.counters().started == {"battery": 1, "target_silent": 1}


def test_garbage_comes_at_its_rate_and_telemetry_faults_touch_only_pose_messages():
    inj = FaultInjector()
    inj.add(Fault("garbage", 0.0, 1.0, value=100.0))
    inj.add(Fault("telemetry_nan", 0.0, 1.0))
    inj.add(Fault("telemetry_time_jump", 0.0, 1.0, value=10.0))
    inj.advance(0.0)
    n = sum(len(inj.garbage(k * 0.005)) for k in range(200))
    assert n == pytest.approx(100, abs=1) and set(GARBAGE_DATAGRAMS) >= set(inj.garbage(0.999) or GARBAGE_DATAGRAMS)
    msgs = [Outgoing("LOCAL_POSITION_NED", {"time_boot_ms": 500, "x": 1.0, "y": 2.0, "z": -3.0, "vx": 0.0,
                                            "vy": 0.0, "vz": 0.0}),
            Outgoing("HEARTBEAT", {"type": 2})]
    out = inj.alter_telemetry(0.5, msgs)
    assert out[1] is msgs[1]
    assert not math.isfinite(out[0].fields["x"]) and out[0].fields["time_boot_ms"] == 10_500
    assert inj.alter_telemetry(1.5, msgs) is msgs  # after the window: untouched


def test_a_shifted_car_jumps_only_in_its_window_and_a_lap_car_repeats():
    car = make_scenario("circle").car
    shifted = ShiftedCar(car)
    shifted.add_jump(2.0, 4.0, (20.0, 0.0))
    for t in (1.0, 3.0, 5.0):
        d = shifted.state(t).p_enu_m - car.state(t).p_enu_m
        assert np.allclose(d, (20.0, 0.0) if 2.0 <= t < 4.0 else (0.0, 0.0))
    lap = LapCar(car, 4.0 * math.pi)
    assert np.allclose(lap.state(1.0 + 4.0 * math.pi).p_enu_m, car.state(1.0).p_enu_m)
    assert np.allclose(car.state(4.0 * math.pi).p_enu_m, car.state(0.0).p_enu_m, atol=1e-6)  # a closed path


def _sp(x=0.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0, az=0.0, mask=0):
    return {"type_mask": mask, "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz, "afx": ax, "afy": ay,
            "afz": az, "yaw": 0.0, "yaw_rate": 0.0}


def test_the_audit_passes_a_clean_stream_and_names_each_bad_setpoint():
    a = SetpointAudit(AuditLimits(fence_radius_m=10.0, alt_min_m=0.5, alt_max_m=5.0, max_step_m=0.5))
    for k in range(50):
        a.observe(0.02 * k, _sp(x=0.01 * k))
    assert a.report().clean and a.report().gap_max_s == pytest.approx(0.02)
    a.observe(1.00, _sp(x=math.nan))
    a.observe(1.02, _sp(x=11.0))
    a.observe(1.04, _sp(x=11.0, z=-6.0))
    a.observe(1.06, _sp(x=1.0, vx=13.0, ax=6.5))
    a.observe(1.08, _sp(x=1.0, vz=4.0))
    a.observe(1.10, _sp(x=1.0, az=-7.5))
    v = a.report().violations
    assert v == {"not_finite": 1, "outside_fence": 2, "outside_altitude_band": 1, "step": 3, "speed_xy": 1,
                 "accel": 1, "speed_z": 1, "accel_z": 1}
    a2 = SetpointAudit()
    a2.observe(0.0, _sp(x=math.nan, mask=mav.POSITION_TARGET_TYPEMASK_X_IGNORE))  # ignored: not checked
    assert a2.report().clean


def test_the_audit_checks_the_first_setpoint_after_a_gap_against_the_vehicle_and_can_excuse_gaps():
    a = SetpointAudit(AuditLimits(max_lead_m=3.0))
    a.observe(0.0, _sp())
    a.observe(2.0, _sp(x=2.0), vehicle_p_ned_m=(0.0, 0.0, -2.0))  # a 2 m step after 2 s: fine, near the vehicle
    a.observe(4.0, _sp(x=9.0), vehicle_p_ned_m=(2.0, 0.0, -2.0))
    r = a.report()
    assert r.violations == {"lead": 1} and r.gap_max_s == pytest.approx(2.0)
    assert a.long_gaps(1.0) == [(0.0, 2.0), (2.0, 4.0)]
    assert a.report(excused=lambda s, e: s < 1.0).gap_max_s == pytest.approx(2.0)
    assert a.report(excused=lambda s, e: True).gap_max_s == 0.0
    with pytest.raises(AuditError):
        AuditLimits(alt_min_m=5.0, alt_max_m=1.0)


def _world(name, **kw):
    w = MockWorld(scenario=make_scenario("circle"), vehicle_endpoint=f"pipe:{name}", ready_after_s=0.2, **kw)
    return w, open_pipe_peer(name)


def test_a_rebooted_autopilot_is_silent_then_counts_time_from_zero_disarmed():
    w, peer = _world("faults-reboot", start_airborne=False)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    try:
        w.schedule(Fault("reboot", 2.0, 1.0))
        seen = []
        for k in range(1, 701):
            w.step_to(k * 0.005)
            for d in peer.receive():
                for m in parser.parse_buffer(d) or []:
                    if m.get_type() == "LOCAL_POSITION_NED":
                        seen.append((k * 0.005, m.time_boot_ms))
        during = [s for s in seen if 2.0 + 0.01 < s[0] < 3.0]
        after = [s for s in seen if s[0] > 3.0]
        assert during == [] and after and after[0][1] < 100  # from zero again
        assert max(b for _, b in seen if _ < 2.0) >= 1900
        assert not w.autopilot.armed and w.autopilot.mode.name == "AUTO.LOITER"
        with pytest.raises(WorldError, match="before now"):
            w.schedule(Fault("battery", 0.1, value=0.5))
    finally:
        w.close()
        close_pipe("faults-reboot")


def test_the_operator_and_the_battery_act_on_the_autopilot_at_their_time():
    w, _ = _world("faults-op", start_airborne=True)
    try:
        w.schedule(Fault("mode_switch", 0.5, mode="POSCTL"))
        w.schedule(Fault("battery", 0.7, value=0.1))
        w.step_to(0.6)
        assert w.autopilot.mode.name == "POSCTL" and w.autopilot.battery_remaining > 0.9
        w.step_to(0.8)
        assert w.autopilot.battery_remaining == pytest.approx(0.1, abs=0.01)
    finally:
        w.close()
        close_pipe("faults-op")
