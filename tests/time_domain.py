"""An independent jerk-limited formulation for cross-checks: direct transcription in TIME.

M intervals of equal duration T/M with T free; state (s, ṡ, s̈) at the nodes, constant jerk
per interval with the exact cubic integration; torque and joint-speed limits at the nodes
and at the interval midpoints (state and coefficients both exact there: the coefficients are
the symbolic CasADi path terms evaluated at the symbolic s). Shares only the model and the
path with diamond_ocp's planners — not the grid, not the variables, not the constraints.
"""

import casadi as ca
import numpy as np


def solve_time_domain(dyn, M, guess):
    """Minimum T; guess: a Result whose sample_at provides the initial trajectory."""
    lim = dyn.problem.limits
    L = dyn.length
    T = ca.SX.sym("T")
    s = ca.SX.sym("s", M + 1)
    v = ca.SX.sym("v", M + 1)
    a = ca.SX.sym("a", M + 1)
    h = T / M
    u = (a[1:] - a[:-1]) / h  # jerk of each interval
    s_mid = s[:-1] + v[:-1] * h / 2 + a[:-1] * h**2 / 8 + u * h**3 / 48
    v_mid = v[:-1] + a[:-1] * h / 2 + u * h**2 / 8
    a_mid = (a[:-1] + a[1:]) / 2
    g = [s[1:] - s[:-1] - v[:-1] * h - a[:-1] * h**2 / 2 - u * h**3 / 6,
         v[1:] - v[:-1] - a[:-1] * h - u * h**2 / 2]
    lbg = [np.zeros(2 * M)]
    ubg = [np.zeros(2 * M)]
    terms = dyn.terms.map(M + 1)
    terms_mid = dyn.terms.map(M)
    for ss, vv, aa, tm in ((s, v, a, terms), (s_mid, v_mid, a_mid, terms_mid)):
        _, _, _, _, q_s, _, a2, a1, a0 = tm(ss.T)
        n = ss.shape[0]
        for i in range(2):
            g.append((a2[i, :] * aa.T + a1[i, :] * (vv**2).T + a0[i, :]).T)
            lbg.append(np.full(n, -lim.tau_max))
            ubg.append(np.full(n, lim.tau_max))
            if lim.qd_max is not None:
                g.append((q_s[i, :] * vv.T).T)
                lbg.append(np.full(n, -lim.qd_max))
                ubg.append(np.full(n, lim.qd_max))
    g.append(u)
    lbg.append(np.full(M, -lim.jerk_max))
    ubg.append(np.full(M, lim.jerk_max))
    x = ca.vertcat(T, s, v, a)
    inf = np.inf
    lbx = np.concatenate([[1e-3], np.full(M + 1, 0.0), np.zeros(M + 1), np.full(M + 1, -inf)])
    ubx = np.concatenate([[10.0], np.full(M + 1, L), np.full(M + 1, inf), np.full(M + 1, inf)])
    for k, val in ((0, 0.0), (M, L)):
        lbx[1 + k] = ubx[1 + k] = val          # s
        lbx[2 + M + k] = ubx[2 + M + k] = 0.0  # v
        lbx[3 + 2 * M + k] = ubx[3 + 2 * M + k] = 0.0  # a
    t0 = np.linspace(0.0, guess.traversal_time, M + 1)
    d = guess.sample_at(t0)
    x0 = np.concatenate([[guess.traversal_time], d["s"], d["sd"], d["sdd"]])
    solver = ca.nlpsol("time_domain", "ipopt", {"x": x, "f": T, "g": ca.vertcat(*g)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                        "ipopt.tol": 1e-9, "ipopt.max_iter": 3000})
    sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    status = solver.stats()["return_status"]
    return float(sol["x"][0]), status
