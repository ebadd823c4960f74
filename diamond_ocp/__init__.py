"""diamond_ocp: time-optimal pick-and-place trajectories for the Diamond parallel robot.

    from diamond_ocp import load_config, solve
    problem = load_config("configs/battery.yaml")
    result = solve(problem, method="convex", N=200)
    result.traversal_time, result.solve_time, result.status
    columns = result.sample(rate=1000)

    planner = Planner(problem)           # reusable, for one task per pick
    result = planner.plan(pick=(-0.15, -0.72), place=(0.2, -0.72))

The import loads numpy, PyYAML and CasADi; matplotlib and MuJoCo are imported inside
the functions that need them.
"""

import sys as _sys


def _run_as_the_command() -> bool:
    """Whether this import is `python -m diamond_ocp ...`'s own (argv[0] is "-m" while the
    module is located; orig_argv names the module), not a program's that imports us."""
    argv = list(getattr(_sys, "orig_argv", ()))
    if _sys.argv[:1] != ["-m"] or "-m" not in argv:
        return False
    name = argv[argv.index("-m") + 1: argv.index("-m") + 2]
    return bool(name) and name[0].split(".")[0] == __name__


if _run_as_the_command():
    # Ctrl-C during the imports (the first ~0.2 s), before the command line's own handling,
    # ends the process as an interrupted command does (the one line; Python's exit by
    # SIGINT, which a shell reports as 130) instead of with a traceback of the imports
    def _interrupted(kind, value, tb, _default=_sys.excepthook):
        if issubclass(kind, KeyboardInterrupt):
            _sys.stderr.write("interrupted\n")
        else:
            _default(kind, value, tb)

    _sys.excepthook = _interrupted

from .config import Problem, load_config, problem_from_dict
from .errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError
from .result import COLUMNS, Result
from .status import Status

__version__ = "0.3.0"


def solve(problem, method=None, N=None):
    from .plan import solve as _solve

    return _solve(problem, method=method, N=N)


solve.__doc__ = """Plan a trajectory; see diamond_ocp.plan.solve."""


def __getattr__(name):
    if name == "Planner":
        from .plan import Planner

        return Planner
    raise AttributeError(f"module 'diamond_ocp' has no attribute {name!r}")


__all__ = [
    "COLUMNS", "ConfigError", "DiamondError", "InfeasibleError", "PathError", "Planner",
    "Problem", "Result", "SolverError", "Status", "load_config", "problem_from_dict", "solve",
]
