"""The QP builders (planner/tracking_qp.py) build the very QP the old one-piece builder did.

``tests/data/mpc_qp_reference.npz`` holds, for the five seeded problems below, the soft and hard
QPs and the solutions of ``TrackingMpc`` as it was before the builders (commit 3670643, its
private ``_p, _c, _a_eq, _b_eq, _g, _hl, _hu, _xl, _xu`` and ``hard_qp()`` after one solve).
Same matrices (values and sparsity pattern), same vectors, same solution.
"""

import dataclasses
import math
import pathlib

import numpy as np
import pytest
import scipy.sparse as sp

from planner.config import PlannerConfig
from planner.errors import PlanningError
from planner.min_jerk import min_jerk_reference
from planner.model import discrete_model
from planner.mpc import TrackingMpc
from planner.planner import autopilot_bounded
from planner.tracking_qp import NS, Slack, build_qp, qp_instance, qp_layout, soft_rows
from planner.types import IPHI, ITH, IVX, IVY, IZ

REFERENCE = pathlib.Path(__file__).resolve().parents[1] / "data" / "mpc_qp_reference.npz"
VARIANTS = [(20, 16), (20, 16), (10, 8), (12, 12), (5, 3)]  # (horizon, polygon sides)


def problem(i):
    """Seeded problem i: limits, state, reference, car and terminal radius."""
    rng = np.random.default_rng(i)
    n, sides = VARIANTS[i]
    base = PlannerConfig()
    # The saved run's autopilot limit (3.58 m/s^2 = g tan 0.35, the default until issue 11 raised the tilt box).
    base = dataclasses.replace(base, autopilot=dataclasses.replace(base.autopilot, accel_max_m_s2=3.58))
    # The saved run's per-axis boxes (disk_polygon_sides 0: before the total limits of issue 9/11).
    lim = dataclasses.replace(base.mpc.limits, v_xy_max_m_s=float(rng.uniform(2, 12)),
                              tilt_max_rad=float(rng.uniform(0.2, 0.4)), disk_polygon_sides=0)
    cfg = dataclasses.replace(base, mpc=dataclasses.replace(base.mpc, horizon=n, terminal_polygon_sides=sides,
                                                            limits=lim))
    x0 = np.zeros(10)
    x0[[0, 4]] = rng.uniform(-3, 3, 2)
    x0[8] = rng.uniform(1, 3)
    x0[[1, 5]] = rng.uniform(-3, 3, 2)
    x0[[2, 6]] = rng.uniform(-0.2, 0.2, 2)
    car = rng.uniform(-3, 3, 2)
    ref = min_jerk_reference(x0, np.r_[car + rng.uniform(-1, 1, 2), 2.0], np.r_[rng.uniform(-2, 2, 2), 0.0],
                             np.zeros(3), n, cfg.mpc.dt_s, 9.81)
    return cfg, x0, ref, car, float(rng.uniform(0.5, 5.0))


@pytest.fixture(scope="module")
def saved():
    return np.load(REFERENCE)


def _matrix(saved, i, name):
    ij = saved[f"p{i}_{name}_ij"]
    return sp.csc_matrix((saved[f"p{i}_{name}_v"], (ij[0], ij[1])), shape=tuple(saved[f"p{i}_{name}_shape"]))


def _same_matrix(old, new):
    a, b = old.tocoo(), sp.csc_matrix(new).tocoo()
    assert a.shape == b.shape
    assert np.array_equal(a.row, b.row) and np.array_equal(a.col, b.col)  # the same pattern: same KKT ordering
    assert np.array_equal(a.data, b.data)


@pytest.mark.parametrize("i", range(len(VARIANTS)))
def test_the_builders_make_the_saved_qp_and_its_solution(saved, i):
    cfg, x0, ref, car, radius = problem(i)
    model = discrete_model(cfg.model, cfg.mpc.dt_s)
    mpc = TrackingMpc(model, autopilot_bounded(cfg), kkt_solver="sparse_multistage")  # the backend of the saved run
    q = qp_instance(mpc.qp, model, x0, ref, car, radius)
    for name, m in (("P", q.p), ("A", q.a), ("G", q.g), ("hP", q.hard.p), ("hA", q.hard.a), ("hG", q.hard.g)):
        _same_matrix(_matrix(saved, i, name), m)
    vectors = {"c": q.c, "b": q.b, "hl": q.h_l, "hu": q.h_u, "xl": q.x_l, "xu": q.x_u, "hc": q.hard.c,
               "hh_u": q.hard.h_u, "hx_l": q.hard.x_l, "hx_u": q.hard.x_u}
    for key, v in vectors.items():
        assert np.array_equal(saved[f"p{i}_{key}"], v), key
    sol = mpc.solve(x0, ref, car, radius)
    assert np.allclose(sol.states, saved[f"p{i}_states"], rtol=0.0, atol=1e-12)
    assert np.allclose(sol.inputs, saved[f"p{i}_inputs"], rtol=0.0, atol=1e-12)
    assert sol.max_slack == pytest.approx(float(saved[f"p{i}_max_slack"]), abs=1e-12)
    hard = mpc.hard_qp()  # what benchmarks hand to OSQP: this cycle's hard QP
    assert np.array_equal(hard["c"], q.hard.c) and np.array_equal(hard["h_u"], q.hard.h_u)
    # The default backend (sparse_ldlt) solves the same QP to the same answer within its tolerance.
    ldlt = TrackingMpc(model, autopilot_bounded(cfg)).solve(x0, ref, car, radius)
    assert np.max(np.abs(ldlt.inputs[:, :2] - saved[f"p{i}_inputs"][:, :2])) < 1e-6  # rad
    assert np.max(np.abs(ldlt.states - saved[f"p{i}_states"])) < 1e-6


def test_both_kinds_of_problem_are_in_the_saved_set(saved):
    slack = [float(saved[f"p{i}_max_slack"]) for i in range(len(VARIANTS))]
    assert min(slack) == 0.0 and max(slack) > 1e-3  # hard-feasible and soft solves both compared


def test_the_layout_names_every_column_once():
    lay = qp_layout(7)
    cols = np.r_[lay.iu.ravel(), lay.states, lay.slacks]
    assert np.array_equal(np.sort(cols), np.arange(lay.nz))
    assert lay.slack(Slack.Z).shape == (7,) and np.all(lay.isl[1:, Slack.Z] == lay.slack(Slack.Z))
    assert len(lay.slacks) == 7 * NS + 1


@pytest.mark.parametrize("sides", [0, 16])
def test_each_soft_row_softens_its_box_with_its_named_slack(sides):
    cfg = PlannerConfig().mpc
    cfg = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, disk_polygon_sides=sides))
    qp = build_qp(discrete_model(PlannerConfig().model, cfg.dt_s), cfg)
    lay, spec = qp.layout, soft_rows(cfg.limits)
    g = qp.g[qp.box_rows].toarray()
    for k in range(1, lay.horizon + 1):
        for j, row in enumerate(spec):
            r = g[(k - 1) * len(spec) + j]
            assert all(r[lay.ix[k, s]] == c for s, c in zip(row.states, row.coefs))
            assert r[lay.isl[k, row.slack]] == row.sign
            assert np.count_nonzero(r) == len(row.states) + 1
    by_state = {(r.states[0], r.slack) for r in spec if r.is_box}
    assert {(IVX, Slack.V_XY), (IVY, Slack.V_XY), (IZ, Slack.Z)} <= by_state
    # The hard QP bounds the same states by the same numbers.
    # (the velocity polygon's faces normal to the axes sit at its apothem, v_max cos(pi/sides); boxes at v_max)
    hard_v = qp.hard.x_u[qp.hard.ix[1:, IVX]]
    apothem = cfg.limits.v_xy_max_m_s * (math.cos(math.pi / sides) if sides else 1.0)
    assert np.allclose(hard_v, apothem, rtol=0, atol=1e-12)
    assert np.all(qp.hard.x_l[qp.hard.ix[1:, IZ]] == cfg.limits.z_min_m)


def test_builders_name_the_argument_with_a_wrong_shape():
    cfg = PlannerConfig().mpc
    model = discrete_model(PlannerConfig().model, cfg.dt_s)
    qp = build_qp(model, cfg)
    with pytest.raises(PlanningError, match="reference must have shape"):
        qp_instance(qp, model, np.zeros(10), np.zeros((5, 10)), np.zeros(2), 1.0)
    with pytest.raises(PlanningError, match=r"model\.b must have shape"):
        build_qp(dataclasses.replace(model, b=np.zeros((10, 2))), cfg)
    with pytest.raises(PlanningError, match="horizon"):
        build_qp(model, dataclasses.replace(cfg, horizon=0))


@pytest.mark.parametrize("sides", [4, 6, 8, 16])
def test_total_limits_are_inscribed_polygons_whose_axis_faces_are_hard_bounds(sides):
    cfg = PlannerConfig().mpc
    cfg = dataclasses.replace(cfg, horizon=5, limits=dataclasses.replace(cfg.limits, disk_polygon_sides=sides))
    qp = build_qp(discrete_model(PlannerConfig().model, cfg.dt_s), cfg)
    h, n = qp.hard, cfg.horizon
    axis_faces = 2 if sides % 4 == 0 else 1  # faces normal to an axis: variable bounds
    per_disk = sides // 2 - axis_faces
    # speed, tilt and tilt rate: their other faces are two-sided rows, then the terminal polygon.
    assert h.terminal_rows == slice(3 * per_disk * n, 3 * per_disk * n + cfg.terminal_polygon_sides)
    faces = h.g[: h.terminal_rows.start].tocsr()
    assert np.all(np.diff(faces.indptr) == 2) and faces.shape[0] == 3 * per_disk * n  # two states per face
    ap = cfg.limits.tilt_max_rad * math.cos(math.pi / sides)
    tilt = [i for i in range(faces.shape[0]) if set(faces[i].indices) <= set(h.ix[1:, [ITH, IPHI]].ravel())
            and faces[i].nnz == 2]
    assert len(tilt) == per_disk * n and np.allclose(h.h_u[tilt], ap) and np.allclose(h.h_l[tilt], -ap)
    assert np.allclose(h.x_u[h.ix[1:, ITH]], ap) and np.allclose(h.x_l[h.ix[1:, ITH]], -ap)  # the face normal to x
    # Every corner of the polygon is on the disk: nothing inside it exceeds the total limit.
    ang = np.pi / sides * (2 * np.arange(sides) + 1)
    corners = cfg.limits.tilt_max_rad * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for row in soft_rows(cfg.limits):
        if row.slack is Slack.TILT and len(row.states) == 2:
            v = corners @ np.array(row.coefs)
            assert np.max(v) <= ap + 1e-12 and np.isclose(np.max(v), ap)


def test_the_polygon_sides_must_be_zero_or_even():
    from companion.config import ChaseConfig, ConfigError, check, from_dict

    with pytest.raises(ConfigError, match="disk_polygon_sides"):
        check(from_dict(ChaseConfig, {"planner": {"mpc": {"limits": {"disk_polygon_sides": 7}}}}))
