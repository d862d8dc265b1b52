"""The tracking MPC's QP (paper section III-C), assembled from small pure builders.

Decision vector, stage by stage so a sparse solver sees the multistage structure::

    z = [u_0, x_1, s_1 | u_1, x_2, s_2 | ... | u_{N-1}, x_N, s_N | s_f]

(``x_0`` is the measured state, not a variable: it enters the first dynamics row's right-hand side.)

``s_k`` (one per `Slack`, per stage) soften the stage's state limits (horizontal speed, tilt and
tilt rate as total limits: a regular polygon inscribed in each disk, `disk_rows`; vertical speed and
altitude boxes) and ``s_f`` the terminal polygon (DESIGN.md §3): a regular M-gon
inscribed in ``B_f = {|p - p_car| <= V*N*dt}``. Every slack costs an exact (large) L1 plus a small
L2 penalty, so the QP is always feasible and the slacks are zero whenever the hard problem is.

In PIQP's form: ``min 1/2 z'Pz + c'z`` s.t. ``A z = b``, ``h_l <= G z <= h_u``, ``x_l <= z <= x_u``.
Each builder makes one named part (cost, dynamics, soft boxes, terminal polygon, bounds, the hard
QP) and checks its inputs' shapes; `build_qp` composes them into a frozen `QpData`, and
`qp_instance` fills in one cycle's data (x0, reference, terminal disk). Pure: numpy and scipy only,
after python-control's ``control/optimal.py`` (one small builder per constraint) and
``control/statesp.py::_ssmatrix`` (shapes checked at the boundary, with the argument's name).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from planner.config import CostConfig, LimitsConfig, MpcConfig
from planner.errors import PlanningError
from planner.model import DiscreteModel
from planner.types import IDPHI, IDTH, IPHI, ITH, IVX, IVY, IVZ, IX, IY, IZ, N_INPUTS, N_STATES

NX, NU = N_STATES, N_INPUTS
FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
Sparse = Any  # scipy.sparse.csc_matrix (scipy ships no type information for it)


class Slack(enum.IntEnum):
    """The slack of one stage, by the box it softens (its offset inside ``s_k``)."""

    V_XY = 0  # |(v_x, v_y)| <= v_xy_max (the inscribed polygon)
    V_Z = 1  # |v_z| <= v_z_max
    TILT = 2  # |(theta, phi)| <= tilt_max (the inscribed polygon)
    TILT_RATE = 3  # |(dtheta, dphi)| <= tilt_rate_max (the inscribed polygon)
    Z = 4  # z_min <= z <= z_max


NS = len(Slack)


def checked(x: ArrayLike, shape: tuple[int, ...], name: str, finite: bool = True) -> FloatArray:
    """``x`` as a float array of ``shape``; `PlanningError` naming ``name`` otherwise."""
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise PlanningError(f"{name} must have shape {shape}, got {a.shape}")
    if finite and not np.isfinite(a).all():
        raise PlanningError(f"{name} must be finite")
    return a


# ------------------------------------------------------------------------------ layout
@dataclass(frozen=True)
class QpLayout:
    """Where each variable sits in ``z``.

    ``ix[k]`` the columns of ``x_k`` (k = 1..N; row 0 unused: x_0 is data), ``iu[k]`` of ``u_k``
    (k = 0..N-1), ``isl[k]`` of ``s_k`` (k = 1..N, indexed by `Slack`), ``isf`` of ``s_f``.
    """

    horizon: int
    ix: IntArray  # (N+1, NX)
    iu: IntArray  # (N, NU)
    isl: IntArray  # (N+1, NS)
    isf: int
    nz: int

    @property
    def states(self) -> IntArray:
        """Columns of x_1..x_N, stage-major (N*NX,)."""
        return self.ix[1:].ravel()

    @property
    def slacks(self) -> IntArray:
        """Columns of every slack: s_1..s_N then s_f."""
        cols: IntArray = np.append(self.isl[1:].ravel(), self.isf)
        return cols

    def slack(self, kind: Slack) -> IntArray:
        """Columns of one kind of stage slack, k = 1..N."""
        return self.isl[1:, kind]


def qp_layout(horizon: int) -> QpLayout:
    """The layout of ``z`` for horizon ``N``."""
    if horizon < 1:
        raise PlanningError(f"mpc.horizon must be >= 1, got {horizon}")
    stage = NU + NX + NS
    base = stage * np.arange(horizon)[:, None]
    ix = np.zeros((horizon + 1, NX), dtype=np.intp)
    isl = np.zeros((horizon + 1, NS), dtype=np.intp)
    iu = base + np.arange(NU)
    ix[1:] = base + NU + np.arange(NX)
    isl[1:] = base + NU + NX + np.arange(NS)
    isf = stage * horizon
    return QpLayout(horizon, ix, iu.astype(np.intp), isl, isf, isf + 1)


# ------------------------------------------------------------------------------ cost
def stage_weights(cost: CostConfig) -> tuple[FloatArray, FloatArray]:
    """Diagonals ``(q, r)`` of the stage cost on the state (NX,) and the input (NU,)."""
    q = np.zeros(NX)
    q[[IX, IY]] = cost.q_pos
    q[[IVX, IVY]] = cost.q_vel
    q[[ITH, IPHI]] = cost.q_tilt
    q[[IDTH, IDPHI]] = cost.q_tilt_rate
    q[IZ] = cost.q_z
    q[IVZ] = cost.q_vz
    r = np.array([cost.r_tilt_cmd, cost.r_tilt_cmd, cost.r_thrust])
    return q, r


@dataclass(frozen=True)
class QuadraticCost:
    """``1/2 z'Pz + c'z``; the state reference's part of ``c`` is added per cycle (`linear_cost`)."""

    p: Sparse
    c: FloatArray
    q_stage: FloatArray  # (NX,) state weights, k = 1..N-1
    q_term: FloatArray  # (NX,) state weights at k = N


def quadratic_cost(lay: QpLayout, cost: CostConfig, u_hover: ArrayLike) -> QuadraticCost:
    """Tracking cost ``sum (x-r)'Q(x-r) + (u-u_h)'R(u-u_h)`` (terminal ``Q_f = factor*Q``) plus
    every slack's ``l1*s + l2*s^2/2`` (the exact penalty)."""
    u_h = checked(u_hover, (NU,), "u_hover")
    q, r = stage_weights(cost)
    q_term = q * cost.terminal_factor
    n = lay.horizon
    pdiag = np.zeros(lay.nz)
    for k in range(1, n + 1):
        pdiag[lay.ix[k]] = q_term if k == n else q
    pdiag[lay.iu.ravel()] = np.tile(r, n)
    pdiag[lay.slacks] = cost.slack_l2
    c = np.zeros(lay.nz)
    c[lay.slacks] = cost.slack_l1
    c[lay.iu.ravel()] = np.tile(-r * u_h, n)  # (u - u_hover)' R (u - u_hover)
    return QuadraticCost(sp.diags(pdiag, format="csc"), c, q, q_term)


# ------------------------------------------------------------------------------ dynamics
@dataclass(frozen=True)
class Equality:
    """``A z = b``."""

    a: Sparse
    b: FloatArray


def dynamics_equality(lay: QpLayout, model: DiscreteModel) -> Equality:
    """``x_1 - B u_0 = A x_0 + c`` and ``x_{k+1} - A x_k - B u_k = c``, NX rows per stage.

    ``b``'s first block holds ``c`` only: the ``A x_0`` part is added per cycle (`dynamics_rhs`).
    """
    a_d = checked(model.a, (NX, NX), "model.a")
    b_d = checked(model.b, (NX, NU), "model.b")
    c_d = checked(model.c, (NX,), "model.c")
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    vals: list[FloatArray] = []

    def put(r0: int, cidx: IntArray, block: FloatArray) -> None:
        rr, cc = np.nonzero(block)
        rows.append(r0 + rr)
        cols.append(cidx[cc])
        vals.append(block[rr, cc])

    for k in range(lay.horizon):
        put(NX * k, lay.ix[k + 1], np.eye(NX))
        if k > 0:
            put(NX * k, lay.ix[k], -a_d)
        put(NX * k, lay.iu[k], -b_d)
    shape = (NX * lay.horizon, lay.nz)
    a = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
    return Equality(a, np.tile(c_d, lay.horizon))


# ------------------------------------------------------------------------------ inequalities
@dataclass(frozen=True)
class SoftRow:
    """One softened row per stage: ``h_l <= sum_i coefs[i] * x[states[i]] + sign * s[slack] <= h_u``.

    A box row has one state with coefficient 1 (the hard QP makes it a variable bound); a face of
    a total-limit polygon (`disk_rows`) has two.
    """

    states: tuple[int, ...]
    coefs: tuple[float, ...]
    slack: Slack
    sign: float  # -1: an upper bound (x - s <= h_u); +1: a lower bound (x + s >= h_l)
    h_l: float
    h_u: float

    @property
    def is_box(self) -> bool:
        """One state, unit coefficient: a plain bound on that state."""
        return len(self.states) == 1 and self.coefs == (1.0,)


def box_rows(state: int, slack: Slack, lo: float, hi: float) -> list[SoftRow]:
    """``lo <= x[state] <= hi``, softened by ``slack``: the upper row, then the lower (infinite sides dropped)."""
    rows = []
    if math.isfinite(hi):
        rows.append(SoftRow((state,), (1.0,), slack, -1.0, -math.inf, hi))
    if math.isfinite(lo):
        rows.append(SoftRow((state,), (1.0,), slack, 1.0, lo, math.inf))
    return rows


def disk_normals(sides: int) -> FloatArray:
    """One outward unit normal per pair of opposite faces of the regular ``sides``-gon whose faces
    include the axes' (angles ``2 pi i / sides``, i < sides/2), (sides/2, 2)."""
    if sides < 4 or sides % 2:
        raise PlanningError(f"mpc.limits.disk_polygon_sides must be 0 or an even number >= 4, got {sides}")
    ang = 2.0 * np.pi * np.arange(sides // 2) / sides
    n = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    n[np.abs(n) < 1e-12] = 0.0
    return n


def disk_rows(states: tuple[int, int], slack: Slack, radius: float, sides: int) -> list[SoftRow]:
    """``|(x[a], x[b])| <= radius`` as the regular ``sides``-gon INSCRIBED in the disk, softened by ``slack``.

    Inscribed, not circumscribed: every point of the polygon is inside the disk, so a plan inside
    it never exceeds the total limit (a circumscribed polygon's corners would exceed it by
    ``1/cos(pi/sides)``, 8 % for an octagon, and the per-axis box's by sqrt 2); the price is that
    along a face's normal it allows only the apothem ``radius cos(pi/sides)`` (92.4 % for 8 sides).
    The faces normal to an axis are box rows (variable bounds in the hard QP, almost free); the
    others are two-state rows. ``sides == 0``: the per-axis box ``|x[a]|, |x[b]| <= radius``.
    """
    a, b = states
    if sides == 0:
        return box_rows(a, slack, -radius, radius) + box_rows(b, slack, -radius, radius)
    apothem = radius * math.cos(math.pi / sides)
    rows: list[SoftRow] = []
    for c, s in disk_normals(sides):
        if s == 0.0 or c == 0.0:
            rows += box_rows(a if s == 0.0 else b, slack, -apothem, apothem)
        else:
            rows += [SoftRow((a, b), (float(c), float(s)), slack, -1.0, -math.inf, apothem),
                     SoftRow((a, b), (float(c), float(s)), slack, 1.0, -apothem, math.inf)]
    return rows


def soft_rows(lim: LimitsConfig) -> tuple[SoftRow, ...]:
    """The state limits of the paper's X, row by row in the order they sit in ``G``.

    Horizontal speed, tilt and tilt rate are TOTAL limits (issues 9/11: ArduCopter's WPNAV_SPEED,
    WPNAV_ACCEL, PSC_JERK_XY and ANGLE_MAX, PX4's MPC_XY_VEL_MAX and MPC_TILTMAX_AIR bound the
    horizontal vector, not each axis): each is the polygon of `disk_rows` with
    ``lim.disk_polygon_sides`` sides. Vertical speed and altitude are boxes.
    """
    sides = lim.disk_polygon_sides
    rows: list[SoftRow] = []
    rows += disk_rows((IVX, IVY), Slack.V_XY, lim.v_xy_max_m_s, sides)
    rows += box_rows(IVZ, Slack.V_Z, -lim.v_z_max_m_s, lim.v_z_max_m_s)
    rows += disk_rows((ITH, IPHI), Slack.TILT, lim.tilt_max_rad, sides)
    rows += disk_rows((IDTH, IDPHI), Slack.TILT_RATE, lim.tilt_rate_max_rad_s, sides)
    # z_min <= z + s ; z - s <= z_max (the terminal altitude band is the same box)
    rows += [SoftRow((IZ,), (1.0,), Slack.Z, 1.0, lim.z_min_m, math.inf),
             SoftRow((IZ,), (1.0,), Slack.Z, -1.0, -math.inf, lim.z_max_m)]
    return tuple(rows)


@dataclass(frozen=True)
class Inequality:
    """``h_l <= G z <= h_u``."""

    g: Sparse
    h_l: FloatArray
    h_u: FloatArray


def soft_state_boxes(lay: QpLayout, spec: tuple[SoftRow, ...]) -> Inequality:
    """Every `SoftRow` at every stage k = 1..N (stage-major): its states' coefficients and its slack."""
    n, m = lay.horizon, len(spec)
    row_l: list[IntArray] = []
    col_l: list[IntArray] = []
    val_l: list[FloatArray] = []
    stage_row = m * np.arange(n)
    for j, r in enumerate(spec):
        for state, coef in zip(r.states, r.coefs):
            row_l.append(stage_row + j)
            col_l.append(lay.ix[1:, state])
            val_l.append(np.full(n, coef))
        row_l.append(stage_row + j)
        col_l.append(lay.isl[1:, r.slack])
        val_l.append(np.full(n, r.sign))
    g = sp.csc_matrix((np.concatenate(val_l), (np.concatenate(row_l), np.concatenate(col_l))), shape=(n * m, lay.nz))
    return Inequality(g, np.tile([r.h_l for r in spec], n), np.tile([r.h_u for r in spec], n))


def hard_face_rows(lay: QpLayout, spec: tuple[SoftRow, ...], keep: NDArray[np.bool_]) -> Inequality:
    """The hard QP's rows for the `SoftRow` s that are not boxes: one two-sided row per face pair
    (the upper and lower soft rows of one normal merged), per stage, stage-major, on ``keep``'s columns."""
    faces: dict[tuple[tuple[int, ...], tuple[float, ...]], list[float]] = {}
    for r in spec:
        if r.is_box:
            continue
        lo_hi = faces.setdefault((r.states, r.coefs), [-math.inf, math.inf])
        lo_hi[0] = max(lo_hi[0], r.h_l)
        lo_hi[1] = min(lo_hi[1], r.h_u)
    n, m = lay.horizon, len(faces)
    g = sp.lil_matrix((n * m, lay.nz))
    for k in range(1, n + 1):
        for j, (states, coefs) in enumerate(faces):
            for state, coef in zip(states, coefs):
                g[(k - 1) * m + j, lay.ix[k, state]] = coef
    h_l = np.tile([v[0] for v in faces.values()], n)
    h_u = np.tile([v[1] for v in faces.values()], n)
    return Inequality(sp.csc_matrix(g)[:, keep].tocsc(), h_l, h_u)


@dataclass(frozen=True)
class TerminalPolygon:
    """``n_i . p_N - s_f <= n_i . p_car + R cos(pi/M)``; the right-hand side is set per cycle."""

    rows: Inequality
    normals: FloatArray  # (M, 2) outward unit normals
    apothem_factor: float  # cos(pi/M): the inscribed M-gon's apothem over the disk's radius


def terminal_polygon(lay: QpLayout, sides: int) -> TerminalPolygon:
    """The regular ``sides``-gon inscribed in the terminal disk B_f (DESIGN.md §3)."""
    if sides < 3:
        raise PlanningError("mpc.terminal_polygon_sides must be >= 3")
    ang = 2.0 * np.pi * np.arange(sides) / sides
    normals = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    n = lay.horizon
    row = np.arange(sides).repeat(3)
    col = np.tile([lay.ix[n, IX], lay.ix[n, IY], lay.isf], sides)
    val = np.column_stack([normals, -np.ones(sides)]).ravel()
    g = sp.csc_matrix((val, (row, col)), shape=(sides, lay.nz))
    return TerminalPolygon(Inequality(g, np.full(sides, -np.inf), np.zeros(sides)), normals, math.cos(math.pi / sides))


def variable_bounds(lay: QpLayout, lim: LimitsConfig, u_hover: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(x_l, x_u)``: inputs inside U (tilt commands, thrust ratios of hover), slacks >= 0,
    states free (their boxes are the soft rows)."""
    u_h = checked(u_hover, (NU,), "u_hover")
    xl = np.full(lay.nz, -np.inf)
    xu = np.full(lay.nz, np.inf)
    tc, mg = lim.tilt_cmd_max_rad, u_h[2]
    xl[lay.iu] = [-tc, -tc, lim.thrust_min_ratio * mg]
    xu[lay.iu] = [tc, tc, lim.thrust_max_ratio * mg]
    xl[lay.slacks] = 0.0
    return xl, xu


# ------------------------------------------------------------------------------ the hard QP
@dataclass(frozen=True)
class HardQp:
    """The QP without slacks: the state boxes become plain variable bounds; the total-limit
    polygons' other faces (two-sided rows) and the terminal rows stay in ``G``, in that order.

    ``keep`` selects its columns from the soft ``z``; ``ix``/``iu`` index its own ``z``;
    ``terminal_rows`` slices ``G``'s rows.
    """

    p: Sparse
    c: FloatArray
    a: Sparse
    g: Sparse
    h_l: FloatArray
    h_u: FloatArray
    x_l: FloatArray
    x_u: FloatArray
    keep: NDArray[np.bool_]
    ix: IntArray
    iu: IntArray
    terminal_rows: slice


def hard_qp(lay: QpLayout, cost: QuadraticCost, dyn: Equality, term: TerminalPolygon,
            spec: tuple[SoftRow, ...], x_l: FloatArray, x_u: FloatArray) -> HardQp:
    """Drop the slack columns, turn every box `SoftRow` into the bound it softens and every other
    into a hard row (`hard_face_rows`)."""
    keep = np.ones(lay.nz, dtype=bool)
    keep[lay.slacks] = False
    hard_index = np.cumsum(keep) - 1
    hix = hard_index[lay.ix]
    xl_h, xu_h = x_l[keep].copy(), x_u[keep].copy()
    for r in spec:
        if not r.is_box:
            continue
        cols = hix[1:, r.states[0]]
        if r.sign > 0.0:
            xl_h[cols] = r.h_l
        else:
            xu_h[cols] = r.h_u
    faces = hard_face_rows(lay, spec, keep)
    n_face = faces.g.shape[0]
    return HardQp(
        p=cost.p[keep][:, keep].tocsc(),
        c=cost.c[keep].copy(),
        a=dyn.a[:, keep].tocsc(),
        g=sp.vstack([faces.g, term.rows.g[:, keep]], format="csc"),
        h_l=np.r_[faces.h_l, term.rows.h_l],
        h_u=np.r_[faces.h_u, term.rows.h_u],
        x_l=xl_h,
        x_u=xu_h,
        keep=keep,
        ix=hix,
        iu=hard_index[lay.iu],
        terminal_rows=slice(n_face, n_face + term.rows.g.shape[0]),
    )


# ------------------------------------------------------------------------------ composed
@dataclass(frozen=True)
class QpData:
    """The soft QP in PIQP's form, its named parts and the hard QP beside it.

    ``box_rows`` / ``terminal_rows`` slice ``G``'s rows; ``layout`` names the columns.
    """

    layout: QpLayout
    p: Sparse
    c: FloatArray
    a: Sparse
    b: FloatArray
    g: Sparse
    h_l: FloatArray
    h_u: FloatArray
    x_l: FloatArray
    x_u: FloatArray
    q_stage: FloatArray
    q_term: FloatArray
    box_rows: slice
    terminal_rows: slice
    normals: FloatArray
    apothem_factor: float
    hard: HardQp


def build_qp(model: DiscreteModel, cfg: MpcConfig) -> QpData:
    """The tracking MPC's QP for ``model`` and ``cfg`` (no cycle's data yet: see `qp_instance`)."""
    if abs(model.dt_s - cfg.dt_s) > 1e-12:
        raise PlanningError("model and MPC step differ")
    lay = qp_layout(cfg.horizon)
    cost = quadratic_cost(lay, cfg.cost, model.u_hover)
    dyn = dynamics_equality(lay, model)
    spec = soft_rows(cfg.limits)
    boxes = soft_state_boxes(lay, spec)
    term = terminal_polygon(lay, cfg.terminal_polygon_sides)
    x_l, x_u = variable_bounds(lay, cfg.limits, model.u_hover)
    n_box = boxes.g.shape[0]
    return QpData(
        layout=lay,
        p=cost.p,
        c=cost.c,
        a=dyn.a,
        b=dyn.b,
        g=sp.vstack([boxes.g, term.rows.g], format="csc"),
        h_l=np.r_[boxes.h_l, term.rows.h_l],
        h_u=np.r_[boxes.h_u, term.rows.h_u],
        x_l=x_l,
        x_u=x_u,
        q_stage=cost.q_stage,
        q_term=cost.q_term,
        box_rows=slice(0, n_box),
        terminal_rows=slice(n_box, n_box + cfg.terminal_polygon_sides),
        normals=term.normals,
        apothem_factor=term.apothem_factor,
        hard=hard_qp(lay, cost, dyn, term, spec, x_l, x_u),
    )


# ------------------------------------------------------------------------------ one cycle's data
def linear_cost(qp: QpData, reference: FloatArray) -> FloatArray:
    """``c`` with the reference's ``-Q r_k`` on every x_k, k = 1..N; ``reference`` is (N+1, NX)."""
    qref = reference[1:] * qp.q_stage
    qref[-1] = reference[-1] * qp.q_term
    c = qp.c.copy()
    c[qp.layout.states] = -qref.ravel()
    return c


def dynamics_rhs(qp: QpData, model: DiscreteModel, x0: FloatArray) -> FloatArray:
    """``b`` with ``A x_0 + c`` in the first stage's rows."""
    b = qp.b.copy()
    b[:NX] = model.a @ x0 + model.c
    return b


def terminal_bounds(qp: QpData, car_p_m: FloatArray, bf_radius_m: float) -> FloatArray:
    """The terminal rows' ``h_u``: the polygon inscribed in the disk at ``car_p_m``, radius ``bf_radius_m``."""
    return qp.normals @ car_p_m + bf_radius_m * qp.apothem_factor


def qp_instance(qp: QpData, model: DiscreteModel, x0: ArrayLike, reference: ArrayLike, car_p_m: ArrayLike,
                bf_radius_m: float) -> QpData:
    """The QP of one cycle: ``qp`` with the state, reference and terminal disk filled in (soft and hard)."""
    n = qp.layout.horizon
    x = checked(x0, (NX,), "x0")
    ref = checked(reference, (n + 1, NX), "reference")
    car = checked(car_p_m, (2,), "car_p_m")
    if not bf_radius_m > 0.0:
        raise PlanningError(f"terminal radius must be positive, got {bf_radius_m}")
    c = linear_cost(qp, ref)
    h_u = qp.h_u.copy()
    h_u[qp.terminal_rows] = terminal_bounds(qp, car, bf_radius_m)
    hard_h_u = qp.hard.h_u.copy()
    hard_h_u[qp.hard.terminal_rows] = h_u[qp.terminal_rows]
    hard = dataclasses.replace(qp.hard, c=c[qp.hard.keep], h_u=hard_h_u)
    return dataclasses.replace(qp, c=c, b=dynamics_rhs(qp, model, x), h_u=h_u, hard=hard)
