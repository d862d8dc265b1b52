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
from planner.tracking_qp import NX, FloatArray, IntArray, QpData, build_qp, dynamics_rhs, linear_cost, terminal_bounds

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
        # Per-cycle data written straight into the hard QP's own vectors (its columns of the
        # reference cost; the first stage's dynamics rows): no soft vectors unless the hard QP fails.
        self._hard_state_cols = h.ix[1:].ravel()
        self._q_weights = np.vstack([np.tile(q.q_stage, (self.n - 1, 1)), q.q_term])
        self._c_hard = h.c.copy()
        self._hu_hard = h.h_u.copy()  # its terminal rows are written per cycle
        self._b = q.b.copy()
        self._b0 = model.c.copy()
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
        if not (finite(x0) and finite(reference) and finite(car_p_m)):
            raise PlanningError("mpc.solve: non-finite input")
        if not bf_radius_m > 0.0:
            raise PlanningError(f"mpc.solve: terminal radius must be positive, got {bf_radius_m}")

        q, hard = self.qp, self.qp.hard
        # The hard QP's vectors, as `linear_cost` / `dynamics_rhs` make them for the soft one.
        c_hard = self._c_hard
        c_hard[self._hard_state_cols] = -(reference[1:] * self._q_weights).ravel()
        b = self._b
        b[:NX] = self.model.a @ x0 + self._b0
        hu_term = terminal_bounds(q, car_p_m, bf_radius_m)
        self._last = (reference.copy(), x0.copy(), hu_term)
        iterations, solve_time = 0, 0.0
        infeasible = False
        if self.box_solver is not self.hard_solver:
            ok, z, it, st, infeasible = self._run(self.box_solver, c=c_hard, b=b, h_u=hu_term)
            iterations, solve_time = it, st
            if ok and self._inside_faces(z):
                return QpSolution(True, "solved", self._states(x0, z, hard.ix), z[hard.iu], 0.0, iterations, solve_time)
        if not infeasible:  # the box QP infeasible: so is the hard one (a subset of it)
            hu_hard = self._hu_hard
            hu_hard[hard.terminal_rows] = hu_term
            ok, z, it, st, _ = self._run(self.hard_solver, c=c_hard, b=b, h_u=hu_hard)
            iterations, solve_time = iterations + it, solve_time + st
            if ok:
                return QpSolution(True, "solved", self._states(x0, z, hard.ix), z[hard.iu], 0.0, iterations, solve_time)
        # Hard problem infeasible (or the solve failed): the softened QP is always feasible.
        c = linear_cost(q, reference)
        h_u = q.h_u.copy()
        h_u[q.terminal_rows] = hu_term
        self.solver.update(c=c, b=b, h_u=h_u)
        status = self.solver.solve()
        res = self.solver.result
        iterations += int(res.info.iter)
        solve_time += float(res.info.run_time)  # PIQP's update + solve time, s, summed over the solvers run
        z = np.asarray(res.x)
        if not (status == piqp.PIQP_SOLVED and np.isfinite(z).all()):
            return QpSolution(False, str(status), None, None, math.inf, iterations, solve_time)
        lay = q.layout
        return QpSolution(
            True, "solved", self._states(x0, z, lay.ix), z[lay.iu], float(np.max(z[lay.slacks])), iterations,
            solve_time,
        )

    @staticmethod
    def _run(solver: Any, **update: np.ndarray) -> tuple[bool, np.ndarray, int, float, bool]:
        """Update and solve one PIQP solver: (solved with a finite z, z, iterations, PIQP's time, primal infeasible)."""
        solver.update(**update)
        status = solver.solve()
        res = solver.result
        z = np.asarray(res.x)
        ok = status == piqp.PIQP_SOLVED and finite(z)
        return ok, z, int(res.info.iter), float(res.info.run_time), status == piqp.PIQP_PRIMAL_INFEASIBLE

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
