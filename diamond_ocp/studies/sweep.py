"""Running a sweep: one base config, some of its numbers varied over a grid (sweep_file.py),
one task per grid point (sweep_task.py) on an executor (executors.py), the rows appended to
the results file as they finish (results.py). Re-running the same command resumes.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from ..config import Problem
from ..errors import ConfigError
from . import executors
from .progress import Progress
from .results import MANIFEST, RESULTS, ResultStore, read_results
from .sweep_file import Sweep, load_sweep, sweep_from_dict
from .sweep_task import CRASHED, ERROR, INVALID, blank_row, run_task

__all__ = ["CRASHED", "ERROR", "INVALID", "MANIFEST", "RESULTS", "Progress", "Sweep",
           "SweepRun", "load_sweep", "read_results", "run_sweep", "sweep_from_dict"]


def validate_methods(sweep: Sweep, problem: Problem) -> None:
    """Errors that would fail every task are input errors: say so before starting."""
    method = sweep.method or problem.solver.method
    if method == "jerk" and problem.limits.jerk_max is None and "limits.jerk_max" not in sweep.keys:
        raise ConfigError("sweep.method = 'jerk': needs limits.jerk_max in the config")


@dataclass
class SweepRun:
    """What run_sweep did: tasks in the sweep, done before (resumed), done now, wall time,
    whether it was interrupted, and every row of the results file."""

    total: int
    skipped: int
    computed: int
    wall_time: float
    interrupted: bool
    rows: list

    @property
    def rate(self) -> float:
        return self.computed / self.wall_time if self.wall_time > 0 else 0.0


def run_sweep(problem: Problem, sweep: Sweep, out: str | Path, workers: int | None = None,
              scheduler: str | None = None, client=None, progress: bool = True,
              limit: int | None = None) -> SweepRun:
    """Run (or resume) a sweep into ``out`` and return what was done.

    workers: local processes (default: all cores; 1 runs in this process); scheduler: the
    address of a Dask scheduler (or pass a distributed ``client``). limit: stop after this
    many new tasks (for tests and trial runs). KeyboardInterrupt stops the sweep with every
    finished row on disk; run it again to resume."""
    validate_methods(sweep, problem)
    base = problem.to_dict()
    store = ResultStore(Path(out), base, sweep)
    store.check()
    own_client = None
    if scheduler is not None and client is None:
        client = own_client = executors.connect(scheduler)
    already = store.open()
    todo = [t for t in sweep.tasks() if t[0] not in store.done]
    if limit is not None:
        todo = todo[:limit]
    bar = Progress(sweep.n_tasks, already, enabled=progress)
    n_workers = workers or os.cpu_count() or 1
    tasks = [(base, index, values, sweep.method, sweep.N) for index, values in todo]

    def crashed(task, why):
        return blank_row(*task[1:], status=CRASHED, message=why)

    if client is not None:
        rows = executors.run_dask(run_task, tasks, client, crashed)
    elif n_workers == 1 or len(tasks) <= 1:
        rows = executors.run_serial(run_task, tasks)
    else:
        rows = executors.run_processes(run_task, tasks, n_workers, crashed)
    t0 = time.perf_counter()
    interrupted = False
    try:
        for row in rows:
            store.add(row)
            bar.update()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        rows.close()
        store.close()
        bar.close()
        if own_client is not None:
            own_client.close()
    wall = time.perf_counter() - t0
    return SweepRun(total=sweep.n_tasks, skipped=already, computed=bar.count, wall_time=wall,
                    interrupted=interrupted, rows=store.rows())
