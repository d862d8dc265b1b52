"""The paper's tracking MPC (section III-C) as one sparse QP solved by PIQP.

The QP itself (decision vector, cost, dynamics, soft boxes, terminal polygon, bounds) is built by
the pure builders of `planner.tracking_qp` into a frozen `QpData`; this module only solves it.

Up to three PIQP solvers are set up once, and each cycle updates vectors only (x0, reference,
terminal offsets). The *box* QP is solved first: the hard QP (no slacks: the state boxes become
plain variable bounds, which PIQP handles at almost no cost) without the total-limit polygons'
diagonal faces, so the x and y axes stay decoupled (the coupling rows cost ~50 % of the QP time
in fill). Its feasible set contains the hard QP's, so when its minimiser satisfies those faces
(most cycles: the plan is not at a diagonal limit) it IS the hard QP's minimiser. Otherwise the
*hard* QP with the faces is solved, and only when that is infeasible (or fails) the *soft* QP.
With an exact penalty all have the same minimiser whenever the hard problem is feasible, so this
changes nothing but the time, and "slack is zero whenever the hard problem is feasible" holds
by construction. PIQP is imported here
and nowhere else. The solve time reported is PIQP's own (``info.run_time``): the planner reads
no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import piqp

from planner.config import MpcConfig
from planner.errors import PlanningError
from planner.fallback import finite
from planner.model import DiscreteModel
from planner.tracking_qp import NX, FloatArray, IntArray, QpData, build_qp, dynamics_rhs, linear_cost

SLACK_TOL = 1.0e-6  # a slack above this means the hard problem was infeasible
FACE_TOL = 1.0e-6  # the box QP's plan may cross a polygon face by this fraction of its apothem (PIQP's accuracy)
DEFAULT_KKT_SOLVER = "sparse_ldlt"  # the fastest measured at N = 20, 40, 80 (benchmarks/planner_timing.py)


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
        PIQP KKT backend (a ``piqp.KKTSolver`` name; docs/method.md: the default is the fastest
        measured).
    """

    def __init__(self, model: DiscreteModel, cfg: MpcConfig, kkt_solver: str = DEFAULT_KKT_SOLVER) -> None:
        self.cfg = cfg
        self.model = model
        self.n = cfg.horizon
        self.qp: QpData = build_qp(model, cfg)
        q, h = self.qp, self.qp.hard
        # (reference, x0, terminal h_u) of the last solve, for `hard_qp`.
        self._last: tuple[FloatArray, FloatArray, FloatArray] = (np.zeros((self.n + 1, NX)), np.zeros(NX),
                                                                 q.h_u[q.terminal_rows].copy())
        # Per-cycle data written in place into the hard QP's own vectors (issue 11: time): its columns
        # of the reference cost, the first stage's dynamics rows, the terminal rows of h_u. No soft
        # vectors unless the hard QP fails.
        self._hard_state_cols = h.ix[1:].ravel()
        self._hard_ix = h.ix[1:]  # (N, NX): the solution's states, x_1..x_N
        self._hard_iu = h.iu  # (N, NU)
        # -Q per stage: the cost's -(r_k * q) is r_k * (-q) exactly (IEEE negation is exact).
        self._neg_q_weights = -np.vstack([np.tile(q.q_stage, (self.n - 1, 1)), q.q_term])
        self._qref = np.empty((self.n, NX))
        self._c_hard = h.c.copy()
        self._hu_hard = h.h_u.copy()  # its terminal rows are written per cycle
        self._hu_term = self._hu_hard[h.terminal_rows]  # a view: written in place
        self._apothem = q.apothem_factor
        self._b = q.b.copy()
        self._b_head = self._b[:NX]  # a view: A x0 + c, written in place
        self._b0 = model.c.copy()
        self._model_a = np.ascontiguousarray(model.a)
        self.solver = self._new_solver(kkt_solver)
        self.solver.setup(q.p, q.c, q.a, q.b, q.g, q.h_l, q.h_u, q.x_l, q.x_u)
        self.hard_solver = self._new_solver(kkt_solver)
        self.hard_solver.setup(h.p, h.c, h.a, q.b, h.g, h.h_l, h.h_u, h.x_l, h.x_u)
        # The polygons' diagonal faces (hard QP rows before the terminal rows) and the box QP without them.
        nf = h.terminal_rows.start
        faces = h.g[:nf].tocoo()  # two states per face: |z[a]*c_a + z[b]*c_b| <= apothem, row by row
        if not np.array_equal(h.h_l[:nf], -h.h_u[:nf]):
            raise PlanningError("the total-limit polygons' faces must be symmetric (h_l = -h_u)")
        order = np.lexsort((faces.col, faces.row))
        self._face_cols = faces.col[order].reshape(nf, 2).T.astype(np.intp)
        # Divided by the apothem: every face then reads |v| <= 1.
        self._face_coefs = faces.data[order].reshape(nf, 2).T / h.h_u[:nf]
        self.box_solver = self.hard_solver
        if nf:
            t = h.terminal_rows
            self.box_solver = self._new_solver(kkt_solver)
            self.box_solver.setup(h.p, h.c, h.a, q.b, h.g[t], h.h_l[t], h.h_u[t], h.x_l, h.x_u)
        self.solvers: tuple[Any, ...] = tuple(dict.fromkeys((self.box_solver, self.hard_solver, self.solver)))

    def _new_solver(self, kkt_solver: str) -> Any:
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
        # The small vectors tested as Python floats, the reference by its sum (issue 11: time).
        if not (all(map(math.isfinite, x0.tolist())) and all(map(math.isfinite, car_p_m.tolist()))
                and finite(reference)):
            raise PlanningError("mpc.solve: non-finite input")
        if not bf_radius_m > 0.0:
            raise PlanningError(f"mpc.solve: terminal radius must be positive, got {bf_radius_m}")

        q = self.qp
        # The hard QP's vectors, in place, as `linear_cost` / `dynamics_rhs` / `terminal_bounds` make them
        # for the soft one (the same floating-point operations: the plans are bit for bit the same).
        c_hard = self._c_hard
        qref = np.multiply(reference[1:], self._neg_q_weights, out=self._qref)
        c_hard[self._hard_state_cols] = qref.reshape(-1)
        b = self._b
        head = np.matmul(self._model_a, x0, out=self._b_head)
        np.add(head, self._b0, out=head)
        hu_term = np.matmul(q.normals, car_p_m, out=self._hu_term)
        np.add(hu_term, bf_radius_m * self._apothem, out=hu_term)
        self._last = (reference.copy(), x0.copy(), hu_term.copy())
        iterations, solve_time = 0, 0.0
        infeasible = False
        if self.box_solver is not self.hard_solver:
            ok, z, iterations, solve_time, infeasible = self._run(self.box_solver, c_hard, b, hu_term)
            if ok and self._inside_faces(z):
                return self._solution(x0, z, iterations, solve_time)
        if not infeasible:  # the box QP infeasible: so is the hard one (a subset of it)
            ok, z, it, st, _ = self._run(self.hard_solver, c_hard, b, self._hu_hard)
            iterations, solve_time = iterations + it, solve_time + st
            if ok:
                return self._solution(x0, z, iterations, solve_time)
        # Hard problem infeasible (or the solve failed): the softened QP is always feasible.
        c = linear_cost(q, reference)
        h_u = q.h_u.copy()
        h_u[q.terminal_rows] = hu_term
        self.solver.update(c=c, b=b, h_u=h_u)
        status = self.solver.solve()
        res = self.solver.result
        info = res.info
        iterations += int(info.iter)
        solve_time += float(info.run_time)  # PIQP's update + solve time, s, summed over the solvers run
        z = np.asarray(res.x)
        if not (status == piqp.PIQP_SOLVED and np.isfinite(z).all()):
            return QpSolution(False, str(status), None, None, math.inf, iterations, solve_time)
        lay = q.layout
        return QpSolution(
            True, "solved", self._states(x0, z, lay.ix), z[lay.iu], float(np.max(z[lay.slacks])), iterations,
            solve_time,
        )

    def _solution(self, x0: np.ndarray, z: np.ndarray, iterations: int, solve_time: float) -> QpSolution:
        """The hard (or box) QP's solution ``z`` as a plan: x0 then x_1..x_N, the inputs; no slack."""
        states = np.empty((self.n + 1, NX))
        states[0] = x0
        states[1:] = z[self._hard_ix]
        return QpSolution(True, "solved", states, z.take(self._hard_iu), 0.0, iterations, solve_time)

    @staticmethod
    def _run(solver: Any, c: np.ndarray, b: np.ndarray, h_u: np.ndarray) -> tuple[bool, np.ndarray, int, float, bool]:
        """Update and solve one PIQP solver: (solved with a finite z, z, iterations, PIQP's time, primal infeasible)."""
        solver.update(c=c, b=b, h_u=h_u)
        status = solver.solve()
        res = solver.result
        z = np.asarray(res.x)
        info = res.info
        ok = status == piqp.PIQP_SOLVED and finite(z)
        return ok, z, int(info.iter), float(info.run_time), status == piqp.PIQP_PRIMAL_INFEASIBLE

    def _inside_faces(self, z: np.ndarray) -> bool:
        """The box QP's ``z`` satisfies every polygon face (within `FACE_TOL`)."""
        cols, coefs = self._face_cols, self._face_coefs
        v = z.take(cols[0]) * coefs[0] + z.take(cols[1]) * coefs[1]
        return float(np.abs(v).max()) <= 1.0 + FACE_TOL

    def _states(self, x0: np.ndarray, z: np.ndarray, index: IntArray) -> np.ndarray:
        states = np.empty((self.n + 1, NX))
        states[0] = x0
        states[1:] = z[index[1:]]
        return states

    # -------------------------------------------------------------------------- accessors
    def hard_qp(self) -> dict[str, Any]:
        """The hard QP as last solved, ``min 1/2 z'Pz + c'z, A z = b, h_l <= G z <= h_u, x_l <= z <= x_u``.

        For benchmarks that hand the very same problem to another solver; ``iu0`` indexes the
        first input in ``z``.
        """
        h = self.qp.hard
        reference, x0, hu_term = self._last
        c = linear_cost(self.qp, reference)
        b = dynamics_rhs(self.qp, self.model, x0)
        h_u = h.h_u.copy()
        h_u[h.terminal_rows] = hu_term
        return {
            "P": h.p, "c": c[h.keep].copy(), "A": h.a, "b": b.copy(), "G": h.g, "h_l": h.h_l.copy(),
            "h_u": h_u, "x_l": h.x_l, "x_u": h.x_u, "iu0": h.iu[0].copy(),
        }
