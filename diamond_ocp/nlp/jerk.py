"""Jerk-limited transcription on the path grid. Builds, never solves.

The convex transcription (convex.py) keeps s̈ linear in s. With a jerk limit that shape is a
poor one: along a jerk-limited arc da/ds = ±J/ṡ, which is singular at rest (s̈ ∝ s^{1/3}
after a start from rest), and with s̈ linear in s the jerk κ·ṡ varies across every interval,
so a bound on its largest value wastes the rest. Here the same b = ṡ², a = s̈ node unknowns
carry a piecewise-constant jerk in time instead: on interval k, of duration h_k (an
unknown), s⃛ = (a_{k+1} − a_k)/h_k and the exact kinematics of a cubic s(t) link the nodes,
with c_k = ṡ_k = √b_k:

    c_{k+1} − c_k = (a_k + a_{k+1}) h_k / 2                      (ṡ at the end)
    Δs_k = (c_k + c_{k+1}) h_k / 2 − (a_{k+1} − a_k) h_k² / 12     (s at the end)
    c_k² = b_k

Rest to rest with s̈ = 0 at both ends: b_0 = b_N = 0, a_0 = a_N = 0; a start from rest is
just an interval with c_0 = 0, no degenerate case. The objective is T = Σ h_k plus a small
regularisation of the jerk, W Σ h_k (s⃛_k / jerk_max)² with W = SMOOTHING: where a joint-speed
limit is active in a corner, solutions of nearly equal T alternate the jerk between ±jerk_max
(chattering, a torque ripple); the term picks the smoothest of them. It adds at most W·T to
the objective and moves T far less (≤ 4e-6 relative measured on four tasks at five jerk
limits, against solver.tol = 1e-4; the reported T is the trajectory's exact duration, not
the objective). The problem is non-convex through the kinematic equalities; it is
started from the convex solution resampled on this grid and slowed down in time
(planners/jerk.py).

Limits, from their canonical rows (limits.py):
- acceleration level (e.g. the torques): at the nodes, linear in (a, b); inside every
  interval at the fractions ϑ ∈ CHECK_FRACTIONS of its duration, where the state is
  polynomial in the unknowns (Δa = a_{k+1} − a_k, τ = ϑ h_k):

      s − s_k = c_k τ + a_k τ²/2 + Δa ϑ³h²/6,   ṡ = c_k + a_k τ + Δa ϑ²h/2,   s̈ = a_k + Δa ϑ

  and the coefficients there are their first-order Taylor expansion about the position the
  starting guess has at that time (values and s-derivatives are parameters), accurate to
  the square of the distance the solution moves from its guess;
- speed level (the joint speeds): at the nodes as a bound on b, and at the check points
  like the acceleration level;
- jerk level: a value constant on an interval (the path jerk) once per interval, linear:
  −B h_k ≤ α Δa ≤ B h_k, divided by B h̄_k (rows of order one); any other (joint jerk, torque rate) at both ends of every
  interval — with the coefficients of the interval's own segment, as f''' jumps at the
  segment joints — and at the check points, with s⃛ = Δa/h_k.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..mpvc import speed_b_max
from . import rows as R
from .convex import NLPData
from .structured import Block, StructuredNLP

H_FLOOR = 1e-7  # s: lower bound of an interval duration, keeps s⃛ = Δa/h finite
CHECK_FRACTIONS = (0.25, 0.5, 0.75)  # where, in time, limits are imposed inside intervals
SMOOTHING = 1e-3   # W of the jerk regularisation in the objective (module docstring)


def _segments(shapes):
    """The interval block's parameters, in order: (label, width) pairs. The numeric side
    (JerkNLP.data) fills them in the same order."""
    P = len(CHECK_FRACTIONS)
    out = [("ds", 1), ("h_scale", 1), ("offsets", P)]
    for j in range(P):
        for sh in shapes:
            if sh.order <= 2:
                out += [(("check", j, sh.name), sh.width), (("slope", j, sh.name), sh.width)]
    for sh in shapes:
        if sh.order == 3 and sh.piecewise_constant:
            out += [(("constant", sh.name), sh.width), (("bound", sh.name), 1)]
        elif sh.order == 3:
            out += [(("start", sh.name), sh.width), (("end", sh.name), sh.width)]
            out += [(("check3", j, sh.name), sh.width) for j in range(P)]
    return out


@lru_cache(maxsize=64)
def _interval_function(shapes) -> ca.Function:
    """The rows of one interval as an SX Function of (z, q): z = (a_k, c_k, a_k+1, c_k+1,
    η_k) with the duration h_k = η_k h̄_k (h̄_k, the guess's, a parameter: η is of order
    one, as the solvers' initial point and scaling expect), q the parameters of _segments. Rows: the two kinematic links; per piecewise-
    constant jerk-level limit its 2m linear rows (α Δa − B h ≤ 0, α Δa + B h ≥ 0); at each
    check point (fraction-major) the rows of every limit of order ≤ 2; per other
    jerk-level limit its rows at the start, the end and the check points."""
    z, q, par = _symbols(shapes)
    ak, ck, ak1, ck1 = (z[i] for i in range(4))
    h = z[4] * par["h_scale"][0]
    da = ak1 - ak
    rows = [ck1 - ck - (ak + ak1) * h / 2,
            (ck + ck1) * h / 2 - da * h**2 / 12 - par["ds"][0]]
    for sh in shapes:
        if sh.order == 3 and sh.piecewise_constant:
            lin = R.value(sh, par[("constant", sh.name)], 0.0, 0.0, da)
            B = par[("bound", sh.name)][0]
            hs = par["h_scale"][0]   # in units of B h̄ (the jerk at its bound over h̄)
            for j in range(sh.m):
                rows += [lin[j] / (B * hs) - z[4], lin[j] / (B * hs) + z[4]]
    states = []
    for j, th in enumerate(CHECK_FRACTIONS):
        tau = th * h
        u = ck * tau + ak * tau**2 / 2 + da * th**3 * h**2 / 6 - par["offsets"][j]
        v = ck + ak * tau + da * th**2 * h / 2
        acc = ak + da * th
        states.append((v, acc))
        for sh in shapes:
            if sh.order <= 2:
                val = R.value(sh, par[("check", j, sh.name)], v, acc,
                              slope=par[("slope", j, sh.name)], u=u)
                rows += R.constraint_rows(sh, val)
    jerk = da / h
    for sh in shapes:
        if sh.order == 3 and not sh.piecewise_constant:
            rows += R.constraint_rows(sh, R.value(sh, par[("start", sh.name)], ck, ak, jerk))
            rows += R.constraint_rows(sh, R.value(sh, par[("end", sh.name)], ck1, ak1, jerk))
            for j, (v, acc) in enumerate(states):
                rows += R.constraint_rows(
                    sh, R.value(sh, par[("check3", j, sh.name)], v, acc, jerk))
    return ca.Function("jerk_interval", [z, q], [ca.vertcat(*rows)])


def _symbols(shapes):
    """The interval block's z (5), q and q split by the labels of _segments."""
    segs = _segments(shapes)
    z = ca.SX.sym("z", 5)
    q = ca.SX.sym("q", sum(w for _, w in segs))
    par, off = {}, 0
    for label, w in segs:
        par[label] = q[off: off + w]
        off += w
    return z, q, par


@lru_cache(maxsize=64)
def _node_function(shapes) -> ca.Function:
    """Rows of one node, of z = (b_k, a_k, c_k) and q (the node coefficients of every
    acceleration-level limit): the cone c² − b and those limits' rows."""
    acc = [sh for sh in shapes if sh.order == 2]
    z = ca.SX.sym("z", 3)
    b, a, c = z[0], z[1], z[2]
    q = ca.SX.sym("q", max(sum(sh.width for sh in acc), 1))
    rows, off = [c**2 - b], 0
    for sh in acc:
        rows += R.constraint_rows(sh, R.value_b(sh, q[off: off + sh.width], b, a))
        off += sh.width
    return ca.Function("jerk_node", [z, q], [ca.vertcat(*rows)])


@lru_cache(maxsize=64)
def _duration_function(shapes) -> ca.Function:
    """The interval's share of the objective: its duration h, plus the smoothing term of
    each piecewise-constant third-order limit (the same for every N: built once)."""
    z_h, q_h, par_h = _symbols(shapes)
    h_h = z_h[4] * par_h["h_scale"][0]
    share = h_h
    da_h = z_h[2] - z_h[0]
    for sh in shapes:
        if sh.order == 3 and sh.piecewise_constant:
            lin = R.value(sh, par_h[("constant", sh.name)], 0.0, 0.0, da_h)
            B = par_h[("bound", sh.name)][0]
            for j in range(sh.m):   # W h (jerk / bound)², the jerk being lin / h
                share = share + SMOOTHING * lin[j] ** 2 / (B**2 * h_h)
    return ca.Function("jerk_interval_time", [z_h, q_h], [share])


class JerkNLP:
    """The jerk NLP for N intervals and limits of the given shapes; x = (b, a, c, η), rows
    and unknowns by name; ``data`` fills in the numbers."""

    def __init__(self, N: int, shapes: tuple):
        self.N, self.shapes = N, shapes
        P = len(CHECK_FRACTIONS)
        F_i, F_n = _interval_function(shapes), _node_function(shapes)
        kk, kn = np.arange(N), np.arange(N + 1)
        x = {"b": kn, "a": N + 1 + kn, "c": 2 * N + 2 + kn, "h": 3 * N + 3 + kk}
        names = [("link_v", 1), ("link_s", 1)]
        names += [(f"{sh.name}@interval", 2 * sh.m) for sh in shapes
                  if sh.order == 3 and sh.piecewise_constant]
        for j in range(P):
            names += [(f"{sh.name}@check{j}", sh.m) for sh in shapes if sh.order <= 2]
        for sh in shapes:
            if sh.order == 3 and not sh.piecewise_constant:
                names += [(f"{sh.name}@start", sh.m), (f"{sh.name}@end", sh.m)]
                names += [(f"{sh.name}@check{j}", sh.m) for j in range(P)]
        rows, r0 = {}, 0
        for name, m in names:
            rows[name] = (r0 + np.arange(m)[None, :]) * N + kk[:, None]  # (N, m)
            r0 += m
        assert r0 == F_i.size1_out(0)
        n_int = r0 * N
        node_names = [("cone@node", 1)] + [(f"{sh.name}@node", sh.m) for sh in shapes
                                           if sh.order == 2]
        r1 = 0
        for name, m in node_names:
            rows[name] = n_int + (r1 + np.arange(m)[None, :]) * (N + 1) + kn[:, None]
            r1 += m
        params = R.Params()
        duration = _duration_function(shapes)
        interval = Block(
            fun=F_i, objective=duration,
            var=np.array([N + 1, 2 * N + 2, N + 2, 2 * N + 3, 3 * N + 3])[:, None] + kk,
            param=params.add(F_i.size1_in(1), N), row=np.arange(r0)[:, None] * N + kk)
        node = Block(fun=F_n, var=np.array([0, N + 1, 2 * N + 2])[:, None] + kn,
                     param=params.add(F_n.size1_in(1), N + 1),
                     row=n_int + np.arange(r1)[:, None] * (N + 1) + kn)
        stage = np.concatenate([kn, kn, kn, kk + 0.5]).astype(float)
        self.nlp = StructuredNLP(key=("jerk", N, shapes), n_x=4 * N + 3,
                                 n_g=n_int + r1 * (N + 1), n_p=params.size,
                                 blocks=[interval, node], rows=rows, x=x, stage=stage,
                                 expand=False)

    def split(self, x: np.ndarray):
        """(b, a, c, h) from the stacked decision vector in its units (NLPData.physical of
        a solution: the NLP's own unknowns are η = h / h̄)."""
        lay = self.nlp.x
        return tuple(x[lay[k]] for k in ("b", "a", "c", "h"))

    def data(self, dyn, grid, limits, b0, a0, h0, s_check, factors=None) -> NLPData:
        """Parameters, bounds and initial guess.

        limits: in the order of ``shapes``; b0, a0: (N+1,) node values and h0: (N,)
        durations of the starting guess; s_check: (N, P) its positions at the
        CHECK_FRACTIONS of each interval (the Taylor expansion points); factors: per limit
        name an (N,) factor on its bound on each interval."""
        N = self.N
        P = len(CHECK_FRACTIONS)
        factors = factors or {}
        ones = np.ones(N)
        ds = np.diff(grid)
        h_bar = np.maximum(np.asarray(h0, dtype=float), H_FLOOR)  # the unknowns' scale
        s_check = np.clip(s_check, grid[:-1, None], grid[1:, None])
        third = any(lim.order == 3 for lim in limits)
        nodes = dyn.at(grid)
        checks = dyn.at(s_check.ravel(), third=True)  # the slopes need f_sss, q_sss …
        cols = {}
        for lim in limits:
            if lim.order <= 2:
                cols[("check", lim.name)] = R.columns(lim, checks).reshape(N, P, -1)
                cols[("slope", lim.name)] = R.columns(lim, checks, True).reshape(N, P, -1)
            elif lim.piecewise_constant:
                cols[("constant", lim.name)] = R.columns(lim, nodes)[:-1]
            else:
                cols[("start", lim.name)] = R.columns(lim, dyn.at(grid[:-1], third=third))
                cols[("end", lim.name)] = R.columns(lim, dyn.at(grid[1:], "left", third))
                cols[("check3", lim.name)] = R.columns(lim, checks).reshape(N, P, -1)
        by_name = {lim.name: lim for lim in limits}
        Q = []
        for label, w in _segments(self.shapes):
            if label == "ds":
                Q.append(ds[:, None])
            elif label == "h_scale":
                Q.append(h_bar[:, None])
            elif label == "offsets":
                Q.append(s_check - grid[:-1, None])
            elif label[0] in ("check", "slope", "check3"):
                Q.append(cols[(label[0], label[2])][:, label[1]])
            elif label[0] == "bound":
                lim = by_name[label[1]]
                Q.append((lim.bound * factors.get(lim.name, ones))[:, None])
            else:
                Q.append(cols[(label[0], label[1])])
        Q_i = np.concatenate(Q, axis=1)
        acc = [lim for lim in limits if lim.order == 2]
        Q_n = (np.concatenate([R.columns(lim, nodes) for lim in acc], axis=1) if acc
               else np.zeros((N + 1, 1)))
        p = np.concatenate([Q_i.ravel(), Q_n.ravel()])

        rows = self.nlp.rows
        lbg = np.zeros(self.nlp.n_g)
        ubg = np.zeros(self.nlp.n_g)
        for lim, sh in zip(limits, self.shapes):
            f_int = factors.get(lim.name, ones)
            if sh.order == 3 and sh.piecewise_constant:
                r = rows[f"{lim.name}@interval"]
                lbg[r[:, 0::2]], ubg[r[:, 0::2]] = -np.inf, 0.0
                lbg[r[:, 1::2]], ubg[r[:, 1::2]] = 0.0, np.inf
                continue
            lo, hi = R.row_bounds(lim, f_int)
            names = [f"{lim.name}@check{j}" for j in range(P)]
            if sh.order == 3:
                names += [f"{lim.name}@start", f"{lim.name}@end"]
            for name in names:
                lbg[rows[name]], ubg[rows[name]] = lo[:, None], hi[:, None]
            if sh.order == 2:
                f_node = R.node_factors(f_int)
                lo, hi = R.row_bounds(lim, f_node)
                lbg[rows[f"{lim.name}@node"]] = lo[:, None]
                ubg[rows[f"{lim.name}@node"]] = hi[:, None]
        ub_b = np.full(N + 1, np.inf)
        for lim in limits:
            if lim.order == 1:
                f_int = factors.get(lim.name, ones)
                f_node = R.node_factors(f_int)
                ub_b = np.minimum(ub_b, speed_b_max(nodes, lim, f_node))
        ub_b[[0, -1]] = 0.0
        inf = np.inf
        lb_a = np.full(N + 1, -inf)
        ub_a = np.full(N + 1, inf)
        lb_a[[0, -1]] = ub_a[[0, -1]] = 0.0
        lbx = np.concatenate([np.zeros(N + 1), lb_a, np.zeros(N + 1), H_FLOOR / h_bar])
        ubx = np.concatenate([ub_b, ub_a, np.sqrt(ub_b), np.full(N, inf)])
        b0 = np.maximum(b0, 0.0)
        x0 = np.clip(np.concatenate([b0, a0, np.sqrt(b0), h0 / h_bar]), lbx, ubx)
        scale = np.concatenate([np.ones(3 * N + 3), h_bar])
        return NLPData(grid=grid, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, x0=x0,
                       x_scale=scale)
