"""Direct transcription in b = ṡ², a = s̈ (Verscheure et al. 2009). Builds, never solves.

Grid s_0 < … < s_N, Δs_k = s_{k+1} − s_k. Unknowns at the nodes: b_k = ṡ² ≥ 0 and a_k = s̈.
The path acceleration is piecewise linear and continuous in s, so b is piecewise quadratic
and C¹ — a second-order variant of Verscheure's piecewise-constant a, whose time error is
first order in Δs:

    b_{k+1} = b_k + Δs_k (a_k + a_{k+1})              (b' = 2a integrated exactly)
    b_{k+½} = b_k + Δs_k (3a_k + a_{k+1})/4,  a_{k+½} = (a_k + a_{k+1})/2

Every limit of order ≤ 2 is imposed at every node and midpoint, with its coefficients
evaluated there and the exact b, a of the trajectory (profile.LinearAccelerationProfile):
an acceleration-level row ‖a(s) s̈ + b(s) ṡ² + c(s)‖ ≤ B (linear in (a, b) for a scalar row,
a convex quadratic for a norm row, eqs. 4–5); a speed-level row ‖g(s)‖² b ≤ B² (eq. 11), at
the nodes as a bound on b. Jerk-level limits are not part of this problem.

Objective: the time of the two half intervals with b taken linear on each,
T ≈ Σ_k Δs_k/(c_k + c_{k+½}) + Δs_k/(c_{k+½} + c_{k+1}), with auxiliaries c ≥ 0, c² ≤ b in
place of √b (no derivative at b = 0); at the optimum c = √b. The problem is convex
(linear constraints, convex quadratic rows, cones c² ≤ b, a convex objective) and every
function is smooth where the solver evaluates it. The time reported to the user is not this
estimate but the exact duration of the reconstructed trajectory.

The coefficients are NLP parameters, so one built NLP serves every robot, path and limit
value with the same N and the same kinds of limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..limits import squared_norms
from ..mpvc import speed_b_max
from . import rows as R
from .structured import Block, StructuredNLP


# The bound on c at the nodes: C_BOUND √(b's bound), just above what c² ≤ b ≤ b_max implies
# (it only keeps c bounded for the solver). At exactly √b_max it is active wherever b is at
# its bound (a speed-limited arc), a second bound active with the cone at the same point
# (degenerate: the interior point's steps were shorter there). Fast solver iterations on
# the ten test task kinds and ten bench tasks, √b_max -> this: N = 200 298 -> 289, 800 343
# -> 342, 3200 397 -> 393, to 1e-4 2.5 % less iteration work; on 30 other tasks (three
# place points per kind) N = 100 / 400 / 1600 -1.9 / -1.8 / -0.2 %, to 1e-4 from 200 the
# same, to 3e-5 from 100 -1.8 %; T within 5e-10. 1.01 gained at N = 200 and lost at 800,
# 3200; without the bound, -4 % at 200, +5 % at 3200.
C_BOUND = 1.001


@dataclass(frozen=True)
class NLPData:
    """Numbers for one solve (either transcription): parameters, bounds, initial guess."""

    grid: np.ndarray   # (N+1,) m
    p: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    x0: np.ndarray
    x_scale: np.ndarray | None = None  # the physical unknowns are x · x_scale (None: x)

    def physical(self, x: np.ndarray) -> np.ndarray:
        """The unknowns in their units from a solution x of the NLP."""
        return x if self.x_scale is None else x * self.x_scale


@lru_cache(maxsize=64)
def _blocks(shapes: tuple):
    """The interval and node Functions for limits of these shapes (the same for every N:
    built once, so that the NLPs of every grid size share them and their derivatives)."""
    acc = [sh for sh in shapes if sh.order == 2]
    spd = [sh for sh in shapes if sh.order == 1]
    z = ca.SX.sym("z", 7)
    b0, a0, c0, cm, b1, a1, c1 = (z[i] for i in range(7))
    nq = 1 + sum(sh.width for sh in acc) + sum(sh.m for sh in spd)
    q = ca.SX.sym("q", nq)
    ds = q[0]
    bm = b0 + ds * (3 * a0 + a1) / 4
    am = (a0 + a1) / 2
    rows = [b1 - b0 - ds * (a0 + a1)]
    off = 1
    for sh in acc:
        rows += R.constraint_rows(sh, R.value_b(sh, q[off: off + sh.width], bm, am))
        off += sh.width
    for sh in spd:
        rows += [q[off + j] * bm for j in range(sh.m)]
        off += sh.m
    rows.append(cm**2 - bm)
    dt = ds / (c0 + cm) + ds / (cm + c1)
    interval = ca.Function("convex_interval", [z, q], [ca.vertcat(*rows)])
    time = ca.Function("convex_interval_time", [z, q], [dt])

    zn = ca.SX.sym("z", 3)
    b, a, c = zn[0], zn[1], zn[2]
    qn = ca.SX.sym("q", max(sum(sh.width for sh in acc), 1))
    node_rows = []
    off = 0
    for sh in acc:
        node_rows += R.constraint_rows(sh, R.value_b(sh, qn[off: off + sh.width], b, a))
        off += sh.width
    node_rows.append(c**2 - b)
    node = ca.Function("convex_node", [zn, qn], [ca.vertcat(*node_rows)])
    return interval, time, node


class ConvexNLP:
    """The convex NLP for N intervals and limits of the given shapes (rows.Shape), with the
    layout of its x, g and p vectors by name; ``data`` fills in the numbers."""

    def __init__(self, N: int, shapes: tuple):
        self.N, self.shapes = N, shapes
        acc = [sh for sh in shapes if sh.order == 2]
        spd = [sh for sh in shapes if sh.order == 1]
        F_i, T_i, F_n = _blocks(shapes)
        kk, kn = np.arange(N), np.arange(N + 1)
        x = {"b": kn, "a": N + 1 + kn, "c": 2 * N + 2 + kn, "c_mid": 3 * N + 3 + kk}
        params = R.Params()
        # interval rows: link, per limit its mid rows, the mid cone (row r of copy k at r N + k)
        names = [("link", 1)] + [(f"{sh.name}@mid", sh.m) for sh in acc + spd]
        names.append(("cone@mid", 1))
        rows, r0 = {}, 0
        for name, m in names:
            rows[name] = (r0 + np.arange(m)[None, :]) * N + kk[:, None]  # (N, m)
            r0 += m
        n_int = r0 * N
        node_names = [(f"{sh.name}@node", sh.m) for sh in acc] + [("cone@node", 1)]
        r1 = 0
        for name, m in node_names:
            rows[name] = n_int + (r1 + np.arange(m)[None, :]) * (N + 1) + kn[:, None]
            r1 += m
        interval = Block(
            fun=F_i, objective=T_i,
            var=np.array([0, N + 1, 2 * N + 2, 3 * N + 3, 1, N + 2, 2 * N + 3])[:, None] + kk,
            param=params.add(F_i.size1_in(1), N),
            row=np.arange(r0)[:, None] * N + kk)
        node = Block(fun=F_n, var=np.array([0, N + 1, 2 * N + 2])[:, None] + kn,
                     param=params.add(F_n.size1_in(1), N + 1),
                     row=n_int + np.arange(r1)[:, None] * (N + 1) + kn)
        stage = np.concatenate([kn, kn, kn, kk + 0.5]).astype(float)
        self.nlp = StructuredNLP(key=("convex", N, shapes), n_x=4 * N + 3,
                                 n_g=n_int + r1 * (N + 1), n_p=params.size,
                                 blocks=[interval, node], rows=rows, x=x, stage=stage)
        self._acc, self._spd = acc, spd

    def split(self, x: np.ndarray):
        """(b, a, c, c_mid) from the stacked decision vector."""
        lay = self.nlp.x
        return tuple(x[lay[k]] for k in ("b", "a", "c", "c_mid"))

    def data(self, dyn, grid: np.ndarray, limits, x_guess: np.ndarray,
             factors: dict | None = None, nodes=None, mids=None) -> NLPData:
        """Parameters, bounds and initial guess for one problem.

        limits: the limits of order ≤ 2, in the order of ``shapes``; factors: per limit
        name an (N,) factor on its bound on each interval (the back-off), applied to the
        interval's midpoint rows and its two nodes. nodes, mids: the Coefficients at the
        nodes and midpoints, when already evaluated."""
        N = self.N
        ds = np.diff(grid)
        nodes = nodes if nodes is not None else dyn.at(grid)
        mids = mids if mids is not None else dyn.at(grid[:-1] + 0.5 * ds)
        factors = factors or {}
        acc = [lim for lim in limits if lim.order == 2]
        spd = [lim for lim in limits if lim.order == 1]
        cols_i = [ds[:, None]] + [R.columns(lim, mids) for lim in acc]
        for lim in spd:
            g = lim.coefficients(mids)["sd"] / lim.bound   # in units of the bound (rows.py)
            cols_i.append(squared_norms(g))
        Q_i = np.concatenate(cols_i, axis=1)
        Q_n = (np.concatenate([R.columns(lim, nodes) for lim in acc], axis=1) if acc
               else np.zeros((N + 1, 1)))
        p = np.concatenate([Q_i.ravel(), Q_n.ravel()])

        lbg = np.zeros(self.nlp.n_g)
        ubg = np.zeros(self.nlp.n_g)
        rows = self.nlp.rows
        ones = np.ones(N)
        for lim, sh in zip(acc + spd, self._acc + self._spd):
            f_int = factors.get(lim.name, ones)
            f_node = R.node_factors(f_int)
            if lim.order == 2:
                lo, hi = R.row_bounds(lim, f_int)
                lbg[rows[f"{lim.name}@mid"]] = lo[:, None]
                ubg[rows[f"{lim.name}@mid"]] = hi[:, None]
                lo, hi = R.row_bounds(lim, f_node)
                lbg[rows[f"{lim.name}@node"]] = lo[:, None]
                ubg[rows[f"{lim.name}@node"]] = hi[:, None]
            else:
                lbg[rows[f"{lim.name}@mid"]] = -np.inf
                ubg[rows[f"{lim.name}@mid"]] = (f_int**2)[:, None]
        for name in ("cone@mid", "cone@node"):
            lbg[rows[name]] = -np.inf
        ub_b = np.full(N + 1, np.inf)
        for lim in spd:
            f_int = factors.get(lim.name, ones)
            f_node = R.node_factors(f_int)
            ub_b = np.minimum(ub_b, speed_b_max(nodes, lim, f_node))
        ub_b[[0, -1]] = 0.0  # rest to rest
        inf = np.inf
        lbx = np.concatenate([np.zeros(N + 1), np.full(N + 1, -inf), np.zeros(2 * N + 1)])
        ubx = np.concatenate([ub_b, np.full(N + 1, inf), np.sqrt(ub_b) * C_BOUND,
                              np.full(N, inf)])
        x0 = np.clip(x_guess, lbx, ubx)
        return NLPData(grid=grid, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, x0=x0)


def _gradient(f: np.ndarray, x: np.ndarray) -> np.ndarray:
    """np.gradient(f, x) of 1-D arrays (second order inside, first order at the ends), its
    arithmetic in its order (the same bits) without its generic set-up (~60 µs of 80)."""
    dx = np.diff(x)
    out = np.empty(len(f))
    if (dx == dx[0]).all():
        h = dx[0]
        out[1:-1] = (f[2:] - f[:-2]) / (2.0 * h)
        out[0] = (f[1] - f[0]) / h
        out[-1] = (f[-1] - f[-2]) / h
        return out
    dx1, dx2 = dx[:-1], dx[1:]
    out[1:-1] = (-dx2 / (dx1 * (dx1 + dx2)) * f[:-2] + (dx2 - dx1) / (dx1 * dx2) * f[1:-1]
                 + dx1 / (dx2 * (dx1 + dx2)) * f[2:])
    out[0] = (f[1] - f[0]) / dx[0]
    out[-1] = (f[-1] - f[-2]) / dx[-1]
    return out


def guess_from_nodes(grid: np.ndarray, b: np.ndarray, a: np.ndarray | None = None):
    """An initial decision vector (b, a, c, c_mid) from node values of b (and a)."""
    b = np.maximum(b, 0.0)
    if a is None:
        a = _gradient(b, grid) / 2
    ds = np.diff(grid)
    bm = np.maximum(b[:-1] + ds * (3 * a[:-1] + a[1:]) / 4, 0.0)
    return np.concatenate([b, a, np.sqrt(b), np.sqrt(bm)])
