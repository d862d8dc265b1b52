"""The one configuration file: YAML loaded into frozen dataclasses (DESIGN.md §5 "Config").

`yaml` is imported here and nowhere else (STYLE.md house rule 2). Defaults live in the
dataclasses themselves (each package owns its section: `planner.config.PlannerConfig`,
`companion.mission.MissionConfig`, ...); this module only walks them:

- ``from_dict(cls, data)`` builds a dataclass from plain data, field by field, recursively, and
  fails on the first unknown key or wrong type with the key's path
  (``planner.mpc.horizon: expected int, got 'twenty'``);
- after construction every section is checked one way (`check_section`, issue 10): the
  interval its ``RANGES`` gives each number, its ``Literal`` choice fields, then its optional
  ``validate()`` for relations between fields, so range and choice errors name the key path
  too; code that builds or changes a config itself calls `check` (the CLI's ``--connect``);
- ``load_config(path, overrides)`` reads the file, applies ``--set a.b.c=VALUE`` overrides
  *before* validation, and returns a `ChaseConfig`;
- ``to_dict`` / ``dump_yaml`` write the config back (the run folder's ``config.yaml`` and
  ``chase config --print-defaults``) in a form ``load_config`` reads back unchanged.

Every error is a `companion.errors.ConfigError` (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import enum
import functools
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Iterator, Literal, Union

import yaml

from companion.docking import DockingConfig
from companion.errors import ConfigError
from companion.camera import CameraConfig
from companion.mission import MissionConfig
from estimation.config import EstimationConfig
from link.config import LinkConfig
from companion.setpoint_gate import SafetyConfig
from planner.config import PlannerConfig

SigtermAction = Literal["land", "hold", "handback"]
SIGTERM_ACTIONS: tuple[str, ...] = typing.get_args(SigtermAction)


@dataclass(frozen=True)
class LogConfig:
    """Where and what each run records (DESIGN.md §5 "Logs")."""

    runs_dir: str = "runs"  # every run writes <runs_dir>/<UTC timestamp>/
    tlog: bool = True  # record the raw MAVLink stream to flight.tlog
    flush_interval_s: float = 0.5  # cycles.csv is flushed at least this often (a crash loses less)
    # A run folder's size cap (MB = 1e6 bytes): flight.tlog stops at 90 % of it, cycles.csv at
    # 100 % (companion.runlog), each said once; the flight goes on.
    max_run_mb: float = 1000.0
    keep_runs: int = 0  # at start, delete the oldest run folders beyond this many (0: keep all)

    RANGES: ClassVar[dict[str, str]] = {"flush_interval_s": "(0, 1]", "max_run_mb": "[0.1, 1e6]",
                                        "keep_runs": "[0, 100000]"}

    def validate(self) -> None:
        if not self.runs_dir:
            raise ValueError("runs_dir: must not be empty")

    @property
    def max_run_bytes(self) -> int:
        return int(self.max_run_mb * 1e6)


@dataclass(frozen=True)
class ServiceConfig:
    """How `chase run` behaves under systemd (DESIGN.md §5 "systemd")."""

    watchdog: bool = True  # send WATCHDOG=1 each healthy cycle when systemd asks for it
    on_sigterm: SigtermAction = "land"  # what a stop request does in the air
    # The operator commands' unix socket (companion.control); "" picks $RUNTIME_DIRECTORY
    # (systemd RuntimeDirectory=chase), else /run/chase when it is ours, else
    # $XDG_RUNTIME_DIR/chase, else /tmp/chase-<uid> (companion.control_paths). A fixed default
    # keeps config files machine-independent.
    control_socket: str = ""
    # The account chase run runs as (docs/chase.service User=): operator commands talk only to a
    # control socket owned by it, by root or by themselves.
    user: str = "chase"

    def validate(self) -> None:
        if "\0" in self.control_socket or len(self.control_socket.encode()) > 107:
            # sun_path holds 108 bytes including the terminating NUL (unix(7)).
            raise ValueError(f"control_socket: must be a path of at most 107 bytes, got {self.control_socket!r}")
        if not re.fullmatch(r"[a-z_][a-z0-9_-]{0,31}\$?", self.user):
            raise ValueError(f"user: expected a user name ([a-z_][a-z0-9_-]*, at most 32 characters), got {self.user!r}")


@dataclass(frozen=True)
class ChaseConfig:
    """The whole configuration of one run: one section per package."""

    link: LinkConfig = field(default_factory=LinkConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    log: LogConfig = field(default_factory=LogConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    docking: DockingConfig = field(default_factory=DockingConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def validate(self) -> None:
        # The setpoint gate's altitude band must hold the chase's and the climb's heights.
        s = self.safety
        if not s.alt_min_m < self.planner.follow_height_m <= s.alt_max_m:
            raise ValueError(f"safety.alt_min_m: the band [{s.alt_min_m}, {s.alt_max_m}] m must hold "
                             f"planner.follow_height_m ({self.planner.follow_height_m})")
        up = self.planner.offset.up_m
        if up is not None and not s.alt_min_m < up <= s.alt_max_m:
            raise ValueError(f"safety.alt_min_m: the band [{s.alt_min_m}, {s.alt_max_m}] m must hold "
                             f"planner.offset.up_m ({up})")
        # A run that ends on the car must be able to land on it (`chase land-on-car` checks the same).
        if self.mission.end == "land-on-car":
            problem = docking_problem(self)
            if problem is not None:
                raise ValueError(problem)
        if self.mission.safe_altitude_m > s.alt_max_m:
            raise ValueError(f"safety.alt_max_m: must be >= mission.safe_altitude_m ({self.mission.safe_altitude_m}), "
                             f"got {s.alt_max_m}")
        # The filter turns tilt into acceleration with its own g: it must be the planner's.
        if self.estimation.vehicle.g_m_s2 != self.planner.model.g_m_s2:
            raise ValueError(
                f"estimation.vehicle.g_m_s2: must equal planner.model.g_m_s2 ({self.planner.model.g_m_s2}), "
                f"got {self.estimation.vehicle.g_m_s2}"
            )


def docking_problem(cfg: ChaseConfig) -> str | None:
    """Why ``cfg`` cannot land on the car (the chase above the roof, the pressed-in reference
    above the setpoint gate's floor), naming the key; None when it can."""
    d, s = cfg.docking, cfg.safety
    if cfg.planner.controller != "mpc":  # the descent lowers the MPC's reference (Planner.docking_height_m)
        return f"planner.controller: landing on the car needs mpc, got {cfg.planner.controller}"
    if not d.roof_height_m < cfg.planner.follow_height_m:
        return (f"docking.roof_height_m: must be below planner.follow_height_m ({cfg.planner.follow_height_m}), "
                f"got {d.roof_height_m}")
    if d.roof_height_m - d.push_m < s.alt_min_m:
        return (f"docking.push_m: roof_height_m - push_m ({d.roof_height_m - d.push_m:g} m) must not be below "
                f"safety.alt_min_m ({s.alt_min_m}): the setpoint gate would refuse the final setpoints")
    return None


# ---------------------------------------------------------------------------------------------
# The generic loader.


# What a section's ``validate()`` raises for a bad value.
_CONSTRUCTION_ERRORS: tuple[type[Exception], ...] = (ValueError,)


class ConfigKeyError(ConfigError):
    """A `ConfigError` about one key: ``key_path`` (dotted, "" for the root) and ``detail``."""

    def __init__(self, key_path: str, detail: str) -> None:
        super().__init__(f"{key_path}: {detail}" if key_path else detail)
        self.key_path = key_path
        self.detail = detail


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _type_name(tp: Any) -> str:
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def from_dict(cls: type, data: Any, path: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from plain data (a YAML mapping), checking every key.

    Parameters
    ----------
    cls : type
        A dataclass; its fields may be nested dataclasses, ``int``, ``float``, ``str``, ``bool``,
        enums, ``Literal``, tuples/lists of those, or ``Optional`` of any of them.
    data : mapping or None
        Keys are field names; a missing key keeps the field's default, ``None`` means "all
        defaults". ints are accepted for floats; a bool is not an int.
    path : str
        The dotted key path of ``data`` inside the file, used in error messages.

    Returns
    -------
    An instance of ``cls``, after its ``validate()`` (if any) has passed.

    Raises
    ------
    ConfigKeyError
        Unknown key (with a did-you-mean hint), wrong type, missing required key, or a failed
        validation, naming the key path: ``planner.mpc.horzion: unknown key (did you mean horizon?)``.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_dict needs a dataclass, got {cls!r}")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigKeyError(path, f"expected a mapping, got {_describe(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    for key in data:
        if not isinstance(key, str):
            raise ConfigKeyError(path, f"keys must be strings, got {key!r}")
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]}?)" if close else f" (known: {', '.join(fields)})"
            raise ConfigKeyError(_join(path, key), f"unknown key{hint}")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], _join(path, name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigKeyError(_join(path, name), "missing required key")
    obj = cls(**kwargs)
    check_section(obj, path)
    return obj


def _field_error(cls: type, path: str, names: set[str], message: str) -> ConfigKeyError:
    # Convention: "<field>: <problem>" (an index allowed: "<field>[2]: ..."), also accepted as
    # "<Class>.<field>: ...", "<section>.<field>: ..." or a key path below this section
    # ("vehicle.g_m_s2: ..."); a message that names no field stays at the section's path.
    head, sep, rest = message.partition(": ")
    if sep and " " not in head:
        owner, dot, name = head.rpartition(".")
        if dot and name.split("[")[0] in names and owner in (cls.__name__, path, path.rpartition(".")[2]):
            return ConfigKeyError(_join(path, name), rest)
        if head.split(".")[0].split("[")[0] in names:
            return ConfigKeyError(_join(path, head), rest)
    return ConfigKeyError(path, message)


def check_section(obj: Any, path: str = "") -> None:
    """The one validation of a config section (issue 10): ranges, choices, then ``validate()``.

    Every config dataclass declares, on itself and importing nothing:

    - ``RANGES: ClassVar[dict[str, str]]``: an interval per numeric field, ``"(0, 500]"``
      (parenthesis: bound excluded); every ``int``/``float`` field has one (tested), so every
      number has a physical range (issue 8);
    - choice fields typed ``Literal[...]`` (the loader refuses anything else);
    - optionally ``validate()``: the relations between fields, raising
      ``ValueError("<field>: <what is wrong>")``.

    The loader runs this on every section it builds; code that builds a config itself runs
    `check` on the result. Raises `ConfigKeyError` naming the key path.
    """
    cls = type(obj)
    names = {f.name for f in dataclasses.fields(obj)}
    hints = typing.get_type_hints(cls)
    for name, spec in getattr(cls, "RANGES", {}).items():
        lo, hi, lo_open, hi_open = parse_interval(spec)
        value = getattr(obj, name)
        number = int if hints[name] is int else (int, float)
        ok = (isinstance(value, number) and not isinstance(value, bool) and math.isfinite(value)
              and (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi))
        if not ok:
            raise ConfigKeyError(_join(path, name), f"must be in {spec}, got {value!r}")
    for name in names:
        if typing.get_origin(hints[name]) is Literal and getattr(obj, name) not in typing.get_args(hints[name]):
            choices = ", ".join(map(str, typing.get_args(hints[name])))
            raise ConfigKeyError(_join(path, name), f"expected one of {choices}, got {getattr(obj, name)!r}")
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except _CONSTRUCTION_ERRORS as exc:
            raise _field_error(cls, path, names, str(exc)) from exc


def check(cfg: Any, path: str = "") -> Any:
    """`check_section` on ``cfg`` and every section below it (children first); returns ``cfg``."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check(value, _join(path, f.name))
    check_section(cfg, path)
    return cfg


@functools.lru_cache(maxsize=None)
def parse_interval(spec: str) -> tuple[float, float, bool, bool]:
    """``"(0, 500]"`` -> (0.0, 500.0, low excluded, high excluded)."""
    m = _INTERVAL.fullmatch(spec)
    if m is None:
        raise TypeError(f"bad range {spec!r}: expected e.g. '[0, 1]' or '(0, 500]'")
    return float(m["lo"]), float(m["hi"]), m["open"] == "(", m["close"] == ")"


_INTERVAL = re.compile(r"(?P<open>[\[(])\s*(?P<lo>[-+0-9.e]+)\s*,\s*(?P<hi>[-+0-9.e]+)\s*(?P<close>[\])])")


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return repr(value)


def _convert(tp: Any, value: Any, path: str) -> Any:
    """``value`` (plain YAML data) as the field type ``tp``, or `ConfigKeyError`."""
    if tp is Any:
        return value
    origin = typing.get_origin(tp)
    if origin is Union or origin is types.UnionType:
        return _convert_union(tp, value, path)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path)
    if origin is Literal:
        return _convert_choice(typing.get_args(tp), value, path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return _convert_enum(tp, value, path)
    if tp in _SCALARS:
        return _SCALARS[tp](value, path)
    if tp in (tuple, list):
        return _convert_bare_sequence(tp, value, path)
    if origin in (tuple, list):
        return _convert_sequence(tp, origin, value, path)
    raise TypeError(f"{path}: unsupported config field type {tp!r}")


def _convert_union(tp: Any, value: Any, path: str) -> Any:
    args = typing.get_args(tp)
    if value is None and type(None) in args:
        return None
    options = [a for a in args if a is not type(None)]
    for option in options:
        try:
            return _convert(option, value, path)
        except ConfigKeyError:
            if len(options) == 1:
                raise
    raise ConfigKeyError(path, f"expected {' or '.join(_type_name(a) for a in args)}, got {_describe(value)}")


def _convert_choice(choices: tuple, value: Any, path: str) -> Any:
    if value in choices and type(value) in {type(c) for c in choices}:
        return value
    raise ConfigKeyError(path, f"expected one of {', '.join(map(str, choices))}, got {_describe(value)}")


def _convert_enum(tp: type[enum.Enum], value: Any, path: str) -> Any:
    try:
        return tp(value)
    except ValueError:
        choices = ", ".join(str(m.value) for m in tp)
        raise ConfigKeyError(path, f"expected one of {choices}, got {_describe(value)}") from None


def _to_bool(value: Any, path: str) -> bool:
    if isinstance(value, bool):
        return value
    raise ConfigKeyError(path, f"expected bool, got {_describe(value)}")


def _to_int(value: Any, path: str) -> int:
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    raise ConfigKeyError(path, f"expected int, got {_describe(value)}")


def _to_float(value: Any, path: str) -> float:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):  # no key means "unlimited" by inf: every number has a range
            raise ConfigKeyError(path, f"expected a finite float, got {value}")
        return float(value)
    raise ConfigKeyError(path, f"expected float, got {_describe(value)}")


def _to_str(value: Any, path: str) -> str:
    if isinstance(value, str):
        return value
    hint = " (quote it: YAML reads yes/no/on/off as booleans)" if isinstance(value, bool) else ""
    raise ConfigKeyError(path, f"expected str, got {_describe(value)}{hint}")


_SCALARS: dict[type, Callable[[Any, str], Any]] = {bool: _to_bool, int: _to_int, float: _to_float, str: _to_str}


def _convert_bare_sequence(tp: type, value: Any, path: str) -> Any:
    # An unparametrised sequence (e.g. of (name, rate) pairs): nested lists become tuples so
    # the frozen dataclass stays hashable; the section's own checks judge the items. A
    # mapping is read as its (key, value) pairs: `stream_rates_hz: {ATTITUDE: 50}`.
    if isinstance(value, dict) and tp is tuple:
        return tuple((k, _freeze(v)) for k, v in value.items())
    if not isinstance(value, (list, tuple)):
        raise ConfigKeyError(path, f"expected a list, got {_describe(value)}")
    return _freeze(value) if tp is tuple else list(value)


def _convert_sequence(tp: Any, origin: type, value: Any, path: str) -> Any:
    if not isinstance(value, (list, tuple)):
        raise ConfigKeyError(path, f"expected a list, got {_describe(value)}")
    args = typing.get_args(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        if len(value) != len(args):
            raise ConfigKeyError(path, f"expected a list of {len(args)} items, got {len(value)}")
        item_types = list(args)
    else:
        item_types = [args[0] if args else Any] * len(value)
    items = [_convert(t, v, f"{path}[{i}]") for i, (t, v) in enumerate(zip(item_types, value))]
    return tuple(items) if origin is tuple else items


def _freeze(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


# ---------------------------------------------------------------------------------------------
# YAML in and out.


class _Loader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys and reads ``1e-7`` as a float (YAML 1.2 habit).

    PyYAML follows YAML 1.1, where ``1e-7`` (no dot) is a *string*: an operator writing a solver
    tolerance that way would get a confusing type error, so floats follow YAML 1.2's pattern.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_mapping_no_duplicates(loader: _Loader, node: yaml.MappingNode) -> dict:
    loader.flatten_mapping(node)
    seen: dict = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen[key] = loader.construct_object(value_node, deep=True)
    return seen


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping_no_duplicates)


def _parse_yaml(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ConfigError(f"{source}: invalid YAML{where}: {exc.problem}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: invalid YAML: {exc}") from exc


class _Dumper(yaml.SafeDumper):
    """Block-style sections, one key a line; lists of numbers on one line (``[1.0, 2.0]``)."""


def _represent_list(dumper: _Dumper, data: list) -> yaml.Node:
    flow = all(not isinstance(v, (dict, list)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def to_dict(obj: Any) -> Any:
    """Plain data (dicts, lists, scalars) for a config dataclass; ``from_dict`` inverts it."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    return obj


def dump_yaml(cfg: Any, header: str | None = None) -> str:
    """YAML text of a config dataclass, every key in field order; ``header`` becomes # comments."""
    text = yaml.dump(to_dict(cfg), Dumper=_Dumper, sort_keys=False, default_flow_style=False, allow_unicode=True)
    if header:
        text = "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines()) + text
    return text


def iter_keys(obj: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """Every leaf key of a config dataclass as ``(dotted_path, value)``, in field order."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = _join(path, f.name)
        if dataclasses.is_dataclass(value):
            yield from iter_keys(value, key)
        else:
            yield key, value


def format_value(value: Any) -> str:
    """A leaf value as one line of YAML (how docs/config.md writes defaults)."""
    data = to_dict(value)
    return yaml.safe_dump(data, default_flow_style=True, width=10_000).strip().removesuffix("\n...").strip()


# ---------------------------------------------------------------------------------------------
# Overrides and the entry point.


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b.c=VALUE"`` -> (["a", "b", "c"], VALUE parsed as a YAML scalar or flow list)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    parts = key.split(".")
    if not sep or not key or any(not p for p in parts):
        raise ConfigError(f"--set {text}: expected KEY=VALUE with a dotted key, e.g. planner.mpc.horizon=30")
    value = _parse_yaml(raw, f"--set {key}")
    if isinstance(value, dict):
        raise ConfigError(f"--set {key}: a value must be a scalar or a list, not a mapping")
    return parts, value


def apply_override(data: dict, parts: list[str], value: Any) -> dict:
    """A copy of ``data`` with ``value`` at the key path ``parts`` (sections created as needed)."""
    out = dict(data)
    node = out
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = {}
        elif not isinstance(child, dict):
            raise ConfigError(f"--set {'.'.join(parts)}: {'.'.join(parts[: i + 1])} is a value, not a section")
        else:
            child = dict(child)
        node[part] = child
        node = child
    node[parts[-1]] = value
    return out


def load_config(path: str | None, overrides: list[str] | tuple[str, ...] = ()) -> ChaseConfig:
    """Read the YAML file ``path`` (None: defaults), apply ``--set`` overrides, validate.

    Overrides are applied to the file's data before anything is checked, so an override may
    fix a bad value in the file. Errors name where the bad value came from::

        chase.yaml: planner.mpc.horizon: expected int, got 'twenty'
        --set planner.mpc.horzion: unknown key (did you mean horizon?)

    Raises
    ------
    ConfigError
        Unreadable file, invalid YAML, unknown key, wrong type, failed validation.
    """
    data: Any = {}
    if path is not None:
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read config file: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{path}: not a UTF-8 text file (byte {exc.start})") from exc
        data = _parse_yaml(text, path)
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of sections at the top level, got {_describe(data)}")
    parsed = [parse_override(text) for text in overrides]
    for parts, value in parsed:
        data = apply_override(data, parts, value)
    try:
        return from_dict(ChaseConfig, data)
    except ConfigKeyError as exc:
        keys = [".".join(parts) for parts, _ in parsed]
        if any(k == exc.key_path or k.startswith(exc.key_path + ".") or exc.key_path.startswith(k + ".") for k in keys):
            raise ConfigError(f"--set {exc}") from exc
        if path is None:  # the defaults are valid (tested), so an override broke a cross-check
            which = f" {overrides[0]}" if len(overrides) == 1 else ""
            raise ConfigError(f"--set{which}: {exc}") from exc
        raise ConfigError(f"{path}: {exc}") from exc


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and repeatable ``--set KEY=VALUE``, the same on every subcommand."""
    parser.add_argument("--config", metavar="FILE", default=None, help="YAML config file (default: built-in defaults)")
    add_set_argument(parser, "override one key, e.g. --set planner.mpc.horizon=30 (repeatable; VALUE is YAML)")


def add_set_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """Repeatable ``--set KEY=VALUE``, collected in ``args.overrides`` for `load_config`."""
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[], help=help_text)


def config_from_args(args: argparse.Namespace) -> ChaseConfig:
    """The config named by the arguments `add_config_arguments` added."""
    return load_config(args.config, args.overrides)
