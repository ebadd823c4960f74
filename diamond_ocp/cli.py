"""The command line (docs/reference.md, "Command line").

    python -m diamond_ocp solve CONFIG [--method convex|jerk|phase_plane] [--N INT] [--out DIR]
    python -m diamond_ocp bench CONFIG [--out DIR] [--quick]
    python -m diamond_ocp sweep CONFIG SWEEP.yaml [--out DIR] [--workers N] [--scheduler ADDR]
    python -m diamond_ocp simulate CONFIG [--method M | --from OUT_DIR] [--rate HZ]
                                   [--kp KP --kd KD | --bandwidth HZ] [--payload-error F] [--out DIR]

Exit status: 0 success; 1 infeasible task or solver failure; 2 bad input (config or
arguments); 130 when interrupted (Ctrl-C); sweep: 0 when it ran to the end (failed tasks are
rows with their status), 130 when interrupted (rerun to resume). Expected failures print one
line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .config import METHODS, check_N
from .errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError

_PREFIX = {ConfigError: "config error", PathError: "path error", InfeasibleError: "infeasible",
           SolverError: "solver failed"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # exit 2 with a one-line message, as argparse does
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _grid_intervals(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--N = {text!r}: must be a whole number") from None
    try:
        return check_N(value, "--N")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m diamond_ocp",
                     description="Time-optimal pick-and-place trajectories for the Diamond robot.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("solve", help="plan the trajectory of a config and write the outputs")
    p.add_argument("config", help="YAML config (see docs/reference.md)")
    p.add_argument("--method", choices=METHODS, help="planner (default: the config's)")
    p.add_argument("--N", type=_grid_intervals, help="grid intervals (default: the config's)")
    p.add_argument("--out", help="output directory (default: out/<config stem>/)")
    b = sub.add_parser("bench", help="compare planners and peers: time, accuracy, speed")
    b.add_argument("config", help="YAML config (see docs/reference.md)")
    b.add_argument("--out", help="output directory (default: out/<config stem>/bench/)")
    b.add_argument("--quick", action="store_true", help="reduced sweep (for tests)")
    w = sub.add_parser("sweep", help="solve a grid of tasks, results appended to a CSV "
                       "(resumable)")
    w.add_argument("config", help="base YAML config (see docs/reference.md)")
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
    for lim in result.limits:  # every peak that has a limit
        ratio = s[f"peak_{lim.summary}_ratio"]
        text = "n/a" if ratio is None else f"{ratio:.4f}"
        note = "" if lim.name in result.enforced else f" (not enforced by {s['method']})"
        name = f"peak {_SYMBOL.get(lim.name, lim.name)}/{lim.key}"
        lines.append(f"{name:<22}{text}{note}")
    frac = s.get("active_constraints", {}).get("fraction_of_time", {})
    used = [f"{k} {100 * v:.1f} %" for k, v in frac.items() if v > 0]
    lines.append(f"active limits     {', '.join(used) if used else 'none'} (share of time)")
    return lines


def cmd_solve(args) -> int:
    from .config import load_config
    from .io import check_output_dir, discard_outputs, write_outputs
    from .plan import solve
    from .plots import PLOT_FILES

    problem = load_config(args.config)
    out = check_output_dir(args.out or Path("out") / Path(args.config).stem)
    try:
        result = solve(problem, method=args.method, N=args.N)
    except BaseException:
        discard_outputs(out, PLOT_FILES)
        raise
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    written = write_outputs(result, out)
    print("\n".join(_summary_lines(result)))
    print(f"wrote {len(written)} files to {out}/")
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
