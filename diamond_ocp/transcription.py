"""Direct transcription in b = ṡ², a = s̈ (Verscheure et al. 2009). Builds, never solves.

Grid s_0 < … < s_N, Δs_k = s_{k+1} − s_k. Unknowns at the nodes: b_k = ṡ² ≥ 0 and a_k = s̈.
The path acceleration is piecewise linear and continuous in s, so b is piecewise quadratic
and C¹ — a second-order variant of Verscheure's piecewise-constant a, whose time error is
first order in Δs (0.45 % at N = 200 on the battery task, where 0.2 % is required):

    b_{k+1} = b_k + Δs_k (a_k + a_{k+1})              (b' = 2a integrated exactly)
    b_{k+½} = b_k + Δs_k (3a_k + a_{k+1})/4,  a_{k+½} = (a_k + a_{k+1})/2

Limits are imposed at every node and midpoint, with the coefficients evaluated there and the
exact b, a of the trajectory (profile.LinearAccelerationProfile):

    −τ_max ≤ a2_i a + a1_i b + a0_i ≤ τ_max          (eq. 4–5)
    q'_i² b ≤ q̇_max²                                  (eq. 11; a bound on b_k at the nodes)

Objective: the time of the two half intervals with b taken linear on each,
T ≈ Σ_k Δs_k/(c_k + c_{k+½}) + Δs_k/(c_{k+½} + c_{k+1}), with auxiliaries c ≥ 0, c² ≤ b in
place of √b (no derivative at b = 0); at the optimum c = √b. The problem is convex
(linear constraints, cones c² ≤ b, convex objective) and every function is smooth where
Ipopt evaluates it. The time reported to the user is not this estimate but the exact
duration of the reconstructed trajectory. (The jerk-limited, non-convex variant is in
jerk_transcription.py.)

The coefficients are NLP parameters, so one built solver serves every robot, path and
limit with the same N.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .coefficients import PathDynamics
from .mpvc import velocity_b_max


@dataclass(frozen=True)
class TimeOptimalNLP:
    """The symbolic NLP for N intervals and the layout of its x, g and p vectors."""

    N: int
    nlp: dict

    def split(self, x: np.ndarray):
        """(b, a, c, c_mid) from the stacked decision vector."""
        N = self.N
        return x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]


def build_nlp(N: int) -> TimeOptimalNLP:
    b = ca.SX.sym("b", N + 1)
    a = ca.SX.sym("a", N + 1)
    c = ca.SX.sym("c", N + 1)
    cm = ca.SX.sym("c_mid", N)
    ds = ca.SX.sym("ds", N)
    node = [ca.SX.sym(n, N + 1, 2) for n in ("A2", "A1", "A0")]
    mid = [ca.SX.sym(n + "_mid", N, 2) for n in ("A2", "A1", "A0", "QS2")]
    bm = b[:-1] + ds * (3 * a[:-1] + a[1:]) / 4
    am = (a[:-1] + a[1:]) / 2
    link = b[1:] - b[:-1] - ds * (a[:-1] + a[1:])
    dt = ds / (c[:-1] + cm) + ds / (cm + c[1:])
    g = [link]
    for i in range(2):
        g.append(node[0][:, i] * a + node[1][:, i] * b + node[2][:, i])
        g.append(mid[0][:, i] * am + mid[1][:, i] * bm + mid[2][:, i])
    for i in range(2):
        g.append(mid[3][:, i] * bm)
    g += [c**2 - b, cm**2 - bm]
    p = ca.vertcat(ds, *[ca.vec(m) for m in node + mid])
    nlp = {"x": ca.vertcat(b, a, c, cm), "p": p, "f": ca.sum1(dt), "g": ca.vertcat(*g)}
    return TimeOptimalNLP(N=N, nlp=nlp)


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


def nlp_data(nlp: TimeOptimalNLP, dyn: PathDynamics, grid: np.ndarray,
             x_guess: np.ndarray) -> NLPData:
    """Parameters, bounds and initial guess of the NLP for one problem."""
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
    ub_b = velocity_b_max(nodes, limits.qd_max)
    ub_b[[0, -1]] = 0.0  # rest to rest
    lbx = np.concatenate([np.zeros(N + 1), np.full(N + 1, -inf), np.zeros(2 * N + 1)])
    ubx = np.concatenate([ub_b, np.full(N + 1, inf), np.sqrt(ub_b), np.full(N, inf)])
    tm = limits.tau_max
    n_tau = 2 * (2 * N + 1)
    lbg = [np.zeros(N), np.full(n_tau, -tm), np.full(2 * N, -inf), np.full(2 * N + 1, -inf)]
    ubg = [np.zeros(N), np.full(n_tau, tm), np.full(2 * N, qd2), np.zeros(2 * N + 1)]
    x0 = np.clip(x_guess, lbx, ubx)
    return NLPData(grid=grid, p=np.asarray(p), lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg),
                   ubg=np.concatenate(ubg), x0=x0)


def guess_from_nodes(grid: np.ndarray, b: np.ndarray, a: np.ndarray | None = None):
    """An initial decision vector (b, a, c, c_mid) from node values of b (and a)."""
    b = np.maximum(b, 0.0)
    if a is None:
        a = np.gradient(b, grid) / 2
    ds = np.diff(grid)
    bm = np.maximum(b[:-1] + ds * (3 * a[:-1] + a[1:]) / 4, 0.0)
    return np.concatenate([b, a, np.sqrt(b), np.sqrt(bm)])


def tighten(nlp: TimeOptimalNLP, data: NLPData, tau_excess: np.ndarray,
            qd_ratio: np.ndarray, x0: np.ndarray) -> NLPData:
    """Bounds backed off on the intervals where the continuous trajectory broke a limit.

    tau_excess: (N, 2) torque above tau_max between the check points [N m] (≤ 0: none);
    qd_ratio: (N,) largest |θ̇|/θ̇_max on each interval. The torque bounds of the interval's
    check rows move inwards by 1.2·excess; its b bounds (nodes and midpoint) shrink by the
    square of the speed ratio (times 1.001). x0 is the warm start.
    """
    N = nlp.N
    lbg, ubg, ubx = data.lbg.copy(), data.ubg.copy(), data.ubx.copy()
    base = N  # after the N link rows: per joint, N+1 node rows then N midpoint rows
    for i in range(2):
        node0 = base + i * (2 * N + 1)
        mid0 = node0 + N + 1
        margin = 1.2 * np.maximum(tau_excess[:, i], 0.0)
        for rows in (node0 + np.arange(N), node0 + np.arange(1, N + 1), mid0 + np.arange(N)):
            m = np.minimum(margin, 0.25 * (ubg[rows] - lbg[rows]))  # keep lb < ub
            ubg[rows] -= m
            lbg[rows] += m
    shrink = 1.0 / (1.001 * np.maximum(qd_ratio, 1.0) ** 2)
    shrink[qd_ratio <= 1.0] = 1.0
    vel0 = base + 2 * (2 * N + 1)
    for i in range(2):
        rows = vel0 + i * N + np.arange(N)
        ubg[rows] = np.minimum(ubg[rows], ubg[rows] * shrink)
    node_shrink = np.ones(N + 1)
    node_shrink[:-1] = np.minimum(node_shrink[:-1], shrink)
    node_shrink[1:] = np.minimum(node_shrink[1:], shrink)
    ubx[: N + 1] *= node_shrink
    ubx[2 * N + 2: 3 * N + 3] *= np.sqrt(node_shrink)
    return NLPData(grid=data.grid, p=data.p, lbx=data.lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                   x0=np.clip(x0, data.lbx, ubx))
