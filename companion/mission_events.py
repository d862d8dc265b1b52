"""Mission events from one telemetry snapshot: a pure function (`companion.loop.ChaseLoop.sync` applies them).

The link's view of the vehicle becomes the events `companion.mission.transition` understands:
link up / lost (no HEARTBEAT for `LINK_TIMEOUT_S`), the operator or a failsafe taking control,
a low battery, armed / disarmed, airborne / landed. No clock, no state of its own: ``now_s`` and
the mission state before the events are arguments.
"""

from __future__ import annotations

import math

from companion import mission as ms
from companion.mission import MissionState
from link.ports import LandedState, Telemetry

LINK_TIMEOUT_S = 3.0  # no autopilot HEARTBEAT for this long: the link is lost (MAVLink habit: 3 missed at 1 Hz)


def heard(tel: Telemetry, now_s: float) -> bool:
    """The autopilot's HEARTBEAT arrived within `LINK_TIMEOUT_S` of ``now_s``."""
    return tel.connected and math.isfinite(tel.t_heartbeat_s) and now_s - tel.t_heartbeat_s <= LINK_TIMEOUT_S


def takeover_event(tel: Telemetry) -> ms.Event:
    """The mission event for a takeover the link reported, named by its cause (``takeover_cause``)."""
    cause = tel.takeover_cause or "operator"
    return ms.OperatorTookOver() if cause == "operator" else ms.AutopilotFailsafe(cause)


def telemetry_events(tel: Telemetry, now_s: float, state: MissionState, battery_low_pct: float) -> list[ms.Event]:
    """The events ``tel`` says at ``now_s``, in the order they apply, for a mission in ``state``;
    `ms.BatteryLow` below ``battery_low_pct`` (``mission.battery_low_pct``).

    Nothing but `ms.LinkLost` (none in ``idle``) when the autopilot was not heard.
    """
    if not heard(tel, now_s):
        return [] if state is MissionState.IDLE else [ms.LinkLost()]
    events: list[ms.Event] = [ms.LinkUp()]
    # The link's flag stays up until we take control again; it only means something while we
    # command (else a flight after an earlier takeover would start in failsafe).
    if tel.operator_took_over and ms.streams_setpoints(state):
        events.append(takeover_event(tel))
    if tel.autopilot_failsafe:
        events.append(ms.AutopilotFailsafe("autopilot_failsafe"))
    if math.isfinite(tel.battery_remaining_pct) and tel.battery_remaining_pct < battery_low_pct:
        events.append(ms.BatteryLow())
    if tel.armed:
        events.append(ms.Armed())
        if tel.landed_state is LandedState.IN_AIR:
            events.append(ms.Airborne())
        elif tel.landed_state is LandedState.ON_GROUND:
            events.append(ms.Landed())
    else:
        events.append(ms.Disarmed())
    return events
