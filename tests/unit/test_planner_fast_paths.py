"""The planner's in-place and Python-float fast paths give the very same numbers as the plain forms.

Issue 11/10 (branch cycle2): the cycle writes the QP's vectors in place, builds the reference from
one stacked matmul and samples setpoints from two knots as floats. Each is compared here, bit for
bit, with the straightforward form it replaced (the QP builders of `planner.tracking_qp`, the
separate stacks of `planner.min_jerk`, the whole-plan arrays of the old `sample_plan`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from planner.config import PlannerConfig, with_flavour_tuning
from planner.min_jerk import MinJerkBasis, quad_boundary_state, reference_from_samples, reference_from_stacked
from planner.planner import Planner
from planner.setpoint import sample_plan
from planner.tracking_qp import qp_instance
from planner.types import IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, CarMeasurement


def _chase(cfg: PlannerConfig, cycles: int = 40) -> tuple[Planner, list]:
    """A planner fed a car turning at 0.5 rad/s at 4 m/s, starting 1 m off; every result."""
    planner = Planner(cfg)
    x = np.zeros(10)
    x[IX], x[IZ] = 1.0, cfg.follow_height_m
    out = []
    for k in range(cycles):
        t = k * cfg.mpc.dt_s
        ang = 0.5 * t
        car = CarMeasurement(t, np.array([8.0 * np.sin(ang), 8.0 - 8.0 * np.cos(ang)]),
                             np.array([4.0 * np.cos(ang), 4.0 * np.sin(ang)]), ang, 0.5)
        planner.update_car(car)
        res = planner.plan(t, x)
        out.append(res)
        x = res.states[1]
    return planner, out


def test_the_solve_writes_the_same_hard_qp_vectors_as_the_builders():
    for cfg in (PlannerConfig(), with_flavour_tuning(PlannerConfig(), "ardupilot")):
        planner, results = _chase(cfg, 10)
        res = results[-1]
        mpc = planner.mpc
        reference, x0, _ = mpc._last
        centre = res.prediction.p_m[0]
        ref_qp = qp_instance(mpc.qp, mpc.model, x0, reference, centre, res.prediction.bf_radius_m)
        # The last solve's own vectors: recompute them with the same inputs and compare.
        mpc.solve(x0, reference, centre, res.prediction.bf_radius_m)
        assert np.array_equal(mpc._c_hard, ref_qp.hard.c)
        assert np.array_equal(mpc._b, ref_qp.b)
        assert np.array_equal(mpc._hu_hard, ref_qp.hard.h_u)
        hard = mpc.hard_qp()
        assert np.array_equal(hard["c"], ref_qp.hard.c) and np.array_equal(hard["h_u"], ref_qp.hard.h_u)


def test_the_stacked_reference_is_the_separate_stacks_reference():
    rng = np.random.default_rng(3)
    basis = MinJerkBasis(20, 0.04)
    for _ in range(20):
        boundary = rng.normal(scale=3.0, size=(6, 3))
        p, v, a, j = basis.sample(boundary[:3], boundary[3:])
        assert np.array_equal(reference_from_stacked(basis.samples(boundary), 9.81),
                              reference_from_samples(p, v, a, j, 9.81))


def test_planner_reference_is_the_quintic_from_the_quad_boundary_state():
    cfg = PlannerConfig()
    planner, results = _chase(cfg)
    basis = MinJerkBasis(cfg.mpc.horizon, cfg.mpc.dt_s)
    g = cfg.model.g_m_s2
    for res in results[5:]:
        x0, pred = res.states[0], res.prediction
        end = np.array([[*pred.p_m[-1], cfg.follow_height_m], [*pred.v_m_s[-1], 0.0], [*pred.a_m_s2[-1], 0.0]])
        expected = reference_from_samples(*basis.sample(quad_boundary_state(x0, g), end), g)
        assert np.array_equal(planner.reference(x0, pred, far=False), expected)


def _sample_plan_whole_arrays(plan, t_s, mass_kg, g_m_s2, accel_lead_s=0.0):
    """`sample_plan` as it was: the acceleration of every knot, the Hermite on numpy rows."""
    def hermite(y0, m0, y1, m1, h, s):
        s2, s3 = s * s, s * s * s
        return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * m0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * m1

    def knot(t):
        n, h = plan.inputs.shape[0], plan.dt_s
        tau = min(max(t - plan.t0_s, 0.0), n * h)
        k = min(int(tau // h), n - 1)
        return k, (tau - k * h) / h

    x, n, h = plan.states, plan.inputs.shape[0], plan.dt_s
    k, s = knot(t_s)
    acc = np.empty((n + 1, 3))
    acc[:, 0] = g_m_s2 * x[:, ITH]
    acc[:, 1] = -g_m_s2 * x[:, IPHI]
    az = plan.inputs[:, 2] / mass_kg - g_m_s2
    acc[:n, 2] = az
    acc[n, 2] = az[-1]
    p = hermite(x[k, [IX, IY, IZ]], x[k, [IVX, IVY, IVZ]], x[k + 1, [IX, IY, IZ]], x[k + 1, [IVX, IVY, IVZ]], h, s)
    v = hermite(x[k, [IVX, IVY, IVZ]], acc[k], x[k + 1, [IVX, IVY, IVZ]], acc[k + 1], h, s)
    if accel_lead_s != 0.0:
        k, s = knot(t_s + accel_lead_s)
    a = (1.0 - s) * acc[k] + s * acc[k + 1]
    a[2] = acc[k, 2]
    return p, v, a


def test_sample_plan_is_the_whole_array_form_bit_for_bit():
    cfg = dataclasses.replace(PlannerConfig())
    _, results = _chase(cfg, 12)
    plan = results[-1]
    checked = 0
    for dt in np.linspace(-0.05, 0.9, 41):
        for lead in (0.0, 0.04, 0.85):
            got = sample_plan(plan, plan.t0_s + dt, 1.5, 9.81, lead)
            for mine, theirs in zip((got.p_m, got.v_m_s, got.a_m_s2), _sample_plan_whole_arrays(plan, plan.t0_s + dt,
                                                                                                 1.5, 9.81, lead)):
                assert mine.shape == (3,) and np.array_equal(mine, theirs)
                checked += 1
    assert checked == 41 * 3 * 3
