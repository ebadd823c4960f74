"""The command line (docs/reference.md, "Command line").

    python -m diamond_ocp solve CONFIG [--method convex|jerk|phase_plane] [--N INT] [--out DIR]
                                [--rate HZ] [--hold-last] [--cycle] [--no-plots]
    python -m diamond_ocp validate CONFIG
    python -m diamond_ocp compare CONFIG [--N INT] [--out DIR]
    python -m diamond_ocp bench CONFIG [--out DIR] [--quick]
    python -m diamond_ocp sweep CONFIG SWEEP.yaml [--out DIR] [--workers N] [--scheduler ADDR]
    python -m diamond_ocp simulate CONFIG [--method M | --from OUT_DIR] [--rate HZ]
                                   [--kp KP --kd KD | --bandwidth HZ] [--payload-error F]
                                   [--out DIR]

Exit status: 0 success; 1 infeasible task or solver failure; 2 bad input (config or
arguments); 130 when interrupted (Ctrl-C); sweep: 0 when it ran to the end (failed tasks are
rows with their status), 130 when interrupted (rerun to resume). Expected failures print one
line on stderr, never a traceback; a failed solve or compare leaves none of its files in the
output directory. A solve running longer than PROGRESS_DELAY prints its elapsed time on
stderr (never on stdout).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from .config import METHODS, check_N
from .errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError

_PREFIX = {ConfigError: "config error", PathError: "path error", InfeasibleError: "infeasible",
           SolverError: "solver failed"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # exit 2 with one line (argparse prints its usage first)
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _grid_intervals(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--N = {text!r}: must be a whole number") from None
    try:
        return check_N(value, "--N")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"--rate = {text!r}: must be a positive number [Hz]")
    return value


PROGRESS_DELAY = 2.0   # s: a solve shorter than this prints nothing
PROGRESS_EVERY = 5.0   # s between progress lines when stderr is not a terminal
PROGRESS_TTY_EVERY = 0.5  # s between updates of the progress line on a terminal


class _Progress:
    """The elapsed time of a long solve on stderr, from a timer thread: nothing before
    PROGRESS_DELAY; then a line every PROGRESS_EVERY, or on a terminal one line updated in
    place and erased at the end, with the NLP solve under way, its iteration and objective
    (the Solvers' observer: ``observe`` for every solve, ``watch`` for the fast solver's C
    loops, read when the line is written). ``label`` may change while it runs."""

    _NLP = {"convex": "convex NLP", "convex_start": "convex start", "jerk": "jerk NLP",
            "jerk_fallback": "jerk NLP"}

    def __init__(self, label: str, stream=None):
        self.label = label
        self.state = None   # (solver, option set, intervals, iteration, objective)
        self.stream = stream if stream is not None else sys.stderr
        self._stop = threading.Event()
        self._shown = 0
        try:
            self._tty = self.stream.isatty()
        except (AttributeError, ValueError):
            self._tty = False
        self.t0 = time.perf_counter()
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)

    def _run(self) -> None:
        if self._stop.wait(PROGRESS_DELAY):
            return
        while True:
            text = f"{self.label}: {time.perf_counter() - self.t0:.0f} s elapsed{self._doing()}"
            try:
                if self._tty:
                    self.stream.write("\r" + text.ljust(self._shown))
                    self._shown = max(self._shown, len(text))
                else:
                    self.stream.write(text + "\n")
                self.stream.flush()
            except (OSError, ValueError):  # stderr closed: stay quiet
                return
            if self._stop.wait(PROGRESS_TTY_EVERY if self._tty else PROGRESS_EVERY):
                return

    def observe(self, solver, option_set, n, iteration, objective) -> None:
        self.state = (solver, option_set, n, iteration, objective, None)

    __call__ = observe   # the Solvers' observer is this object (it has watch)

    def watch(self, solver, option_set, n, reader) -> None:
        """The fast solver's C loop under way: its iteration and objective from reader()
        when the line is written (Solvers' observer protocol)."""
        self.state = (solver, option_set, n, -1, None, reader)

    def _doing(self) -> str:
        if self.state is None:
            return ""
        solver, option_set, n, it, f, reader = self.state
        if reader is not None:
            it, f = reader()
        what = f", {self._NLP.get(option_set, option_set)} on {n} intervals ({solver}"
        if it < 0:
            return what + ")"
        return what + f", iteration {it}, objective {f:.6g} s)"

    def start(self) -> "_Progress":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        if self._shown:
            try:
                self.stream.write("\r" + " " * self._shown + "\r")
                self.stream.flush()
            except (OSError, ValueError):
                pass


@contextmanager
def progress(label: str):
    """Report the elapsed time of the block on stderr if it runs long (see _Progress)."""
    p = _Progress(label).start()
    try:
        yield p
    finally:
        p.stop()


@contextmanager
def observing(problem, bar):
    """The shared planner's NLP solves reported to the progress ``bar`` during the block."""
    from .plan import shared_planner

    solvers = shared_planner(problem.solver.nlp_solver).solvers
    solvers.observer = bar
    try:
        yield
    finally:
        solvers.observer = None


class _Version(argparse.Action):
    """--version: the version line (provenance.version_text), found only when asked for."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from .provenance import version_text

        print(version_text())
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m diamond_ocp",
                     description="Time-optimal pick-and-place trajectories for the Diamond robot. "
                     "Reference: docs/reference.md (commands, config keys, output files).")
    parser.add_argument("--version", action=_Version, help="print the version of diamond_ocp, "
                        "its git commit, CasADi's and Ipopt's, and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("solve", help="plan the trajectory of a config and write the outputs",
                       description="Plan the time-optimal trajectory of a config and write "
                       "summary.json, trajectory.csv, joints.csv, joints.json, the figures "
                       "and, with --cycle or a cycle section, cycle.csv and cycle.png.")
    p.add_argument("config", help="YAML config (keys: docs/reference.md, Config)")
    p.add_argument("--method", choices=METHODS, help="planner (default: the config's)")
    p.add_argument("--N", type=_grid_intervals, help="grid intervals (default: the config's)")
    p.add_argument("--out", help="output directory (default: out/<config stem>/)")
    p.add_argument("--rate", type=_rate, metavar="HZ", help="sample rate of the written "
                   "files [Hz] (default: the config's output.sample_rate)")
    p.add_argument("--hold-last", action="store_true", help="trajectory.csv and joints.* on "
                   "a uniform grid: every step 1/rate, the final state held to fill the last "
                   "(default: the last row at t = T exactly)")
    p.add_argument("--no-plots", action="store_true", help="write no figures (the data "
                   "files only; figures of an earlier run are removed)")
    p.add_argument("--cycle", action="store_true", help="also plan the return move (place to "
                   "pick, payload 0) and write the full cycle with its dwells as cycle.csv "
                   "(dwells from the config's cycle section, default 0.05 s each)")
    v = sub.add_parser("validate", help="check a config and its path in the workspace "
                       "without solving; print the margins",
                       description="Check a config and its path without solving: exit 0 "
                       "and the margins (path length, reach and singularity angles, gravity "
                       "torque), 2 for a bad config or a path outside the workspace, 1 when "
                       "the motors cannot hold the robot on the path.")
    v.add_argument("config", help="YAML config (keys: docs/reference.md, Config)")
    c = sub.add_parser("compare", help="every method on one task: compare.png, compare.md, "
                       "compare.json",
                       description="Solve the task with every method (convex, jerk where "
                       "limits.jerk_max is set, phase_plane) and write one figure and one "
                       "table.")
    c.add_argument("config", help="YAML config (keys: docs/reference.md, Config)")
    c.add_argument("--N", type=_grid_intervals, help="grid intervals (default: the config's)")
    c.add_argument("--out", help="output directory (default: out/<config stem>/compare/)")
    b = sub.add_parser("bench", help="compare planners and peers: time, accuracy, speed")
    b.add_argument("config", help="YAML config (keys: docs/reference.md, Config)")
    b.add_argument("--out", help="output directory (default: out/<config stem>/bench/)")
    b.add_argument("--quick", action="store_true", help="reduced sweep (for tests)")
    w = sub.add_parser("sweep", help="solve a grid of tasks, results appended to a CSV "
                       "(resumable)")
    w.add_argument("config", help="base YAML config (keys: docs/reference.md, Config)")
    w.add_argument("sweep", help="YAML sweep: the keys to vary and their values")
    w.add_argument("--out", help="output directory (default: out/<config stem>/<sweep stem>/)")
    w.add_argument("--workers", type=_workers, help="local worker processes (default: all "
                   "cores; 1: in this process)")
    w.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. "
                   "tcp://10.0.0.5:8786 (instead of local processes)")
    from .simulate import add_parser as add_simulate_parser  # numpy only, no mujoco

    add_simulate_parser(sub)
    return parser


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"--workers = {text!r}: must be a whole number ≥ 1")
    return value


_SYMBOL = {"torque": "|tau|", "joint_speed": "|qd|", "jerk": "|sddd|",
           "joint_jerk": "|qddd|", "torque_rate": "|dtau/dt|", "speed": "|v|",
           "acceleration": "|a|"}


def _summary_lines(result) -> list[str]:
    s = result.summary()
    lines = [
        f"method            {s['method']}",
        f"N                 {s['N']}",
        f"traversal time    {s['traversal_time']:.6f} s",
        f"solve time        {s['solve_time']:.3f} s" + (
            f" ({s['nlp_solver']})" if s.get("nlp_solver") else ""),
        f"status            {s['status']}",
    ]
    names = [f"peak {_SYMBOL.get(lim.name, lim.name)}/{lim.key}" for lim in result.limits]
    width = max([22] + [len(n) + 2 for n in names])   # a column for the longest name too
    for lim, name in zip(result.limits, names):  # every peak that has a limit
        ratio = s[f"peak_{lim.summary}_ratio"]
        text = "n/a" if ratio is None else f"{ratio:.4f}"
        note = "" if lim.name in result.enforced else f" (not enforced by {s['method']})"
        lines.append(f"{name:<{width}}{text}{note}")
    frac = s.get("active_constraints", {}).get("fraction_of_time", {})
    used = [f"{k} {100 * v:.1f} %" for k, v in frac.items() if v > 0]
    lines.append(f"active limits     {', '.join(used) if used else 'none'} (share of time)")
    return lines


def _check_method_argument(method: str | None, problem) -> None:
    """--method jerk needs a jerk limit: an argument error, before any work."""
    if method == "jerk" and problem.limits.jerk_max is None:
        raise ConfigError("--method = 'jerk': needs limits.jerk_max in the config (the path "
                          "jerk limit [m/s³])")


def _write_error(out: Path, exc: OSError) -> ConfigError:
    where = exc.filename or out
    return ConfigError(f"--out {out}: cannot write {where} ({exc.strerror or exc})")


def _cycle_lines(cycle) -> list[str]:
    tau_max = cycle.loaded.problem.limits.tau_max
    rms = cycle.rms_torque
    return [
        f"cycle time        {cycle.cycle_time:.6f} s ({cycle.cycles_per_minute:.1f} cycles/min): "
        f"loaded {cycle.loaded.traversal_time:.6f} s, dwell {cycle.dwell_place:g} s, "
        f"empty {cycle.empty.traversal_time:.6f} s, dwell {cycle.dwell_pick:g} s",
        f"RMS torque        {rms[0]:.3f}, {rms[1]:.3f} N m over the cycle "
        f"({100 * rms[0] / tau_max:.1f} %, {100 * rms[1] / tau_max:.1f} % of tau_max)",
    ]


def cmd_solve(args) -> int:
    from .config import CycleOptions, load_config
    from .io import CYCLE_PLOT, check_output_dir, discard_outputs, write_outputs
    from .plan import solve
    from .plots import PLOT_FILES, Drawer
    from .provenance import config_record, provenance

    out = check_output_dir(args.out or Path("out") / Path(args.config).stem)
    # the figures' process, importing matplotlib while this one solves (plots.Drawer)
    drawer = None if args.no_plots else Drawer.start()
    try:
        try:  # whatever fails, the directory keeps no file of an earlier run
            problem = load_config(args.config)
            config = config_record(args.config)  # the bytes just read, hashed
            _check_method_argument(args.method, problem)
            method = args.method or problem.solver.method
            with progress(f"solving ({method})") as bar, observing(problem, bar):
                result = solve(problem, method=args.method, N=args.N)
                cycle = None
                if args.cycle or problem.cycle is not None:
                    from .studies.analysis import sorting_cycle

                    opts = problem.cycle or CycleOptions()
                    bar.label = f"solving the return move ({method})"
                    cycle = sorting_cycle(problem, opts.dwell_pick, opts.dwell_place,
                                          method=result.method, N=args.N, loaded=result)
        except BaseException:
            discard_outputs(out, (*PLOT_FILES, CYCLE_PLOT))
            raise
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
        try:
            written = write_outputs(result, out, plots=not args.no_plots, rate=args.rate,
                                    hold_last=args.hold_last, cycle=cycle,
                                    provenance=provenance(result, config), drawer=drawer)
        except OSError as exc:
            raise _write_error(out, exc) from None
    finally:
        if drawer is not None:
            drawer.cancel()   # nothing left to do after a draw
    lines = _summary_lines(result)
    if cycle is not None:
        lines += _cycle_lines(cycle)
    print("\n".join(lines))
    print(f"wrote {len(written)} files to {out}/")
    return 0


def cmd_validate(args) -> int:
    from .config import load_config
    from .limits import active_limits
    from .mpvc import check_static
    from .studies.analysis import workspace_margins

    problem = load_config(args.config)
    m = workspace_margins(problem)  # PathError where the workspace check fails
    need_s, need_p = m["serial_required"], m["parallel_required"]
    lines = [
        f"config            {args.config}: valid",
        f"method            {problem.solver.method} (N = {problem.solver.N})",
        f"path length       {m['path_length']:.6f} m ({m['segments']} segments)",
    ]
    for c in m["chains"]:
        lines.append(f"chain {c['chain']}           arm-rod angle ≥ {c['angle']:.2f}° at s = "
                     f"{c['s']:.4f} m (needs ≥ {need_s:.2f}°), {1e3 * c['reach']:.1f} mm "
                     "inside reach")
    p = m["parallel"]
    lines.append(f"distal rods       ≥ {p['angle']:.2f}° from parallel at s = {p['s']:.4f} m "
                 f"(needs ≥ {need_p:.2f}°)")
    g = m["gravity"]
    lines.append(f"gravity torque    max |a0| = {g['torque']:.3f} N m (joint {g['joint']}, s = "
                 f"{g['s']:.4f} m), {100 * g['ratio']:.1f} % of tau_max")
    lines.append(f"static margin     tau_max − max |a0| = {g['margin']:.3f} N m "
                 f"(tau_max = {g['tau_max']:g} N m)")
    print("\n".join(lines))
    check_static(m["dynamics"], active_limits(problem.limits))  # InfeasibleError: exit 1
    print("ok                within the workspace; the motors can hold the robot on the path")
    return 0


def cmd_compare(args) -> int:
    from .config import load_config
    from .io import COMPARE_FILES, check_output_dir, discard_outputs, write_compare
    from .plan import solve
    from .provenance import config_record, provenance
    from .studies.analysis import (compare_methods, comparison_markdown, comparison_row,
                                   failed_row)

    out = check_output_dir(args.out or Path("out") / Path(args.config).stem / "compare")
    results, rows, errors = [], [], []
    try:  # whatever fails, the directory keeps no file of an earlier comparison
        problem = load_config(args.config)
        config = config_record(args.config)
        for method in compare_methods(problem):
            try:
                with progress(f"compare: solving ({method})"):
                    r = solve(problem, method=method, N=args.N)
            except (InfeasibleError, SolverError) as exc:  # a row with its status
                rows.append(failed_row(method, exc))
                errors.append((method, exc))
                continue
            results.append(r)
            rows.append(comparison_row(r))
        if not results:  # nothing to compare: the first failure is the error
            raise errors[0][1]
    except BaseException:
        discard_outputs(out, COMPARE_FILES, data=False)
        raise
    for method, exc in errors:   # (the planners' messages start with their method)
        text = str(exc)
        print(f"warning: {text if text.startswith(method + ':') else f'{method}: {text}'}",
              file=sys.stderr)
    table = comparison_markdown(rows, results[0].limits)
    report = {"config": problem.to_dict(), "N": args.N or problem.solver.N, "methods": rows,
              "provenance": provenance(None, config)}  # each row names its NLP solver
    try:
        written = write_compare(out, results, report, table)
    except OSError as exc:
        raise _write_error(out, exc) from None
    print(table, end="")
    print(f"wrote {', '.join(p.name for p in written)} to {out}/")
    return 0


def cmd_bench(args) -> int:
    from .config import load_config
    from .io import check_output_dir
    from .studies.bench import markdown, run

    problem = load_config(args.config)
    out = check_output_dir(args.out or Path("out") / Path(args.config).stem / "bench")
    report = run(problem, out, quick=args.quick)
    print(markdown(report))
    print(f"wrote bench.json, bench.md, bench_accuracy.png to {out}/")
    return 0


def cmd_sweep(args) -> int:
    from .config import load_config
    from .io import check_output_dir
    from .studies.sweep import load_sweep, run_sweep

    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers and --scheduler: give one (the Dask cluster has its own "
                          "workers)")
    problem = load_config(args.config)
    sweep = load_sweep(args.sweep)
    out = check_output_dir(args.out or
                           Path("out") / Path(args.config).stem / Path(args.sweep).stem)
    run = run_sweep(problem, sweep, out, workers=args.workers, scheduler=args.scheduler)
    counts: dict = {}
    for r in run.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    print(f"tasks             {len(run.rows)} of {run.total} done ({run.skipped} from an "
          f"earlier run, {run.computed} now in {run.wall_time:.1f} s, "
          f"{run.rate:.1f} tasks/s)")
    print("status            " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    ok = [r for r in run.rows if r["status"] in ("optimal", "acceptable")]
    if ok:
        best = min(ok, key=lambda r: r["traversal_time"])
        worst = max(ok, key=lambda r: r["traversal_time"])

        def where(r):
            return ", ".join(f"{k} = {r[k]:g}" for k in sweep.keys)

        print(f"fastest           {best['traversal_time']:.6f} s at {where(best)}")
        print(f"slowest           {worst['traversal_time']:.6f} s at {where(worst)}")
    if run.rows:
        from .plots import plot_sweep, save_figure

        save_figure(plot_sweep(run.rows, sweep.keys, sweep.values), out / "sweep.png")
    print(f"wrote results.csv, sweep.json{', sweep.png' if run.rows else ''} to {out}/")
    if counts.get("error"):
        print(f"warning: {counts['error']} tasks stopped on an unexpected exception (a bug in "
              "diamond_ocp; the message column of results.csv has it)", file=sys.stderr)
    if run.interrupted:
        print(f"interrupted: {run.total - len(run.rows)} tasks left; run the same command "
              "again to resume", file=sys.stderr)
        return 130
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "solve":
            return cmd_solve(args)
        if args.command == "validate":
            return cmd_validate(args)
        if args.command == "compare":
            return cmd_compare(args)
        if args.command == "bench":
            return cmd_bench(args)
        if args.command == "sweep":
            return cmd_sweep(args)
        if args.command == "simulate":
            from .simulate import run as run_simulate

            return run_simulate(args)
    except DiamondError as exc:
        print(f"{_PREFIX.get(type(exc), 'error')}: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 2
