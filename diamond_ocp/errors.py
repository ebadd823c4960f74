"""The exception tree of diamond_ocp.

    DiamondError
    ├── ConfigError        bad input: a config key, a value, a command-line argument (exit 2)
    ├── PathError          the path cannot be built or leaves the workspace (exit 2)
    ├── InfeasibleError    the task cannot be done within the limits (exit 1)
    ├── SolverError        the solver failed, or the verified trajectory breaks a limit;
    │                      carries the failed result (exit 1)
    ├── SweepError         a sweep could not run its tasks (studies/executors.py, exit 1)
    └── MissingMuJoCo      `simulate` without MuJoCo installed (simulate/_mujoco.py, exit 2)

Every message names the key (or the point of the path) and the rule that was broken.
"""

from __future__ import annotations


class DiamondError(Exception):
    """Base class of every error diamond_ocp raises on purpose."""

    exit_status = 1


class ConfigError(DiamondError, ValueError):
    """A config value, or a command-line argument, breaks a rule (docs/reference.md)."""

    exit_status = 2


class PathError(DiamondError, ValueError):
    """The path is outside the workspace, in the wrong working mode or near a singularity."""

    exit_status = 2


class InfeasibleError(DiamondError):
    """No trajectory along the path respects the limits.

    ``s`` is the path parameter [m] where the problem was found to fail, when known;
    ``result`` is the failed result, when a solve produced one.
    """

    def __init__(self, message: str, s: float | None = None, result=None):
        super().__init__(message)
        self.s = s
        self.result = result


class SolverError(DiamondError):
    """The optimiser stopped without a solution; ``result`` holds what it returned."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result
