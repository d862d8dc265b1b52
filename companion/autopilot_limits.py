"""The planner's autopilot limits read from the autopilot's own parameters (issue 9).

``planner.autopilot`` (speed, acceleration, jerk, tilt) says what the autopilot's position
controller lets a setpoint do; a plan above it is flown with a lag that grows with the plan.
After connecting, the companion reads the parameters that set those limits, converts them to
SI here (the one place units are converted) and plans with ``min(config, autopilot)`` for each:
never above the autopilot, and never above what the operator configured.

Per flavour (docs/sitl.md lists them with their stock values):

- ArduPilot (GUIDED's shaper flies every setpoint within these): WPNAV_SPEED [cm/s],
  WPNAV_ACCEL [cm/s^2], PSC_JERK_XY [m/s^3], ANGLE_MAX [cdeg] (ATC_ANGLE_MAX [deg] where a
  newer ArduCopter renamed it).
- PX4: MPC_XY_VEL_MAX [m/s], MPC_TILTMAX_AIR [deg] (what mc_pos_control's PositionControl
  holds an offboard setpoint to); MPC_ACC_HOR [m/s^2] and MPC_JERK_AUTO (else MPC_JERK_MAX)
  [m/s^3] are read, checked and reported but not applied: they shape only the Auto/Manual
  trajectory generator, not offboard setpoints (applying them anyway cost the random car's p95
  0.079 -> 0.135 m in the mock for no protection; docs/sitl.md).

Every one of them bounds the horizontal VECTOR (speed, acceleration, jerk, total lean); with
``planner.mpc.limits.disk_polygon_sides`` the planner holds a plan to each as a magnitude (the
inscribed polygons of ``planner.tracking_qp.disk_rows``), by default per axis (corners up to sqrt 2 x).

A parameter that does not answer keeps the configured value (said once, at the read); a value
that is not finite, not positive or outside the parameter's plausible range is refused with
a log line and never used. Pure apart from logging: the values come in, the limits go out.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Mapping

from link.ports import Flavour, LinkError
from planner.config import AutopilotLimitsConfig

_log = logging.getLogger("companion")

# A parameter this close to the config (relative) is the config's value: 45 deg is 0.785398 rad,
# the config says 0.7854; no planner is rebuilt for a rounding.
SAME_REL = 1e-4
PARAM_READ_TIMEOUT_S = 3.0  # the whole read, all names together (each re-sent every 0.5 s)


@dataclass(frozen=True)
class LimitParam:
    """One limit's parameter(s): the names tried in order, the factor to SI and the plausible SI range."""

    limit: str  # field of AutopilotLimitsConfig
    names: tuple[str, ...]
    to_si: tuple[float, ...]  # one factor per name
    lo_si: float
    hi_si: float
    # False: read, checked and reported, not applied, because the autopilot's setpoint tracking
    # does not obey it (PX4 offboard: MPC_ACC_HOR and MPC_JERK_* shape only Auto/Manual setpoints).
    applies: bool = True


_DEG = math.radians(1.0)
# Ranges: the upstream parameters' documented ranges, widened a little (beyond them a value is garbage).
LIMIT_PARAMS: dict[Flavour, tuple[LimitParam, ...]] = {
    Flavour.ARDUPILOT: (
        LimitParam("speed_max_m_s", ("WPNAV_SPEED",), (0.01,), 0.05, 50.0),
        LimitParam("accel_max_m_s2", ("WPNAV_ACCEL",), (0.01,), 0.05, 20.0),
        LimitParam("jerk_max_m_s3", ("PSC_JERK_XY",), (1.0,), 0.1, 200.0),
        LimitParam("tilt_max_rad", ("ANGLE_MAX", "ATC_ANGLE_MAX"), (0.01 * _DEG, _DEG), 5.0 * _DEG, 85.0 * _DEG),
    ),
    Flavour.PX4: (
        LimitParam("speed_max_m_s", ("MPC_XY_VEL_MAX",), (1.0,), 0.05, 50.0),
        LimitParam("accel_max_m_s2", ("MPC_ACC_HOR",), (1.0,), 0.05, 20.0, applies=False),
        LimitParam("jerk_max_m_s3", ("MPC_JERK_AUTO", "MPC_JERK_MAX"), (1.0, 1.0), 0.1, 500.0, applies=False),
        LimitParam("tilt_max_rad", ("MPC_TILTMAX_AIR",), (_DEG,), 5.0 * _DEG, 89.0 * _DEG),
    ),
}


def param_names(flavour: Flavour | None) -> tuple[str, ...]:
    """Every parameter name to read for ``flavour`` (empty when unknown)."""
    if flavour is None:
        return ()
    return tuple(n for lp in LIMIT_PARAMS.get(flavour, ()) for n in lp.names)


@dataclass(frozen=True)
class LimitInForce:
    """One limit: the configured value, the autopilot's (SI, NaN when none), the one in force,
    where it came from (``config`` or ``autopilot``), the parameter read (raw value, as sent) and a note."""

    limit: str
    config: float
    autopilot: float
    in_force: float
    source: str
    param: str = ""
    raw: float = math.nan
    note: str = ""


@dataclass(frozen=True)
class AutopilotLimits:
    """The limits in force (``limits``, ready for ``planner.autopilot``) and how each was chosen."""

    flavour: str
    limits: AutopilotLimitsConfig
    detail: tuple[LimitInForce, ...]

    def as_dict(self) -> dict:
        """For ``chase status`` and summary.json: limit -> in_force, config, autopilot, source, param, note."""
        return {"flavour": self.flavour, **{d.limit: {"in_force": d.in_force, "config": d.config,
                                                      "autopilot": d.autopilot if math.isfinite(d.autopilot) else None,
                                                      "source": d.source, "param": d.param or None,
                                                      "raw": d.raw if math.isfinite(d.raw) else None,
                                                      "note": d.note or None} for d in self.detail}}


_SHORT = {"speed_max_m_s": ("speed", "m/s", 1.0), "accel_max_m_s2": ("accel", "m/s^2", 1.0),
          "jerk_max_m_s3": ("jerk", "m/s^3", 1.0), "tilt_max_rad": ("tilt", "deg", 180.0 / math.pi)}


def format_limits(d: Mapping) -> str:
    """One line of `AutopilotLimits.as_dict` for ``chase status``: each limit in force and its source."""
    parts = []
    for key, (label, unit, k) in _SHORT.items():
        item = d.get(key)
        if not isinstance(item, Mapping) or not isinstance(item.get("in_force"), (int, float)):
            continue
        src = item.get("param") if item.get("source") == "autopilot" else "config"
        parts.append(f"{label} {float(item['in_force']) * k:.3g} {unit} ({src})")
    return ", ".join(parts) if parts else "-"


def config_only(config: AutopilotLimitsConfig, flavour: str, note: str) -> AutopilotLimits:
    """The configured limits, unchanged, each with ``note`` (no parameters were read)."""
    detail = tuple(LimitInForce(f.name, getattr(config, f.name), math.nan, getattr(config, f.name), "config", note=note)
                   for f in dataclasses.fields(config))
    return AutopilotLimits(flavour, config, detail)


def resolve_limits(config: AutopilotLimitsConfig, flavour: Flavour | None, values: Mapping[str, float],
                   refused: Mapping[str, str] | None = None) -> AutopilotLimits:
    """``min(config, autopilot)`` per limit from the parameters read (``values``: name -> raw value).

    ``refused`` names parameters the link could not decode (name -> why). Logs one line per
    limit that keeps the configured value because its parameter is missing or unusable.
    """
    refused = dict(refused or {})
    if flavour not in LIMIT_PARAMS:
        return config_only(config, str(getattr(flavour, "value", flavour)), "unknown autopilot: no parameters read")
    detail = []
    out = {}
    for lp in LIMIT_PARAMS[flavour]:
        cfg_value = float(getattr(config, lp.limit))
        chosen = None
        notes = []
        for name, factor in zip(lp.names, lp.to_si):
            if name in refused:
                notes.append(f"{name} refused: {refused[name]}")
                continue
            if name not in values:
                continue
            raw = float(values[name])
            si = raw * factor
            if not (math.isfinite(si) and lp.lo_si <= si <= lp.hi_si):
                notes.append(f"{name} = {raw!r} refused (outside {lp.lo_si / factor:g}..{lp.hi_si / factor:g})")
                _log.warning("autopilot parameter %s = %r is not a usable %s (expected %g..%g): ignored, "
                             "planner.autopilot.%s stays %g", name, raw, lp.limit, lp.lo_si / factor,
                             lp.hi_si / factor, lp.limit, cfg_value)
                continue
            chosen = (name, raw, si)
            break
        if chosen is None:
            if not notes:
                notes.append(f"{' / '.join(lp.names)} not answered")
                _log.info("autopilot parameter %s not answered: planner.autopilot.%s stays %g",
                          " / ".join(lp.names), lp.limit, cfg_value)
            detail.append(LimitInForce(lp.limit, cfg_value, math.nan, cfg_value, "config", note="; ".join(notes)))
            out[lp.limit] = cfg_value
            continue
        name, raw, si = chosen
        if not lp.applies:
            notes.append(f"{name} not applied: {flavour.value} offboard does not shape setpoints with it")
            in_force, source = cfg_value, "config"
        elif si < cfg_value * (1.0 - SAME_REL):
            in_force, source = si, "autopilot"
        else:
            in_force, source = cfg_value, "config"
            notes.append("config is at or below the autopilot's")
        note = "; ".join(notes)
        detail.append(LimitInForce(lp.limit, cfg_value, si, in_force, source, name, raw, note))
        out[lp.limit] = in_force
    limits = dataclasses.replace(config, **out)
    result = AutopilotLimits(flavour.value, limits, tuple(detail))
    _log.info("autopilot limits in force (%s): %s", flavour.value, ", ".join(
        f"{d.limit} {d.in_force:.4g}" + (f" ({d.param} {d.raw:g})" if d.source == "autopilot" else " (config)")
        for d in detail))
    return result


def read_autopilot_limits(autopilot, config: AutopilotLimitsConfig, flavour: Flavour | None,
                          timeout_s: float = PARAM_READ_TIMEOUT_S) -> AutopilotLimits:
    """Read the limit parameters through ``autopilot.read_params`` (`link.params`) and resolve them.

    An adapter without parameter access, or a link error during the read, keeps the config (logged).
    """
    names = param_names(flavour)
    read = getattr(autopilot, "read_params", None)
    flavour_name = str(getattr(flavour, "value", flavour))
    if not names or read is None:
        _log.info("autopilot parameters not read (%s): planner.autopilot from the config",
                  "no parameter access" if read is None else "unknown autopilot")
        return config_only(config, flavour_name, "parameters not read")
    try:
        result = read(names, timeout_s)
    except (LinkError, ValueError) as exc:  # a failed read keeps the config, said once
        _log.warning("reading the autopilot's parameters failed (%s): planner.autopilot from the config", exc)
        return config_only(config, flavour_name, f"read failed: {exc}")
    return resolve_limits(config, flavour, result.values, result.refused)
