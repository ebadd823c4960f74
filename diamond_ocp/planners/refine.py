"""Accuracy to a tolerance: the grid is refined where the discretisation error is, until the
estimated relative error of the traversal time is below solver.tol (both NLP methods).

The estimate is local Richardson extrapolation. A solve on the grid G and one on G's every
other node (G/2, nested in G) give, on every interval K of G/2, the difference δ_K of the
time the two spend on it; with the transcriptions' order p in Δs (ORDER), the error of G
on K is δ_K / (2^p − 1). Their sum (signed: time that moves between neighbouring
intervals cancels, as it does in T; but at least 1/CANCEL of their magnitudes, ``estimate``)
is the estimate of T's error. Where it exceeds tol·T,
the intervals are cut into pieces in proportion to |δ_K|^(1/(p+1)) (the fewest intervals
for the predicted error, ``subdivision``), the problem is solved again, and the cut
intervals get new estimates from the change of the time spent on them (the others keep
theirs). The error concentrates where a limit switches, where the profile rides a curved
limit curve and at the ends (the ramps from and to rest), so from N = 200 one or two rounds reach
1e-4 at 325–475 intervals on the test task kinds (tests/conftest.py), where the N grid
alone needs 400–800.

The solves compared are the NLP's own optima (Result.nlp_profile). Where the convex
back-off then moved bounds in to make the limits hold between the nodes, the time it added
is known exactly and counts on top of the Richardson estimate (and, per interval, where
the grid is cut next). Compared with the backed-off solutions instead, the back-off's cost
(which the coarse solve, never backed off, lacks) cancelled against the coarse grid's
error: on the velocity-bound test task at N = 400 and tol 1e-4 the estimate read 5.8e-5
where the error was 2.9e-4, of which 0.8e-4 the back-off's.

The estimate is honest to the extent that the order holds locally: tests/test_refine.py
compares it with the true error (the converged phase plane, a fine jerk solve) on tasks of
different kinds.
"""

from __future__ import annotations

import dataclasses
import heapq
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InfeasibleError, SolverError
from ..result import LIMIT_TOL, raise_on_broken_limits

ORDER = 2.0        # the transcriptions' order in Δs (measured 1.2–2.6 between doublings
                   # of the convex grid, erratic where a switch crosses a node)
MAX_ROUNDS = 8     # refinement rounds after the first estimate (a small N needs more)
BUCKETS = 8        # refined grids grow by multiples of N/BUCKETS intervals, so that the
                   # built NLPs of a few sizes serve every task
SAFETY = 2.0       # the estimate reported and held to tol: the Richardson sum with order 2
                   # times this (alone it undershot the true error by up to 2.2x on the
                   # test tasks, where the order drops near switches)
CANCEL = 8.0       # ... and that sum taken as at least 1/CANCEL of the sum of the local
                   # estimates' magnitudes (the jerk method's cancel, see ``estimate``)
MARGIN = 0.5       # subdivide until the predicted error is below MARGIN·tol ...
MAX_SPLIT = 4      # ... cutting an interval into at most this many pieces per round (the
                   # order is only an approximation: a wrong one is corrected next round)
LIMIT_ROUNDS = 2   # bisections of the intervals whose verified peaks break a limit
MAX_GROWTH = 8     # the refined grid has at most this many times the configured intervals
MAX_FLOOR = 1600   # ... or this many, if more (a small solver.N may still reach tol)
STALL = 0.8        # two rounds in a row that leave the estimate above this share of the
                   # last one end the refinement (the estimate no longer follows the grid)


@dataclass
class Refinement:
    """What the refinement did: the estimated relative error of T, the final number of
    intervals, the bisection rounds, and the estimates per interval of the final grid."""

    error_estimate: float | None
    N: int
    rounds: int
    local: np.ndarray | None
    stopped: str = ""   # why the refinement stopped short of the tolerance, if it did

    def info(self) -> dict:
        return {"error_estimate": self.error_estimate, "refinement_rounds": self.rounds,
                "final_N": self.N}


def with_fallback(solve):
    """solve(grid, role, fallback) -> Result as the solve_on(grid, role) of ``adaptive``
    and ``verified``: the main solve may fall back to Ipopt, the others (which only refine
    a result already found) may not. Where the fast solver fails on a refined grid, the
    refinement stops with the last result and a warning: letting Ipopt take over there
    cost minutes on the tasks where the fast solver fails (jerk_max ≥ 1e6 m/s³, where
    Ipopt needs up to ~1800 iterations per solve)."""
    return lambda grid, role: solve(grid, role, role == "main")


def verified(result, solve_on=None, grid=None):
    """The result if its verified peaks (Result.enforced_check) keep every enforced limit to
    LIMIT_TOL; else, with solve_on, the grid bisected where they do not and solved again
    (LIMIT_ROUNDS times at most); else SolverError with status limits_exceeded."""
    for round_ in range(LIMIT_ROUNDS + 1):
        chk = result.enforced_check
        n = len(result.profile.dt)
        worst = np.zeros(n)
        for lim in result.limits:
            if lim.name in result.enforced:
                worst = np.maximum(worst, chk.worst_per_interval(lim, n))
        bad = np.flatnonzero(worst > 1 + LIMIT_TOL)
        if not len(bad):
            return result
        if solve_on is None or grid is None or round_ == LIMIT_ROUNDS:
            break
        grid = bisect(grid, bad)
        result = solve_on(grid, "refine")
    raise_on_broken_limits(result, "between the grid nodes", "raise solver.N or set solver.tol")
    return result


def finish(result, ref: Refinement, tol: float, n_initial: int, t0: float):
    """The final Result with the refinement's figures, the whole time, and a warning where
    the estimate is above tol."""
    warnings = list(result.warnings)
    if ref.error_estimate is None or ref.error_estimate > tol:
        est = "unknown" if ref.error_estimate is None else f"{ref.error_estimate:.1e}"
        warnings.append(f"solver.tol = {tol:g} not reached: estimated relative error of T "
                        f"{est} ({ref.stopped or 'the refinement rounds ran out'})")
    return dataclasses.replace(result, solve_time=time.perf_counter() - t0,
                               warnings=tuple(warnings),
                               info={**result.info, **ref.info(), "initial_N": n_initial})


def coarse_of(grid: np.ndarray, keep=()) -> np.ndarray:
    """A grid nested in grid with every interval made of two (or three) of grid's (G/2):
    between the nodes at the parameters ``keep`` (the segment joints, and the ends) every
    other node, the last coarse interval of a stretch with an odd count spanning three.
    A stretch of one interval stays one (it has no estimate of its own then)."""
    fixed = _nodes_at(grid, np.asarray(keep, dtype=float))
    fixed = np.unique(np.concatenate([[0, len(grid) - 1], fixed])).astype(int)
    take = np.zeros(len(grid), dtype=bool)
    take[fixed] = True
    for a, b in zip(fixed[:-1], fixed[1:]):
        inner = np.arange(a + 2, b - 1, 2)     # every other node, none next to b
        take[inner] = True
    return grid[take]


def _nodes_at(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The indices of the nodes of grid (increasing) equal to one of values, in increasing
    order: np.flatnonzero(np.isin(grid, values)) by one search (~10x faster here)."""
    if not len(values) or not len(grid):
        return np.zeros(0, dtype=np.int64)
    i = np.minimum(np.searchsorted(grid, values), len(grid) - 1)
    return np.unique(i[grid[i] == values])


def bisect(grid: np.ndarray, which: np.ndarray) -> np.ndarray:
    """grid with the midpoints of the intervals ``which`` inserted."""
    mids = 0.5 * (grid[which] + grid[np.asarray(which) + 1])
    return np.sort(np.concatenate([grid, mids]))


def times_at(profile, s: np.ndarray) -> np.ndarray:
    """The times [s] at which a profile passes the path parameters s, which are nodes of
    the profile (exact: its node times)."""
    k = np.minimum(np.searchsorted(profile.s, s), len(profile.s) - 1)   # (np.clip: slower)
    return profile.t[k]


def interval_times(profile, grid: np.ndarray) -> np.ndarray:
    """Time spent on each interval of grid (whose nodes are the profile's nodes)."""
    return np.diff(times_at(profile, grid))


def _local_from(coarse_profile, fine_profile, coarse_grid, fine_grid) -> np.ndarray:
    """Error estimates per fine interval [s] from solves on a nested coarse grid and on the
    fine one: δ_K / (2^p − 1) on each coarse interval K, shared by its fine intervals in
    proportion to their length."""
    delta = (interval_times(coarse_profile, coarse_grid)
             - interval_times(fine_profile, coarse_grid))
    share = delta / (2.0**ORDER - 1.0)
    K = np.clip(np.searchsorted(coarse_grid, fine_grid[:-1], side="right") - 1, 0,
                len(coarse_grid) - 2)
    lengths = np.diff(fine_grid)
    totals = np.bincount(K, weights=lengths, minlength=len(coarse_grid) - 1)
    return share[K] * lengths / totals[K]


def estimate(local: np.ndarray, result) -> float:
    """The estimated relative error of T: SAFETY times the sum of the signed local
    estimates (the Richardson estimate of the NLP optimum's error, in which the local
    shifts of time between neighbouring intervals cancel as they do in T), but at least
    1/CANCEL of the sum of their magnitudes, plus the time the back-off added to that
    optimum (known, not estimated), over T.

    The floor is the jerk method's: its local estimates shift time between neighbouring
    intervals (the switches of the jerk move with the grid) and sum to 1/2–1/70 of their
    magnitudes. The error of its T does not fall smoothly with N there, and where the
    coarse and the fine T happened to be close the signed sum alone read up to 5.3x below
    the true error: at N = 200 and tol 1e-4, 5 of 30 tasks (the ten test task kinds and
    twenty bench tasks) stopped without refining, one of them 1.23x its tol off (against
    fixed grids of 6400 intervals). With the floor, over N = 100–800 the first estimate is
    at most 1.27x below the true error, and over N = 100–400 and tol 3e-5–3e-4 (270
    solves) one ends above its tol (1.25x at N = 100, tol 3e-5) instead of five (up to
    2.27x), for up to 14 % more iteration work (27 % at N = 400, tol 1e-4; none at 3e-4).
    The convex method's local estimates share one sign (a coarser grid is slower
    everywhere): the floor never binds there (the same grids, bit for bit, on those 270
    solves)."""
    T = result.traversal_time
    rich = max(abs(np.sum(local)), np.sum(np.abs(local)) / CANCEL)
    return float((SAFETY * rich + abs(T - result.nlp_profile.duration)) / T)


def backoff_cost(result, grid: np.ndarray) -> np.ndarray:
    """The time [s] the back-off added on each interval of grid (the result's), as a
    magnitude (where it only moved time between intervals, more than its sum: the grid is
    cut there a little more than needed); 0 where the result is the NLP's own optimum."""
    if result.nlp_profile is result.profile:
        return np.zeros(len(grid) - 1)
    return np.abs(interval_times(result.profile, grid)
                  - interval_times(result.nlp_profile, grid))


def subdivision(local: np.ndarray, target: float, step: int, cap: int) -> np.ndarray:
    """Pieces per interval (≥ 1, at most MAX_SPLIT) for the fewest intervals whose
    predicted error Σ e_K / n_K^p is at most target: n_K ∝ e_K^(1/(p+1)) (the Lagrange
    condition of min Σ n_K), intervals below one piece left whole; the added count rounded
    up to a multiple of step (adding pieces where the predicted error is largest) and the
    total kept to cap."""
    p = ORDER
    e = np.abs(np.asarray(local, dtype=float))
    split = e > 0
    c = 0.0
    for _ in range(20):           # the whole intervals' errors count against the target
        budget = target - np.sum(e[~split])
        if budget <= 0 or not split.any():
            split = e > 0
            c = np.inf
            break
        w = e[split] ** (1.0 / (p + 1.0))
        c = (np.sum(w) / budget) ** (1.0 / p)
        keep = np.zeros_like(split)
        keep[split] = c * w > 1.0
        if np.array_equal(keep, split):
            break
        split = keep
    n = np.ones(len(e), dtype=int)
    if np.isfinite(c):
        n[split] = np.ceil(c * e[split] ** (1.0 / (p + 1.0))).astype(int)
    else:
        n[split] = MAX_SPLIT
    n = np.minimum(n, MAX_SPLIT)
    room = cap - len(e)
    while np.sum(n - 1) > room and np.any(n > 1):   # over the cap: the smallest splits go
        n[np.argmin(np.where(n > 1, e, np.inf))] -= 1
    # round up to the bucket size, a piece at a time where it gains most (the first such
    # interval on a tie): np.argmax of the gains after each piece, by a heap of the
    # intervals whose gain is among the `extra` largest (a piece lowers its interval's gain,
    # so no other can be the largest within `extra` pieces while one of those is left)
    extra = (-int(np.sum(n - 1))) % step
    if extra:
        def gains():   # of one more piece on each interval (−inf where it has MAX_SPLIT)
            return np.where(n < MAX_SPLIT, e / n**p - e / (n + 1.0)**p, -np.inf)

        gain = gains()
        if np.isnan(gain).any():   # (no order for a heap: the plain loop)
            for _ in range(extra):
                n[np.argmax(gain)] += 1
                gain = gains()
            return n
        cand = np.arange(len(gain))
        if extra < len(gain):
            kth = np.partition(gain, len(gain) - extra)[len(gain) - extra]
            cand = np.flatnonzero(gain >= kth)
        heap = list(zip((-gain[cand]).tolist(), cand.tolist()))
        heapq.heapify(heap)
        for _ in range(extra):
            _, k = heapq.heappop(heap)
            n[k] += 1
            g = (float(e[k] / n[k]**p - e[k] / (n[k] + 1.0)**p) if n[k] < MAX_SPLIT
                 else -np.inf)
            heapq.heappush(heap, (-g, k))
    return n


def subdivide(grid: np.ndarray, n: np.ndarray) -> np.ndarray:
    """grid with interval k cut into n[k] equal pieces."""
    n = np.asarray(n, dtype=int)
    k = np.repeat(np.arange(len(n)), n)                  # the interval of each new node
    j = np.arange(len(k)) - np.repeat(np.cumsum(n) - n, n)  # its place in the interval
    inner = grid[k] + (grid[k + 1] - grid[k]) * (j / n[k])
    return np.append(inner, grid[-1])


def adaptive(solve_on, grid: np.ndarray, tol: float, n_base: int, keep=()):
    """Solve to the tolerance: solve_on(grid, role) -> Result for any grid, role "main"
    (the configured grid: its failures are the solve's), "estimate" (the coarse solve,
    which only feeds the estimate: it may be a looser one) or "refine" (a refined grid);
    returns the final Result and the Refinement. Where the coarse solve fails, the estimate
    comes from the grid and its bisection instead; a failed refinement solve ends the
    refinement with the last result (and says so). n_base: the configured N (the
    bucket size); keep: path parameters that stay nodes of the coarse grid (joints).

    Each round cuts the intervals into the pieces ``subdivision`` predicts from their
    estimates, solves on the new grid and re-estimates the cut intervals from the change
    of the time spent on them: an interval cut into n had the error e, now e / n^p, so the
    change is e (1 − n^−p) and the new error the change / (n^p − 1)."""
    coarse = coarse_of(grid, keep)
    r = solve_on(grid, "main")
    try:
        r_c = solve_on(coarse, "estimate")
        local = _local_from(r_c.nlp_profile, r.nlp_profile, coarse, grid)
    except (InfeasibleError, SolverError):
        # G/2 too coarse to solve (the jerk NLP on ~5 intervals): the estimate from G and
        # the grid with every interval of G bisected (2G) instead, going on from 2G
        fine = bisect(grid, np.arange(len(grid) - 1))
        try:
            r_f = solve_on(fine, "refine")
        except (InfeasibleError, SolverError) as exc:
            return r, Refinement(None, len(grid) - 1, 0, None,
                                 f"the coarse solve of the estimate and the solve on the "
                                 f"bisected grid failed: {exc}")
        local = _local_from(r.nlp_profile, r_f.nlp_profile, grid, fine)
        grid, r = fine, r_f
    rounds = 0
    step = max(1, n_base // BUCKETS)
    last, stalls = np.inf, 0
    n_max = max(MAX_GROWTH * n_base, MAX_FLOOR)
    while estimate(local, r) > tol and rounds < MAX_ROUNDS:
        stalls = stalls + 1 if estimate(local, r) > STALL * last else 0
        if stalls >= 2:
            return r, Refinement(estimate(local, r),
                                 len(grid) - 1, rounds, local,
                                 "the estimate stopped decreasing with the grid")
        if len(grid) - 1 >= n_max:
            return r, Refinement(estimate(local, r),
                                 len(grid) - 1, rounds, local,
                                 f"the grid reached {n_max} intervals")
        last = estimate(local, r)
        target = MARGIN * tol * r.traversal_time / SAFETY
        # the back-off's cost counts where it was paid (it shrinks with the intervals:
        # the excess between the nodes does), in the units of the Richardson estimates
        n = subdivision(np.abs(local) + backoff_cost(r, grid) / SAFETY, target, step, n_max)
        new_grid = subdivide(grid, n)
        try:
            r_new = solve_on(new_grid, "refine")
        except (InfeasibleError, SolverError) as exc:
            return r, Refinement(estimate(local, r),
                                 len(grid) - 1, rounds, local,
                                 f"a refined solve failed: {exc}")
        cut = n > 1
        old_t = interval_times(r.nlp_profile, grid)
        new_t = interval_times(r_new.nlp_profile, grid)
        on_old = local.copy()
        on_old[cut] = (old_t[cut] - new_t[cut]) / (n[cut] ** ORDER - 1.0)
        # onto the new grid: a cut interval's estimate shared by its pieces
        local = np.repeat(on_old / n, n)
        grid, r = new_grid, r_new
        rounds += 1
    return r, Refinement(error_estimate=estimate(local, r),
                         N=len(grid) - 1, rounds=rounds, local=local)
