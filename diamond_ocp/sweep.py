"""Sweeps: one base config, some of its numbers varied over a grid, one solve per task.

SWEEP.yaml (validated like a config: unknown keys are errors, every error names the key):

    method: convex        # optional, default: the config's solver.method
    N: 200                # optional, default: the config's solver.N
    vary:                 # combined as a grid; the first key varies slowest
      path.place[0]: {start: 0.05, stop: 0.35, num: 7}   # inclusive, evenly spaced
      robot.m_payload: [0.05, 0.10, 0.20]                # or a list of values

A swept key is any number of SPEC §5 (``robot.l1``, ``limits.tau_max``, ``path.lift``,
``solver.N`` …) or a point coordinate (``path.pick[1]``, ``path.place[0]``).

Every task is a pure function of (base config, its values, method, N) — ``run_task`` — so
the results do not depend on which process or machine ran it (executors.py). The results
file holds one row per finished task, appended as tasks finish; a task whose config is
invalid or whose solve fails is a row with its status, never a crash. A sweep directory
also holds ``sweep.json`` (the base config and the sweep), so that re-running the same
command resumes: rows already present are skipped, and a different sweep is refused.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .config import _LIMIT_KEYS, _ROBOT_KEYS, METHODS, Problem, check_method, check_N
from .errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError

RESULTS = "results.csv"
MANIFEST = "sweep.json"

# Status of a row: a Result status (optimal, acceptable, infeasible, max_iter, failed), or
INVALID = "invalid"    # the task's config is not a valid problem (ConfigError, PathError)
CRASHED = "crashed"    # the task killed its worker process every time it was tried
ERROR = "error"        # an unexpected exception in the task (a bug: please report it)

_KEY = re.compile(r"^(robot|limits|path|solver)\.([A-Za-z_0-9]+)(?:\[(\d+)\])?$")
_SCALARS = {
    "robot": set(_ROBOT_KEYS),
    "limits": set(_LIMIT_KEYS),
    "path": {"lift", "corner"},
    "solver": {"N"},
}
_POINTS = {"path": {"pick", "place"}}
UNITS = {
    "robot.l1": "m", "robot.l2": "m", "robot.e_base": "m", "robot.e_platform": "m",
    "robot.I_arm": "kg m²", "robot.m_arm": "kg", "robot.l_c": "m", "robot.m_dist": "kg",
    "robot.m_platform": "kg", "robot.m_payload": "kg", "robot.g": "m/s²",
    "limits.tau_max": "N m", "limits.qd_max": "rad/s", "limits.jerk_max": "m/s³",
    "limits.joint_jerk_max": "rad/s³", "limits.tau_rate_max": "N m/s",
    "path.lift": "m", "path.corner": "m", "solver.N": "-",
}
OUTPUT_COLUMNS = ("method", "N", "status", "traversal_time", "solve_time", "iterations",
                  "peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio", "message")


def unit(key: str) -> str:
    return UNITS.get(re.sub(r"\[\d\]$", "", key), "m")


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: swept keys with their values, the method and N (None: config's)."""

    keys: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]
    method: str | None = None
    N: int | None = None

    @property
    def n_tasks(self) -> int:
        return math.prod(len(v) for v in self.values)

    def tasks(self):
        """(index, {key: value}) for every grid point, the first key varying slowest."""
        for i, combo in enumerate(itertools.product(*self.values)):
            yield i, dict(zip(self.keys, combo))

    def to_dict(self) -> dict:
        return {"method": self.method, "N": self.N,
                "vary": {k: list(v) for k, v in zip(self.keys, self.values)}}


def _check_key(key: Any) -> str:
    m = _KEY.match(key) if isinstance(key, str) else None
    if not m:
        raise ConfigError(f"sweep.vary: {key!r}: not a config key (write section.key, e.g. "
                          "robot.m_payload, or section.point[i], e.g. path.place[0])")
    section, name, index = m.group(1), m.group(2), m.group(3)
    if index is None:
        if name in _SCALARS[section]:
            return key
        if name in _POINTS.get(section, ()):
            raise ConfigError(f"sweep.vary.{key}: a point; vary one coordinate, "
                              f"{key}[0] (x) or {key}[1] (y)")
    elif name in _POINTS.get(section, ()):
        if index in ("0", "1"):
            return key
        raise ConfigError(f"sweep.vary.{key}: a point has coordinates [0] (x) and [1] (y)")
    allowed = sorted(f"{section}.{k}" for k in _SCALARS[section]) + sorted(
        f"{section}.{k}[0|1]" for k in _POINTS.get(section, ()))
    raise ConfigError(f"sweep.vary.{key}: not a number of the config (allowed in {section}: "
                      f"{', '.join(allowed)})")


def _finite(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} = {value!r}: must be a finite number")
    return float(value)


def _values(spec: Any, key: str) -> tuple[float, ...]:
    where = f"sweep.vary.{key}"
    if isinstance(spec, (list, tuple)):
        if not spec:
            raise ConfigError(f"{where} = []: needs at least one value")
        values = tuple(_finite(v, f"{where}[{i}]") for i, v in enumerate(spec))
    elif isinstance(spec, Mapping):
        extra = set(spec) - {"start", "stop", "num"}
        missing = {"start", "stop", "num"} - set(spec)
        if extra or missing:
            raise ConfigError(f"{where}: a range is {{start, stop, num}}"
                              + (f"; unknown: {', '.join(sorted(map(str, extra)))}" if extra
                                 else "")
                              + (f"; missing: {', '.join(sorted(missing))}" if missing else ""))
        start = _finite(spec["start"], f"{where}.start")
        stop = _finite(spec["stop"], f"{where}.stop")
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ConfigError(f"{where}.num = {num!r}: must be a whole number ≥ 1")
        if num == 1:
            values = (start,)
        else:
            # 12 significant digits: 0.3, not 0.30000000000000004, in the results file
            values = tuple(float(f"{start + (stop - start) * i / (num - 1):.12g}")
                           for i in range(num))
    else:
        raise ConfigError(f"{where} = {spec!r}: must be a list of values or a range "
                          "{start, stop, num}")
    if len(set(values)) != len(values):
        raise ConfigError(f"{where}: values repeat ({list(values)})")
    if key == "solver.N":
        for v in values:
            check_N(int(v) if float(v).is_integer() else v, where)
    return values


def sweep_from_dict(data: Any) -> Sweep:
    if not isinstance(data, Mapping):
        raise ConfigError(f"sweep: must be a mapping with keys vary, method, N (got {data!r})")
    unknown = set(data) - {"vary", "method", "N"}
    if unknown:
        raise ConfigError(f"sweep.{sorted(map(str, unknown))[0]}: unknown key "
                          "(allowed: vary, method, N)")
    vary = data.get("vary")
    if not isinstance(vary, Mapping) or not vary:
        raise ConfigError("sweep.vary: needs at least one key to vary, e.g. "
                          "'path.place[0]: {start: 0.05, stop: 0.35, num: 7}'")
    keys = tuple(_check_key(k) for k in vary)
    values = tuple(_values(vary[k], k) for k in keys)
    method = data.get("method")
    if method is not None:
        method = check_method(method, "sweep.method")
    N = data.get("N")
    if N is not None:
        N = check_N(N, "sweep.N")
        if "solver.N" in keys:
            raise ConfigError("sweep.N: give N either here or in sweep.vary.solver.N, not both")
    return Sweep(keys=keys, values=values, method=method, N=N)


def load_sweep(path: str | Path) -> Sweep:
    import yaml

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: sweep file not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{p}: YAML does not parse{where}") from None
    return sweep_from_dict(data)


def apply(base: Mapping[str, Any], values: Mapping[str, float]) -> dict:
    """A copy of the config dict ``base`` with the swept values put in."""
    cfg = json.loads(json.dumps(base))
    for key, value in values.items():
        section, name, index = _KEY.match(key).groups()
        if key == "solver.N":
            value = int(value)
        if index is None:
            cfg[section][name] = value
        else:
            cfg[section][name][int(index)] = value
    return cfg


# --- one task ----------------------------------------------------------------------------

def blank_row(index: int, values: Mapping[str, float], method, N, status: str = "",
              message: str = "") -> dict:
    """A row with the task's identity and no results (NaN times and ratios)."""
    return {"task": index, **values, "method": method or "", "N": N or "", "status": status,
            "traversal_time": math.nan, "solve_time": math.nan, "iterations": "",
            "peak_torque_ratio": math.nan, "peak_velocity_ratio": math.nan,
            "peak_jerk_ratio": math.nan, "message": message}


def run_task(base: Mapping[str, Any], index: int, values: Mapping[str, float],
             method: str | None, N: int | None) -> dict:
    """Solve one task and return its row (never raises for a bad or failed task).

    Runs in a worker: the solver of each (method, N) is built at the worker's first task
    and reused for the next ones (the cache of solvers.py lives in the process)."""
    from .config import problem_from_dict
    from .solvers import solve

    row = blank_row(index, values, method, N)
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
    s = result.summary()
    row.update(status=s["status"], traversal_time=s["traversal_time"],
               solve_time=s["solve_time"], iterations=s["iterations"], message=s["message"])
    for k in ("peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio"):
        row[k] = math.nan if s[k] is None else s[k]
    return row


# --- the results file ----------------------------------------------------------------------

def columns(sweep: Sweep) -> list[str]:
    return ["task", *sweep.keys, *OUTPUT_COLUMNS]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)  # shortest exact repr: a float read back is the same float
    return str(value)


def format_row(row: Mapping[str, Any], cols) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row[c]) for c in cols])
    return buf.getvalue()


def parse_value(column: str, text: str):
    if column in ("task", "iterations", "N"):
        return int(text) if text else None
    if column in ("method", "status", "message"):
        return text
    return float(text)


def read_results(path: str | Path) -> list[dict]:
    """The rows of a results.csv, typed (an unfinished last line is ignored)."""
    path = Path(path)
    with open(path, encoding="utf-8", newline="") as fh:
        text = fh.read()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        return []
    return [{c: parse_value(c, v) for c, v in zip(header, line)} for line in reader
            if len(line) == len(header)]


class ResultStore:
    """results.csv and sweep.json in one directory; rows are appended one complete line at
    a time and flushed, so an interrupted sweep keeps every finished task."""

    def __init__(self, out: Path, base: Mapping[str, Any], sweep: Sweep):
        self.out = Path(out)
        self.sweep = sweep
        self.cols = columns(sweep)
        self.manifest = {"config": base, "sweep": sweep.to_dict(), "columns": self.cols}
        self.done: set[int] = set()
        self._fh = None

    def check(self) -> None:
        """Raise ConfigError if the directory holds another sweep (writes nothing)."""
        man = self.out / MANIFEST
        if man.exists():
            old = json.loads(man.read_text(encoding="utf-8"))
            expected = json.loads(json.dumps(self.manifest))  # as it reads back from disk
            if old != expected:
                which = [k for k in expected if old.get(k) != expected[k]]
                raise ConfigError(
                    f"--out {self.out}: holds the results of a different sweep ({MANIFEST}: "
                    f"{', '.join(which)} differ); choose another --out or remove the directory")

    def open(self) -> int:
        """Create or resume; returns the number of tasks already done."""
        self.check()
        man = self.out / MANIFEST
        res = self.out / RESULTS
        self.out.mkdir(parents=True, exist_ok=True)
        if not man.exists():
            from .io import write_summary

            write_summary(man, self.manifest)
        if res.exists():
            with open(res, "rb+") as fh:  # drop an unfinished last line (killed mid-write)
                data = fh.read()
                if data and not data.endswith(b"\n"):
                    fh.truncate(data.rfind(b"\n") + 1)
            self.done = {r["task"] for r in read_results(res)}
        new = not res.exists() or res.stat().st_size == 0
        self._fh = open(res, "a", encoding="utf-8", newline="")
        if new:
            self._fh.write(",".join(self.cols) + "\n")
            self._fh.flush()
        return len(self.done)

    def add(self, row: Mapping[str, Any]) -> None:
        if row["task"] in self.done:
            return
        self._fh.write(format_row(row, self.cols))
        self._fh.flush()
        self.done.add(row["task"])

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def rows(self) -> list[dict]:
        return sorted(read_results(self.out / RESULTS), key=lambda r: r["task"])


def validate_methods(sweep: Sweep, problem: Problem) -> None:
    """Errors that would fail every task are input errors: say so before starting."""
    method = sweep.method or problem.solver.method
    assert method in METHODS
    if method == "jerk" and problem.limits.jerk_max is None and "limits.jerk_max" not in sweep.keys:
        raise ConfigError("sweep.method = 'jerk': needs limits.jerk_max in the config")


# --- running a sweep -----------------------------------------------------------------------

class Progress:
    """A one-line progress bar on stderr with rate and ETA (a line per 10 % if not a TTY)."""

    def __init__(self, total: int, already: int, stream=None, enabled: bool = True):
        import sys
        import time

        self.total, self.already, self.count = total, already, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = self._last = time.perf_counter()
        self._clock = time.perf_counter
        self._next_tenth = 1

    @property
    def rate(self) -> float:
        elapsed = self._clock() - self.t0
        return self.count / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        done = self.already + self.count
        left = self.total - done
        rate = self.rate
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        width = 30
        fill = int(width * done / self.total) if self.total else width
        return (f"sweep [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} "
                f"{rate:.1f} tasks/s, ETA {eta}")

    def update(self) -> None:
        self.count += 1
        if not self.enabled:
            return
        now = self._clock()
        done = self.already + self.count
        if self.tty and (now - self._last > 0.2 or done == self.total):
            self.stream.write("\r" + self.line())
            self.stream.flush()
            self._last = now
        elif not self.tty and done * 10 >= self._next_tenth * self.total:
            self.stream.write(self.line() + "\n")
            while done * 10 >= self._next_tenth * self.total:
                self._next_tenth += 1

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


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
    import time

    from . import executors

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
    if client is not None:
        rows = executors.run_dask(base, todo, sweep.method, sweep.N, client)
    elif n_workers == 1 or len(todo) <= 1:
        rows = executors.run_serial(base, todo, sweep.method, sweep.N)
    else:
        rows = executors.run_processes(base, todo, sweep.method, sweep.N, n_workers)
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
