"""Jerk-limited transcription on the path grid. Builds, never solves.

The convex transcription (transcription.py) keeps s̈ linear in s. With a jerk limit that
shape is a poor one: along a jerk-limited arc da/ds = ±J/ṡ, which is singular at rest
(s̈ ∝ s^{1/3} after a start from rest), and with s̈ linear in s the jerk κ·ṡ varies across
every interval, so a bound on its largest value wastes the rest. Here the same b = ṡ², a = s̈
node unknowns on the same grid carry a piecewise-constant jerk in time instead: on
interval k, of duration h_k (an unknown), s⃛ = (a_{k+1} − a_k)/h_k and the exact kinematics
of a cubic s(t) link the nodes, with c_k = ṡ_k = √b_k:

    c_{k+1} − c_k = (a_k + a_{k+1}) h_k / 2                      (ṡ at the end)
    Δs_k = (c_k + c_{k+1}) h_k / 2 − (a_{k+1} − a_k) h_k² / 12     (s at the end)
    c_k² = b_k

(together they give b_{k+1} − b_k = Δs_k (a_k + a_{k+1}) + (a_{k+1}² − a_k²) h_k²/12: the convex
relation plus a correction of the order of the jerk). The limits of the convex problem stay
as they are — torque linear in (a, b) at the nodes, joint speed as a bound on b — and the
jerk limit is linear too: −J h_k ≤ a_{k+1} − a_k ≤ J h_k. Rest to rest with s̈ = 0 at both
ends: b_0 = b_N = 0, a_0 = a_N = 0; a start from rest is just an interval with c_0 = 0, no
degenerate case. The objective is T = Σ h_k, exact. The problem is non-convex through the
kinematic equalities; it is started from the convex solution resampled on this grid and
slowed down in time (sequential scheme, solvers.solve_jerk: convex solve, then this NLP).
The rows are written once per interval and once per node, and the NLP and its derivatives
assembled from them (structured.py).

Between the nodes the torque follows the cubic s(t); it is also imposed at the fractions
ϑ ∈ CHECK_FRACTIONS of each interval in time, τ = ϑ h_k, where the state is polynomial in
the unknowns (Δa = a_{k+1} − a_k):

    s − s_k = c_k ϑh + a_k ϑ²h²/2 + Δa ϑ³h²/6,   ṡ = c_k + a_k ϑh + Δa ϑ²h/2,   s̈ = a_k + Δa ϑ

and the coefficients there are their first-order Taylor expansion about the position the
starting guess has at that time (values and s-derivatives are parameters), accurate to the
square of the distance the solution moves from its guess.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .coefficients import PathDynamics
from .mpvc import velocity_b_max
from .structured import Block, assemble, parameters
from .transcription import NLPData

H_FLOOR = 1e-7  # s: lower bound of an interval duration, keeps s⃛ = Δa/h finite
LEFT_LIMIT = 1e-12  # relative offset that evaluates a coefficient just left of a node
CHECK_FRACTIONS = (0.25, 0.5, 0.75)  # where, in time, torques are imposed inside intervals


@dataclass(frozen=True)
class JerkNLP:
    """Symbolic jerk NLP for N intervals; x = (b, a, c, h).

    extras: the optional limits built in, a subset of ("joint_jerk", "tau_rate").
    """

    N: int
    nlp: dict
    extras: tuple = ()
    derivatives: dict | None = None  # nlpsol options jac_g, hess_lag, where built

    def split(self, x: np.ndarray):
        N = self.N
        return x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]


def _rate_terms(kind, v, acc, jerk, terms):
    """Joint jerk or torque rate of both joints at states (v, acc, jerk), per eq.:

    q⃛ = q_s s⃛ + 3 q_ss ṡ s̈ + q_sss ṡ³,
    τ̇ = a2_s ṡ s̈ + a2 s⃛ + a1_s ṡ³ + 2 a1 ṡ s̈ + a0_s ṡ       (_s = d/ds).
    terms: the six (n, 2) parameter blocks (q_s, q_ss, q_sss) or (a2, a1, a2_s, a1_s, a0_s).
    """
    out = []
    for i in range(2):
        if kind == "joint_jerk":
            q_s, q_ss, q_sss = (x[:, i] for x in terms)
            out.append(q_s * jerk + 3 * q_ss * v * acc + q_sss * v**3)
        else:
            a2, a1, a2_s, a1_s, a0_s = (x[:, i] for x in terms)
            out.append(a2_s * v * acc + a2 * jerk + a1_s * v**3 + 2 * a1 * v * acc + a0_s * v)
    return out


EXTRA_TERMS = {"joint_jerk": ("q_s", "q_ss", "q_sss"),
               "tau_rate": ("a2", "a1", "a2_s", "a1_s", "a0_s")}


def jerk_data(nlp: JerkNLP, dyn: PathDynamics, grid: np.ndarray, b0, a0, h0,
              s_check) -> NLPData:
    """Parameters, bounds and initial guess.

    b0, a0: (N+1,) node values and h0: (N,) durations of the starting guess; s_check: (N, P)
    its positions at the CHECK_FRACTIONS of each interval (the Taylor expansion points).
    """
    lim = dyn.problem.limits
    N = nlp.N
    ds = np.diff(grid)
    nodes = dyn.at(grid)
    s_check = np.clip(s_check, grid[:-1, None], grid[1:, None])
    pts = s_check.ravel()  # row k: fractions of interval k
    c = dyn.at(pts)
    d = dyn.torque_terms_s(pts)
    P = s_check.shape[1]

    def cols(x):  # (N*P, 2) -> (N, 2P), column 2j + i
        return x.reshape(N, 2 * P).ravel("F")

    p = np.concatenate([ds, [lim.jerk_max], nodes.a2.ravel("F"), nodes.a1.ravel("F"),
                        nodes.a0.ravel("F"), (s_check - grid[:-1, None]).ravel("F"),
                        cols(c.a2), cols(c.a1), cols(c.a0), cols(d[0]), cols(d[1]),
                        cols(d[2])])
    inf = np.inf
    ub_b = velocity_b_max(nodes, lim.qd_max)
    ub_b[[0, -1]] = 0.0
    lb_a = np.full(N + 1, -inf)
    ub_a = np.full(N + 1, inf)
    lb_a[[0, -1]] = ub_a[[0, -1]] = 0.0
    lbx = np.concatenate([np.zeros(N + 1), lb_a, np.zeros(N + 1), np.full(N, H_FLOOR)])
    ubx = np.concatenate([ub_b, ub_a, np.sqrt(ub_b), np.full(N, inf)])
    tm = lim.tau_max
    lbg = [np.zeros(3 * N + 1), np.full(2 * (N + 1), -tm), np.full(N, -inf),
           np.zeros(N), np.full(2 * N * P, -tm)]
    ubg = [np.zeros(3 * N + 1), np.full(2 * (N + 1), tm), np.zeros(N),
           np.full(N, inf), np.full(2 * N * P, tm)]
    extra_p = []
    for kind in nlp.extras:
        bound = lim.joint_jerk_max if kind == "joint_jerk" else lim.tau_rate_max
        # the interval after a node sees the coefficients at the node, the interval before
        # it their limit from the left (the third path derivative jumps at segment joints)
        after = rate_coefficients(dyn, kind, grid)
        before = rate_coefficients(dyn, kind, grid - LEFT_LIMIT * dyn.length)
        node_terms = [np.vstack([x[:1], y[1:]]) for x, y in zip(after, before)]
        check_terms = rate_coefficients(dyn, kind, pts)
        extra_p += [x.ravel("F") for x in after] + [x.ravel("F") for x in node_terms]
        extra_p += [cols(x) for x in check_terms]
        n_rows = 2 * (2 * N) + 2 * N * P
        lbg.append(np.full(n_rows, -bound))
        ubg.append(np.full(n_rows, bound))
    p = np.concatenate([p] + extra_p)
    lbg, ubg = np.concatenate(lbg), np.concatenate(ubg)
    b0 = np.maximum(b0, 0.0)
    x0 = np.clip(np.concatenate([b0, a0, np.sqrt(b0), h0]), lbx, ubx)
    return NLPData(grid=grid, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, x0=x0)


def rate_coefficients(dyn: PathDynamics, kind: str, s: np.ndarray) -> list[np.ndarray]:
    """The (n, 2) blocks of EXTRA_TERMS[kind] at the path parameters s."""
    c = dyn.at(s)
    if kind == "joint_jerk":
        return [c.q_s, c.q_ss, dyn.q_sss(s)]
    a2_s, a1_s, a0_s = dyn.torque_terms_s(s)
    return [c.a2, c.a1, a2_s, a1_s, a0_s]


# --- the NLP from one interval and one node (structured.py) --------------------------------

def _interval_function(extras: tuple) -> ca.Function:
    """The rows of one interval as an SX Function of (z, q, J): z = (a_k, c_k, a_k+1, c_k+1,
    h_k), q the interval's parameters (ds_k, the P expansion offsets, the 6 check-point
    coefficient blocks of 2P, then per extra limit its terms at the node after, the node
    before and the check points). Rows: the two kinematic links, the two jerk bounds, the
    check-point torques (fraction-major, then joint), then per extra limit its rows at the
    start node (2 joints), the end node (2) and the check points (fraction-major)."""
    P = len(CHECK_FRACTIONS)
    z = ca.SX.sym("z", 5)
    ak, ck, ak1, ck1, h = (z[i] for i in range(5))
    n_q = 1 + P + 6 * 2 * P + sum((2 + 2 + 2 * P) * len(EXTRA_TERMS[k]) for k in extras)
    q = ca.SX.sym("q", n_q)
    J = ca.SX.sym("J")
    ds, s_off = q[0], q[1:1 + P]
    off = 1 + P
    inner = []
    for _ in range(6):
        inner.append(q[off: off + 2 * P])
        off += 2 * P
    da = ak1 - ak
    rows = [ck1 - ck - (ak + ak1) * h / 2,
            (ck + ck1) * h / 2 - da * h**2 / 12 - ds,
            da - J * h, da + J * h]
    states = []
    for j, th in enumerate(CHECK_FRACTIONS):
        u = ck * th * h + ak * (th * h) ** 2 / 2 + da * th**3 * h**2 / 6 - s_off[j]
        v = ck + ak * th * h + da * th**2 * h / 2
        acc = ak + da * th
        states.append((v, acc))
        for i in range(2):
            col = 2 * j + i
            A2i = inner[0][col] + inner[3][col] * u
            A1i = inner[1][col] + inner[4][col] * u
            A0i = inner[2][col] + inner[5][col] * u
            rows.append(A2i * acc + A1i * v**2 + A0i)
    jerk = da / h
    for kind in extras:
        n = len(EXTRA_TERMS[kind])
        blocks = []
        for width in (2, 2, 2 * P):
            blocks.append([q[off + m * width: off + (m + 1) * width].T for m in range(n)])
            off += n * width
        after, before, at_checks = blocks
        rows += _rate_terms(kind, ck, ak, jerk, after)
        rows += _rate_terms(kind, ck1, ak1, jerk, before)
        for j, (v, acc) in enumerate(states):
            rows += _rate_terms(kind, v, acc, jerk, [m[:, 2 * j: 2 * j + 2] for m in at_checks])
    assert off == n_q
    return ca.Function("jerk_interval", [z, q, J], [ca.vertcat(*rows)])


def _node_function() -> ca.Function:
    """Rows of one node, of z = (b_k, a_k, c_k) and q = (A2, A1, A0 of both joints): the
    cone c² − b and the torques of joints 1 and 2."""
    z = ca.SX.sym("z", 3)
    q = ca.SX.sym("q", 6)
    b, a, c = z[0], z[1], z[2]
    return ca.Function("jerk_node", [z, q], [ca.vertcat(
        c**2 - b, q[0] * a + q[2] * b + q[4], q[1] * a + q[3] * b + q[5])])


def build_jerk_nlp(N: int, extras: tuple = ()) -> JerkNLP:
    """The jerk NLP for N intervals (rows in the order jerk_data expects: the two
    kinematic links, the cones, the node torques of joint 1 and of joint 2, the jerk
    bounds, the check-point torques, the extra limits), assembled from one interval and one
    node block with its derivatives (nlp.derivatives: nlpsol options)."""
    P = len(CHECK_FRACTIONS)
    x = ca.MX.sym("x", 4 * N + 3)
    b, a, c, h = x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]
    sizes = [N, 1, 2 * (N + 1), 2 * (N + 1), 2 * (N + 1), N * P] + [N * 2 * P] * 6
    for kind in extras:
        n = len(EXTRA_TERMS[kind])
        sizes += [2 * (N + 1)] * n + [2 * (N + 1)] * n + [N * 2 * P] * n
    p, part = parameters(sizes)
    J = part[1]
    A2, A1, A0 = (ca.reshape(m, N + 1, 2) for m in part[2:5])
    q_rows = [part[0].T, ca.reshape(part[5], N, P).T]
    q_rows += [ca.reshape(m, N, 2 * P).T for m in part[6:12]]
    k = 12
    for kind in extras:
        n = len(EXTRA_TERMS[kind])
        after = [ca.reshape(m, N + 1, 2) for m in part[k: k + n]]
        before = [ca.reshape(m, N + 1, 2) for m in part[k + n: k + 2 * n]]
        at_checks = [ca.reshape(m, N, 2 * P) for m in part[k + 2 * n: k + 3 * n]]
        k += 3 * n
        q_rows += [m[:-1, :].T for m in after] + [m[1:, :].T for m in before]
        q_rows += [m.T for m in at_checks]
    F_i = _interval_function(tuple(extras))
    R = F_i.size1_out(0)
    kk, kn = np.arange(N), np.arange(N + 1)
    r = np.arange(R)[:, None]
    n_g = 2 * N + 3 * (N + 1) + (R - 2) * N
    z = ca.SX.sym("z", 5)
    duration = ca.Function("jerk_interval_time",
                           [z] + [ca.SX.sym(f"q{i}", F_i.sparsity_in(i)) for i in (1, 2)],
                           [z[4]])
    interval = Block(
        fun=F_i, z=ca.vertcat(a[:-1].T, c[:-1].T, a[1:].T, c[1:].T, h.T),
        params=[ca.vertcat(*q_rows), J],
        var=np.array([N + 1, 2 * N + 2, N + 2, 2 * N + 3, 3 * N + 3])[:, None] + kk,
        row=np.where(r < 2, r * N + kk, 2 * N + 3 * (N + 1) + (r - 2) * N + kk),
        objective=duration)
    node = Block(
        fun=_node_function(), z=ca.vertcat(b.T, a.T, c.T),
        params=[ca.vertcat(A2[:, 0].T, A2[:, 1].T, A1[:, 0].T, A1[:, 1].T, A0[:, 0].T,
                           A0[:, 1].T)],
        var=np.array([0, N + 1, 2 * N + 2])[:, None] + kn,
        row=2 * N + np.arange(3)[:, None] * (N + 1) + kn)
    nlp, derivatives = assemble(x, p, [interval, node], n_g)
    return JerkNLP(N=N, nlp=nlp, extras=tuple(extras), derivatives=derivatives)
