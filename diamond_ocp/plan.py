"""Planning a task: ``solve(problem, method, N)`` and the reusable ``Planner``.

A Planner keeps what it has built (the transcriptions per structure, the solvers with their
compiled functions) for every task it plans; ``solve`` uses one shared Planner per process
for the same reason. Nothing of it depends on the robot or the path, so a new pick and
place point costs only the evaluation and the solve.

A Planner also keeps its last ``cache`` Results (RESULT_CACHE by default) by task: the
problem (robot, limits, path, solver settings: a frozen, hashable Problem), the method and
N. A task planned again (the same pick and place on a sorting line) is answered with the
same Result object, without solving; its solve_time is that of the solve that made it.
``solve`` does not cache: a one-shot call always solves.
"""

from __future__ import annotations

from collections import OrderedDict

from . import coefficients, evaluate, path
from .config import Problem, check_method, check_N
from .errors import ConfigError
from .model import generic_model
from .nlp.solvers import NLP_SOLVERS, Solvers
from .planners.convex import plan_convex
from .planners.jerk import plan_jerk
from .planners.phase_plane import solve_phase_plane
from .planners.phase_plane_jerk import solve_phase_plane_jerk
from .result import Result

# Results a Planner keeps by default (0.1–2 MB each, measured: N = 200 to the refined grids
# of solver.tol = 1e-4)
RESULT_CACHE = 16


class Planner:
    """Plans tasks for a problem template (robot, limits, solver settings).

    nlp_solver: "fast" (default: the structure-exploiting solver, Ipopt as its fallback) or
    "ipopt"; default: the template's solver.nlp_solver. cache: how many Results it keeps
    for tasks planned again (0: none; module docstring). The Results it returns are shared
    with its cache: read them, do not write into their arrays.

        planner = Planner(load_config("configs/battery.yaml"))
        for pick, place in picks:
            result = planner.plan(pick, place)
    """

    def __init__(self, problem: Problem | None = None, nlp_solver: str | None = None,
                 cache: int = RESULT_CACHE):
        self.problem = problem
        name = nlp_solver or (problem.solver.nlp_solver if problem is not None else "fast")
        if name not in NLP_SOLVERS:
            raise ConfigError(f"nlp_solver = {name!r}: unknown (allowed: "
                              f"{', '.join(NLP_SOLVERS)})")
        if isinstance(cache, bool) or not isinstance(cache, int) or cache < 0:
            raise ConfigError(f"Planner cache = {cache!r}: must be an integer ≥ 0")
        self.solvers = Solvers(name)
        self.cache = cache
        self._results: OrderedDict = OrderedDict()

    def plan(self, pick=None, place=None, problem: Problem | None = None,
             method: str | None = None, N: int | None = None) -> Result:
        """The trajectory from ``pick`` to ``place`` [m] (the template's path otherwise),
        or of ``problem``; method and N default to the problem's."""
        problem = problem or self.problem
        if problem is None:
            raise ConfigError("Planner.plan: give a problem (no template was given)")
        changes = {k: [float(v[0]), float(v[1])] for k, v in (("pick", pick), ("place", place))
                   if v is not None}
        if changes:
            problem = problem.replace(path=changes)
        return self.solve(problem, method, N)

    def solve(self, problem: Problem, method: str | None = None,
              N: int | None = None) -> Result:
        """Plan ``problem`` (see solve()), or answer from the cache where this task (the
        problem, method and N) was planned before (module docstring)."""
        # a bad argument is named as the caller gave it: the argument (the command line
        # checks its --method and --N itself), or the config key it defaults to
        key = "method" if method else "solver.method"
        method = check_method(method or problem.solver.method, key)
        N = check_N(N if N is not None else problem.solver.N, "N" if N is not None else
                    "solver.N")
        if not self.cache:
            return self._plan(problem, method, N, key)
        task = (problem, method, N)
        result = self._results.get(task)
        if result is None:
            result = self._plan(problem, method, N, key)
            self._results[task] = result
            while len(self._results) > self.cache:
                self._results.popitem(last=False)
        else:
            self._results.move_to_end(task)
        return result

    def _plan(self, problem: Problem, method: str, N: int, key: str) -> Result:
        if method == "convex":
            return plan_convex(problem, N, solvers=self.solvers)
        if method == "jerk":
            if problem.limits.jerk_max is None:
                raise ConfigError(f"{key} = 'jerk': needs limits.jerk_max")
            return plan_jerk(problem, N, solvers=self.solvers)
        if problem.limits.jerk_max is not None:
            return solve_phase_plane_jerk(problem, N)
        return solve_phase_plane(problem, N)


_shared: dict = {}


def shared_planner(nlp_solver: str = "fast") -> Planner:
    """The process's Planner for ``solve`` (one per NLP solver)."""
    if nlp_solver not in _shared:
        _shared[nlp_solver] = Planner(nlp_solver=nlp_solver, cache=0)
    return _shared[nlp_solver]


def reset() -> None:
    """Forget the shared planners and everything cached on the way (model functions, paths,
    dense coefficients): the next solve builds everything again, as in a fresh process."""
    _shared.clear()
    coefficients._fine.cache_clear()
    evaluate.model_functions.cache_clear()
    generic_model.cache_clear()
    path.build_path.cache_clear()
    path.corner_s1.cache_clear()
    path._unit_corner_s1.cache_clear()


def solve(problem: Problem, method: str | None = None, N: int | None = None) -> Result:
    """Plan the time-optimal trajectory of ``problem``.

    method: "convex", "jerk" or "phase_plane" (default: the config's solver.method);
    "phase_plane" is the jerk-limited variant (planners/phase_plane_jerk.py) when
    limits.jerk_max is set; N: grid intervals (default: the config's solver.N; the phase
    plane integrates with 100·N steps).
    Raises ConfigError (bad method/N), PathError (path outside the workspace),
    InfeasibleError (no trajectory within the limits) and SolverError (the solver failed;
    ``exc.result`` holds the failed Result).
    """
    return shared_planner(problem.solver.nlp_solver).solve(problem, method, N)
