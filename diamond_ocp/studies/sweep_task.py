"""One task of a sweep: the base config with the swept values put in, solved, as a row.

Every task is a pure function of (base config, its values, method, N), so its row does not
depend on which process or machine ran it (executors.py).
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

from ..config import problem_from_dict
from ..errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError
from ..plan import solve
from .sweep_file import KEY

# Status of a row: a Result status (optimal, acceptable, infeasible, max_iter, failed), or
INVALID = "invalid"    # the task's config is not a valid problem (ConfigError, PathError)
CRASHED = "crashed"    # the task killed its worker process every time it was tried
ERROR = "error"        # an unexpected exception in the task (a bug: please report it)
OUTPUT_COLUMNS = ("method", "N", "status", "traversal_time", "solve_time", "iterations",
                  "peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio", "message")


def apply(base: Mapping[str, Any], values: Mapping[str, float]) -> dict:
    """A copy of the config dict ``base`` with the swept values put in."""
    cfg = json.loads(json.dumps(base))
    for key, value in values.items():
        section, name, index = KEY.match(key).groups()
        if key == "solver.N":
            value = int(value)
        if index is None:
            cfg[section][name] = value
        else:
            cfg[section][name][int(index)] = value
    return cfg


def blank_row(index: int, values: Mapping[str, float], method, N, status: str = "",
              message: str = "") -> dict:
    """A row with the task's identity and no results (NaN times and ratios)."""
    return {"task": index, **values, "method": method or "", "N": int(N) if N else "",
            "status": status,
            "traversal_time": math.nan, "solve_time": math.nan, "iterations": "",
            "peak_torque_ratio": math.nan, "peak_velocity_ratio": math.nan,
            "peak_jerk_ratio": math.nan, "message": message}


def run_task(base: Mapping[str, Any], index: int, values: Mapping[str, float],
             method: str | None, N: int | None) -> dict:
    """Solve one task and return its row (never raises for a bad or failed task).

    Runs in a worker: what the solve builds for each (method, N) — the transcription, the
    solver's compiled functions — is built at the worker's first task and reused for the
    next ones (the process's shared Planner keeps it)."""
    solver = base.get("solver") or {}
    row = blank_row(index, values, method or solver.get("method"),
                    N or values.get("solver.N") or solver.get("N"))
    try:
        problem = problem_from_dict(apply(base, values))
        row["method"] = method or problem.solver.method
        row["N"] = N or problem.solver.N
        result = solve(problem, method=row["method"], N=row["N"])
    except (ConfigError, PathError) as exc:
        row.update(status=INVALID, message=str(exc))
        return row
    except (InfeasibleError, SolverError) as exc:
        failed = exc.result
        fallback = "infeasible" if isinstance(exc, InfeasibleError) else "failed"
        row.update(status=failed.status.value if failed is not None else fallback,
                   message=str(exc))
        if failed is not None:
            row.update(solve_time=failed.solve_time, iterations=failed.iterations)
        return row
    except DiamondError as exc:
        row.update(status="failed", message=str(exc))
        return row
    except Exception as exc:  # a bug: keep the sweep going, say so in the row
        row.update(status=ERROR, message=f"{type(exc).__name__}: {exc}")
        return row
    # the Result's own figures (not its summary: the peaks of the enforced limits come
    # from the planner's check, without measuring every other kind)
    row.update(status=result.status.value, traversal_time=result.traversal_time,
               solve_time=result.solve_time, iterations=result.iterations,
               message=result.message)
    for k in ("peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio"):
        v = getattr(result, k)
        row[k] = math.nan if v is None else v
    return row
