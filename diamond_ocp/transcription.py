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
limit with the same N. The rows are written once per interval and once per node and the
NLP, its Jacobian and its Lagrangian Hessian are assembled from them (structured.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .coefficients import PathDynamics
from .mpvc import velocity_b_max
from .structured import Block, assemble, parameters


@dataclass(frozen=True)
class TimeOptimalNLP:
    """The symbolic NLP for N intervals and the layout of its x, g and p vectors."""

    N: int
    nlp: dict
    derivatives: dict | None = None  # nlpsol options jac_g, hess_lag

    def split(self, x: np.ndarray):
        """(b, a, c, c_mid) from the stacked decision vector."""
        N = self.N
        return x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]


def _interval_function() -> tuple[ca.Function, ca.Function]:
    """Rows and objective of one interval: z = (b_k, a_k, c_k, c_mid_k, b_k+1, a_k+1,
    c_k+1), q = (Δs_k, midpoint A2, A1, A0 of joints 1 and 2, midpoint q'² of both).
    Rows: the link, the midpoint torques of joints 1 and 2, the midpoint joint speeds of
    joints 1 and 2, the midpoint cone."""
    z = ca.SX.sym("z", 7)
    q = ca.SX.sym("q", 9)
    b0, a0, c0, cm, b1, a1, c1 = (z[i] for i in range(7))
    ds = q[0]
    bm = b0 + ds * (3 * a0 + a1) / 4
    am = (a0 + a1) / 2
    rows = [b1 - b0 - ds * (a0 + a1)]
    rows += [q[1 + i] * am + q[3 + i] * bm + q[5 + i] for i in range(2)]
    rows += [q[7 + i] * bm for i in range(2)]
    rows += [cm**2 - bm]
    dt = ds / (c0 + cm) + ds / (cm + c1)
    return (ca.Function("convex_interval", [z, q], [ca.vertcat(*rows)]),
            ca.Function("convex_interval_time", [z, q], [dt]))


def _node_function() -> ca.Function:
    """Rows of one node, z = (b_k, a_k, c_k), q = (A2, A1, A0 of joints 1 and 2): the
    torques of joints 1 and 2 and the cone c² − b."""
    z = ca.SX.sym("z", 3)
    q = ca.SX.sym("q", 6)
    b, a, c = z[0], z[1], z[2]
    return ca.Function("convex_node", [z, q], [ca.vertcat(
        q[0] * a + q[2] * b + q[4], q[1] * a + q[3] * b + q[5], c**2 - b)])


def build_nlp(N: int) -> TimeOptimalNLP:
    """The convex NLP for N intervals, assembled from one interval and one node block
    (structured.py). Rows: N links; per joint its N+1 node torques then N midpoint torques;
    the midpoint joint speeds of joint 1 then joint 2 (N each); the N+1 node cones and the
    N midpoint cones."""
    x = ca.MX.sym("x", 4 * N + 3)
    b, a, c, cm = x[: N + 1], x[N + 1: 2 * N + 2], x[2 * N + 2: 3 * N + 3], x[3 * N + 3:]
    sizes = [N] + [2 * (N + 1)] * 3 + [2 * N] * 4
    p, part = parameters(sizes)
    node = [ca.reshape(m, N + 1, 2) for m in part[1:4]]
    mid = [ca.reshape(m, N, 2) for m in part[4:8]]
    kk, kn = np.arange(N), np.arange(N + 1)
    tau0 = [N + i * (2 * N + 1) for i in range(2)]   # first node torque row of joint i
    vel0 = N + 2 * (2 * N + 1)
    cone0 = vel0 + 2 * N
    F_i, T_i = _interval_function()
    interval = Block(
        fun=F_i, z=ca.vertcat(b[:-1].T, a[:-1].T, c[:-1].T, cm.T, b[1:].T, a[1:].T, c[1:].T),
        params=[ca.vertcat(part[0].T, *[m[:, i].T for m in mid for i in range(2)])],
        var=np.array([0, N + 1, 2 * N + 2, 3 * N + 3, 1, N + 2, 2 * N + 3])[:, None] + kk,
        row=np.vstack([kk, tau0[0] + N + 1 + kk, tau0[1] + N + 1 + kk, vel0 + kk,
                       vel0 + N + kk, cone0 + N + 1 + kk]),
        objective=T_i)
    nodes = Block(
        fun=_node_function(), z=ca.vertcat(b.T, a.T, c.T),
        params=[ca.vertcat(*[m[:, i].T for m in node for i in range(2)])],
        var=np.array([0, N + 1, 2 * N + 2])[:, None] + kn,
        row=np.vstack([tau0[0] + kn, tau0[1] + kn, cone0 + kn]))
    nlp, derivatives = assemble(x, p, [interval, nodes], cone0 + 2 * N + 1, expand=True)
    return TimeOptimalNLP(N=N, nlp=nlp, derivatives=derivatives)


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
