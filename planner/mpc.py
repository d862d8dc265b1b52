"""The paper's tracking MPC (section III-C) as one sparse QP solved by PIQP.

Decision vector, stage by stage so PIQP's sparse solver sees the multistage structure::

    z = [u_0, x_1, s_1 | u_1, x_2, s_2 | ... | u_{N-1}, x_N, s_N | s_f]

(``x_0`` is the measured state, not a variable: it enters the first dynamics row's right-hand side.)

``s_k`` (5 per stage) soften the stage's state boxes (horizontal speed, vertical speed, tilt,
tilt rate, altitude) and ``s_f`` the terminal polygon (DESIGN.md §3): a regular M-gon inscribed
in ``B_f = {|p - p_car| <= V*N*dt}``. Every slack costs an exact (large) L1 plus a small L2
penalty, so the QP is always feasible and the slacks are zero whenever the hard problem is.

Two PIQP solvers are set up once, and each cycle updates vectors only (x0, reference, terminal
offsets). The *hard* QP (no slacks: the state boxes become plain variable bounds, which PIQP
handles at almost no cost) is solved first; only when it is infeasible (or fails) is the
*soft* QP solved. With an exact penalty both have the same minimiser whenever the hard problem
is feasible, so this changes nothing but the time (the hard QP is ~2.5x cheaper), and "slack
is zero whenever the hard problem is feasible" holds by construction. PIQP is imported here
and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import piqp
import scipy.sparse as sp

from planner.config import MpcConfig
from planner.errors import PlanningError
from planner.model import DiscreteModel
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_INPUTS, N_STATES

NX, NU = N_STATES, N_INPUTS
NS = 5  # slacks per stage: |v_xy|, |v_z|, |tilt|, |tilt rate|, altitude
SLACK_TOL = 1.0e-6  # a slack above this means the hard problem was infeasible


@dataclass(frozen=True, slots=True)
class QpSolution:
    """What one QP solve returns, before fallbacks are considered."""

    ok: bool
    status: str
    states: np.ndarray | None
    inputs: np.ndarray | None
    max_slack: float
    iterations: int
    solve_time_s: float


class TrackingMpc:
    """Sparse tracking MPC, set up once for a model and a configuration.

    Parameters
    ----------
    model : DiscreteModel
        ``X+ = A X + B U + c`` at ``cfg.dt_s``.
    cfg : MpcConfig
        Horizon, limits, weights, solver settings.
    kkt_solver : str
        PIQP KKT backend: ``"sparse_multistage"`` (default, exploits the stage structure) or
        ``"sparse_ldlt"``.
    """

    def __init__(self, model: DiscreteModel, cfg: MpcConfig, kkt_solver: str = "sparse_multistage"):
        if cfg.horizon < 1:
            raise PlanningError(f"mpc.horizon must be >= 1, got {cfg.horizon}")
        if abs(model.dt_s - cfg.dt_s) > 1e-12:
            raise PlanningError("model and MPC step differ")
        if cfg.terminal_polygon_sides < 3:
            raise PlanningError("mpc.terminal_polygon_sides must be >= 3")
        self.cfg = cfg
        self.model = model
        self.n = cfg.horizon
        self._layout()
        self._build(kkt_solver)

    # ----------------------------------------------------------------------------- layout
    def _layout(self) -> None:
        n = self.n
        # Index of x_k (k = 1..N; row 0 unused: x_0 is data), u_k (k = 0..N-1), s_k (k = 1..N).
        self.ix = np.zeros((n + 1, NX), dtype=int)
        self.iu = np.zeros((n, NU), dtype=int)
        self.isl = np.zeros((n + 1, NS), dtype=int)
        k_off = 0
        for k in range(n):
            self.iu[k] = np.arange(k_off, k_off + NU)
            k_off += NU
            self.ix[k + 1] = np.arange(k_off, k_off + NX)
            k_off += NX
            self.isl[k + 1] = np.arange(k_off, k_off + NS)
            k_off += NS
        self.isf = k_off
        self.nz = k_off + 1

    # ------------------------------------------------------------------------------ build
    def _build(self, kkt_solver: str) -> None:
        cfg, lim, cost, n = self.cfg, self.cfg.limits, self.cfg.cost, self.n
        m = self.model
        nz = self.nz

        q = np.zeros(NX)
        q[[IX, IY]] = cost.q_pos
        q[[IVX, IVY]] = cost.q_vel
        q[[ITH, IPHI]] = cost.q_tilt
        q[[IDTH, IDPHI]] = cost.q_tilt_rate
        q[IZ] = cost.q_z
        q[IVZ] = cost.q_vz
        r = np.array([cost.r_tilt_cmd, cost.r_tilt_cmd, cost.r_thrust])
        pdiag = np.zeros(nz)
        self._q_stage = q
        self._q_term = q * cost.terminal_factor
        for k in range(1, n + 1):
            pdiag[self.ix[k]] = self._q_term if k == n else q
        for k in range(n):
            pdiag[self.iu[k]] = r
        pdiag[self.isl[1:].ravel()] = cost.slack_l2
        pdiag[self.isf] = cost.slack_l2
        self._p = sp.diags(pdiag, format="csc")
        self._c = np.zeros(nz)
        self._c[self.isl[1:].ravel()] = cost.slack_l1
        self._c[self.isf] = cost.slack_l1
        self._c[self.iu.ravel()] = np.tile(-r * m.u_hover, n)  # (u - u_hover)' R (u - u_hover)
        self._ix_flat = self.ix[1:].ravel()

        # Equalities: x_1 - B u_0 = A x_0 + c; x_{k+1} - A x_k - B u_k = c.
        rows, cols, vals = [], [], []

        def put(r0, cidx, block):
            rr, cc = np.nonzero(block)
            rows.extend(r0 + rr)
            cols.extend(cidx[cc])
            vals.extend(block[rr, cc])

        for k in range(n):
            r0 = NX * k
            put(r0, self.ix[k + 1], np.eye(NX))
            if k > 0:
                put(r0, self.ix[k], -m.a)
            put(r0, self.iu[k], -m.b)
        n_eq = NX * n
        self._a_eq = sp.csc_matrix((vals, (rows, cols)), shape=(n_eq, nz))
        self._b_eq = np.tile(m.c, n)

        # Softened inequalities, stage by stage: x_i -/+ s <= / >= bound.
        rows, cols, vals, hl, hu = [], [], [], [], []
        row = 0
        boxes = (
            (IVX, 0, lim.v_xy_max_m_s),
            (IVY, 0, lim.v_xy_max_m_s),
            (IVZ, 1, lim.v_z_max_m_s),
            (ITH, 2, lim.tilt_max_rad),
            (IPHI, 2, lim.tilt_max_rad),
            (IDTH, 3, lim.tilt_rate_max_rad_s),
            (IDPHI, 3, lim.tilt_rate_max_rad_s),
        )
        for k in range(1, n + 1):
            for i_state, i_slack, bound in boxes:
                # x - s <= bound
                rows += [row, row]
                cols += [self.ix[k, i_state], self.isl[k, i_slack]]
                vals += [1.0, -1.0]
                hl.append(-np.inf)
                hu.append(bound)
                row += 1
                # x + s >= -bound
                rows += [row, row]
                cols += [self.ix[k, i_state], self.isl[k, i_slack]]
                vals += [1.0, 1.0]
                hl.append(-bound)
                hu.append(np.inf)
                row += 1
            # z_min <= z + s ; z - s <= z_max (the terminal altitude band is the same box)
            rows += [row, row]
            cols += [self.ix[k, IZ], self.isl[k, 4]]
            vals += [1.0, 1.0]
            hl.append(lim.z_min_m)
            hu.append(np.inf)
            row += 1
            rows += [row, row]
            cols += [self.ix[k, IZ], self.isl[k, 4]]
            vals += [1.0, -1.0]
            hl.append(-np.inf)
            hu.append(lim.z_max_m)
            row += 1
        # Terminal polygon: n_i . p_N - s_f <= n_i . p_car + R cos(pi/M).
        sides = cfg.terminal_polygon_sides
        ang = 2.0 * np.pi * np.arange(sides) / sides
        self._normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        self._apothem_factor = math.cos(math.pi / sides)
        self._term_rows = np.arange(row, row + sides)
        for i in range(sides):
            rows += [row, row, row]
            cols += [self.ix[n, IX], self.ix[n, IY], self.isf]
            vals += [self._normals[i, 0], self._normals[i, 1], -1.0]
            hl.append(-np.inf)
            hu.append(0.0)
            row += 1
        self._g = sp.csc_matrix((vals, (rows, cols)), shape=(row, nz))
        self._hl = np.array(hl)
        self._hu = np.array(hu)

        # Hard bounds: inputs inside U, slacks >= 0, states free.
        xl = np.full(nz, -np.inf)
        xu = np.full(nz, np.inf)
        tc = lim.tilt_cmd_max_rad
        mg = m.u_hover[2]
        for k in range(n):
            xl[self.iu[k]] = [-tc, -tc, lim.thrust_min_ratio * mg]
            xu[self.iu[k]] = [tc, tc, lim.thrust_max_ratio * mg]
        xl[self.isl[1:].ravel()] = 0.0
        xl[self.isf] = 0.0
        self._xl, self._xu = xl, xu

        self.solver = self._new_solver(kkt_solver)
        self.solver.setup(self._p, self._c, self._a_eq, self._b_eq, self._g, self._hl, self._hu, self._xl, self._xu)

        # The hard QP: slack columns dropped, state boxes as variable bounds, terminal rows kept.
        keep = np.ones(nz, dtype=bool)
        keep[self.isl[1:].ravel()] = False
        keep[self.isf] = False
        self._keep = keep
        hard_index = np.cumsum(keep) - 1
        self._hix_flat = hard_index[self._ix_flat]
        self._hiu = hard_index[self.iu]
        self._hix = hard_index[self.ix]
        xl_h, xu_h = xl[keep].copy(), xu[keep].copy()
        for k in range(1, n + 1):
            for i_state, _, bound in boxes:
                xl_h[self._hix[k, i_state]] = -bound
                xu_h[self._hix[k, i_state]] = bound
            xl_h[self._hix[k, IZ]] = lim.z_min_m
            xu_h[self._hix[k, IZ]] = lim.z_max_m
        self._c_hard = self._c[keep].copy()
        self._hu_hard = self._hu[self._term_rows].copy()
        self._hard_matrices = (
            self._p[keep][:, keep].tocsc(),
            self._a_eq[:, keep].tocsc(),
            self._g[self._term_rows][:, keep].tocsc(),
            xl_h,
            xu_h,
        )
        p_h, a_h, g_h, _, _ = self._hard_matrices
        self.hard_solver = self._new_solver(kkt_solver)
        self.hard_solver.setup(p_h, self._c_hard, a_h, self._b_eq, g_h, np.full(sides, -np.inf), self._hu_hard, xl_h, xu_h)

    def _new_solver(self, kkt_solver: str):
        solver = piqp.SparseSolver()
        s = solver.settings
        cfg = self.cfg.solver
        s.eps_abs = cfg.eps_abs
        s.eps_rel = cfg.eps_rel
        s.eps_duality_gap_abs = cfg.eps_duality_gap_abs
        s.eps_duality_gap_rel = cfg.eps_duality_gap_rel
        s.max_iter = cfg.max_iter
        s.preconditioner_iter = cfg.preconditioner_iter
        s.verbose = False
        s.compute_timings = True  # the solve time reported is PIQP's own: the planner reads no clock
        try:
            s.kkt_solver = getattr(piqp.KKTSolver, kkt_solver)
        except AttributeError as exc:
            raise PlanningError(f"unknown PIQP KKT solver {kkt_solver!r}") from exc
        return solver

    # ------------------------------------------------------------------------------ solve
    def solve(self, x0: np.ndarray, reference: np.ndarray, car_p_m: np.ndarray, bf_radius_m: float) -> QpSolution:
        """Solve for the current state, reference (N+1, 10) and terminal disk (centre, radius)."""
        n = self.n
        x0 = np.asarray(x0, dtype=float)
        reference = np.asarray(reference, dtype=float)
        car_p_m = np.asarray(car_p_m, dtype=float)
        if x0.shape != (NX,) or reference.shape != (n + 1, NX) or car_p_m.shape != (2,):
            raise PlanningError(
                f"mpc.solve: expected x0 (10,), reference ({n + 1}, 10), car (2,); "
                f"got {x0.shape}, {reference.shape}, {car_p_m.shape}"
            )
        if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(reference)) and np.all(np.isfinite(car_p_m))):
            raise PlanningError("mpc.solve: non-finite input")
        if not bf_radius_m > 0.0:
            raise PlanningError(f"mpc.solve: terminal radius must be positive, got {bf_radius_m}")

        c = self._c
        qref = reference[1:] * self._q_stage
        qref[-1] = reference[-1] * self._q_term
        c[self._ix_flat] = -qref.ravel()
        self._b_eq[:NX] = self.model.a @ x0 + self.model.c
        self._hu[self._term_rows] = self._normals @ car_p_m + bf_radius_m * self._apothem_factor

        self._c_hard[self._hix_flat] = c[self._ix_flat]
        self._hu_hard[:] = self._hu[self._term_rows]
        self.hard_solver.update(c=self._c_hard, b=self._b_eq, h_u=self._hu_hard)
        status = self.hard_solver.solve()
        res = self.hard_solver.result
        iterations = int(res.info.iter)
        solve_time = float(res.info.run_time)  # PIQP's update + solve time, s
        z = np.asarray(res.x)
        if status == piqp.PIQP_SOLVED and np.all(np.isfinite(z)):
            return QpSolution(
                True, "solved", self._states(x0, z, self._hix), z[self._hiu], 0.0, iterations, solve_time
            )
        # Hard problem infeasible (or the solve failed): the softened QP is always feasible.
        self.solver.update(c=c, b=self._b_eq, h_u=self._hu)
        status = self.solver.solve()
        res = self.solver.result
        iterations += int(res.info.iter)
        solve_time += float(res.info.run_time)
        z = np.asarray(res.x)
        if not (status == piqp.PIQP_SOLVED and np.all(np.isfinite(z))):
            return QpSolution(False, str(status), None, None, math.inf, iterations, solve_time)
        slacks = np.concatenate([z[self.isl[1:].ravel()], [z[self.isf]]])
        return QpSolution(
            True, "solved", self._states(x0, z, self.ix), z[self.iu], float(np.max(slacks)), iterations, solve_time
        )

    def _states(self, x0: np.ndarray, z: np.ndarray, index: np.ndarray) -> np.ndarray:
        states = np.empty((self.n + 1, NX))
        states[0] = x0
        states[1:] = z[index[1:]]
        return states

    # -------------------------------------------------------------------------- accessors
    def hard_qp(self) -> dict:
        """The hard QP as last solved, ``min 1/2 z'Pz + c'z, A z = b, g z <= h_u, x_l <= z <= x_u``.

        For benchmarks that hand the very same problem to another solver; ``iu0`` indexes the
        first input in ``z``.
        """
        p_h, a_h, g_h, xl_h, xu_h = self._hard_matrices
        return {
            "P": p_h, "c": self._c_hard.copy(), "A": a_h, "b": self._b_eq.copy(), "G": g_h,
            "h_u": self._hu_hard.copy(), "x_l": xl_h, "x_u": xu_h, "iu0": self._hiu[0].copy(),
        }
