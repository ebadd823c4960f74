"""Benchmark: the planners against the phase-plane baseline, toppra and an industrial
S-curve — traversal time, accuracy, limit violation at 1 kHz, solve time, memory (issue 5).

    python -m diamond_ocp bench CONFIG [--out DIR]

Timings are wall-clock on this machine: cold = first call with every cache emptied (model
along the path, symbolic NLP and Ipopt solver built again, as in a fresh process but with
the libraries loaded), warm = median of repeated calls with them reused.
"""

from __future__ import annotations

import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .config import Problem
from .result import Result

FULL_SWEEP = (25, 50, 100, 200, 400, 800, 1600, 3200)
QUICK_SWEEP = (25, 50, 100)
TOPPRA_SWEEP = (200, 800, 3200, 12800)
ACCURACY_GOAL = 1e-4   # relative T error the "time to accuracy" comparison asks for
LIMIT_GOAL = 5e-3      # and the largest limit excess at 1 kHz it allows


def violation(r: Result) -> float:
    """Largest relative excess over the limits the method is meant to keep, at 1 kHz."""
    s = r.summary()
    ratios = [s["peak_torque_ratio"], s["peak_velocity_ratio"]]
    if r.enforces_jerk or r.method == "s_curve":
        ratios.append(s["peak_jerk_ratio"])
    return max(0.0, max(x for x in ratios if x is not None) - 1.0)


def _timed(fn, repeats: int):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def _cold_and_warm(make, repeats):
    from . import solvers

    solvers.clear_caches()  # cold: model, symbolic NLP and solver all built again
    t0 = time.perf_counter()
    r = make()
    cold = time.perf_counter() - t0
    r, warm = _timed(make, repeats)
    return r, cold, warm


def _peak_rss_of_solve(config: str, method: str, N: int) -> float:
    """Peak resident memory [MB] of a fresh process that loads the config and solves."""
    # VmHWM of the child's own address space (ru_maxrss would include the parent's RSS,
    # which Linux carries over the fork)
    code = ("from diamond_ocp import load_config, solve\n"
            f"solve(load_config({config!r}), method={method!r}, N={N})\n"
            "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.split()[-2]) / 1024.0


_TIMERS = {"ipopt": "OverallAlgorithm", "linear_systems": "PDSystemSolverTotal",
           "function_evaluations": "Function Evaluations"}


def profile(make, kind: str) -> dict:
    """Where one solve's time goes [s]: the whole call, building the Ipopt solver (CasADi's
    derivatives), Ipopt's own time and, inside it, the primal-dual linear systems (MUMPS)
    and the function evaluations (from Ipopt's timing statistics), and the rest (model
    along the path, grids, checks, reconstruction). ``make`` must solve with an empty
    solver cache; kind: the solver whose statistics are read ("convex" or "jerk")."""
    import re
    import tempfile

    from . import solvers

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "ipopt.txt"
        with solvers.ipopt_timing(log):
            t0 = time.perf_counter()
            r = make()
            first = time.perf_counter() - t0
            text = log.read_text()  # before the next build, which truncates the file
            key = next(k for k in solvers._solver_cache if k[0] == kind)
            t0 = time.perf_counter()
            nlp, _ = solvers._solver_cache[key]
            solvers._ipopt(kind, nlp.nlp, key[2], nlp.derivatives)
            build = time.perf_counter() - t0
    out = {"total": first, "build": build, "iterations": r.iterations}
    for name, label in _TIMERS.items():
        m = re.search(re.escape(label) + r"\.*:\s*[\d.]+ \(sys:\s*[\d.]+ wall:\s*([\d.]+)\)",
                      text)
        out[name] = float(m.group(1)) if m else None
    if out["ipopt"] is not None:
        out["ipopt_per_iteration"] = out["ipopt"] / max(r.iterations, 1)
        out["rest"] = first - build - out["ipopt"]
    return out


def run(problem: Problem, out_dir: Path, quick: bool = False, repeats: int = 5) -> dict:
    from .peers import solve_s_curve, solve_toppra, toppra_available
    from .phase_plane import solve_phase_plane
    from .solvers import solve_convex, solve_jerk

    t_start = time.perf_counter()
    N = problem.solver.N
    nojerk = problem.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    ref_free = solve_phase_plane(nojerk, 400 if quick else 2000, dyn=None).traversal_time
    has_jerk = problem.limits.jerk_max is not None
    ref_jerk = solve_jerk(problem, 400 if quick else 800).traversal_time if has_jerk else None

    rows = []

    def add(name, make, ref, note=""):
        r, cold, warm = _cold_and_warm(make, repeats)
        rows.append({"method": name, "N": r.N, "traversal_time": r.traversal_time,
                     "error": r.traversal_time / ref - 1 if ref else None,
                     "violation": violation(r), "cold_time": cold, "warm_time": warm,
                     "note": note})
        return r

    add("convex", lambda: solve_convex(nojerk, N), ref_free)
    add("phase_plane", lambda: solve_phase_plane(nojerk, N), ref_free, f"{100 * N} Heun steps")
    if has_jerk:
        add("jerk", lambda: solve_jerk(problem, N), ref_jerk)
        from .phase_plane_jerk import solve_phase_plane_jerk

        add("phase_plane_jerk", lambda: solve_phase_plane_jerk(problem, N), ref_jerk,
            "S-curves between switching points")
    if toppra_available():
        for scheme in ("interpolation", "collocation"):
            add(f"toppra_{scheme}", lambda s=scheme: solve_toppra(nojerk, N, s), ref_free,
                "seidel, constant-acceleration output")
    sc = add("s_curve", lambda: solve_s_curve(problem), ref_jerk or ref_free,
             "7-segment S-curve, (v, a) by bisection")
    saving = {"vs_s_curve_convex": 1 - rows[0]["traversal_time"] / sc.traversal_time}
    if has_jerk:
        saving["vs_s_curve_jerk"] = 1 - ref_jerk / sc.traversal_time

    # accuracy and solve time against N
    sweep = []
    for n in (QUICK_SWEEP if quick else FULL_SWEEP):
        r, warm = _timed(lambda n=n: solve_convex(nojerk, n), 1 if quick else 3)
        sweep.append({"method": "convex", "N": n, "error": r.traversal_time / ref_free - 1,
                      "violation": violation(r), "solve_time": warm})
    if toppra_available():
        for scheme in ("interpolation", "collocation"):
            for n in ((200,) if quick else TOPPRA_SWEEP):
                r, warm = _timed(lambda n=n, s=scheme: solve_toppra(nojerk, n, s),
                                 1 if quick else 3)
                sweep.append({"method": f"toppra_{scheme}", "N": n,
                              "error": r.traversal_time / ref_free - 1,
                              "violation": violation(r), "solve_time": warm})
    conv = [x for x in sweep if x["method"] == "convex" and 100 <= x["N"] <= 1600]
    exponent = (float(np.polyfit(np.log([x["N"] for x in conv]),
                                 np.log([x["solve_time"] for x in conv]), 1)[0])
                if len(conv) >= 2 else None)

    def time_to_accuracy(method, need_limits):
        ok = [x for x in sweep if x["method"] == method and abs(x["error"]) <= ACCURACY_GOAL
              and (not need_limits or x["violation"] <= LIMIT_GOAL)]
        return min((x["solve_time"] for x in ok), default=None)

    tta = {m: time_to_accuracy(m, m != "toppra_collocation")
           for m in ("convex", "toppra_interpolation", "toppra_collocation")}
    memory = _peak_rss_of_solve(problem.source, "convex", N) if problem.source else None

    profiles = {"convex": profile(lambda: solve_convex(nojerk, N), "convex")}
    if has_jerk:
        profiles["jerk"] = profile(lambda: solve_jerk(problem, N), "jerk")
    throughput = {w: sweep_throughput(problem, 6 if quick else 40, w) for w in (1, 2)}
    speedup = throughput[2]["steady_rate"] / throughput[1]["steady_rate"]

    jerk_warm = next((r["warm_time"] for r in rows if r["method"] == "jerk"), None)
    jerk_cold = next((r["cold_time"] for r in rows if r["method"] == "jerk"), None)
    targets = [
        _target("convex warm solve at N = %d" % N, rows[0]["warm_time"], 0.010, "s"),
        _target("jerk warm solve at N = %d" % N, jerk_warm, 0.100, "s"),
        _target("jerk cold solve at N = %d" % N, jerk_cold, 0.5, "s"),
        _target("convex solve-time exponent, N = 100…1600", exponent, 1.2, ""),
        _target("peak memory of a battery convex solve", memory, 300.0, "MB"),
        _target("convex time to 1e-4 vs half toppra interpolation's",
                tta["convex"], None if tta["toppra_interpolation"] is None
                else 0.5 * tta["toppra_interpolation"], "s"),
        _target("convex time to 1e-4 vs toppra collocation's", tta["convex"],
                tta["toppra_collocation"], "s"),
        _target("sweep throughput, convex N = 200, 2 workers", throughput[2]["steady_rate"],
                50.0, "tasks/s", higher_is_better=True),
        _target("sweep speed-up from 1 to 2 workers", speedup, 1.7, "×",
                higher_is_better=True),
    ]
    report = {
        "machine": {"platform": platform.platform(), "processor": platform.machine(),
                    "cpus": _cpus(), "python": platform.python_version()},
        "config": problem.source, "N": N, "reference_time_no_jerk": ref_free,
        "reference_time_jerk": ref_jerk, "methods": rows, "sweep": sweep,
        "solve_time_exponent": exponent, "time_to_accuracy": tta, "saving": saving,
        "peak_memory_mb": memory, "profile": profiles, "sweep_throughput": {str(w): t for w, t in
                                                      throughput.items()},
        "targets": targets,
        "bench_time": time.perf_counter() - t_start,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench.json").write_text(json.dumps(report, indent=2))
    (out_dir / "bench.md").write_text(markdown(report))
    _plot(report, out_dir / "bench_accuracy.png")
    return report


def _cpus():
    import os

    return os.cpu_count()


def sweep_throughput(problem: Problem, n_tasks: int, workers: int) -> dict:
    """Tasks per second of a sweep of convex battery-size tasks at N = 200 (place x varied
    over ±5 cm) through the sweep's local process executor with ``workers`` processes.

    steady_rate leaves out the start-up (spawning the workers, importing, building each
    worker's solver): it counts the tasks finished after each worker's first one, over the
    time since the first ``workers`` had finished; total_rate includes everything."""
    from .executors import run_processes
    from .sweep import Sweep

    x0 = problem.path.place[0]
    values = tuple(float(f"{x0 + 0.05 * (2 * i / (n_tasks - 1) - 1):.12g}")
                   for i in range(n_tasks))
    sweep = Sweep(keys=("path.place[0]",), values=(values,), method="convex", N=200)
    base = problem.replace(limits={"jerk_max": None}, solver={"method": "convex"}).to_dict()
    t0 = time.perf_counter()
    stamps, ok = [], 0
    for row in run_processes(base, list(sweep.tasks()), "convex", 200, workers):
        stamps.append(time.perf_counter() - t0)
        ok += row["status"] in ("optimal", "acceptable")
    total = stamps[-1]
    steady = ((len(stamps) - workers) / (stamps[-1] - stamps[workers - 1])
              if len(stamps) > workers and stamps[-1] > stamps[workers - 1] else None)
    return {"workers": workers, "tasks": n_tasks, "solved": ok, "wall_time": total,
            "total_rate": n_tasks / total, "steady_rate": steady}


def _target(name, value, limit, unit, higher_is_better=False):
    if value is None or limit is None:
        return {"target": name, "value": value, "limit": limit, "met": None, "unit": unit}
    met = value >= limit if higher_is_better else value <= limit
    return {"target": name, "value": value, "limit": limit, "met": bool(met),
            "unit": unit, "by": limit / value if higher_is_better else value / limit,
            "higher_is_better": higher_is_better}


def _fmt(x, spec):
    return "—" if x is None else format(x, spec)


def markdown(rep: dict) -> str:
    lines = [f"Machine: {rep['machine']['platform']}, {rep['machine']['cpus']} CPUs, "
             f"Python {rep['machine']['python']}", "",
             f"Reference T without jerk limit: {rep['reference_time_no_jerk']:.6f} s"
             + (f"; with jerk limit: {rep['reference_time_jerk']:.6f} s"
                if rep["reference_time_jerk"] else ""), "",
             "| method | N | T [s] | error | violation @1 kHz | cold [s] | warm [s] | note |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rep["methods"]:
        lines.append(
            f"| {r['method']} | {_fmt(r['N'], 'd')} | {_fmt(r['traversal_time'], '.6f')} | "
            f"{_fmt(None if r['error'] is None else 100 * r['error'], '+.4f')} % | "
            f"{_fmt(None if r['violation'] is None else 100 * r['violation'], '.3f')} % | "
            f"{_fmt(r['cold_time'], '.4f')} | {_fmt(r['warm_time'], '.4f')} | {r['note']} |")
    lines += ["", "Savings against the S-curve: " + ", ".join(
        f"{k} {100 * v:.1f} %" for k, v in rep["saving"].items()), "",
        "| sweep | N | error | violation | solve [s] |", "|---|---|---|---|---|"]
    for x in rep["sweep"]:
        lines.append(f"| {x['method']} | {x['N']} | {100 * x['error']:+.5f} % | "
                     f"{100 * x['violation']:.3f} % | {x['solve_time']:.4f} |")
    if rep.get("profile"):
        lines += ["", "Where a cold solve's time goes [s] (Ipopt's timing statistics; the jerk "
                  "solve's Ipopt figures are its jerk NLP's, its convex start is in 'rest'):",
                  "", "| solve | total | build Ipopt solver | Ipopt | of it: linear systems | "
                  "of it: function evaluations | iterations | Ipopt per iteration | rest |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for kind, pr in rep["profile"].items():
            lines.append(
                f"| {kind} | {pr['total']:.4f} | {pr['build']:.4f} | {_fmt(pr['ipopt'], '.4f')} "
                f"| {_fmt(pr['linear_systems'], '.4f')} | "
                f"{_fmt(pr['function_evaluations'], '.4f')} | {pr['iterations']} | "
                f"{_fmt(pr.get('ipopt_per_iteration'), '.5f')} | {_fmt(pr.get('rest'), '.4f')} |")
    lines += ["", "| sweep throughput | tasks | wall [s] | tasks/s (all) | tasks/s (steady) |",
              "|---|---|---|---|---|"]
    for w, t in rep.get("sweep_throughput", {}).items():
        lines.append(f"| {w} worker{'s' if w != '1' else ''} | {t['tasks']} | "
                     f"{t['wall_time']:.2f} | {t['total_rate']:.1f} | "
                     f"{_fmt(t['steady_rate'], '.1f')} |")
    lines += ["", f"Convex solve-time exponent (N = 100…1600): "
              f"{_fmt(rep['solve_time_exponent'], '.2f')}", "",
              "| target | measured | limit | met |", "|---|---|---|---|"]
    # "no (k×)": the measured value is k times the limit (k times short of it where more
    # is better)
    for t in rep["targets"]:
        met = {True: "yes", False: f"no ({_fmt(t.get('by'), '.1f')}×)", None: "n/a"}[t["met"]]
        bound = "≥ " if t.get("higher_is_better") else "≤ "
        lines.append(f"| {t['target']} | {_fmt(t['value'], '.4g')} {t['unit']} | "
                     f"{bound}{_fmt(t['limit'], '.4g')} {t['unit']} | {met} |")
    lines += ["", f"Benchmark wall time: {rep['bench_time']:.1f} s"]
    return "\n".join(lines) + "\n"


def _plot(rep, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for k, m in enumerate(sorted({x["method"] for x in rep["sweep"]})):
        pts = [x for x in rep["sweep"] if x["method"] == m]
        ax.loglog([x["solve_time"] for x in pts], [abs(x["error"]) + 1e-12 for x in pts],
                  "o-", color=f"C{k}", label=m)
        for x in pts:
            ax.annotate(str(x["N"]), (x["solve_time"], abs(x["error"]) + 1e-12), fontsize=7)
    ax.axhline(ACCURACY_GOAL, color="k", ls=":", lw=0.8)
    ax.set_xlabel("solve time [s]")
    ax.set_ylabel("relative error of T [-]")
    ax.set_title("Accuracy against solve time (labels: N)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
