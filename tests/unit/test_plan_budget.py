"""A deterministic planner (issue 10): the plan never depends on the machine's load; the companion
holds the time budget on its own clock (companion/plan_budget.py), and a PlanningError while
planning is a counted fallback, never the end of the service."""

import ast
import dataclasses
import logging
import math
import pathlib
import time

import numpy as np

from companion.app import App
from companion.clock import SimClock
from companion.config import ChaseConfig
from companion.mission import MissionState
from companion.notify import Notifier
from companion.plan_budget import PlanBudget, error_kind, fallback_plan, is_late
from link.fake_autopilot import FakeAutopilot
from link.ports import Flavour, TargetObservation
from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.planner import Planner
from planner.types import IX, IY, IZ, CarMeasurement, PlanStatus

PLANNER_DIR = pathlib.Path(__file__).resolve().parents[2] / "planner"
CLOCK_MODULES = {"time", "datetime"}


def _car(t, r=2.0, w=0.5):
    p = np.array([r * math.cos(w * t), r * math.sin(w * t)])
    v = np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t)])
    return CarMeasurement(t_s=t, p_m=p, v_m_s=v, heading_rad=math.atan2(v[1], v[0]))


def _chase(planner: Planner, cycles: int = 25):
    """Plans along a circle chase, each solve starting from the previous plan's next state."""
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [2.0, 0.0, 2.0]
    plans = []
    for k in range(cycles):
        t = k * planner.cfg.mpc.dt_s
        planner.update_car(_car(t))
        res = planner.plan(t, x)
        plans.append(res)
        x = res.states[1]
    return plans


# ------------------------------------------------------------------ the planner reads no clock
def test_no_planner_module_imports_a_clock():
    for path in sorted(PLANNER_DIR.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            assert not CLOCK_MODULES & set(names), f"{path.name} imports {names}"


def test_the_same_inputs_give_identical_plans_under_a_slow_clock(monkeypatch):
    quiet = _chase(Planner(PlannerConfig()))
    ticks = {"t": 0.0}

    def slow_clock():  # every read is one second later: any budget held inside would trip
        ticks["t"] += 1.0
        return ticks["t"]

    for name in ("perf_counter", "monotonic", "time", "process_time"):
        monkeypatch.setattr(time, name, slow_clock)
    tight = PlannerConfig()
    tight = dataclasses.replace(tight, mpc=dataclasses.replace(
        tight.mpc, solver=dataclasses.replace(tight.mpc.solver, time_budget_s=1e-6)))
    loaded = _chase(Planner(tight))
    assert ticks["t"] == 0.0  # nothing in the planner read the clock
    for a, b in zip(quiet, loaded):
        assert a.status is b.status is PlanStatus.OPTIMAL
        assert np.array_equal(a.states, b.states) and np.array_equal(a.inputs, b.inputs)
        assert a.iterations == b.iterations


# ------------------------------------------------------------------ the budget policy (pure)
def test_late_only_beyond_a_positive_budget():
    assert not is_late(1.0, 0.0)  # 0: no budget (lock-step simulation)
    assert not is_late(0.05, 0.05)
    assert is_late(0.0501, 0.05)


def test_a_late_plan_flies_the_previous_plan_shifted_and_is_counted():
    planner = Planner(PlannerConfig())
    first, second = _chase(planner, 2)
    budget = PlanBudget.from_config(planner.cfg)
    budget.budget_s = 0.05
    assert budget.check(second, 0.01, first, second.states[0]) is second and budget.late == 0
    flown = budget.check(second, 0.08, first, second.states[0])
    assert budget.late == 1
    assert flown.status is PlanStatus.FALLBACK_SHIFTED and flown.t0_s == second.t0_s
    assert np.array_equal(flown.states[:-1], first.states[1:])  # one step on
    assert flown.solve_time_s == second.solve_time_s and flown.prediction is second.prediction


def test_a_late_plan_without_a_previous_one_is_flown_late():
    planner = Planner(PlannerConfig())
    (only,) = _chase(planner, 1)
    budget = PlanBudget(0.05, planner.model.u_hover, 20, planner.cfg.mpc.dt_s)
    assert budget.check(only, 1.0, None, only.states[0]) is only and budget.late == 1


def test_a_failure_without_a_previous_plan_holds_where_the_vehicle_is():
    x = np.zeros(10)
    x[[IX, IY, IZ]] = [1.0, -2.0, 3.0]
    x[1] = 4.0  # moving: the hold is at rest
    hold = fallback_plan(None, 5.0, x, np.array([0.0, 0.0, 14.7]), 20, 0.04)
    assert hold.status is PlanStatus.HOLD and hold.t0_s == 5.0
    assert np.all(hold.states[:, [IX, IY, IZ]] == [1.0, -2.0, 3.0]) and np.all(hold.states[:, 1] == 0.0)
    assert fallback_plan(None, 5.0, np.full(10, np.nan), np.zeros(3), 20, 0.04) is None


def test_planning_errors_are_logged_once_per_kind_and_all_counted(caplog):
    budget = PlanBudget(0.05, np.array([0.0, 0.0, 14.7]), 20, 0.04)
    x = np.zeros(10)
    assert error_kind(PlanningError("predict time must be finite, got nan")) == error_kind(
        PlanningError("predict time must be finite, got 3.5"))
    with caplog.at_level(logging.WARNING, logger="companion"):
        for t in (1.0, 1.1, 1.2):
            budget.failed(PlanningError(f"predict time {t} s is before the latest measurement at {t + 1} s"), t, None, x)
        budget.failed(PlanningError("plan() before any car measurement"), 1.3, None, x)
    assert budget.errors == 4 and budget.status() == {"late_plans": 0, "planning_errors": 4}
    assert len([r for r in caplog.records if "planning failed" in r.getMessage()]) == 2


# ------------------------------------------------------------------ in the loop
class CircleCar:
    """A car on a 2 m circle at 1 m/s, 10 Hz, stamped on the run's clock."""

    def __init__(self, clock):
        self.clock, self.next_t, self._latest = clock, 0.0, None

    def drain(self):
        out = []
        while self.next_t <= self.clock.now() + 1e-9:
            t, w = self.next_t, 0.5
            p = np.array([2.0 * math.sin(w * t), 2.0 - 2.0 * math.cos(w * t), 0.0])
            v = np.array([math.cos(w * t), math.sin(w * t), 0.0])
            out.append(TargetObservation(t_s=self.clock.now(), t_arrival_s=self.clock.now(), t_sender_s=t,
                                         position_enu_m=p, velocity_enu_m_s=v, heading_rad=w * t, source="test"))
            self.next_t += 0.1
        if out:
            self._latest = out[-1]
        return out

    def latest(self):
        return self._latest

    def close(self):
        pass


class ScriptedPlanner:
    """Wraps the planner: records its plans; sleeps the run's clock or raises on chosen calls."""

    def __init__(self, planner, clock, slow_every=0, slow_s=0.0, fail_calls=()):
        self.planner, self.clock = planner, clock
        self.cfg = planner.cfg
        self.slow_every, self.slow_s, self.fail_calls = slow_every, slow_s, set(fail_calls)
        self.calls = 0
        self.plans = []

    def update_car(self, car):
        self.planner.update_car(car)

    def restart(self):
        self.planner.restart()

    def plan(self, t, x, approach=True):
        self.calls += 1
        if self.calls in self.fail_calls:
            raise PlanningError(f"scripted failure at t={t}")
        res = self.planner.plan(t, x, approach)
        if self.slow_every and self.calls % self.slow_every == 0:
            self.clock.sleep(self.slow_s)  # a solve that took this long on the run's clock
        self.plans.append(res)
        return res


def _app(budget_s):
    cfg = ChaseConfig()
    solver = dataclasses.replace(cfg.planner.mpc.solver, time_budget_s=budget_s)
    cfg = dataclasses.replace(cfg, planner=dataclasses.replace(cfg.planner, mpc=dataclasses.replace(cfg.planner.mpc,
                                                                                                    solver=solver)))
    clock = SimClock(tick_s=0.005)
    ap = FakeAutopilot(clock, flavour=Flavour.PX4)
    app = App(cfg, clock, ap, CircleCar(clock), notifier=Notifier(environ={}))
    app.connect(5.0)
    app.arm()
    app.takeoff(2.0)
    app.wait_airborne(2.0, 10.0)
    app.start_chase()
    return app, clock, ap


def test_a_late_step_on_the_loops_clock_flies_the_shifted_plan_and_is_counted():
    app, clock, _ = _app(budget_s=0.05)
    late = ScriptedPlanner(app.loop.planner, clock, slow_every=7, slow_s=0.06)
    app.loop.planner = late
    statuses = []
    app.loop.on_cycle.append(lambda: statuses.append(app.loop.plan.status if app.loop.plan is not None else None))
    app.run(duration_s=3.0)
    slow = late.calls // 7
    assert slow >= 3 and app.loop.stats.late_plans == slow
    assert statuses.count(PlanStatus.FALLBACK_SHIFTED) >= slow  # held until the next planning step
    assert app.status()["planning"] == {"late_plans": slow, "planning_errors": 0}
    assert app.mission.state is MissionState.CHASING


def test_a_planning_error_in_a_cycle_is_a_counted_fallback_and_the_loop_goes_on():
    app, clock, ap = _app(budget_s=0.0)
    failing = ScriptedPlanner(app.loop.planner, clock, fail_calls=range(5, 12))
    app.loop.planner = failing
    t0 = clock.now()
    app.run(duration_s=3.0)  # must not raise
    assert app.loop.stats.planning_errors == 7
    assert app.mission.state is MissionState.CHASING
    assert app.loop.plan is not None and app.loop.plan.status in (PlanStatus.OPTIMAL, PlanStatus.SOFT)
    gaps = np.diff([t for t, _ in ap.setpoints if t >= t0])
    assert gaps.max() <= 1.0 / app.cfg.link.setpoint_rate_hz + 1e-6  # the stream never stopped
