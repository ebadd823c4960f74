"""Benchmark: the planners' speed and accuracy against toppra, the phase plane and
an industrial S-curve, each figure against its target.

    python -m diamond_ocp bench CONFIG [--out DIR] [--quick]

Protocol (all wall-clock, time.perf_counter, on this machine):
- a new task is a solve in a warm process of a task the process has not seen. Warm: the
  config's task and Settings.warmup other tasks were solved first, which builds what the
  robot, N and the grid sizes the refinement reaches need. Not seen: the place point moves
  by up to ±PLACE_SPAN in x from task to task, and the caches kept per task (path, dense
  coefficients) are emptied before each timed call, so every method meets every task for
  the first time;
- a repeated task is the same problem solved again, those caches kept (the Planners of the
  timed rows keep no Results); the repeated-task target asks a Planner with its result
  cache (plan.RESULT_CACHE), which answers without solving;
- cold is the first call after plan.reset() with a new Planner (the compiled libraries are
  loaded from the disk cache, not compiled);
- figures are medians over the calls of a series; the subprocess rows (cold start, peak
  memory) and the sweeps run in fresh processes with OPENBLAS_NUM_THREADS=1;
- the targets against toppra, the time to ACCURACY_GOAL against toppra collocation's and the
  refinement's cost are medians of paired ratios: each task timed both ways one right after
  the other (the machine's speed drifts over the minutes between two series).
Errors in T are against converged references: the phase plane at a large N without the
jerk limit, the jerk method on the fixed grid (solver.tol = null) of the largest N of the
scaling series with it. A "violation"
is Result.worst_excess(): the largest relative excess of the verified trajectory over the
limits the method enforces; above LIMIT_TOL (0.5 %) a trajectory does not count as keeping
its limits.

Where the config sets solver.tol (the grid refinement), the new-task rows are repeated on
the fixed grid (solver.tol = null) to show what the refinement costs. The targets "at N"
(against toppra, which does not refine; the latencies; the sweeps) take the fixed grid,
and their notes give the figure as configured.

--quick runs every section with fewer calls, a short N range, short sweeps and a loose
solver.tol (QUICK.tol), and starts the subprocess rows at once to run beside the rest: its
figures exercise the code, they are not measurements.
"""

from __future__ import annotations

import json
import operator
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .. import coefficients
from .. import path as path_module
from ..coefficients import PathDynamics
from ..config import Problem
from ..nlp.convex import ConvexNLP
from ..nlp.jerk import JerkNLP
from ..plan import Planner, reset
from ..planners import convex as convex_planner
from ..planners.phase_plane import solve_phase_plane
from ..result import LIMIT_TOL, Result
from . import executors, peers, sweep_task

BENCH_N = 200          # grid intervals of every row that names no other N
PLACE_SPAN = 0.02      # m: new tasks move the place point within ±PLACE_SPAN in x
SWEEP_SPAN = 0.05      # m: the sweeps' place points spread over ±SWEEP_SPAN in x
ACCURACY_GOAL = 1e-4   # relative error of T that "time to accuracy" asks for
SWEEP_WORKERS = 2
SUBPROCESS_TIMEOUT = 600.0  # s, one subprocess row
GOLDEN = (5**0.5 - 1) / 2
# a comparison per rule: met = RULES[rule](value, limit)
RULES = {"<=": operator.le, "<": operator.lt, ">=": operator.ge, "==": operator.eq}


@dataclass(frozen=True)
class Settings:
    """How much of each section runs (FULL for the figures, QUICK for the tests)."""

    calls: int               # new-task calls per headline row
    table_calls: int         # warm calls per method-table row outside the headline
    scaling_N: tuple         # grid sizes of the scaling and accuracy series
    scaling_calls: int       # new-task calls per N (fewer above 800, see calls_at)
    toppra_N: tuple          # grid sizes of toppra's accuracy series
    reference_N: int         # phase-plane reference (100 Heun steps per interval)
    sweep_tasks: tuple       # (convex, jerk) tasks per sweep, at most ...
    sweep_budget: float      # ... and no more than finish in this many seconds
    cold_runs: int           # fresh `solve` subprocesses
    memory_N: int            # the jerk solve whose peak memory is measured
    breakdown_calls: int     # new tasks whose time is broken down
    overlap: bool            # subprocess rows run beside the in-process ones
    warmup: int              # distinct tasks solved before a series (the grid sizes the
                             # refinement reaches are built in a warm process)
    tol: float | None = None  # solver.tol to bench with; None: the config's

    def calls_at(self, N: int) -> int:
        """Calls at N: scaling_calls up to N = 800, fewer above (at least 3)."""
        return min(self.scaling_calls, max(3, round(self.scaling_calls * 800 / N)))


FULL = Settings(calls=15, table_calls=7, scaling_N=(100, 200, 400, 800, 1600, 3200),
                scaling_calls=7, toppra_N=(200, 800, 3200, 12800), reference_N=2000,
                sweep_tasks=(600, 240), sweep_budget=20.0, cold_runs=3, memory_N=3200,
                breakdown_calls=7, overlap=False, warmup=5)
# quick: a loose tolerance, so that the refinement stops at its first estimate
QUICK = Settings(calls=1, table_calls=0, scaling_N=(100, 200, 400), scaling_calls=1,
                 toppra_N=(200, 800), reference_N=400, sweep_tasks=(6, 4),
                 sweep_budget=20.0, cold_runs=1,
                 memory_N=400, breakdown_calls=1, overlap=True, warmup=0, tol=1e-2)


def _say(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)


# --- tasks and timing --------------------------------------------------------------------


WARMUP_START = 1000  # index of the first warm-up task in the sequence (never a timed one)


def new_tasks(problem: Problem, n: int, start: int = 1) -> list[Problem]:
    """n tasks that differ from ``problem`` and from each other in the place point's x:
    members start, start+1, … of a golden-ratio sequence over ±PLACE_SPAN."""
    x0, y0 = problem.path.place
    return [problem.replace(path={"place": [x0 + PLACE_SPAN * (2 * ((k * GOLDEN) % 1) - 1),
                                            y0]}) for k in range(start, start + n)]


def fixed_grid(problem: Problem) -> Problem:
    """The problem solved on its N-interval grid alone (solver.tol = null: no refinement)."""
    return problem if problem.solver.tol is None else problem.replace(solver={"tol": None})


def forget_tasks() -> None:
    """Empty the caches kept per task (paths, the corners' fixed points per size, dense
    coefficients), keeping everything built per robot and N and the unit corner's fixed
    point (one per corner shape, path._unit_corner_s1): the next solve of any task is its
    first in this process."""
    path_module.build_path.cache_clear()
    path_module.corner_s1.cache_clear()
    coefficients._fine.cache_clear()


def time_calls(fn, tasks, fresh: bool = True) -> tuple[list, list]:
    """Wall times [s] and results of fn(task) for each task; fresh: each as a new task."""
    times, results = [], []
    for task in tasks:
        if fresh:
            forget_tasks()
        t0 = time.perf_counter()
        out = fn(task)
        times.append(time.perf_counter() - t0)
        results.append(out)
    return times, results


def time_pairs(first, second, tasks_first, tasks_second) -> dict:
    """Each task timed by first(task) and, right after, its counterpart by second (each as
    a new task, time_calls): the pairs' ratios first / second with their median, min and
    max, and the medians of the two times."""
    a, b = [], []
    for p, q in zip(tasks_first, tasks_second):
        (t,), _ = time_calls(first, [p])
        a.append(t)
        (t,), _ = time_calls(second, [q])
        b.append(t)
    ratios = [x / y for x, y in zip(a, b)]
    return {"pairs": len(ratios), "median": _median(ratios), "min": min(ratios),
            "max": max(ratios), "ratios": ratios, "first_median": _median(a),
            "second_median": _median(b)}


def _named(pairs: dict) -> dict:
    """time_pairs of the fast solver (first) against toppra (second), in bench.json's keys."""
    out = {k: v for k, v in pairs.items() if not k.endswith("_median")}
    return {**out, "fast_median": pairs["first_median"], "toppra_median": pairs["second_median"]}


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def _series(times, results, **info) -> dict:
    """A timed series as a report row: median, spread, the T of each task."""
    return {**info, "calls": len(times), "median": _median(times), "min": min(times),
            "max": max(times), "times": times,
            "T": [r.traversal_time for r in results],
            "iterations": _median([r.iterations for r in results]),
            "final_N": _median([r.N for r in results]),
            "refinement_rounds": _median([r.info.get("refinement_rounds") for r in results]),
            "solved_by": sorted({r.nlp_solver for r in results if r.nlp_solver})}


def _error(result: Result, reference: float | None) -> float | None:
    return None if reference is None else result.traversal_time / reference - 1.0


# --- where the time goes -----------------------------------------------------------------


class Probe:
    """Exclusive wall time per category of the calls it wraps while active: a wrapped call
    inside another counts for its own category only, so the categories and the rest add up
    to the total. NLP solves are kept per option set with their iterations."""

    def __init__(self):
        self.times: dict = {}
        self.solves: dict = {}
        self._stack: list = []
        self._undo: list = []

    def wrap(self, owner, name: str, category) -> None:
        """Time ``owner.name`` (a module function, a class's function or an instance's
        method); category: a name, or a function of the call's arguments giving one."""
        if not hasattr(owner, name):
            return
        had = name in vars(owner)
        old = vars(owner).get(name)
        fn = getattr(owner, name)
        probe = self

        def timed(*args, **kwargs):
            cat = category(args, kwargs) if callable(category) else category
            probe._stack.append(0.0)
            t0 = time.perf_counter()
            try:
                out = fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t0
                inner = probe._stack.pop()
                probe.times[cat] = probe.times.get(cat, 0.0) + dt - inner
                if probe._stack:
                    probe._stack[-1] += dt
            if cat.startswith("nlp_solve:"):
                _, attempts = out
                entry = probe.solves.setdefault(cat.split(":", 1)[1], {
                    "solves": 0, "iterations": 0, "solvers": []})
                entry["solves"] += 1
                entry["iterations"] += sum(a[2] for a in attempts)
                entry["solvers"] += [a[0] for a in attempts]
            return out

        setattr(owner, name, timed)
        self._undo.append((owner, name, had, old))

    def restore(self) -> None:
        for owner, name, had, old in reversed(self._undo):
            if had:
                setattr(owner, name, old)
            else:
                delattr(owner, name)
        self._undo.clear()


def _option_set(args, kwargs) -> str:
    """The category of a Solvers.solve_in_turn call: its first option set."""
    tries = kwargs.get("tries", args[2] if len(args) > 2 else None)
    return "nlp_solve:" + (str(tries[0][0]) if tries else "?")


@contextmanager
def probing(planner: Planner):
    """A Probe on the solve path of ``planner``: the model along the path (the path and
    workspace check of PathDynamics, every evaluation of the model), the NLP's data, the
    NLP solves and the convex back-off check."""
    probe = Probe()
    try:
        probe.wrap(PathDynamics, "__init__", "model")
        probe.wrap(coefficients, "evaluate", "model")
        probe.wrap(ConvexNLP, "data", "nlp_data")
        probe.wrap(JerkNLP, "data", "nlp_data")
        # every solve, Solvers.solve's and the jerk method's option sets in turn, goes
        # through solve_in_turn (wrapping solve instead missed the jerk solves)
        probe.wrap(planner.solvers, "solve_in_turn", _option_set)
        probe.wrap(convex_planner, "check_profile", "backoff_check")
        yield probe
    finally:
        probe.restore()


def breakdown(planner: Planner, tasks, method: str, N: int) -> dict:
    """Where the time of a new task goes [s]: each column the median over the tasks of its
    own figure, the rest included (a task's total less its categories, never negative), so
    the columns need not add up to the median total."""
    rows = []
    for task in tasks:
        forget_tasks()
        with probing(planner) as probe:
            t0 = time.perf_counter()
            planner.solve(task, method, N)
            total = time.perf_counter() - t0
        cats = {k: v for k, v in probe.times.items() if not k.startswith("nlp_solve:")}
        nlp = {k.split(":", 1)[1]: v for k, v in probe.times.items()
               if k.startswith("nlp_solve:")}
        rows.append((total, cats, nlp, probe.solves))
    out = {"calls": len(rows), "total": _median([r[0] for r in rows])}
    for cat in ("model", "nlp_data", "backoff_check"):
        out[cat] = _median([r[1].get(cat, 0.0) for r in rows])
    solves = {}
    for option_set in dict.fromkeys(k for r in rows for k in r[2]):
        seen = [r[3][option_set] for r in rows if option_set in r[3]]
        t = _median([r[2].get(option_set, 0.0) for r in rows])
        its = _median([x["iterations"] for x in seen])
        solves[option_set] = {"time": t, "solves": _median([x["solves"] for x in seen]),
                              "iterations": its, "per_iteration": t / its if its else None,
                              "solvers": sorted({n for x in seen for n in x["solvers"]}),
                              "in_calls": len(seen)}
    out["nlp_solve"] = solves
    out["nlp_solve_total"] = sum(v["time"] for v in solves.values())
    out["rest"] = _median([r[0] - sum(r[1].get(cat, 0.0) for cat in
                                      ("model", "nlp_data", "backoff_check"))
                           - sum(r[2].values()) for r in rows])
    return out


# --- subprocess rows ---------------------------------------------------------------------


def _child_env(**extra) -> dict:
    return {**os.environ, "OPENBLAS_NUM_THREADS": "1", **extra}


class Child:
    """A subprocess started now; its wall time is taken when it ends (a thread waits for
    it), so it stays right when the parent collects it later."""

    def __init__(self, args, env=None):
        self.args = [str(a) for a in args]
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=env)
        self._out = None
        self._thread = threading.Thread(target=self._wait, daemon=True)
        self._thread.start()

    def _wait(self):
        try:
            out, err = self.proc.communicate(timeout=SUBPROCESS_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        self._out = (time.perf_counter() - self.t0, self.proc.returncode, out, err)

    def result(self) -> dict:
        self._thread.join()
        wall, code, out, err = self._out
        return {"wall": wall, "returncode": code, "stdout": out, "stderr": err}


def _solve_command(config: Path, out: Path) -> list:
    return [sys.executable, "-m", "diamond_ocp", "solve", config, "--out", out]


_MEMORY_CODE = """\
import sys
from diamond_ocp import load_config
from diamond_ocp.plan import Planner
problem = load_config(sys.argv[1])
Planner(problem).solve(problem, sys.argv[2], int(sys.argv[3]))
print([x for x in open('/proc/self/status') if x.startswith('VmHWM')][0].strip())
"""


class Children:
    """The subprocess rows: cold starts of `solve`, the first run with an empty compiled-code
    cache, the peak memory of a jerk solve. With ``overlap`` they start at once and run
    beside the rest; else one at a time when collected."""

    def __init__(self, config: Path, tmp: Path, settings: Settings, has_jerk: bool):
        self.config, self.tmp, self.settings, self.has_jerk = config, tmp, settings, has_jerk
        self._started: dict = {}
        if settings.overlap:
            self._start_all()

    def _starters(self):
        s = self.settings
        out = {}
        for k in range(s.cold_runs):
            out[f"cold_{k}"] = lambda k=k: Child(
                _solve_command(self.config, self.tmp / f"cold_{k}"), _child_env())
        cache = self.tmp / "empty_cache"
        cache.mkdir(exist_ok=True)
        out["empty_cache"] = lambda: Child(
            _solve_command(self.config, self.tmp / "first_run"),
            _child_env(DIAMOND_OCP_CACHE=str(cache)))
        if self.has_jerk and Path("/proc/self/status").exists():
            out["memory"] = lambda: Child(
                [sys.executable, "-c", _MEMORY_CODE, self.config, "jerk", s.memory_N],
                _child_env())
        return out

    def _start_all(self):
        for name, start in self._starters().items():
            self._started[name] = start()

    def collect(self) -> dict:
        results = {}
        for name, start in self._starters().items():
            child = self._started.get(name) or start()
            results[name] = child.result()
        return results


def _tail(text: str, n: int = 3) -> str:
    return " | ".join(text.strip().splitlines()[-n:])


def cold_start_rows(results: dict, settings: Settings, has_jerk: bool) -> dict:
    """The cold-start, first-run and memory figures from the subprocess results."""
    runs = [results[f"cold_{k}"] for k in range(settings.cold_runs)]
    ok = [r for r in runs if r["returncode"] == 0]
    cold = {"command": "python -m diamond_ocp solve CONFIG --out TMP",
            "walls": [r["wall"] for r in ok], "median": _median([r["wall"] for r in ok]),
            "compiled": any("compiling" in r["stderr"] for r in runs),
            "error": None if len(ok) == len(runs) else _tail(runs[0]["stderr"])}
    first = results["empty_cache"]
    compiling = [x for x in first["stderr"].splitlines() if "compiling" in x]
    empty = {"command": "DIAMOND_OCP_CACHE=<new empty dir> python -m diamond_ocp solve "
             "CONFIG --out TMP",
             "wall": first["wall"] if first["returncode"] == 0 else None,
             "printed_compiling": bool(compiling), "compiling_lines": compiling,
             "error": None if first["returncode"] == 0 else _tail(first["stderr"])}
    memory = {"method": "jerk", "N": settings.memory_N, "vmhwm_mb": None, "error": None}
    if "memory" in results:
        r = results["memory"]
        line = next((x for x in r["stdout"].splitlines() if "VmHWM" in x), None)
        if r["returncode"] == 0 and line is not None:
            memory["vmhwm_mb"] = int(line.split()[-2]) / 1024.0  # "VmHWM:  66000 kB"
        else:
            memory["error"] = _tail(r["stderr"])
    else:
        memory["error"] = ("no limits.jerk_max in the config" if not has_jerk
                           else "no /proc/self/status on this system (VmHWM is Linux's)")
    return {"cold_start": cold, "first_run": empty, "memory": memory}


# --- sweeps ------------------------------------------------------------------------------


@contextmanager
def _environment(**values):
    """os.environ with some values set (what spawned worker processes inherit)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _crashed(task, why):
    return sweep_task.blank_row(*task[1:], status=sweep_task.CRASHED, message=why)


def sweep_throughput(problem: Problem, method: str, n_tasks: int, N: int,
                     workers: int = SWEEP_WORKERS, budget: float = float("inf")) -> dict:
    """Tasks per second of a sweep of ``method`` tasks (place x over ±SWEEP_SPAN) through
    the sweep's local process executor with ``workers`` processes; the sweep stops (its
    queued tasks cancelled) once ``budget`` seconds have passed.

    total_rate counts everything from the call on (spawning the workers, their imports,
    each worker's first build); steady_rate the tasks finished after the first ``workers``
    ones, over the time since those had finished."""
    base = problem.to_dict()
    x0 = problem.path.place[0]
    xs = np.linspace(x0 - SWEEP_SPAN, x0 + SWEEP_SPAN, n_tasks)
    tasks = [(base, i, {"path.place[0]": float(f"{x:.12g}")}, method, N)
             for i, x in enumerate(xs)]
    stamps, solved = [], 0
    with _environment(OPENBLAS_NUM_THREADS="1"):
        t0 = time.perf_counter()
        rows = executors.run_processes(sweep_task.run_task, tasks, workers, _crashed)
        try:
            for row in rows:
                stamps.append(time.perf_counter() - t0)
                solved += row["status"] in ("optimal", "acceptable")
                if stamps[-1] > budget and len(stamps) > 2 * workers:
                    break
        finally:
            rows.close()
    done = len(stamps)
    steady = None
    if done > workers and stamps[-1] > stamps[workers - 1]:
        steady = (done - workers) / (stamps[-1] - stamps[workers - 1])
    return {"method": method, "N": N, "workers": workers, "tasks": done, "planned": n_tasks,
            "solved": solved, "wall_time": stamps[-1], "startup": stamps[workers - 1],
            "total_rate": done / stamps[-1], "steady_rate": steady,
            "budget": budget, "stopped_by_budget": done < n_tasks}


# --- targets -----------------------------------------------------------------------------


def target(key: str, name: str, value, limit, unit: str = "", rule: str = "<=",
           kind: str = "target", reason: str | None = None, note: str = "") -> dict:
    """One target row: met = RULES[rule](value, limit), ratio = value / limit; without a
    value or a limit, met and ratio are None and ``reason`` says why."""
    row = {"key": key, "target": name, "value": value, "limit": limit, "unit": unit,
           "rule": rule, "kind": kind, "note": note, "met": None, "ratio": None,
           "reason": None}
    if value is None or limit is None:
        row["reason"] = reason or "not measured"
        return row
    row["met"] = bool(RULES[rule](value, limit))
    if rule != "==" and limit:
        row["ratio"] = value / limit
    return row


def _value(section: dict | None, key: str):
    return None if section is None else section.get(key)


def targets(rep: dict) -> list[dict]:
    """Every planning-speed target against what was measured."""
    N = rep["N"]
    rows = {r["key"]: r for r in rep["new_task"]}
    # at the same N as toppra: the N-interval grid alone (solver.tol = null), where the
    # config refines; the figure as configured goes into the note
    same_n = {m: rows.get(f"{m}_new_fixed_grid/fast") or rows.get(f"{m}_new/fast")
              for m in ("convex", "jerk")}
    conv, jerk = rows.get("convex_new/fast"), rows.get("jerk_new/fast")
    conv_rep = rows.get("convex_repeat_cached/fast")
    solved_again = rows.get("convex_repeat_fixed_grid/fast") or rows.get("convex_repeat/fast")
    top = rows.get("toppra_new")
    no_toppra = rep["toppra"] or "toppra not measured"
    no_jerk = None if rep["reference"]["jerk"] else "no limits.jerk_max in the config"
    c, j = _value(same_n["convex"], "median"), _value(same_n["jerk"], "median")
    t = _value(top, "median")
    grid = " (its grid alone, solver.tol = null)" if rep["solver"]["tol"] is not None else ""

    def configured(row):
        if row is None or rep["solver"]["tol"] is None:
            return ""
        return (f"to solver.tol = {rep['solver']['tol']:g}: {1e3 * row['median']:.2f} ms "
                f"(final N {row.get('final_N')})")

    def against(method, factor):
        """The paired ratio to toppra (Bench.toppra_paired) against ``factor``, or the two
        series' medians where the pairs were not measured."""
        paired = (rep.get("vs_toppra") or {}).get(method)
        own = c if method == "convex" else j
        if paired is None:
            return own, None if t is None else factor * t, "s", []
        note = [(f"median of {paired['pairs']} paired tasks ({paired['min']:.2f}–"
                 f"{paired['max']:.2f}×; {1e3 * paired['fast_median']:.2f} against toppra's "
                 f"{1e3 * paired['toppra_median']:.2f} ms)")]
        if own is not None and t is not None:
            note.append(f"the two series' medians: {1e3 * own:.2f} against "
                        f"{1e3 * t:.2f} ms ({own / t:.2f}×)")
        return paired["median"], factor, "×", note

    value, limit, unit, note = against("convex", 1.0)
    out = [
        target("convex_vs_toppra", f"convex new task at N = {N}{grid} no slower than toppra "
               "(interpolation, same N, same tasks)", value, limit, unit, reason=no_toppra,
               note="; ".join(note + [x for x in (configured(conv),) if x])),
        target("convex_new", f"convex new task at N = {N}{grid}", c, 0.010, "s",
               note=configured(conv)),
        target("convex_repeat", f"convex repeated task at N = {N}{grid}, answered by the "
               "Planner's result cache", _value(conv_rep, "median"), 0.005, "s",
               note="; ".join(x for x in (
                   "" if solved_again is None else
                   f"solved again (cache off): {1e3 * solved_again['median']:.2f} ms",
                   configured(rows.get("convex_repeat/fast"))) if x)),
    ]
    value, limit, unit, note = against("jerk", 5.0)
    out += [
        target("jerk_vs_toppra", f"jerk new task at N = {N}{grid} within 5× toppra's",
               value, limit, unit, reason=no_jerk or no_toppra,
               note="; ".join(note + [x for x in (configured(jerk),) if x])),
        target("jerk_new_stretch", f"jerk new task at N = {N}{grid}", j, 0.020, "s",
               kind="stretch", reason=no_jerk, note=configured(jerk)),
    ]
    for method, row in (("convex", conv), ("jerk", jerk)):
        fixed = rows.get(f"{method}_new_fixed_grid/fast")
        f = _value(fixed, "median")
        series = None if row is None or f is None else row["median"] / f
        paired = (rep.get("refinement_cost") or {}).get(method)
        cost = paired["median"] if paired else series
        note = [] if row is None or row.get("final_N") is None else [f"final N {row['final_N']}"]
        if paired:
            note.append(f"median of {paired['pairs']} paired tasks ({paired['min']:.2f}–"
                        f"{paired['max']:.2f}×); the two series' medians: "
                        + ("—" if series is None else f"{series:.2f}×"))
        out.append(target(
            f"refinement_cost_{method}", f"{method} new task to solver.tol, in single "
            f"N = {N} solves (the refinement's cost)", cost, 3.0, "×",
            reason=("solver.tol is null: no refinement" if rep["solver"]["tol"] is None
                    else (method == "jerk" and no_jerk) or "not measured"),
            note="; ".join(note)))
    tta = rep["time_to_accuracy"]
    cv, tc = tta["convex"], tta["toppra_collocation"]
    note = ""
    if tc.get("time") is not None:
        note = (f"toppra collocation at N = {tc['N']} breaks its limits by "
                f"{100 * tc['violation']:.2f} %" + (" (marked: > 0.5 %)"
                                                    if tc["violation"] > LIMIT_TOL else ""))
    value, limit, unit = cv.get("time"), tc.get("time"), "s"
    paired = rep.get("time_to_accuracy_paired") or {}
    if paired:
        value, limit, unit = paired["median"], 1.0, "×"
        note = "; ".join(x for x in [
            (f"median of {paired['pairs']} paired tasks ({paired['min']:.2f}–"
             f"{paired['max']:.2f}×; {1e3 * paired['fast_median']:.2f} against toppra "
             f"collocation's {1e3 * paired['toppra_median']:.2f} ms)"),
            (f"the accuracy series' times: {1e3 * cv['time']:.2f} against "
             f"{1e3 * tc['time']:.2f} ms ({cv['time'] / tc['time']:.2f}×)"), note] if x)
    out.append(target(
        "time_to_accuracy", f"convex time to {ACCURACY_GOAL:g} (limits within "
        f"{100 * LIMIT_TOL:g} %) no slower than toppra collocation's time to "
        f"{ACCURACY_GOAL:g}", value, limit, unit,
        reason=cv.get("reason") or tc.get("reason"), note=note))
    sw = rep["sweeps"]
    for method, goal in (("convex", 100.0), ("jerk", 20.0)):
        s = sw.get(method) or {}
        note = [f"start-up included: {s['total_rate']:.1f} tasks/s"] if s.get("total_rate") \
            else []
        conf = sw.get(f"{method}_configured") or {}
        if conf.get("steady_rate") is not None:
            note.append(f"to solver.tol = {conf['tol']:g}: {conf['steady_rate']:.1f} tasks/s")
        out.append(target(f"sweep_{method}", f"sweep throughput, {method} N = {N}{grid}, "
                          f"{SWEEP_WORKERS} workers, start-up excluded",
                          s.get("steady_rate"), goal, "tasks/s", ">=",
                          reason=s.get("reason") or "too few tasks for a steady rate",
                          note="; ".join(note)))
    cold, first = rep["cold_start"], rep["first_run"]
    out.append(target("cold_start", "cold start: `solve` in a fresh process (median)",
                      cold["median"], 2.0, "s", reason=cold["error"],
                      note="it compiled (the cache was not warm)" if cold["compiled"] else ""))
    first_ok = None if first["wall"] is None else bool(
        first["printed_compiling"] or first["wall"] <= 2.0)
    out.append(target("first_run_says_compiling", "first run after install (empty compiled "
                      "cache) prints the 'compiling' line when it takes over 2 s", first_ok,
                      True, "", "==", reason=first["error"],
                      note=("" if first["wall"] is None else
                            f"{first['wall']:.2f} s, 'compiling' "
                            f"{'printed' if first['printed_compiling'] else 'not printed'}")))
    sc = rep["scaling"]
    lo, hi = sc["N"][0], sc["N"][-1]
    for method in ("convex", "jerk"):
        out.append(target(f"exponent_{method}", f"{method} solve-time exponent on the fixed "
                          f"grid, N = {lo}…{hi}", sc["exponent"].get(method), 1.1, "",
                          reason=(method == "jerk" and no_jerk) or "fewer than 2 N"))
    mem = rep["memory"]
    out.append(target("memory_jerk", f"peak memory of a jerk solve at N = {mem['N']} "
                      "(fresh process)", mem["vmhwm_mb"], 300.0, "MB", "<",
                      reason=mem["error"]))
    out.append(target("convex_new_moonshot", f"convex new task at N = {N}{grid}", c, 0.002,
                      "s", kind="moonshot"))
    return out


# --- the sections ------------------------------------------------------------------------


class Bench:
    """The in-process sections of one benchmark run."""

    def __init__(self, problem: Problem, settings: Settings, N: int):
        self.s, self.N = settings, N
        self.problem = problem
        self.has_jerk = problem.limits.jerk_max is not None
        self.nojerk = problem.replace(limits={"jerk_max": None}, solver={"method": "convex"})
        # every timed row solves (cache=0: the sections reuse the same tasks); the Planner's
        # result cache is timed by its own row (cached_repeat_row)
        self.planners = {name: Planner(problem, nlp_solver=name, cache=0)
                         for name in ("fast", "ipopt")}
        self.toppra = peers.toppra_available()
        self.tasks = {"convex": new_tasks(self.nojerk, max(settings.calls, 1)),
                      "jerk": new_tasks(problem, max(settings.calls, 1)) if self.has_jerk
                      else []}
        self.ref_free = self.ref_jerk = None
        self.ref_info: dict = {}

    def solve(self, solver: str, task: Problem, method: str, N: int | None = None) -> Result:
        return self.planners[solver].solve(task, method, N or self.N)

    def warm_up(self, solver: str, base: Problem, method: str, N: int | None = None):
        """Solve ``base`` and Settings.warmup tasks none of the timed ones is."""
        for q in [base] + new_tasks(base, self.s.warmup, WARMUP_START):
            self.solve(solver, q, method, N)

    def references(self):
        """The converged optimum without the jerk limit (phase plane, large N) and with it
        (the jerk method on the fixed grid of the largest N of the scaling series)."""
        r = solve_phase_plane(self.nojerk, self.s.reference_N)
        self.ref_free = r.traversal_time
        self.ref_info["no_jerk"] = {"T": r.traversal_time, "method": "phase_plane",
                                    "N": self.s.reference_N,
                                    "steps": r.info.get("steps"), "violation": r.worst_excess()}
        if self.has_jerk:
            n = max(self.s.scaling_N)
            r = self.solve("fast", self.problem.replace(solver={"tol": None}), "jerk", n)
            self.ref_jerk = r.traversal_time
            self.ref_info["jerk"] = {"T": r.traversal_time, "method": "jerk", "N": n,
                                     "tol": None, "violation": r.worst_excess()}
        else:
            self.ref_info["jerk"] = None

    def new_task_rows(self) -> list[dict]:
        """The headline rows: convex new and repeated task, jerk new task, with both NLP
        solvers, and toppra (interpolation) on the same convex tasks."""
        rows = []
        for solver in ("fast", "ipopt"):
            _say(f"new tasks, {solver}")
            self.warm_up(solver, self.nojerk, "convex")
            t, r = time_calls(lambda q: self.solve(solver, q, "convex"), self.tasks["convex"])
            rows.append(_series(t, r, key=f"convex_new/{solver}", label="convex, new task",
                                method="convex", nlp_solver=solver, N=self.N))
            q0 = self.tasks["convex"][0]
            self.solve(solver, q0, "convex")
            t, r = time_calls(lambda q: self.solve(solver, q, "convex"),
                              [q0] * self.s.calls, fresh=False)
            rows.append(_series(t, r, key=f"convex_repeat/{solver}",
                                label="convex, repeated task", method="convex",
                                nlp_solver=solver, N=self.N))
            if self.has_jerk:
                self.warm_up(solver, self.problem, "jerk")
                t, r = time_calls(lambda q: self.solve(solver, q, "jerk"), self.tasks["jerk"])
                rows.append(_series(t, r, key=f"jerk_new/{solver}", label="jerk, new task",
                                    method="jerk", nlp_solver=solver, N=self.N))
        if self.problem.solver.tol is not None:
            rows += self.fixed_grid_rows()
        rows.append(self.cached_repeat_row())
        if self.toppra:
            _say("new tasks, toppra")
            peers.solve_toppra(self.nojerk, self.N)  # imports toppra
            t, r = time_calls(lambda q: peers.solve_toppra(q, self.N, "interpolation"),
                              self.tasks["convex"])
            rows.append(_series(t, r, key="toppra_new", label="toppra interpolation, new task",
                                method="toppra_interpolation", nlp_solver="", N=self.N))
        by_key = {r["key"]: r for r in rows}
        for r in rows:
            if r.get("nlp_solver") == "ipopt":
                fast = by_key[r["key"].replace("/ipopt", "/fast")]
                diff = [abs(a / b - 1) for a, b in zip(fast["T"], r["T"])]
                fast["T_rel_diff_vs_ipopt"] = r["T_rel_diff_vs_ipopt"] = max(diff)
                fast["speedup_vs_ipopt"] = r["median"] / fast["median"]
        return rows

    def cached_repeat_row(self) -> dict:
        """A repeated task as a Planner with its result cache (the default) answers it: the
        first task of the convex series (on its grid alone where the config refines),
        planned once untimed, then again."""
        q0 = self.tasks["convex"][0]
        if self.problem.solver.tol is not None:
            q0 = fixed_grid(q0)
        planner = Planner(q0, nlp_solver="fast")
        planner.solve(q0, "convex", self.N)
        t, r = time_calls(lambda q: planner.solve(q, "convex", self.N),
                          [q0] * self.s.calls, fresh=False)
        return _series(t, r, key="convex_repeat_cached/fast",
                       label="convex, repeated task, Planner's result cache",
                       method="convex", nlp_solver="fast", N=self.N)

    def _methods(self):
        """(method, the config's task for it): convex (without the jerk limit) and, where
        the config sets jerk_max, jerk."""
        yield "convex", self.nojerk
        if self.has_jerk:
            yield "jerk", self.problem

    def refinement_cost(self) -> dict:
        """The refinement's cost, paired: each new task solved as configured and on its
        N-interval grid alone, one right after the other, and the median over the tasks
        of the ratio of the two times (the ratio of two series' medians measured minutes
        apart moved by up to 25 % between runs on this shared machine)."""
        if self.problem.solver.tol is None:
            return {}
        out = {}
        for method, base in self._methods():
            _say(f"refinement cost, {method}, paired")
            self.solve("fast", base, method)
            self.solve("fast", fixed_grid(base), method)
            solve = (lambda p, m=method: self.solve("fast", p, m))
            pairs = time_pairs(solve, solve, self.tasks[method],
                               [fixed_grid(q) for q in self.tasks[method]])
            out[method] = {k: pairs[k] for k in ("pairs", "median", "min", "max", "ratios")}
        return out

    def toppra_paired(self) -> dict:
        """The fast solver against toppra, paired: each new task solved by the fast solver
        on its N-interval grid alone (convex, jerk) and, right after, by toppra
        (interpolation, N intervals) on the same task without the jerk limit; the median
        over the tasks of the ratio of the two times. The toppra series of the new-task
        rows is timed minutes after the fast one, and its median moved by 5.6-10.4 ms
        between runs on this shared machine while the fast one did not follow."""
        if not self.toppra:
            return {}
        out = {}
        for method, base in self._methods():
            _say(f"against toppra, {method}, paired")
            self.solve("fast", fixed_grid(base), method)
            peers.solve_toppra(self.nojerk, self.N, "interpolation")
            out[method] = _named(time_pairs(
                lambda p, m=method: self.solve("fast", p, m),
                lambda p: peers.solve_toppra(p, self.N, "interpolation"),
                [fixed_grid(q) for q in self.tasks[method]], self.tasks["convex"]))
        return out

    def accuracy_paired(self, tta: dict) -> dict:
        """time_to_accuracy's two fastest points timed in pairs, as toppra_paired: each new
        task by the convex method at its point (as configured or on the fixed grid, from
        its N) and, right after, by toppra collocation at its N; the median over the tasks
        of the ratio of the two times. The two series of the accuracy section are timed
        minutes apart, and their ratio moved 0.77–1.55× between runs of the same code on
        this shared machine. Empty without both points."""
        cv, tc = tta.get("convex") or {}, tta.get("toppra_collocation") or {}
        if not self.toppra or cv.get("time") is None or tc.get("time") is None:
            return {}
        _say("time to accuracy, paired")
        configured = cv["variant"] == "convex"
        n_ours, n_toppra = cv["N"], tc["N"]

        def ours(q):
            return self.solve("fast", q if configured else fixed_grid(q), "convex", n_ours)

        ours(self.nojerk)
        peers.solve_toppra(self.nojerk, n_toppra, "collocation")
        pairs = time_pairs(ours, lambda p: peers.solve_toppra(p, n_toppra, "collocation"),
                           self.tasks["convex"], self.tasks["convex"])
        return {**_named(pairs), "N": n_ours, "variant": cv["variant"], "toppra_N": n_toppra}

    def fixed_grid_rows(self) -> list[dict]:
        """The new-task rows on the N-interval grid alone (solver.tol = null: no
        refinement), both NLP solvers: what the refinement costs on top, and the solvers
        compared on one and the same NLP."""
        rows = []
        for solver in ("fast", "ipopt"):
            for method in ("convex", "jerk"):
                if method == "jerk" and not self.has_jerk:
                    continue
                _say(f"new tasks, {method} on the fixed grid, {solver}")
                base = fixed_grid(self.nojerk if method == "convex" else self.problem)
                tasks = [fixed_grid(q) for q in self.tasks[method]]
                self.solve(solver, base, method)
                t, r = time_calls(lambda q: self.solve(solver, q, method), tasks)
                rows.append(_series(t, r, key=f"{method}_new_fixed_grid/{solver}",
                                    label=f"{method}, new task, fixed grid", method=method,
                                    nlp_solver=solver, N=self.N))
                if method == "convex" and solver == "fast":
                    t, r = time_calls(lambda q: self.solve(solver, q, method),
                                      [tasks[0]] * self.s.calls, fresh=False)
                    rows.append(_series(t, r, key="convex_repeat_fixed_grid/fast",
                                        label="convex, repeated task, fixed grid",
                                        method=method, nlp_solver=solver, N=self.N))
        return rows

    def _cold(self, make) -> tuple[Result, float]:
        reset()
        forget_tasks()
        t0 = time.perf_counter()
        r = make()
        return r, time.perf_counter() - t0

    def method_table(self, new_rows: list[dict]) -> list[dict]:
        """Each method at N on the config's task: T, error, violation, cold and warm time
        (warm: new tasks in a warm process; the headline series where there is one)."""
        N, nj, pj = self.N, self.nojerk, self.problem
        headline = {r["key"]: r for r in new_rows}
        specs = [("convex", nj, "no_jerk", "", "convex_new/fast",
                  lambda q: Planner(nj).solve(q, "convex", N)),
                 ("phase_plane", nj, "no_jerk", f"{100 * N} Heun steps", None,
                  lambda q: Planner(nj).solve(q, "phase_plane", N))]
        if self.has_jerk:
            specs += [("jerk", pj, "jerk", "", "jerk_new/fast",
                       lambda q: Planner(pj).solve(q, "jerk", N)),
                      ("phase_plane_jerk", pj, "jerk", "S-curves between switching points",
                       None, lambda q: Planner(pj).solve(q, "phase_plane", N))]
        if self.toppra:
            for scheme in ("interpolation", "collocation"):
                specs.append((f"toppra_{scheme}", nj, "no_jerk",
                              "seidel, constant-acceleration output",
                              "toppra_new" if scheme == "interpolation" else None,
                              lambda q, sc=scheme: peers.solve_toppra(q, N, sc)))
        specs.append(("s_curve", pj, "jerk" if self.has_jerk else "no_jerk",
                      "7-segment S-curve, (v, a) by bisection", None, peers.solve_s_curve))
        rows = []
        for name, base, ref_kind, note, key, make in specs:
            _say(f"method table, {name}")
            r, cold = self._cold(lambda: make(base))
            if key in headline:
                warm, calls = headline[key]["median"], headline[key]["calls"]
            else:  # the cold call has built what the warm ones reuse
                t, _ = time_calls(make, new_tasks(base, self.s.table_calls))
                warm, calls = _median(t), len(t)
            ref = self.ref_free if ref_kind == "no_jerk" else self.ref_jerk
            rows.append({"method": name, "N": r.N, "traversal_time": r.traversal_time,
                         "reference": ref_kind, "error": _error(r, ref),
                         "violation": r.worst_excess(), "cold_time": cold, "warm_time": warm,
                         "warm_calls": calls, "nlp_solver": r.nlp_solver, "note": note})
        return rows

    def _n_series(self, base: Problem, method: str, warmup: bool) -> list[dict]:
        """New-task solve time (fast solver) at each N of the scaling series, and the
        accuracy of the config's task there; warmup: solve Settings.warmup other tasks
        first (the refined grid sizes)."""
        ref = self.ref_free if method == "convex" else self.ref_jerk
        out = []
        for n in self.s.scaling_N:
            _say(f"N series, {method} N = {n}" + ("" if warmup else ", fixed grid"))
            if warmup:
                self.warm_up("fast", base, method, n)
            r0 = self.solve("fast", base, method, n)
            tasks = new_tasks(base, self.s.calls_at(n))
            t, r = time_calls(lambda q: self.solve("fast", q, method, n), tasks)
            out.append({"N": n, "time": _median(t), "calls": len(t), "max": max(t),
                        "fallbacks": sum(x.nlp_solver not in ("", "fast") for x in r),
                        "iterations": _median([x.iterations for x in r]),
                        "final_N": r0.N, "T": r0.traversal_time, "error": _error(r0, ref),
                        "violation": r0.worst_excess()})
        return out

    def scaling(self) -> dict:
        """Both methods on the fixed grid (solver.tol = null) against N: the cost of one
        transcription of N intervals and its least-squares exponent in N; and the convex
        method as configured (its refinement included) against its starting N."""
        out = {"N": list(self.s.scaling_N), "fixed_grid": {}, "configured": {},
               "exponent": {}, "tol": self.problem.solver.tol}
        for method in ("convex", "jerk"):
            if method == "jerk" and not self.has_jerk:
                continue
            base = fixed_grid(self.nojerk if method == "convex" else self.problem)
            pts = out["fixed_grid"][method] = self._n_series(base, method, warmup=False)
            if len(pts) >= 2:
                out["exponent"][method] = float(np.polyfit(
                    np.log([p["N"] for p in pts]), np.log([p["time"] for p in pts]), 1)[0])
        if self.problem.solver.tol is None:
            out["configured"]["convex"] = out["fixed_grid"]["convex"]
        else:
            out["configured"]["convex"] = self._n_series(self.nojerk, "convex", warmup=True)
        return out

    def toppra_accuracy(self) -> list[dict]:
        """toppra's accuracy and new-task time against N, both schemes."""
        rows = []
        if not self.toppra:
            return rows
        for scheme in ("interpolation", "collocation"):
            for n in self.s.toppra_N:
                _say(f"accuracy, toppra {scheme} N = {n}")
                r0 = peers.solve_toppra(self.nojerk, n, scheme)
                tasks = new_tasks(self.nojerk, self.s.calls_at(n))
                t, _ = time_calls(lambda q: peers.solve_toppra(q, n, scheme), tasks)
                rows.append({"method": f"toppra_{scheme}", "N": n, "time": _median(t),
                             "calls": len(t), "T": r0.traversal_time, "final_N": r0.N,
                             "error": _error(r0, self.ref_free),
                             "violation": r0.worst_excess(),
                             "peak_torque_ratio": r0.peak_torque_ratio})
        return rows

    def breakdowns(self) -> dict:
        out = {}
        for method in ("convex", "jerk"):
            if method == "jerk" and not self.has_jerk:
                continue
            out[method] = {}
            for solver in ("fast", "ipopt"):
                _say(f"breakdown, {method} {solver}")
                tasks = self.tasks[method][:self.s.breakdown_calls]
                out[method][solver] = breakdown(self.planners[solver], tasks, method, self.N)
        return out


def time_to_accuracy(accuracy: list[dict]) -> dict:
    """Per method, the fastest point of its N series within ACCURACY_GOAL of the optimum;
    the convex method's must also keep its limits within LIMIT_TOL, toppra collocation's
    need not (it breaks the torque limit between nodes: its violation is reported)."""
    out = {}
    for method, keep in (("convex", True), ("toppra_interpolation", True),
                         ("toppra_collocation", False)):
        # the convex method: as configured or on the fixed grid, whichever is faster
        pts = [p for p in accuracy if p["method"] == method
               or method == "convex" and p["method"] == "convex_fixed_grid"]
        if not pts:
            out[method] = {"time": None, "reason": "toppra not installed"
                           if method.startswith("toppra") else "not measured"}
            continue
        ok = [p for p in pts if abs(p["error"]) <= ACCURACY_GOAL
              and (not keep or p["violation"] <= LIMIT_TOL)]
        if not ok:
            out[method] = {"time": None, "reason": f"no N up to {max(p['N'] for p in pts)} "
                           f"within {ACCURACY_GOAL:g}" + (" keeping the limits" if keep
                                                         else "")}
            continue
        best = min(ok, key=lambda p: p["time"])
        out[method] = {"time": best["time"], "N": best["N"], "variant": best["method"],
                       "final_N": best["final_N"], "error": best["error"],
                       "violation": best["violation"], "keeps_limits": keep,
                       "reason": None}
    return out


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"platform": platform.platform(), "cpu": cpu, "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


class _Clock:
    """Wall time per section of the run: ``with clock(name): ...``."""

    def __init__(self):
        self.times: dict = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = time.perf_counter() - t0


def run(problem: Problem, out_dir: Path, quick: bool = False, N: int = BENCH_N) -> dict:
    """Run the benchmark, write bench.json, bench.md and bench_accuracy.png to out_dir and
    return the report."""
    settings = QUICK if quick else FULL
    t_start = time.perf_counter()
    host = machine()
    if settings.tol is not None:
        problem = problem.replace(solver={"tol": settings.tol})
    out_dir = Path(out_dir)
    has_jerk = problem.limits.jerk_max is not None
    with tempfile.TemporaryDirectory(prefix="diamond_bench_") as tmp:
        tmp = Path(tmp)
        config = tmp / "config.yaml"
        config.write_text(yaml.safe_dump(problem.to_dict(), sort_keys=False))
        children = Children(config, tmp, settings, has_jerk)
        bench = Bench(problem, settings, N)
        clock = _Clock()
        with clock("references"):
            bench.references()
        with clock("new_task"):
            new_rows = bench.new_task_rows()
        with clock("refinement_cost"):
            refinement = bench.refinement_cost()
        with clock("vs_toppra"):
            vs_toppra = bench.toppra_paired()
        with clock("methods"):
            methods = bench.method_table(new_rows)
        with clock("scaling"):
            scaling = bench.scaling()
        with clock("toppra_accuracy"):
            accuracy = [{"method": "convex", **p} for p in scaling["configured"]["convex"]]
            if problem.solver.tol is not None:
                accuracy += [{"method": "convex_fixed_grid", **p}
                             for p in scaling["fixed_grid"]["convex"]]
            accuracy += bench.toppra_accuracy()
            tta = time_to_accuracy(accuracy)
            tta_paired = bench.accuracy_paired(tta)
        with clock("breakdown"):
            breakdowns = bench.breakdowns()
        sweeps = {}
        for method, n_tasks in zip(("convex", "jerk"), settings.sweep_tasks):
            if method == "jerk" and not has_jerk:
                sweeps[method] = {"reason": "no limits.jerk_max in the config"}
                continue
            base = bench.nojerk if method == "convex" else problem
            # the target's sweep on the N-interval grid alone (as the other N = 200
            # targets); where the config refines, a shorter one as configured for its note
            runs = [(method, base.replace(solver={"tol": None}), settings.sweep_budget)]
            if problem.solver.tol is not None:
                runs.append((f"{method}_configured", base, settings.sweep_budget / 2))
            for key, b, budget in runs:
                _say(f"sweep, {key}")
                with clock(f"sweep_{key}"):
                    sweeps[key] = {**sweep_throughput(b, method, n_tasks, N, budget=budget),
                                   "tol": b.solver.tol}
        _say("subprocess rows")
        with clock("subprocesses"):
            sub = cold_start_rows(children.collect(), settings, has_jerk)
    sc_row = next(r for r in methods if r["method"] == "s_curve")
    conv_row = next(r for r in methods if r["method"] == "convex")
    saving = {"vs_s_curve_convex": 1 - conv_row["traversal_time"] / sc_row["traversal_time"]}
    if bench.ref_jerk is not None:
        saving["vs_s_curve_jerk"] = 1 - bench.ref_jerk / sc_row["traversal_time"]
    report = {
        "machine": host, "config": problem.source, "N": N, "quick": quick,
        "solver": {"tol": problem.solver.tol, "nlp_solver": problem.solver.nlp_solver},
        "toppra": None if bench.toppra else "toppra not installed (the dev extra has it)",
        "reference": bench.ref_info, "new_task": new_rows, "methods": methods,
        "refinement_cost": refinement, "vs_toppra": vs_toppra, "saving": saving,
        "accuracy": accuracy,
        "time_to_accuracy": tta, "time_to_accuracy_paired": tta_paired, "scaling": scaling,
        "breakdown": breakdowns, "sweeps": sweeps, **sub, "section_times": clock.times,
    }
    report["targets"] = targets(report)
    report["bench_time"] = time.perf_counter() - t_start
    if hasattr(os, "getloadavg"):
        host["load_average_end"] = list(os.getloadavg())
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench.json").write_text(json.dumps(report, indent=2))
    (out_dir / "bench.md").write_text(markdown(report))
    plot_accuracy(report, out_dir / "bench_accuracy.png")
    return report


# --- output ------------------------------------------------------------------------------


def _f(x, spec: str, scale: float = 1.0) -> str:
    return "—" if x is None else format(scale * x, spec)


def _ms(x) -> str:
    return _f(x, ".2f", 1e3)


def _violation(x: float) -> str:
    """A violation cell in %, bold above LIMIT_TOL."""
    v = _f(x, ".3f", 100) + " %"
    return f"**{v}**" if x > LIMIT_TOL else v


def _result(t: dict) -> str:
    """'met' / 'missed' with value/limit, or why there is none."""
    if t["met"] is None:
        return f"n/a ({t['reason']})"
    word = "met" if t["met"] else "**missed**"
    return f"{word} ({t['ratio']:.2f}× the limit)" if t["ratio"] is not None else word


def _quantity(x, unit: str) -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x is None:
        return "—"
    if unit == "s":
        return f"{1e3 * x:.2f} ms"
    return f"{x:.3g} {unit}".strip()


def markdown(rep: dict) -> str:
    m = rep["machine"]
    ref = rep["reference"]
    load = m.get("load_average")
    lines = [f"# Benchmark{' (quick: indicative figures only)' if rep['quick'] else ''}", "",
             f"Machine: {m['platform']}, {m['cpu']}, {m['cpus']} CPUs, Python {m['python']}"
             + (f"; load average {load[0]:.2f} at the start, "
                f"{m['load_average_end'][0]:.2f} at the end" if load else ""),
             "", f"Config: {rep['config']}, N = {rep['N']} (the starting grid; solver.tol = "
             f"{rep['solver']['tol']}); reference T without jerk limit "
             f"{ref['no_jerk']['T']:.6f} s (phase plane, N = {ref['no_jerk']['N']})"
             + (f", with it {ref['jerk']['T']:.6f} s (jerk method, fixed grid of N = "
                f"{ref['jerk']['N']})"
                if ref["jerk"] else ""), "",
             "## Targets", "", "| target | measured | limit | result | note |",
             "|---|---|---|---|---|"]
    for t in rep["targets"]:
        kind = "" if t["kind"] == "target" else f"({t['kind']}) "
        limit = ("" if t["rule"] == "==" else t["rule"].replace("<=", "≤").replace(">=", "≥")
                 + " ") + _quantity(t["limit"], t["unit"])
        lines.append(f"| {kind}{t['target']} | {_quantity(t['value'], t['unit'])} | {limit} | "
                     f"{_result(t)} | {t['note']} |")
    lines += ["", "## New tasks in a warm process", "",
              f"Medians of new tasks (place x within ±{100 * PLACE_SPAN:g} cm, per-task caches "
              "emptied before each call) and of a repeated task; ΔT: largest relative "
              "difference of T between the fast solver and Ipopt on the same tasks.", "",
              "| row | NLP solver | calls | median [ms] | min | max | iterations | final N "
              "| ΔT fast/ipopt | Ipopt / fast |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["new_task"]:
        solver = r["nlp_solver"] or "—"
        if r.get("solved_by") and r["solved_by"] != [r["nlp_solver"]]:
            solver += f" (solved by {', '.join(r['solved_by'])})"
        lines.append(f"| {r['label']} | {solver} | {r['calls']} | {_ms(r['median'])} | "
                     f"{_ms(r['min'])} | {_ms(r['max'])} | {_f(r['iterations'], '.0f')} | "
                     f"{_f(r['final_N'], '.0f')} | {_f(r.get('T_rel_diff_vs_ipopt'), '.1e')} | "
                     f"{_f(r.get('speedup_vs_ipopt'), '.1f')} |")
    lines += ["", "## Methods", "",
              f"The config's task at N = {rep['N']}; error against the reference of its kind; "
              "violation: largest excess of the verified trajectory over the limits the "
              f"method enforces (**bold**: above {100 * LIMIT_TOL:g} %); cold: first call "
              "after plan.reset(); warm: median of new tasks.", "",
              "| method | N | T [s] | error | violation | cold [ms] | warm [ms] | note |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rep["methods"]:
        v = _violation(r["violation"])
        ref_note = " vs jerk optimum" if r["reference"] == "jerk" else ""
        lines.append(f"| {r['method']} | {r['N']} | {r['traversal_time']:.6f} | "
                     f"{_f(r['error'], '+.4f', 100)} %{ref_note} | {v} | {_ms(r['cold_time'])} | "
                     f"{_ms(r['warm_time'])} | {r['note']} |")
    lines += ["", "Savings against the S-curve: " + ", ".join(
        f"{k.replace('vs_s_curve_', '')} optimum {100 * v:.1f} %"
        for k, v in rep["saving"].items()), ""]
    lines += ["## Accuracy against solve time", "",
              "Error of T on the config's task against the reference without jerk limit; "
              "time: median of new tasks at that N; convex: as configured, convex_fixed_grid: "
              "solver.tol = null.", "",
              "| method | N | final N | T [s] | error | violation | time [ms] |",
              "|---|---|---|---|---|---|---|"]
    for p in rep["accuracy"]:
        v = _violation(p["violation"])
        lines.append(f"| {p['method']} | {p['N']} | {p['final_N']} | {p['T']:.6f} | "
                     f"{_f(p['error'], '+.5f', 100)} % | {v} | {_ms(p['time'])} |")
    lines += ["", f"Time to {ACCURACY_GOAL:g}:"]
    for method, t in rep["time_to_accuracy"].items():
        if t["time"] is None:
            lines.append(f"- {method}: — ({t['reason']})")
        else:
            mark = " (**breaks its limits by more than 0.5 %**)" \
                if t["violation"] > LIMIT_TOL else ""
            variant = f", {t['variant']}, final N = {t['final_N']}" \
                if method == "convex" else ""
            lines.append(f"- {method}: {_ms(t['time'])} ms at N = {t['N']}{variant} (error "
                         f"{100 * t['error']:+.5f} %, violation {100 * t['violation']:.3f} %)"
                         + mark)
    paired = rep.get("time_to_accuracy_paired") or {}
    if paired:
        lines.append(f"- paired ({paired['pairs']} new tasks, each by the convex method "
                     f"({paired['variant']}, N = {paired['N']}) and right after by toppra "
                     f"collocation at N = {paired['toppra_N']}): median ratio "
                     f"{paired['median']:.2f}× ({paired['min']:.2f}–{paired['max']:.2f}×; "
                     f"{_ms(paired['fast_median'])} against {_ms(paired['toppra_median'])} ms)")
    sc = rep["scaling"]
    lines += ["", "## Scaling (fast solver, new tasks)", "",
              "Both methods on the fixed grid (solver.tol = null), and the convex method as "
              f"configured (solver.tol = {sc['tol']}) from each starting N; median and "
              "slowest call; fallbacks: calls the fast solver handed to Ipopt.", "",
              "| N | calls | convex [ms] | slowest | fallbacks | jerk [ms] | slowest | "
              "iterations | fallbacks | convex as configured [ms] | final N |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    fixed, conf = sc["fixed_grid"], sc["configured"]
    by_N = {m: {p["N"]: p for p in pts} for m, pts in fixed.items()}
    conf_by_N = {p["N"]: p for p in conf.get("convex", [])}
    for n in sc["N"]:
        c, j, k = by_N["convex"][n], by_N.get("jerk", {}).get(n, {}), conf_by_N.get(n, {})
        lines.append(f"| {n} | {c['calls']} | {_ms(c['time'])} | {_ms(c['max'])} | "
                     f"{c['fallbacks']} | {_ms(j.get('time'))} | {_ms(j.get('max'))} | "
                     f"{_f(j.get('iterations'), '.0f')} | {j.get('fallbacks', '—')} | "
                     f"{_ms(k.get('time'))} | {k.get('final_N', '—')} |")
    lines += ["", "Least-squares exponent of time in N on the fixed grid: " + ", ".join(
        f"{k} {v:.2f}" for k, v in sc["exponent"].items()) + "; peak memory (VmHWM) of a "
        f"fresh process solving jerk at N = {rep['memory']['N']}: "
        f"{_f(rep['memory']['vmhwm_mb'], '.0f')} MB", ""]
    lines += ["## Where a new task's time goes [ms]", "",
              "Exclusive times: the model along the path (path, workspace check, every "
              "evaluation of the model, those of the checks included), the NLP's data, the "
              "NLP solves per option set, the convex back-off check, the rest (grids, guess, "
              "profile, Result). Each column is the median of its own figure over the tasks, so "
              "the columns need not add up to the total.", "",
              "| method | NLP solver | total | model | NLP data | NLP solves (solves, iterations, "
              "ms per iteration) | back-off check | rest |", "|---|---|---|---|---|---|---|---|"]
    for method, by_solver in rep["breakdown"].items():
        for solver, b in by_solver.items():
            solves = "; ".join(
                f"{k} {_ms(v['time'])} ({_f(v['solves'], '.0f')}×, "
                f"{_f(v['iterations'], '.0f')} it, "
                f"{_f(v['per_iteration'], '.3f', 1e3)})"
                + ("" if v["solvers"] == [solver] else f" [{', '.join(v['solvers'])}]")
                for k, v in b["nlp_solve"].items())
            lines.append(f"| {method} | {solver} | {_ms(b['total'])} | {_ms(b['model'])} | "
                         f"{_ms(b['nlp_data'])} | {solves} | {_ms(b['backoff_check'])} | "
                         f"{_ms(b['rest'])} |")
    lines += ["", "## Sweeps (local process executor)", "",
              "Tasks: finished of planned (a sweep stops after its time budget); start-up: "
              "until the first task of each worker had finished.",
              "", "| method | solver.tol | workers | tasks | solved | wall [s] | start-up [s] | "
              "tasks/s (all) | tasks/s (steady) |", "|---|---|---|---|---|---|---|---|---|"]
    for key, s in rep["sweeps"].items():
        method = key.split("_")[0]
        if "tasks" not in s:
            lines.append(f"| {method} | — | — | — | — | — | — | — | — ({s['reason']}) |")
            continue
        tol = "null (grid alone)" if s["tol"] is None else f"{s['tol']:g}"
        lines.append(f"| {method} | {tol} | {s['workers']} | {s['tasks']} of {s['planned']} "
                     f"({s['budget']:g} s budget) | {s['solved']} | "
                     f"{s['wall_time']:.2f} | {s['startup']:.2f} | {s['total_rate']:.1f} | "
                     f"{_f(s['steady_rate'], '.1f')} |")
    cold, first = rep["cold_start"], rep["first_run"]
    lines += ["", "## Cold start", "",
              f"- `{cold['command']}`: " + (", ".join(f"{w:.2f}" for w in cold["walls"])
                                            + f" s, median {_f(cold['median'], '.2f')} s"
                                            if cold["walls"] else f"failed: {cold['error']}"),
              f"- first run after install, `{first['command']}`: "
              + (f"{first['wall']:.2f} s, 'compiling' line "
                 f"{'printed' if first['printed_compiling'] else 'not printed'}"
                 if first["wall"] is not None else f"failed: {first['error']}"),
              "", f"Benchmark wall time: {rep['bench_time']:.1f} s"]
    return "\n".join(lines) + "\n"


def plot_accuracy(rep: dict, path: Path) -> None:
    """|error of T| against solve time per method and N; hollow markers: the trajectory
    breaks a limit by more than LIMIT_TOL. Labels (N) are placed where they overlap no
    other label and no marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    floor = 1e-9
    series = {}
    for p in rep["accuracy"]:
        series.setdefault(p["method"], []).append(p)
    pp = next((r for r in rep["methods"] if r["method"] == "phase_plane"), None)
    if pp is not None and pp["warm_time"] is not None:
        series["phase_plane"] = [{"N": pp["N"], "time": pp["warm_time"], "error": pp["error"],
                                  "violation": pp["violation"]}]
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    markers = {"convex": "o", "convex_fixed_grid": "P", "toppra_interpolation": "s",
               "toppra_collocation": "^", "phase_plane": "D"}
    labels = []
    for k, (method, pts) in enumerate(series.items()):
        pts = sorted(pts, key=lambda p: p["N"])
        color, marker = f"C{k}", markers.get(method, "o")
        x = [p["time"] for p in pts]
        y = [max(abs(p["error"]), floor) for p in pts]
        ax.plot(x, y, "-", color=color, lw=1.0, alpha=0.6)
        for xi, yi, p in zip(x, y, pts):
            broken = p["violation"] > LIMIT_TOL
            ax.plot([xi], [yi], marker=marker, ms=7, ls="none", color=color,
                    mfc="none" if broken else color, mew=1.5)
            labels.append((xi, yi, str(p["N"])))
        ax.plot([], [], marker=marker, ls="-", color=color, label=method)
    ax.axhline(ACCURACY_GOAL, color="k", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("solve time of a new task [s]")
    ax.set_ylabel("|relative error of T|")
    ax.set_title("Accuracy against solve time (labels: N)")
    ax.grid(alpha=0.3, which="both")
    handles, names = ax.get_legend_handles_labels()
    handles += [Line2D([], [], marker="o", ls="none", color="0.3", mfc="none", mew=1.5),
                Line2D([], [], color="k", ls=":", lw=0.8)]
    names += [f"breaks a limit by > {100 * LIMIT_TOL:g} %", f"goal {ACCURACY_GOAL:g}"]
    ax.legend(handles, names, fontsize=8, loc="lower left", framealpha=0.9)
    ax.margins(0.12)
    _place_labels(fig, ax, labels)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


def _place_labels(fig, ax, labels) -> None:
    """Annotate each (x, y, text) at the first of a few offsets where the text overlaps no
    marker, no label placed before and not the legend (the first offset if none is free)."""
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    r = 6.0  # px around each marker
    taken = []
    for x, y, _ in labels:
        px, py = ax.transData.transform((x, y))
        taken.append(Bbox([[px - r, py - r], [px + r, py + r]]))
    legend = ax.get_legend()
    if legend is not None:
        taken.append(legend.get_window_extent(renderer))
    offsets = [(6, 5), (6, -12), (-6, 5), (-6, -12), (6, 14), (-6, 14), (6, -21), (-6, -21),
               (14, -3), (-14, -3)]
    for x, y, text in labels:
        placed = None
        for dx, dy in offsets:
            ann = ax.annotate(text, (x, y), xytext=(dx, dy), textcoords="offset points",
                              fontsize=7, ha="left" if dx > 0 else "right")
            box = ann.get_window_extent(renderer)
            if not any(box.overlaps(o) for o in taken):
                placed = box
                break
            ann.remove()
        if placed is None:
            ann = ax.annotate(text, (x, y), xytext=offsets[0], textcoords="offset points",
                              fontsize=7)
            placed = ann.get_window_extent(renderer)
        taken.append(placed)

