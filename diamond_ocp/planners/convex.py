"""The convex planner: grid, starting guess, NLP solve and the back-off that makes the limits
hold between the grid nodes (docs/reference.md, "Methods").

After a solve the continuous trajectory is checked as the verification checks it (the
enforced limits, result.VERIFY_SAMPLES points in time per interval; the Result reuses the
last one as its enforced_check); where a limit is exceeded by more than BACKOFF_TOL
(relative), the bounds of that limit on that interval are backed off and the NLP is solved
again from its solution, at most BACKOFF_ROUNDS times. BACKOFF_TOL = 0.2 % keeps a 2.5x
margin to the 0.5 % the limits must hold to everywhere.

To the tolerance (refine.py) every solve after the first starts warm from the last solution
on another grid (nlp/warm.py: its unknowns moved onto the new grid): on the test tasks the
refined solve then takes 13–16 Mehrotra iterations instead of 15–18 cold (27–59 cold before
the cold start's multipliers were centred: nlp/fast.MEHROTRA_MU_START), the coarse solve of
the error estimate ~14 (at the tight tolerance) instead of ~20 (loose). The back-off
re-solves start warm from the solution they back off from.
"""

from __future__ import annotations

import time

import numpy as np

from ..coefficients import PathDynamics, make_grid
from ..limits import active_limits, check_profile
from ..mpvc import AccelerationRows, check_static, mpvc, reachable_b
from ..nlp import rows
from ..nlp.convex import guess_from_nodes
from ..nlp.solvers import Solvers
from ..nlp.warm import WarmPoint
from ..profile import LinearAccelerationProfile
from ..result import Result, finish, verify_density
from . import refine

BACKOFF_TOL = 2e-3
BACKOFF_ROUNDS = 3
BACKOFF_GAIN = 1.2     # an acceleration-level bound moves in by this times the excess
BACKOFF_FLOOR = 0.75   # and never below this share of the limit on one interval


def convex_limits(problem):
    """The limits the convex transcription enforces: every one of order ≤ 2."""
    return tuple(lim for lim in active_limits(problem.limits) if lim.order <= 2)


# The starting guess is START_SCALE times the forward-backward profile under the MPVC
# (mpvc.reachable_b, START_PASSES passes): near the optimum, but inside every limit. Measured
# on the ten test task kinds (tests/conftest.py), Mehrotra iterations of the cold convex
# solve against the guess before (a quarter of the MPVC's minimum, tapered to 0 at the ends
# by sin²): N = 200 234 -> 186, N = 400 247 -> 196, N = 1000 279 -> 223; the jerk method's
# convex start (then to tol 1e-5) at N = 200 231 -> 113, at N = 1000 225 -> 127 (its jerk
# solves 428 -> 435 iterations there, one task 36 -> 46), and 14-17 per task to the tighter
# tol 1e-8 it has now (nlp/fast.py MODES); T the same to 1e-11. Scale 0.9 made the jerk
# starts slower than before (260), 0.6-0.8 and 2 or 3 passes were alike (183-205).
START_SCALE = 0.8
START_PASSES = 2


def initial_b(grid: np.ndarray, rows: AccelerationRows, sd_max: np.ndarray) -> np.ndarray:
    """The starting guess of b at the grid nodes (START_SCALE, above): rows, the
    acceleration-level rows at the grid nodes; sd_max, the MPVC there."""
    cap = np.minimum(sd_max**2, 1e6)   # a path stretch without any limit: ṡ ≤ 1000 m/s
    cap[[0, -1]] = 0.0                 # rest to rest
    b = reachable_b(rows, grid, cap, START_PASSES)
    return START_SCALE * b


def backoff_factors(check, limits, n_intervals: int, factors: dict) -> dict | None:
    """New bound factors per limit and interval where the check found an excess above
    BACKOFF_TOL, or None where none did. An acceleration-level bound moves in by
    BACKOFF_GAIN times the relative excess, a speed-level bound by the excess itself (the
    speed scales linearly with it)."""
    out, moved = {}, False
    for lim in limits:
        ratio = check.worst_per_interval(lim, n_intervals)
        f = factors.get(lim.name, np.ones(n_intervals)).copy()
        over = ratio > 1 + BACKOFF_TOL
        if np.any(over):
            moved = True
            if lim.order == 1:
                f[over] /= ratio[over] * (1 + 0.5 * BACKOFF_TOL)
            else:
                f[over] *= np.maximum(1 - BACKOFF_GAIN * (ratio[over] - 1), BACKOFF_FLOOR)
        out[lim.name] = f
    return out if moved else None


def plan_convex(problem, N: int, dyn=None, solvers=None) -> Result:
    """The convex method to the configured accuracy: on the grid of N intervals, refined
    (refine.py) until the estimated relative error of T is below solver.tol."""
    t0 = time.perf_counter()
    solvers = solvers or Solvers()
    dyn = dyn or PathDynamics(problem)
    grid = make_grid(dyn.path, N)
    tol = problem.solver.tol
    if tol is None:
        return refine.verified(solve_convex(problem, N, dyn, solvers, grid=grid))
    last: dict = {}

    def solve(g, role, fallback):
        # the coarse solve only feeds the error estimate: no back-off, and it is no start
        # for the refined solves (they start from the last solve on the refinement's grids)
        r, point = _solve(problem, dyn, solvers, g, backoff=role != "estimate",
                          fallback=fallback, warm=last.get("point"))
        if role != "estimate" and point is not None:
            last["point"] = point
        return r

    solve_on = refine.with_fallback(solve)
    result, ref = refine.adaptive(solve_on, grid, tol, N, keep=dyn.path.joints)
    result = refine.verified(result, solve_on, result.profile.s)
    return refine.finish(result, ref, tol, N, t0)


def solve_convex(problem, N: int, dyn=None, solvers=None, backoff: bool = True,
                 grid=None, fallback: bool = True) -> Result:
    """Time-optimal trajectory under every limit of order ≤ 2 (convex NLP) on one grid
    (default: make_grid's of N intervals).

    backoff=False is the solve of a starting guess (for the jerk method): no re-solves to
    make the limits hold between the nodes, and the looser option set "convex_start"."""
    solvers = solvers or Solvers()
    dyn = dyn or PathDynamics(problem)
    grid = make_grid(dyn.path, N) if grid is None else np.asarray(grid, dtype=float)
    return _solve(problem, dyn, solvers, grid, backoff, fallback)[0]


def _solve(problem, dyn, solvers, grid, backoff: bool = True, fallback: bool = True,
           warm: WarmPoint | None = None) -> tuple[Result, WarmPoint | None]:
    """solve_convex on ``grid``, started from ``warm`` (a solution of the same task on
    another grid) where given; returns the Result and its final NLP solution as a
    WarmPoint for the next solve (None where it failed). A warm solve
    without back-off is held to the tight option set: from a start this close to the
    answer the loose one would stop near the start, not near its own optimum."""
    t0 = time.perf_counter()
    limits = convex_limits(problem)
    N = len(grid) - 1
    nlp = solvers.convex_nlp(N, rows.shapes(limits))
    # the model at the nodes and midpoints: the static check there (the NLP's own points,
    # where its rows would be infeasible), the starting guess and the NLP's parameters
    both = dyn.at(np.sort(np.concatenate([grid, grid[:-1] + 0.5 * np.diff(grid)])))
    rows_both = AccelerationRows.of(both, limits)   # for the check and the guess
    nodes, mids = both.every_other(0), both.every_other(1)
    moved = warm.onto(nlp.nlp, grid) if warm is not None else None
    if moved is not None:   # the static check alone: no guess from the MPVC needed
        check_static(dyn, limits, both, rows_both.static_ok())
        guess, warm = moved, WarmPoint(nlp.nlp, grid, moved)
    else:
        m = mpvc(both, limits, rows_both)
        check_static(dyn, limits, both, m.static_ok)
        b0 = initial_b(grid, rows_both.every_other(0), m.sd_max[0::2])
        guess, warm = guess_from_nodes(grid, b0), None
    option_set = "convex" if backoff or warm is not None else "convex_start"
    factors: dict = {}
    rounds = 0
    attempts = []
    first = None   # the NLP's own optimum, before any back-off
    while True:
        data = nlp.data(dyn, grid, limits, guess, factors, nodes=nodes, mids=mids)
        sol, tried = solvers.solve(nlp.nlp, data, option_set, problem.solver.max_iter, warm,
                                   fallback)
        attempts += tried
        b, a, _, _ = nlp.split(sol.x)
        b = b.copy()
        b[[0, -1]] = 0.0  # rest to rest (the solver returns its bound to ~1e-17)
        profile = LinearAccelerationProfile.from_nodes(grid, b, a)
        if first is None:
            first = profile
        check = None
        if not sol.status.ok or rounds == BACKOFF_ROUNDS or not backoff:
            break
        check = check_profile(limits, dyn, profile, verify_density(N))
        new = backoff_factors(check, limits, N, factors)
        if new is None:
            break
        factors, guess, warm = new, sol.x, sol
        rounds += 1
    point = WarmPoint(nlp.nlp, grid, sol.x) if sol.status.ok else None
    return finish("convex", N, sol.status, profile, dyn, t0, message=sol.message,
                  iterations=sol.iterations, enforced=[lim.name for lim in limits],
                  nlp_solver=sol.solver, objective=sol.f, backoff_rounds=rounds,
                  attempts=attempts, checked=check,
                  nlp_profile=first if rounds else None), point
