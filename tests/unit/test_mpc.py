"""The tracking MPC's QP: constraints, exact slacks, accuracy against a second solver."""

import numpy as np
import pytest
import scipy.sparse as sp

from planner.config import LimitsConfig, MpcConfig, PlannerConfig
from planner.min_jerk import min_jerk_reference
from planner.model import discrete_model
from planner.mpc import SLACK_TOL, TrackingMpc
from planner.tracking_qp import disk_normals, qp_instance
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ

CFG = PlannerConfig()
MODEL = discrete_model(CFG.model, CFG.mpc.dt_s)


def _hover(x=0.0, y=0.0, z=2.0):
    x0 = np.zeros(10)
    x0[[IX, IY, IZ]] = [x, y, z]
    return x0


def _ref(x0, end_xy, end_v=(0.0, 0.0)):
    return min_jerk_reference(
        x0, np.r_[end_xy, 2.0], np.r_[end_v, 0.0], np.zeros(3), CFG.mpc.horizon, CFG.mpc.dt_s, 9.81
    )


def _hard_feasible(mpc: TrackingMpc, x0, car_p, radius) -> bool:
    """Feasibility of the hard problem (all slacks forced to zero) by an LP."""
    from scipy.optimize import linprog  # at use: not loaded by every xdist worker's collection
    q = qp_instance(mpc.qp, mpc.model, x0, np.zeros((mpc.n + 1, 10)), car_p, radius)
    keep = np.ones(q.layout.nz, dtype=bool)
    keep[q.layout.slacks] = False
    a_eq = q.a[:, keep]
    g = q.g[:, keep]
    up = np.isfinite(q.h_u)
    lo = np.isfinite(q.h_l)
    a_ub = sp.vstack([g[up], -g[lo]])
    b_ub = np.r_[q.h_u[up], -q.h_l[lo]]
    xl, xu = q.x_l[keep], q.x_u[keep]
    bounds = list(zip(np.where(np.isfinite(xl), xl, None), np.where(np.isfinite(xu), xu, None)))
    res = linprog(np.zeros(keep.sum()), A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=q.b, bounds=bounds, method="highs")
    return res.status == 0


TOTAL = MpcConfig(limits=LimitsConfig(disk_polygon_sides=16))  # total limits (not the default yet)


def test_returned_plan_obeys_dynamics_and_every_constraint():
    mpc = TrackingMpc(MODEL, TOTAL)
    rng = np.random.default_rng(0)
    lim = TOTAL.limits
    for _ in range(10):
        x0 = _hover(*rng.uniform(-2, 2, 2))
        x0[[IVX, IVY]] = rng.uniform(-2, 2, 2)
        car = rng.uniform(-3, 3, 2)
        sol = mpc.solve(x0, _ref(x0, car + rng.uniform(-1, 1, 2)), car, 5.0)
        assert sol.ok and sol.max_slack <= SLACK_TOL
        x, u = sol.states, sol.inputs
        assert np.allclose(x[0], x0, atol=1e-7)
        for k in range(CFG.mpc.horizon):
            assert np.allclose(x[k + 1], MODEL.step(x[k], u[k]), atol=1e-6)
        tol = 1e-6
        assert np.all(np.abs(u[:, :2]) <= lim.tilt_cmd_max_rad + tol)
        mg = MODEL.u_hover[2]
        assert np.all(u[:, 2] >= lim.thrust_min_ratio * mg - tol) and np.all(u[:, 2] <= lim.thrust_max_ratio * mg + tol)
        # Total limits: the inscribed polygons lie inside the disks.
        assert np.all(np.hypot(x[1:, ITH], x[1:, IPHI]) <= lim.tilt_max_rad + tol)
        assert np.all(np.hypot(x[1:, IDTH], x[1:, IDPHI]) <= lim.tilt_rate_max_rad_s + tol)
        assert np.all(np.hypot(x[1:, IVX], x[1:, IVY]) <= lim.v_xy_max_m_s + tol)
        assert np.all(np.abs(x[1:, IVZ]) <= lim.v_z_max_m_s + tol)
        assert np.all(x[1:, IZ] >= lim.z_min_m - tol)
        # Terminal position inside the inscribed 16-gon, hence inside B_f.
        d = x[-1, [IX, IY]] - car
        assert np.all(mpc.qp.normals @ d <= 5.0 * mpc.qp.apothem_factor + tol)


@pytest.mark.parametrize("sides", [0, 8, 16])
def test_a_diagonal_chase_never_plans_more_than_the_total_tilt(sides):
    """ArduCopter's WPNAV_ACCEL and ANGLE_MAX, PX4's MPC_TILTMAX_AIR bound the total lean: a car far
    off on the diagonal saturates both axes, which the per-axis box (sides 0) let reach sqrt 2 x."""
    cfg = MpcConfig(limits=LimitsConfig(tilt_max_rad=0.25, tilt_cmd_max_rad=0.25, disk_polygon_sides=sides))
    mpc = TrackingMpc(discrete_model(CFG.model, cfg.dt_s), cfg)
    x0 = _hover()
    car = np.array([6.0, 6.0])
    sol = mpc.solve(x0, _ref(x0, car), car, 20.0)
    assert sol.ok and sol.max_slack <= SLACK_TOL
    total = float(np.max(np.hypot(sol.states[1:, ITH], sol.states[1:, IPHI])))
    if sides == 0:
        assert total > 1.3 * 0.25  # the box's corner: both axes at the limit
    else:
        assert 0.25 * np.cos(np.pi / sides) - 1e-6 <= total <= 0.25 + 1e-6  # up to the polygon, never beyond


def test_the_decoupled_box_qp_first_changes_no_plan():
    """The box QP (no diagonal faces) is solved first; its plan is kept only inside every face,
    where it is the hard QP's minimiser: the same plans as solving the hard QP directly."""
    cfg = MpcConfig(limits=LimitsConfig(tilt_max_rad=0.25, tilt_cmd_max_rad=0.25, disk_polygon_sides=16))
    model = discrete_model(CFG.model, cfg.dt_s)
    chained, direct = TrackingMpc(model, cfg), TrackingMpc(model, cfg)
    direct.box_solver = direct.hard_solver  # hard QP with the faces, straight away
    rng = np.random.default_rng(3)
    ap = 0.25 * np.cos(np.pi / cfg.limits.disk_polygon_sides)
    normals = disk_normals(cfg.limits.disk_polygon_sides)
    diagonal = normals[np.all(normals != 0.0, axis=1)]
    active = 0
    for i in range(20):
        x0 = _hover()
        x0[[IVX, IVY]] = rng.uniform(-2, 2, 2) * (i % 2)
        car = rng.uniform(-6, 6, 2) * (1.0 if i % 2 else 0.1)  # far and moving / near and still
        a, b = chained.solve(x0, _ref(x0, car), car, 10.0), direct.solve(x0, _ref(x0, car), car, 10.0)
        assert a.ok and b.ok and a.max_slack == pytest.approx(b.max_slack, abs=1e-6)
        assert np.max(np.abs(a.inputs[:, :2] - b.inputs[:, :2])) < 1e-5
        faces = np.abs(b.states[1:][:, [ITH, IPHI]] @ diagonal.T)
        active += np.max(faces) > ap - 1e-6  # a diagonal face holds
    assert 0 < active < 20  # both paths exercised


def test_slack_is_zero_whenever_the_hard_problem_is_feasible():
    lim = LimitsConfig(v_xy_max_m_s=2.0, tilt_max_rad=0.3, disk_polygon_sides=16)
    cfg = MpcConfig(limits=lim)
    mpc = TrackingMpc(discrete_model(CFG.model, cfg.dt_s), cfg)
    rng = np.random.default_rng(1)
    seen = {True: 0, False: 0}
    for _ in range(40):
        x0 = _hover()
        x0[[IVX, IVY]] = rng.uniform(-3.0, 3.0, 2)  # sometimes above the 2 m/s bound
        car = rng.uniform(-3, 3, 2)
        radius = rng.uniform(0.5, 5.0)
        feasible = _hard_feasible(mpc, x0, car, radius)
        sol = mpc.solve(x0, _ref(x0, car), car, radius)
        assert sol.ok
        seen[feasible] += 1
        if feasible:
            assert sol.max_slack <= SLACK_TOL
        else:
            assert sol.max_slack > SLACK_TOL
    assert seen[True] >= 5 and seen[False] >= 5  # both cases exercised


def test_piqp_first_input_matches_osqp_near_saturation():
    osqp = pytest.importorskip("osqp")
    mpc = TrackingMpc(MODEL, TOTAL)
    x0 = _hover()
    x0[IVX] = -1.0  # moving the wrong way: the first tilt commands saturate
    car = np.array([4.0, 2.0])
    ref = _ref(x0, car + [2.0, 1.0], end_v=(2.0, 1.0))
    sol = mpc.solve(x0, ref, car, 5.0)
    assert sol.ok and sol.max_slack <= SLACK_TOL  # hard-feasible: no L1 term active
    assert abs(sol.inputs[0, 0]) > 0.9 * CFG.mpc.limits.tilt_cmd_max_rad
    # The same (hard) QP in OSQP's form l <= A z <= u: the one PIQP solved (no slack). OSQP does not
    # reach 1e-10 on the soft QP since the total-tilt polygon's rows (200000 iterations, thrust off
    # by 3e-5 relative); on the hard one it does.
    h = mpc.hard_qp()
    big = 1e20
    a = sp.vstack([h["A"], h["G"], sp.eye(h["P"].shape[0])]).tocsc()
    lo = np.r_[h["b"], np.maximum(h["h_l"], -big), np.where(np.isfinite(h["x_l"]), h["x_l"], -big)]
    up = np.r_[h["b"], np.minimum(h["h_u"], big), np.where(np.isfinite(h["x_u"]), h["x_u"], big)]
    prob = osqp.OSQP()
    prob.setup(h["P"], h["c"], a, lo, up, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True, verbose=False)
    out = prob.solve(raise_error=False)
    assert out.info.status == "solved"
    z = out.x
    iu0 = h["iu0"]
    assert np.max(np.abs(sol.inputs[0, :2] - z[iu0[:2]])) < 1e-5  # rad
    assert abs(sol.inputs[0, 2] - z[iu0[2]]) < 1e-5 * MODEL.u_hover[2]  # relative thrust


def test_updates_reuse_the_solver_without_rebuilding_it():
    assert len(TrackingMpc(MODEL, CFG.mpc).solvers) == 2  # per-axis boxes (the default): hard, soft
    mpc = TrackingMpc(MODEL, TOTAL)
    solvers = mpc.solvers
    assert len(solvers) == 3  # box, hard (with the polygons' diagonal faces), soft
    for i in range(3):
        x0 = _hover(0.1 * i)
        assert mpc.solve(x0, _ref(x0, [1.0, 0.0]), np.array([1.0, 0.0]), 5.0).ok
    assert mpc.solvers == solvers


def test_an_infeasible_hard_problem_is_solved_softly_with_the_violation_in_the_slack():
    mpc = TrackingMpc(MODEL, CFG.mpc)
    x0 = _hover()
    x0[IVX] = 14.0  # above the 12 m/s box: no input can fix x_1
    sol = mpc.solve(x0, _ref(x0, [5.0, 0.0]), np.array([5.0, 0.0]), 5.0)
    assert sol.ok and sol.max_slack > 0.1
    assert np.all(np.isfinite(sol.states)) and np.all(np.abs(sol.inputs[:, :2]) <= CFG.mpc.limits.tilt_cmd_max_rad + 1e-6)


def test_bad_shapes_and_non_finite_inputs_are_rejected():
    from planner.errors import PlanningError

    mpc = TrackingMpc(MODEL, CFG.mpc)
    x0 = _hover()
    with pytest.raises(PlanningError):
        mpc.solve(x0[:9], _ref(x0, [1, 0]), np.zeros(2), 5.0)
    bad = x0.copy()
    bad[0] = np.nan
    with pytest.raises(PlanningError):
        mpc.solve(bad, _ref(x0, [1, 0]), np.zeros(2), 5.0)
    with pytest.raises(PlanningError):
        mpc.solve(x0, _ref(x0, [1, 0]), np.zeros(2), 0.0)
