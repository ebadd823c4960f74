"""diamond_ocp: time-optimal pick-and-place trajectories for the Diamond parallel robot.

    from diamond_ocp import load_config, solve
    problem = load_config("configs/battery.yaml")
    result = solve(problem, method="convex", N=200)
    result.traversal_time, result.solve_time, result.status
    columns = result.sample(rate=1000)

Heavy imports (CasADi, matplotlib) happen inside the functions that need them.
"""

from .config import Problem, load_config, problem_from_dict
from .errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError
from .result import COLUMNS, Result, Status


def solve(problem, method=None, N=None):
    from .solvers import solve as _solve

    return _solve(problem, method=method, N=N)


solve.__doc__ = """Plan a trajectory; see diamond_ocp.solvers.solve."""

__all__ = [
    "COLUMNS", "ConfigError", "DiamondError", "InfeasibleError", "PathError", "Problem",
    "Result", "SolverError", "Status", "load_config", "problem_from_dict", "solve",
]
__version__ = "0.1.0"
