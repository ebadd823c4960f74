"""Run a planning method on a problem: build (or reuse) the solver, solve, time it, map the
status, and return one Result (SPEC §8). Raises InfeasibleError / SolverError on failure."""

from __future__ import annotations

import time

import numpy as np

from .config import Problem, check_method, check_N
from .errors import InfeasibleError, SolverError
from .result import Result, Status

# Ipopt settings. tol is Ipopt's (scaled) NLP error; the objective is the traversal time in
# seconds (~0.1–1 s). The convex NLP needs 1e-12: at 1e-10 Ipopt stops 1e-4 short of the
# optimum at N = 3200 (measured). The jerk NLP (JERK_OPTIONS) converges to 1e-5 of its
# optimum at 1e-10 and takes 4x the iterations at 1e-12. The monotone barrier strategy with
# a small initial barrier avoided the long excursions of the adaptive one (objective up to
# 20x the optimum, restoration phases) from the unscaled convex start: 107 instead of 310
# iterations on the battery task. From the slowed-down start (START_TIME_SCALE) it is still
# the better one: 25, 34, 95, 105 iterations at jerk_max = 1e3, 1e4, 1e5, 1e7 m/s³ against
# 24, 55, 83, 390 adaptive; mu_init 1e-2 or 1e-4 were not better overall. Where it fails,
# the adaptive strategy is tried from the same start (JERK_FALLBACK).
IPOPT_OPTIONS = {
    "tol": 1e-12,
    "acceptable_tol": 1e-9,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}

# The convex NLP is convex: Mehrotra's predictor-corrector halves the iterations at N = 800
# (45 -> 23) and leaves T unchanged (to 1e-10). It made the non-convex jerk NLP diverge.
CONVEX_OPTIONS = {"mehrotra_algorithm": "yes"}
# The convex solve that only starts the jerk solve: its solution is resampled on another
# grid and moved by the jerk NLP, so 1e-6 is plenty (the jerk T is unchanged to 1e-10).
CONVEX_START_OPTIONS = {"tol": 1e-6, "acceptable_tol": 1e-4}
JERK_OPTIONS = {"tol": 1e-10, "mu_strategy": "monotone", "mu_init": 1e-3}
JERK_FALLBACK = {"tol": 1e-10, "mu_strategy": "adaptive"}
JERK_PRIMARY_MAX_ITER = 400  # the first attempt gives way to the fallback after this many

_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
}

_solver_cache: dict = {}
_nlp_cache: dict = {}


def clear_caches() -> None:
    """Forget every built solver, symbolic NLP and model along a path (the next solve
    builds everything again, as in a fresh process)."""
    from . import coefficients

    _solver_cache.clear()
    _nlp_cache.clear()
    coefficients._model_along_path.cache_clear()
    coefficients._fine.cache_clear()

# Limits are verified on the continuous trajectory at BACKOFF_SAMPLES points per interval;
# where a limit is exceeded by more than BACKOFF_TOL (relative), the bounds of that interval
# are backed off and the NLP is solved again from its solution, at most BACKOFF_ROUNDS times.
# BACKOFF_TOL = 0.2 % keeps a 2.5x margin to the 0.5 % the limits must hold to at 1 kHz; at
# 0.1 % the battery task re-solved for an excess of 0.105 % in its corners, which doubled
# the solve time (a warm re-solve takes as many Ipopt iterations as the first).
BACKOFF_SAMPLES = 8
BACKOFF_TOL = 2e-3
BACKOFF_ROUNDS = 3


def _ipopt(name: str, nlp: dict, max_iter: int, derivatives: dict | None = None):
    """An Ipopt nlpsol; derivatives: prebuilt jac_g / hess_lag Functions (else CasADi
    derives them from the NLP)."""
    import casadi as ca

    opts = {"ipopt." + k: v for k, v in IPOPT_OPTIONS.items()}
    if name in ("convex", "convex_start"):
        opts.update({"ipopt." + k: v for k, v in CONVEX_OPTIONS.items()})
    if name == "convex_start":
        opts.update({"ipopt." + k: v for k, v in CONVEX_START_OPTIONS.items()})
    elif name == "jerk":
        opts.update({"ipopt." + k: v for k, v in JERK_OPTIONS.items()})
    elif name == "jerk_fallback":
        opts.update({"ipopt." + k: v for k, v in JERK_FALLBACK.items()})
    opts["ipopt.max_iter"] = max_iter
    opts["print_time"] = False
    opts.update({"ipopt." + k: v for k, v in _profile_options.items()})
    opts.update(derivatives or {})
    return ca.nlpsol(name, "ipopt", nlp, opts)


_profile_options: dict = {}


class ipopt_timing:
    """Context manager: solvers built inside it write Ipopt's timing statistics of each
    solve to ``path`` (the last solve's survive), for bench's profile. Every cache is
    emptied on entry (a cold start), the solver cache on exit too (no profiling solver
    outlives it)."""

    def __init__(self, path):
        self.path = str(path)

    def __enter__(self):
        clear_caches()
        _profile_options.update({"output_file": self.path, "file_print_level": 3,
                                 "print_timing_statistics": "yes"})
        return self

    def __exit__(self, *exc):
        _profile_options.clear()
        _solver_cache.clear()
        return False


def _nlp(kind: str, N: int, extras: tuple = ()):
    """The symbolic NLP of a kind ("convex" or "jerk"), cached per (kind, N, extras)."""
    key = (kind, N, extras)
    if key not in _nlp_cache:
        if kind == "convex":
            from .transcription import build_nlp

            _nlp_cache[key] = build_nlp(N)
        else:
            from .jerk_transcription import build_jerk_nlp

            _nlp_cache[key] = build_jerk_nlp(N, extras)
    return _nlp_cache[key]


def _cached(kind: str, N: int, max_iter: int, extras: tuple = ()):
    """The NLP and its built Ipopt solver, cached per (kind, N, max_iter, extras); kind
    "jerk_fallback" is the jerk NLP with the fallback options."""
    key = (kind, N, max_iter, extras)
    if key not in _solver_cache:
        nlp = _nlp("convex" if kind.startswith("convex") else "jerk", N, extras)
        _solver_cache[key] = (nlp, _ipopt(kind, nlp.nlp, max_iter, nlp.derivatives))
    return _solver_cache[key]


def _initial_b(dyn, grid: np.ndarray) -> np.ndarray:
    """A cheap starting guess: a fraction of the MPVC, tapered to 0 at both ends."""
    from .mpvc import mpvc

    lim = dyn.problem.limits
    m = mpvc(dyn.at(grid), lim.tau_max, lim.qd_max)
    b = np.minimum(m.sd_max**2, 1e3)
    taper = np.sin(np.pi * grid / grid[-1]) ** 2
    return (0.25 * np.min(b[1:-1]) + 1e-3) * taper


def _call(solver, data):
    sol = solver(x0=data.x0, p=data.p, lbx=data.lbx, ubx=data.ubx, lbg=data.lbg,
                 ubg=data.ubg)
    stats = solver.stats()
    status = _STATUS.get(stats["return_status"], Status.FAILED)
    return status, np.asarray(sol["x"]).ravel(), stats, float(sol["f"])


def _finish(method, N, status, profile, stats, t0, dyn, **info) -> Result:
    T = profile.duration if status.ok else float("nan")
    if status.ok and not np.isfinite(T):  # e.g. a node at rest inside a too coarse grid
        status, T = Status.FAILED, float("nan")
        stats = dict(stats, return_status=f"{stats['return_status']}, but the trajectory "
                     "stops inside the path (grid too coarse: raise solver.N)")
    result = Result(method=method, N=N, status=status, traversal_time=T,
                    solve_time=time.perf_counter() - t0, profile=profile, dynamics=dyn,
                    message=stats["return_status"], iterations=int(stats["iter_count"]),
                    info=info)
    _raise_on_failure(result)
    return result


def solve_convex(problem: Problem, N: int, dyn=None, backoff: bool = True) -> Result:
    """Time-optimal trajectory under torque and joint-speed limits (convex NLP).

    backoff=False is the solve of a starting guess (for the jerk method): no re-solves to
    make the limits hold between the nodes, and Ipopt's tolerance CONVEX_START_OPTIONS."""
    from .coefficients import PathDynamics, make_grid
    from .mpvc import check_static
    from .profile import LinearAccelerationProfile
    from .transcription import guess_from_nodes, nlp_data, tighten

    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    check_static(dyn)
    grid = make_grid(dyn.path, N)
    nlp, solver = _cached("convex" if backoff else "convex_start", N, problem.solver.max_iter)
    data = nlp_data(nlp, dyn, grid, guess_from_nodes(grid, _initial_b(dyn, grid)))
    rounds = 0
    while True:
        status, x, stats, f = _call(solver, data)
        b, a, _, _ = nlp.split(x)
        b = b.copy()
        b[[0, -1]] = 0.0  # rest to rest (Ipopt returns its bound to ~1e-17)
        profile = LinearAccelerationProfile.from_nodes(grid, b, a)
        if not status.ok or rounds == BACKOFF_ROUNDS or not backoff:
            break
        tau_excess, qd_ratio = interval_excess(profile, dyn)
        lim = problem.limits
        if (np.max(tau_excess) <= BACKOFF_TOL * lim.tau_max
                and np.max(qd_ratio) <= 1 + BACKOFF_TOL):
            break
        data = tighten(nlp, data, tau_excess, qd_ratio, x)
        rounds += 1
    return _finish("convex", N, status, profile, stats, t0, dyn, objective=f,
                   backoff_rounds=rounds)


def interval_excess(profile, dyn):
    """Largest torque above tau_max [N m] per interval and joint, (N, 2), and largest
    |θ̇|/θ̇_max per interval, (N,), on BACKOFF_SAMPLES points in time per interval."""
    lim = dyn.problem.limits
    frac = (np.arange(BACKOFF_SAMPLES) + 0.5) / BACKOFF_SAMPLES
    t = (profile.t[:-1, None] + profile.dt[:, None] * frac).ravel()
    s, sd, sdd, _ = profile.sample(t)
    c = dyn.at(s)
    n = len(profile.dt)
    tau = np.abs(c.torque(sdd, sd**2)).reshape(n, BACKOFF_SAMPLES, 2).max(axis=1)
    tau_excess = tau - lim.tau_max
    if lim.qd_max is None:
        return tau_excess, np.zeros(n)
    qd = (np.abs(c.q_s) * sd[:, None]).reshape(n, BACKOFF_SAMPLES, 2).max(axis=(1, 2))
    return tau_excess, qd / lim.qd_max


# The jerk NLP starts from the convex solution slowed down START_TIME_SCALE times in time
# (ṡ/λ, s̈/λ², s⃛/λ³, the dynamic part of the torques /λ²): well inside the torque limits
# and nearly inside the jerk limit, so Ipopt starts from the interior and only speeds it
# up, instead of first pulling a trajectory far outside the jerk limit (where the convex
# solution is) back in. Battery task, N = 200, Ipopt iterations for jerk_max = 500, 1e3,
# 1e4, 1e5, 1e7 m/s³: λ = 1: 125, 108, 77, 172, 400 + 262 (fallback); λ = 1.5: 31, 29, 37,
# 108, 190; λ = 2: 25, 25, 34, 95, 105; λ = 3: 28, 26, 36, 51, 400 + 171. Same optimum.
START_TIME_SCALE = 2.0
RAMP_RESOLUTION = 3   # intervals at least in a jerk ramp from (to) rest at the path ends
RAMP_GROWTH = 1.5     # growth of the interval durations away from the ends
# Shortest end interval, as a share of the uniform one: a ramp much shorter than the grid
# resolves costs no time worth resolving (with h = T/(20 N) at N = 200 the unresolved
# ramp can cost ~h/2 ≈ 3e-5 s), and intervals of 1e-6 s beside 1e-3 s left the jerk NLP
# badly scaled: at jerk_max = 1e7 m/s³ (ramps of ~3 µs) Ipopt needed 400 + 546 iterations.
RAMP_FLOOR = 0.05


def time_grid(profile, N: int, ramp_start: float, ramp_end: float, joints=()):
    """N+1 nodes equally spaced in time along a profile, refined at the ends: (s_k, t_k).

    The jerk transcription resolves time, not length: near rest a grid uniform in s puts
    tens of milliseconds into one interval. The convex solution's timing is close enough
    to the jerk-limited one to place the nodes. Where the jerk ramp from (to) rest, of
    estimated duration ramp_start (ramp_end) [s], is shorter than RAMP_RESOLUTION uniform
    intervals, the end intervals shrink to ramp/RAMP_RESOLUTION (not below RAMP_FLOOR times
    the uniform duration) and grow geometrically by RAMP_GROWTH to the uniform duration.
    The node nearest to each segment joint is moved onto it, so that the jumps of the third
    path derivative (and of the joint jerk) fall on nodes.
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
        dense_t = np.linspace(0.0, T, 40 * N + 1)
        dense_s = np.maximum.accumulate(profile.sample(dense_t)[0])
        for sj in joints:
            k = int(np.argmin(np.abs(s[1:-1] - sj))) + 1
            if s[k - 1] < sj < s[k + 1]:
                s[k] = sj
                t[k] = float(np.interp(sj, dense_s, dense_t))
    return s, t


def solve_jerk(problem: Problem, N: int, dyn=None) -> Result:
    """Time-optimal trajectory with the path-jerk limit as well (sequential scheme).

    1. the convex problem on the usual grid; 2. a new grid of N intervals equally spaced in
    the convex solution's time; 3. the jerk NLP (jerk_transcription.py) on it, started from
    the convex solution sampled at the new nodes and slowed down START_TIME_SCALE times.
    """
    from .coefficients import PathDynamics
    from .jerk_transcription import CHECK_FRACTIONS, jerk_data
    from .profile import ConstantJerkProfile

    t0 = time.perf_counter()
    if problem.limits.jerk_max is None:
        from .errors import ConfigError

        raise ConfigError("solver.method = 'jerk': needs limits.jerk_max")
    dyn = dyn or PathDynamics(problem)
    try:
        convex = solve_convex(problem, N, dyn, backoff=False)
    except (InfeasibleError, SolverError) as exc:
        raise type(exc)(f"jerk: the convex starting solve failed: {exc}",
                        result=exc.result) from None
    J = problem.limits.jerk_max
    cp = convex.profile
    grid, t_guess = time_grid(cp, N, abs(cp.a[0]) / J, abs(cp.a[-1]) / J,
                              joints=dyn.path.joints[1:-1])
    _, sd, sdd, _ = cp.sample(t_guess)
    h = np.diff(t_guess)
    s_check = cp.sample((t_guess[:-1, None] + h[:, None] * np.array(CHECK_FRACTIONS)).ravel())[0]
    extras = tuple(k for k, v in (("joint_jerk", problem.limits.joint_jerk_max),
                                  ("tau_rate", problem.limits.tau_rate_max)) if v is not None)
    nlp, solver = _cached("jerk", N, min(problem.solver.max_iter, JERK_PRIMARY_MAX_ITER),
                          extras)
    lam = START_TIME_SCALE  # the start: the convex solution slowed down (see there)
    data = jerk_data(nlp, dyn, grid, (sd / lam) ** 2, sdd / lam**2, h * lam,
                     s_check.reshape(N, -1))
    status, x, stats, f = _call(solver, data)
    attempts = [(stats["return_status"], int(stats["iter_count"]))]
    if not status.ok:
        _, fallback = _cached("jerk_fallback", N, problem.solver.max_iter, extras)
        status, x, stats, f = _call(fallback, data)
        attempts.append((stats["return_status"], int(stats["iter_count"])))
    _, a, c, h = nlp.split(x)
    c = np.maximum(c, 0.0)
    c[[0, -1]] = 0.0
    a = a.copy()
    a[[0, -1]] = 0.0
    profile = ConstantJerkProfile(s=grid, v=c, a=a, h=h)
    return _finish("jerk", N, status, profile, stats, t0, dyn, objective=f,
                   convex_time=convex.traversal_time, convex_iterations=convex.iterations,
                   attempts=attempts)


def _raise_on_failure(result: Result) -> None:
    if result.status.ok:
        return
    if result.status is Status.INFEASIBLE:
        raise InfeasibleError(
            f"{result.method}: the solver found no trajectory within the limits "
            f"(Ipopt: {result.message})", result=result)
    raise SolverError(
        f"{result.method}: the solver failed after {result.iterations} iterations "
        f"(status {result.status.value}, Ipopt: {result.message})", result=result)


def solve(problem: Problem, method: str | None = None, N: int | None = None) -> Result:
    """Plan the time-optimal trajectory of ``problem`` (SPEC §8).

    method: "convex", "jerk" or "phase_plane" (default: the config's solver.method);
    "phase_plane" is the jerk-limited variant (phase_plane_jerk.py) when limits.jerk_max
    is set; N: grid intervals (default: the config's solver.N; the phase plane integrates
    with 100·N steps).
    Raises ConfigError (bad method/N), PathError (path outside the workspace),
    InfeasibleError (no trajectory within the limits) and SolverError (the solver failed;
    ``exc.result`` holds the failed Result).
    """
    method = check_method(method or problem.solver.method)
    N = check_N(N if N is not None else problem.solver.N)
    if method == "convex":
        return solve_convex(problem, N)
    if method == "jerk":
        return solve_jerk(problem, N)
    if problem.limits.jerk_max is not None:
        from .phase_plane_jerk import solve_phase_plane_jerk

        return solve_phase_plane_jerk(problem, N)
    from .phase_plane import solve_phase_plane

    return solve_phase_plane(problem, N)
