"""Run a planning method on a problem: build (or reuse) the solver, solve, time it, map the
status, and return one Result (SPEC §8). Raises InfeasibleError / SolverError on failure."""

from __future__ import annotations

import time

import numpy as np

from .config import Problem, check_method, check_N
from .errors import InfeasibleError, SolverError
from .result import Result, Status

# Ipopt settings of the convex solve. tol is the NLP error (scaled); the objective is the
# traversal time in seconds (~0.1–1 s) so 1e-10 keeps T accurate far beyond 1e-6 relative.
IPOPT_OPTIONS = {
    "tol": 1e-10,
    "acceptable_tol": 1e-7,
    "mu_strategy": "adaptive",
    "print_level": 0,
    "sb": "yes",
}

_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
}

_solver_cache: dict = {}


def _convex_solver(N: int, max_iter: int):
    """The built Ipopt solver of the convex NLP for N intervals (cached per N, max_iter)."""
    key = ("convex", N, max_iter)
    if key not in _solver_cache:
        import casadi as ca

        from .transcription import build_convex_nlp

        nlp = build_convex_nlp(N)
        opts = {"ipopt." + k: v for k, v in IPOPT_OPTIONS.items()}
        opts["ipopt.max_iter"] = max_iter
        opts["print_time"] = False
        _solver_cache[key] = (nlp, ca.nlpsol("convex", "ipopt", nlp.nlp, opts))
    return _solver_cache[key]


def _initial_b(dyn, grid: np.ndarray) -> np.ndarray:
    """A cheap starting guess: a fraction of the MPVC, tapered to 0 at both ends."""
    from .mpvc import mpvc

    lim = dyn.problem.limits
    m = mpvc(dyn.at(grid), lim.tau_max, lim.qd_max)
    b = np.minimum(m.sd_max**2, 1e3)
    L = grid[-1]
    taper = np.sin(np.pi * grid / L) ** 2
    return 0.25 * np.min(b[1:-1]) * taper + 1e-3 * taper


def solve_convex(problem: Problem, N: int, dyn=None) -> Result:
    from .coefficients import PathDynamics, make_grid
    from .profile import LinearAccelerationProfile
    from .transcription import convex_data

    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    _check_static(dyn)
    grid = make_grid(dyn.path, N)
    nlp, solver = _convex_solver(N, problem.solver.max_iter)
    data = convex_data(nlp, dyn, grid, _initial_b(dyn, grid))
    sol = solver(x0=data.x0, p=data.p, lbx=data.lbx, ubx=data.ubx, lbg=data.lbg,
                 ubg=data.ubg)
    stats = solver.stats()
    solve_time = time.perf_counter() - t0
    status = _STATUS.get(stats["return_status"], Status.FAILED)
    b, a, _, _ = nlp.split(np.asarray(sol["x"]).ravel())
    b = b.copy()
    b[[0, -1]] = 0.0  # rest to rest (Ipopt returns its bound to ~1e-17)
    profile = LinearAccelerationProfile.from_nodes(grid, b, a)
    T = profile.duration if status.ok else float("nan")
    result = Result(method="convex", N=N, status=status, traversal_time=T,
                    solve_time=solve_time, profile=profile, dynamics=dyn,
                    message=stats["return_status"], iterations=int(stats["iter_count"]),
                    info={"objective": float(sol["f"])})
    _raise_on_failure(result)
    return result


def _check_static(dyn) -> None:
    """Raise InfeasibleError where the motors cannot hold the robot at rest on the path."""
    from .mpvc import torque_b_max

    c = dyn.fine
    _, ok = torque_b_max(c, dyn.problem.limits.tau_max)
    if not np.all(ok):
        k = int(np.argmin(ok))
        tau_static = np.max(np.abs(c.a0[k]))
        raise InfeasibleError(
            f"limits.tau_max = {dyn.problem.limits.tau_max:g} N m cannot hold the robot at "
            f"s = {c.s[k]:.4f} m, r = ({c.f[k, 0]:.4f}, {c.f[k, 1]:.4f}) m: no path "
            f"acceleration keeps both torques within the limit there (gravity alone needs "
            f"{tau_static:.3g} N m)", s=float(c.s[k]))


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
    N: grid intervals (default: the config's solver.N).
    Raises ConfigError (bad method/N), PathError (path outside the workspace),
    InfeasibleError (no trajectory within the limits) and SolverError (the solver failed;
    ``exc.result`` holds the failed Result).
    """
    method = check_method(method or problem.solver.method)
    N = check_N(N if N is not None else problem.solver.N)
    if method == "convex":
        return solve_convex(problem, N)
    if method == "jerk":
        from .jerk import solve_jerk

        return solve_jerk(problem, N)
    from .phase_plane import solve_phase_plane

    return solve_phase_plane(problem, N)
