"""Direct transcription in b = ṡ², a = s̈ (Verscheure et al. 2009). Builds, never solves.

Grid s_0 < … < s_N, Δs_k = s_{k+1} − s_k. Unknowns at the nodes: b_k = ṡ² ≥ 0 and a_k = s̈.
The path acceleration is piecewise linear and continuous in s, so b is piecewise quadratic
and C¹ (a second-order variant of Verscheure's piecewise-constant a, whose time error is
first order in Δs: 0.45 % at N = 200 on the battery task, against 0.2 % required):

    b_{k+1} = b_k + Δs_k (a_k + a_{k+1})              (b' = 2a integrated exactly)
    b_{k+½} = b_k + Δs_k (3a_k + a_{k+1})/4,  a_{k+½} = (a_k + a_{k+1})/2

Limits are imposed at every node and at every midpoint, with the coefficients evaluated
there and the exact b, a of the trajectory (profile.LinearAccelerationProfile):

    −τ_max ≤ a2_i a + a1_i b + a0_i ≤ τ_max          (eq. 4–5)
    q'_i² b ≤ q̇_max²                                  (eq. 11; a bound on b_k at the nodes)

Objective: the traversal time of the two half intervals with b taken linear on each,
T ≈ Σ_k Δs_k/(c_k + c_{k+½}) + Δs_k/(c_{k+½} + c_{k+1}), with auxiliaries c ≥ 0, c² ≤ b in
place of √b, which has no derivative at b = 0. At the optimum c = √b. The set is convex
(linear constraints, convex cones c² ≤ b) and every function is smooth where Ipopt
evaluates it. The time reported to the user is not this estimate but the exact duration of
the reconstructed trajectory.

The coefficients are NLP parameters, so one built solver serves every robot, path and
limit with the same N.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .coefficients import Coefficients, PathDynamics


@dataclass(frozen=True)
class ConvexNLP:
    """The symbolic NLP for N intervals and the layout of its x, g and p vectors."""

    N: int
    nlp: dict

    @property
    def n_x(self) -> int:
        return 4 * self.N + 3

    def split(self, x: np.ndarray):
        """(b, a, c, c_mid) from the stacked decision vector."""
        N = self.N
        return x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]


def build_convex_nlp(N: int) -> ConvexNLP:
    b = ca.SX.sym("b", N + 1)
    a = ca.SX.sym("a", N + 1)
    c = ca.SX.sym("c", N + 1)
    cm = ca.SX.sym("c_mid", N)
    ds = ca.SX.sym("ds", N)
    node = [ca.SX.sym(n, N + 1, 2) for n in ("A2", "A1", "A0")]
    mid = [ca.SX.sym(n + "_mid", N, 2) for n in ("A2", "A1", "A0", "QS2")]
    bm = b[:-1] + ds * (3 * a[:-1] + a[1:]) / 4
    am = (a[:-1] + a[1:]) / 2
    g = [b[1:] - b[:-1] - ds * (a[:-1] + a[1:])]
    for i in range(2):
        g.append(node[0][:, i] * a + node[1][:, i] * b + node[2][:, i])
        g.append(mid[0][:, i] * am + mid[1][:, i] * bm + mid[2][:, i])
    for i in range(2):
        g.append(mid[3][:, i] * bm)
    g += [c**2 - b, cm**2 - bm]
    T = ca.sum1(ds / (c[:-1] + cm) + ds / (cm + c[1:]))
    p = ca.vertcat(ds, *[ca.vec(m) for m in node + mid])
    nlp = {"x": ca.vertcat(b, a, c, cm), "p": p, "f": T, "g": ca.vertcat(*g)}
    return ConvexNLP(N=N, nlp=nlp)


@dataclass(frozen=True)
class ConvexData:
    """Numbers for one solve: parameters, bounds and an initial guess."""

    grid: np.ndarray   # (N+1,) m
    p: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    x0: np.ndarray
    nodes: Coefficients
    mids: Coefficients


def convex_data(nlp: ConvexNLP, dyn: PathDynamics, grid: np.ndarray,
                b_guess: np.ndarray) -> ConvexData:
    """Parameters, bounds and initial guess of the convex NLP for one problem."""
    limits = dyn.problem.limits
    N = nlp.N
    ds = np.diff(grid)
    nodes = dyn.at(grid)
    mids = dyn.at(grid[:-1] + 0.5 * ds)
    p = np.concatenate([ds, nodes.a2.ravel("F"), nodes.a1.ravel("F"), nodes.a0.ravel("F"),
                        mids.a2.ravel("F"), mids.a1.ravel("F"), mids.a0.ravel("F"),
                        (mids.q_s**2).ravel("F")])
    inf = np.inf
    qd2 = limits.qd_max**2 if limits.qd_max is not None else inf
    qs2 = np.max(nodes.q_s**2, axis=1)
    with np.errstate(divide="ignore"):
        ub_b = np.where(qs2 > 0, qd2 / qs2, inf)
    ub_b[[0, -1]] = 0.0  # rest to rest
    lbx = np.concatenate([np.zeros(N + 1), np.full(N + 1, -inf), np.zeros(2 * N + 1)])
    ubx = np.concatenate([ub_b, np.full(N + 1, inf), np.sqrt(ub_b), np.full(N, inf)])
    tm = limits.tau_max
    n_tau = 2 * (2 * N + 1)
    lbg = np.concatenate([np.zeros(N), np.full(n_tau, -tm), np.full(2 * N, -inf),
                          np.full(2 * N + 1, -inf)])
    ubg = np.concatenate([np.zeros(N), np.full(n_tau, tm), np.full(2 * N, qd2),
                          np.zeros(2 * N + 1)])
    # reorder the torque rows to the order of build_convex_nlp: node1, mid1, node2, mid2
    b0 = np.clip(b_guess, 0.0, ub_b)
    a0 = np.gradient(b0, grid) / 2
    bm0 = np.maximum(b0[:-1] + ds * (3 * a0[:-1] + a0[1:]) / 4, 0.0)
    x0 = np.concatenate([b0, a0, np.sqrt(b0), np.sqrt(bm0)])
    return ConvexData(grid=grid, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, x0=x0,
                      nodes=nodes, mids=mids)
