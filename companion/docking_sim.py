"""One landing on the moving car, over MAVLink in lock-step, and its verdict (issue 12).

`fly_land_on_car` is `companion.mavlink_sim.run_mavlink` with a roof platform on the mock's car
(`sitl_mock.docking`): take off, chase at the follow height, ``chase land-on-car`` after
``request_after_s`` of chase (`companion.app.App.land_on_car`, what the control socket calls),
then run until the companion has disarmed on the roof (or ``timeout_s``). The verdict comes
from the mock's truth (its contact events), the counts from the companion (its docking session):

- ``success``: the first roof contact attached (no crash, no ground contact), the quad is still
  on the roof and disarmed at the end, and the contact was within the issue's bounds
  (`TOUCHDOWN_BOUNDS`: <= 0.15 m from the roof centre, <= 0.5 m/s down, <= 0.3 m/s across);
- ``aborts``: the companion's aborted descents by reason (`companion.docking.ABORT_REASONS`).

A flight that cannot start (the mock refuses to arm: `RunNotFlown`) is no landing; the
benchmark counts it apart.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from companion.config import ChaseConfig
from companion.errors import ChaseError
from companion.mavlink_sim import MavlinkSimOptions, MavlinkSimRun, run_mavlink
from sitl_mock.docking import RoofPlatform
from link.ports import LinkError
from sitl_mock.faults import Fault
from sitl_mock.scenarios import Scenario

# The targets at contact: distance from the roof centre, vertical and horizontal relative speed.
TOUCHDOWN_BOUNDS = {"offset_m": 0.15, "vz_m_s": 0.5, "vxy_rel_m_s": 0.3}


@dataclass(frozen=True)
class LandingResult:
    """One landing: the verdict, the contact's figures (nan without one), what the companion did."""

    success: bool
    outcome: str  # "landed", "out_of_bounds", a crash kind, "no_contact", "not_disarmed"
    offset_m: float
    vz_m_s: float
    vxy_rel_m_s: float
    request_to_touchdown_s: float
    attempts: int
    aborts: dict
    abort_log: tuple
    final_state: str
    wall_s: float
    run: MavlinkSimRun
    # The mock's autopilot went through a failsafe (PX4 offboard loss: with the link's loss, the
    # disarm's ACK can take longer than COM_OF_LOSS_T after the stream stopped at touchdown).
    autopilot_failsafe: bool = False


class RunNotFlown(Exception):
    """The flight never reached the chase (arming or take-off refused): no landing to judge."""


def landing_config(cfg: ChaseConfig, platform: RoofPlatform, follow_above_roof_m: float = 1.5) -> ChaseConfig:
    """``cfg`` with the companion's roof height the mock's, chasing ``follow_above_roof_m`` above it."""
    docking = dataclasses.replace(cfg.docking, roof_height_m=platform.height_m)
    planner = dataclasses.replace(cfg.planner, follow_height_m=platform.height_m + follow_above_roof_m)
    return dataclasses.replace(cfg, docking=docking, planner=planner)


# The default roof (frozen, so one shared instance is safe as a default argument).
_DEFAULT_PLATFORM = RoofPlatform()


def fly_land_on_car(cfg: ChaseConfig, scenario: Scenario, seed: int = 0, autopilot: str = "px4",
                    faults: str = "clean", platform: RoofPlatform = _DEFAULT_PLATFORM, request_after_s: float = 6.0,
                    timeout_s: float = 40.0, after_disarm_s: float = 2.0, silence_s: float = 0.0,
                    world: str = "stock") -> LandingResult:
    """Chase, land on the car after ``request_after_s`` of chase; verdict as in the module docstring.

    ``cfg`` is used as given (see `landing_config` for the roof height and follow height).
    ``silence_s`` > 0: the car falls silent that long (`sitl_mock.faults` ``target_silent``) 2 s
    into the first descent, to exercise the ``target_age`` abort and the retry.
    """
    seen: dict = {}

    def during(app, world) -> bool:
        t = app.clock.now() - app.chase_started_s
        if "asked_s" not in seen and t >= request_after_s:
            app.land_on_car()
            seen["asked_s"] = app.clock.now()
        seen["app"] = app
        state = app.mission.state.value
        seen["world"] = world
        if state == "docking" and "docking_s" not in seen:
            seen["docking_s"] = app.clock.now()
        if silence_s > 0.0 and "silenced" not in seen and app.clock.now() - seen.get("docking_s", math.inf) >= 2.0:
            world.schedule(Fault("target_silent", world.t_s, silence_s))
            seen["silenced"] = True
        if state == "connected" and "disarmed_s" not in seen:
            seen["disarmed_s"] = app.clock.now()
        if "disarmed_s" in seen:
            return app.clock.now() - seen["disarmed_s"] >= after_disarm_s  # still on the roof after?
        if math.isfinite(app.loop.docking.touchdown_s):
            return app.clock.now() - app.loop.docking.touchdown_s >= 10.0  # the disarm never came
        return t >= timeout_s or state in ("failsafe", "landing", "returning")

    try:
        run = run_mavlink(cfg, scenario, MavlinkSimOptions(duration_s=timeout_s + after_disarm_s + 5.0, seed=seed,
                                                       autopilot=autopilot, faults=faults,
                                                       platform=platform, world=world), during_chase=during)
    except (LinkError, ChaseError) as exc:
        if "app" in seen:
            raise
        raise RunNotFlown(f"{type(exc).__name__}: {exc}") from exc
    session = seen["app"].loop.docking
    first = next((e for e in run.docking_events if e.kind != "detach"), None)
    last_kind = run.docking_events[-1].kind if run.docking_events else ""
    nan = math.nan
    if first is None:
        outcome = "no_contact"
    elif first.crash:
        outcome = first.kind
    elif last_kind != "attach" or any(e.crash for e in run.docking_events):
        outcome = next((e.kind for e in run.docking_events if e.crash), "detached")
    elif "disarmed_s" not in seen:
        outcome = "not_disarmed"
    elif (first.offset_m > TOUCHDOWN_BOUNDS["offset_m"] or first.vz_m_s > TOUCHDOWN_BOUNDS["vz_m_s"]
          or first.vxy_rel_m_s > TOUCHDOWN_BOUNDS["vxy_rel_m_s"]):
        outcome = "out_of_bounds"
    else:
        outcome = "landed"
    asked = seen.get("asked_s", nan)
    return LandingResult(
        success=outcome == "landed",
        outcome=outcome,
        offset_m=first.offset_m if first is not None else nan,
        vz_m_s=first.vz_m_s if first is not None else nan,
        vxy_rel_m_s=first.vxy_rel_m_s if first is not None else nan,
        request_to_touchdown_s=(first.t_s - asked) if first is not None and not first.crash else nan,
        attempts=session.attempts,
        aborts=dict(session.aborts),
        abort_log=tuple(session.abort_log),
        final_state=run.final_state,
        wall_s=run.wall_s,
        run=run,
        autopilot_failsafe=bool(seen["world"].autopilot.failsafe),
    )
