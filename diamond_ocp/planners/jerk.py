"""The jerk-limited planner (sequential scheme): the convex problem first, then a grid of N
intervals equally spaced in the convex solution's time, then the jerk NLP (nlp/jerk.py) on
it, started from the convex solution sampled at the new nodes and slowed down in time.

The start: the convex solution slowed down START_TIME_SCALE times (ṡ/λ, s̈/λ², s⃛/λ³, the
dynamic part of the torques /λ²) lies well inside the torque limits and nearly inside the
jerk limit, so the solver starts from the interior and only speeds it up, instead of first
pulling a trajectory far outside the jerk limit (where the convex solution is) back in.

To the tolerance (refine.py) every solve after the first starts warm from the last jerk
solution on another grid, at its own speed (no slowing down): the refined solve then takes
~14–29 iterations instead of ~37–49 (nlp/fast.py, WARM_MU_BARRIER).

Grid sequencing (solve_jerk_sequenced): where the fast solver solves, the first jerk solve
on a grid of N ≥ SEQUENCE_MIN_N intervals is preceded by one on every SEQUENCE_FACTOR-th
node of that grid, and starts warm from it. The grid's NLP is the same as a cold solve's:
T the same where both reach the tolerance (where a cold solve stops at the acceptable level
it can end farther from Ipopt's: tau_rate_max 300 N m/s at N = 800, cold 6.8e-6 off after
243 iterations, sequenced 3.3e-9). The cold solve's iterations grow with N (median 26.5 at
N = 400, 39 at 3200, on the tasks of SEQUENCE_FACTOR's comment), the warm solve's much less
(20 and 21, after 22–27 on the coarse grid). The cold start's jerk rows are violated in
proportion to N, at the convex solution's acceleration jumps; a start smoothed to keep
them took more iterations, not fewer (N = 800: 1.4–1.7 times as many).

Where the solve is sequenced, the convex start is solved on N // SEQUENCE_FACTOR intervals
too (JerkStart): it places the N-interval time grid as well as the convex solution on N
did. On the same tasks, against fixed grids of 6400 intervals, the jerk T's error was
3.15e-5 / 7.15e-6 / 2.00e-7 (median) at N = 400 / 800 / 3200, against 3.12e-5 / 6.85e-6 /
1.97e-7 from the convex start on N (the largest 8.7e-5 / 1.5e-5 / 6.8e-7 against 8.2e-5 /
1.6e-5 / 7.2e-7; the two T up to 1.3e-5 apart at N = 400, 6e-8 at 3200), and a new task
took 0.78 / 0.77 / 0.78 / 0.81 of the time at N = 400 / 800 / 1600 / 3200 (paired in one
process: 32, 16, 8 and 4 pairs; the convex start on N was 18–27 % of a task).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..coefficients import PathDynamics
from ..errors import ConfigError, InfeasibleError, SolverError
from ..limits import active_limits, by_name
from ..nlp import rows
from ..nlp.jerk import CHECK_FRACTIONS
from ..nlp.solvers import Solvers
from ..profile import ConstantJerkProfile
from ..result import Result, finish
from . import refine
from .convex import solve_convex

START_TIME_SCALE = 2.0
JERK_PRIMARY_MAX_ITER = 400  # an attempt gives way to the next after this (not Ipopt's last)
RAMP_RESOLUTION = 3   # intervals at least in a jerk ramp from (to) rest at the path ends
RAMP_GROWTH = 1.5     # growth of the interval durations away from the ends
# Shortest end interval, as a share of the uniform one: a ramp much shorter than the grid
# resolves costs no time worth resolving (with h = T/(20 N) at N = 200 the unresolved ramp
# can cost ~h/2 ≈ 3e-5 s), and much shorter intervals beside the uniform ones leave the
# NLP badly scaled.
RAMP_FLOOR = 0.05
# Grid sequencing (module docstring). Measured on the ten test task kinds and ten bench
# tasks (new place points), iteration work (the fine solve's iterations plus the coarse
# one's / SEQUENCE_FACTOR) against the cold solve: N = 400 0.77, 800 0.64, 1600 0.58,
# 3200 0.61; factor 2: 0.95–0.87, 4: 0.81–0.67, 16 at N ≥ 1600: 0.57–0.59; at N = 200 (a
# coarse grid of 25 or 50) 0.95, not worth a second solve. T the same to 2.6e-10 at
# N ≥ 800; at N = 400 up to 9.1e-9 apart on five tasks, where the sequenced T is the one
# within 1.4e-10 of Ipopt's (battery task) and the cold one 8.7e-9 from it. Wall time of
# a new task, paired: 0.93 (N = 400), 0.82 (800), 0.76 (1600), 0.73 (3200).
SEQUENCE_MIN_N = 400
SEQUENCE_FACTOR = 8


def time_grid(profile, N: int, ramp_start: float, ramp_end: float, joints=(), dense=None):
    """N+1 nodes equally spaced in time along a profile, refined at the ends: (s_k, t_k).

    The jerk transcription resolves time, not length: near rest a grid uniform in s puts
    tens of milliseconds into one interval. The convex solution's timing is close enough
    to the jerk-limited one to place the nodes. Where the jerk ramp from (to) rest, of
    estimated duration ramp_start (ramp_end) [s], is shorter than RAMP_RESOLUTION uniform
    intervals, the end intervals shrink to ramp/RAMP_RESOLUTION (not below RAMP_FLOOR times
    the uniform duration) and grow geometrically by RAMP_GROWTH to the uniform duration.
    The node nearest to each segment joint is moved onto it, so that the jumps of the third
    path derivative (and of the joint jerk) fall on nodes (dense: the profile's dense map
    from s to t, _dense's, when already computed).
    """
    T = profile.duration

    def ramp(duration, h_uniform):
        steps = []
        h = max(duration / RAMP_RESOLUTION, RAMP_FLOOR * h_uniform)
        while h < h_uniform and len(steps) < N // 4:
            steps.append(h)
            h *= RAMP_GROWTH
        return steps

    h_u = T / N
    head, tail = ramp(ramp_start, h_u), ramp(ramp_end, h_u)
    n_mid = N - len(head) - len(tail)
    rest = T - sum(head) - sum(tail)
    dts = np.concatenate([head, np.full(n_mid, rest / n_mid), tail[::-1]])
    t = np.concatenate([[0.0], np.cumsum(dts)])
    t[-1] = T
    s = profile.sample(t)[0]
    s[0], s[-1] = profile.s[0], profile.s[-1]
    s = np.maximum.accumulate(s)
    if len(joints):
        dense_s, dense_t = dense if dense is not None else _dense(profile, N)
        for sj in joints:
            k = int(np.argmin(np.abs(s[1:-1] - sj))) + 1
            if s[k - 1] < sj < s[k + 1]:
                s[k] = sj
                t[k] = float(np.interp(sj, dense_s, dense_t))
    return s, t


def plan_jerk(problem, N: int, dyn=None, solvers=None) -> Result:
    """The jerk method to the configured accuracy: its time grid of N intervals refined
    (refine.py) until the estimated relative error of T is below solver.tol."""
    t0 = time.perf_counter()
    solvers = solvers or Solvers()
    dyn = dyn or PathDynamics(problem)
    start = JerkStart.of(problem, N, dyn, solvers)
    tol = problem.solver.tol
    if tol is None:
        result = refine.verified(solve_jerk_sequenced(problem, start.grid, start, dyn,
                                                      solvers))
        return dataclasses.replace(result, solve_time=time.perf_counter() - t0)
    last: dict = {}

    def solve(g, role, fallback):
        # every solve after the first starts warm from the last one on the refinement's
        # grids (the coarse solve of the estimate is no start for the others); the first
        # (the main one) is sequenced
        warm = last.get("result")
        if warm is None:
            r = solve_jerk_sequenced(problem, g, start, dyn, solvers, fallback=fallback)
        else:
            r = solve_jerk_on(problem, g, start, dyn, solvers, fallback=fallback, warm=warm)
        if role != "estimate":
            last["result"] = r
        return r

    solve_on = refine.with_fallback(solve)
    result, ref = refine.adaptive(solve_on, start.grid, tol, N,
                                  keep=start.grid[np.isin(start.grid, dyn.path.joints)])
    result = refine.verified(result, solve_on, result.profile.s)
    return refine.finish(result, ref, tol, N, t0)


def solve_jerk(problem, N: int, dyn=None, solvers=None) -> Result:
    """Time-optimal trajectory under every limit, the path jerk included, on the time grid
    of N intervals (no refinement)."""
    t0 = time.perf_counter()
    solvers = solvers or Solvers()
    dyn = dyn or PathDynamics(problem)
    start = JerkStart.of(problem, N, dyn, solvers)
    result = solve_jerk_sequenced(problem, start.grid, start, dyn, solvers)
    return dataclasses.replace(result, solve_time=time.perf_counter() - t0)


def sequenced(N: int, solvers) -> bool:
    """Whether the first jerk solve on N intervals is sequenced: N ≥ SEQUENCE_MIN_N and the
    fast solver solves (configured, and its C kernel compiled; without it Ipopt solves
    every NLP, cold, as the reference)."""
    return N >= SEQUENCE_MIN_N and solvers.nlp_solver == "fast" and solvers.fast.available


def solve_jerk_sequenced(problem, grid: np.ndarray, start: JerkStart, dyn, solvers,
                         fallback: bool = True) -> Result:
    """solve_jerk_on from the start, cold; but where sequenced(N, solvers), first on
    every SEQUENCE_FACTOR-th of the grid's nodes (N // SEQUENCE_FACTOR intervals, the first
    attempt alone) and then on the grid, warm from that solution (module docstring).
    Where the coarse solve fails, the grid's solve is the cold one; where the warm one
    fails, its fallbacks (the fast solver's second option set, then Ipopt) start from the
    coarse solution too. The Result's info["coarse_start"] holds the coarse solve's N and
    iterations; its iterations are the grid's solve's."""
    N = len(grid) - 1
    coarse = None
    if sequenced(N, solvers):
        nodes = np.round(np.linspace(0, N, N // SEQUENCE_FACTOR + 1)).astype(int)
        try:
            coarse = solve_jerk_on(problem, grid[nodes], start, dyn, solvers, fallback=False)
        except (InfeasibleError, SolverError):
            pass   # the grid's solve cold
    result = solve_jerk_on(problem, grid, start, dyn, solvers, fallback=fallback,
                           warm=coarse)
    if coarse is None:
        return result
    return dataclasses.replace(result, info={
        **result.info, "coarse_start": {"N": coarse.N, "iterations": coarse.iterations}})


@dataclass(frozen=True)
class JerkStart:
    """The convex solution that places the jerk grid and starts the jerk NLP: its profile,
    the time grid of N intervals (s) and a dense map from s to its time. Where the jerk
    solve is sequenced (sequenced(N, solvers)) the convex solve is on N // SEQUENCE_FACTOR
    intervals, the coarse jerk solve's number (module docstring), and on N where it fails
    there."""

    convex: Result
    grid: np.ndarray
    dense_s: np.ndarray
    dense_t: np.ndarray

    @classmethod
    def of(cls, problem, N: int, dyn, solvers) -> "JerkStart":
        jerk = by_name(active_limits(problem.limits), "jerk")
        if jerk is None:
            raise ConfigError("method 'jerk': needs limits.jerk_max")
        try:
            convex = _convex_start(problem, N, dyn, solvers)
        except InfeasibleError as exc:
            # the static check before any solve (no result) is the task's, not the start's
            what = "" if exc.result is None else "the convex starting solve failed: "
            raise InfeasibleError(f"jerk: {what}{exc}", s=exc.s, result=exc.result) from None
        except SolverError as exc:
            raise SolverError(f"jerk: the convex starting solve failed: {exc}",
                              result=exc.result) from None
        cp = convex.profile
        J = jerk.bound
        dense_s, dense_t = _dense(cp, N)
        grid, _ = time_grid(cp, N, abs(cp.a[0]) / J, abs(cp.a[-1]) / J,
                            joints=dyn.path.joints[1:-1], dense=(dense_s, dense_t))
        return cls(convex=convex, grid=grid, dense_s=dense_s, dense_t=dense_t)

    def times(self, s: np.ndarray) -> np.ndarray:
        """The convex solution's times at the path parameters s (increasing)."""
        return _times(self.dense_s, self.dense_t, s)


def _convex_start(problem, N: int, dyn, solvers) -> Result:
    """The convex solution of the jerk start: on N // SEQUENCE_FACTOR intervals where the
    jerk solve on N is sequenced, and on N where it is not or that fails (a coarse grid
    too coarse for the task)."""
    if sequenced(N, solvers):
        try:
            return solve_convex(problem, N // SEQUENCE_FACTOR, dyn, solvers, backoff=False)
        except (InfeasibleError, SolverError):
            pass
    return solve_convex(problem, N, dyn, solvers, backoff=False)


def _dense(profile, N: int | None = None):
    """A dense map from a profile's s to its time, (s, t): 40 points per interval of N
    (default: of the profile)."""
    dense_t = np.linspace(0.0, profile.duration, 40 * (N or len(profile.dt)) + 1)
    return np.maximum.accumulate(profile.sample(dense_t)[0]), dense_t


def _times(dense_s, dense_t, s: np.ndarray) -> np.ndarray:
    """The times of a dense map at the path parameters s (increasing), exact at the ends."""
    t = np.interp(s, dense_s, dense_t)
    t[0], t[-1] = 0.0, dense_t[-1]
    return np.maximum.accumulate(t)


def solve_jerk_on(problem, grid: np.ndarray, start: JerkStart, dyn, solvers,
                  fallback: bool = True, warm: Result | None = None) -> Result:
    """The jerk NLP (nlp/jerk.py) on a grid of path parameters, started from the convex
    solution at the same points, slowed down START_TIME_SCALE times, or warm from a jerk
    solution of the same task on another grid (``warm``, a Result: its trajectory at the
    grid's points, also the check points' expansion positions); fallback: where the first
    attempt fails, the fast solver's "jerk_fallback" option set, then Ipopt on both
    (Solvers.solve_in_turn); else the first attempt alone."""
    t0 = time.perf_counter()
    limits = active_limits(problem.limits)
    N = len(grid) - 1
    if warm is not None:
        cp = warm.profile
        t_guess = _times(*_dense(cp), grid)
        lam = 1.0
    else:
        cp = start.convex.profile
        t_guess = start.times(grid)
        lam = START_TIME_SCALE
    _, sd, sdd, _ = cp.sample(t_guess)
    h = np.diff(t_guess)
    s_check = cp.sample((t_guess[:-1, None] + h[:, None] * np.array(CHECK_FRACTIONS)).ravel())[0]
    nlp = solvers.jerk_nlp(N, rows.shapes(limits))
    data = nlp.data(dyn, grid, limits, (sd / lam) ** 2, sdd / lam**2, h * lam,
                    s_check.reshape(N, -1))
    max_iter = problem.solver.max_iter
    cap = min(max_iter, JERK_PRIMARY_MAX_ITER)
    # the fast solver's second option set before Ipopt: on the velocity-bound test task at
    # N = 3200, cold, the fast "jerk" attempt failed (its line search, 62 iterations) and its
    # "jerk_fallback" converged in 71 (4 s in all), where Ipopt took 130 iterations, 55 s
    # (sequenced, the first attempt converges there: 20 iterations)
    sol, attempts = solvers.solve_in_turn(
        nlp.nlp, data, [("jerk", cap, cap, warm), ("jerk_fallback", cap, max_iter, None)],
        fallback)
    _, a, c, h = nlp.split(data.physical(sol.x))
    c = np.maximum(c, 0.0)
    c[[0, -1]] = 0.0
    a = a.copy()
    a[[0, -1]] = 0.0
    profile = ConstantJerkProfile(s=grid, v=c, a=a, h=h)
    return finish("jerk", N, sol.status, profile, dyn, t0, message=sol.message,
                  iterations=sol.iterations, enforced=[lim.name for lim in limits],
                  nlp_solver=sol.solver, objective=sol.f,
                  convex_time=start.convex.traversal_time,
                  convex_iterations=start.convex.iterations, attempts=attempts)
