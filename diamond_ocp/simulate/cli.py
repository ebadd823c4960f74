"""The ``simulate`` subcommand.

    python -m diamond_ocp simulate CONFIG [--method M | --from OUT_DIR] [--rate HZ]
        [--hold zoh|linear] [--kp KP --kd KD | --bandwidth HZ] [--payload-error FRACTION]
        [--torque-error FRACTION] [--no-animation] [--out DIR]

Exit status: 0 written; 1 the plan failed (infeasible, solver); 2 bad input (config,
arguments, a missing or malformed trajectory.csv) or MuJoCo not installed. Expected
failures print one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DiamondError, InfeasibleError, PathError, SolverError

from ._mujoco import require_mujoco

_PREFIX = {ConfigError: "config error", PathError: "path error", InfeasibleError: "infeasible",
           SolverError: "solver failed"}


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser(
        "simulate", help="replay a planned trajectory in MuJoCo (tracking, margins)",
        description="Replay a planned trajectory in MuJoCo: feed-forward torques at the "
        "controller rate, optionally a joint PD, and a mismatch study (payload, torque "
        "constant). Writes simulation.json, simulation.png, simulation.gif.")
    p.add_argument("config", help="YAML config (the robot, limits and path)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--method", help="plan with this method first (default: the config's)")
    src.add_argument("--from", dest="from_dir", metavar="OUT_DIR",
                     help="replay OUT_DIR/trajectory.csv (written by solve) instead of planning")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="controller rate [Hz] (default 1000)")
    p.add_argument("--hold", choices=("zoh", "linear"), default="zoh",
                   help="feed-forward between samples: zero-order hold as a drive applies "
                   "it (default) or linear interpolation")
    p.add_argument("--kp", type=float, help="joint PD stiffness [N m/rad] (default: none)")
    p.add_argument("--kd", type=float, help="joint PD damping [N m s/rad] (default: none)")
    p.add_argument("--bandwidth", type=float, metavar="HZ",
                   help="joint PD from a bandwidth [Hz], critically damped, on the arm "
                   "inertia at the start (8 is the default PD); instead of --kp/--kd")
    p.add_argument("--payload-error", type=float, default=0.5, metavar="FRACTION",
                   help="mismatch study: payload (1 ± FRACTION)·m_payload (default 0.5; "
                   "0: no payload cases)")
    p.add_argument("--torque-error", type=float, default=0.05, metavar="FRACTION",
                   help="mismatch study: delivered torque (1 ± FRACTION) × command "
                   "(default 0.05; 0: no torque cases)")
    p.add_argument("--no-animation", action="store_true", help="skip simulation.gif")
    p.add_argument("--out", help="output directory (default: out/<config stem>/simulate/)")
    return p


REST_TOL = 1e-9       # m/s: |ṡ| at the first and last rows of a plan (rest to rest: 0)
# the largest |τ_MuJoCo − τ_plan| / tau_max of a plan --from may have: MuJoCo's inverse
# dynamics of the plan's motion against its tau columns. A plan for the config's robot is
# ~4e-12 off (the battery task); one for a 10 % heavier payload 3.7e-3, for 0.5 kg instead
# of 0.05 kg 0.27, which the kinematic check (replay.check_fits: the geometry) cannot see
TORQUE_FIT_TOL = 1e-4


def _read_plan(from_dir: str):
    from ..io import read_trajectory

    path = Path(from_dir) / "trajectory.csv"
    if not path.is_file():
        raise ConfigError(f"--from {from_dir}: no trajectory.csv there (write one with "
                          f"`python -m diamond_ocp solve CONFIG --out {from_dir}`)")
    try:
        rows = read_trajectory(path)
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        text = " ".join(str(exc).split())
        raise ConfigError(f"--from {from_dir}: trajectory.csv cannot be read: "
                          f"{text[:200]}") from None
    for end, k in (("first", 0), ("last", -1)):
        if np.isfinite(rows["sd"][k]) and not abs(rows["sd"][k]) <= REST_TOL:
            raise ConfigError(
                f"--from {from_dir}: trajectory.csv is not at rest at its {end} row (ṡ = "
                f"{rows['sd'][k]:.4g} m/s at t = {rows['t'][k]:.4g} s): a plan runs from rest "
                "to rest (a file cut short?)")
    return rows


def _check_torques(from_dir: str, sim) -> None:
    """ConfigError where the plan's torques are not the config robot's (TORQUE_FIT_TOL)."""
    err = sim.inverse_dynamics_error
    if not err <= TORQUE_FIT_TOL:
        raise ConfigError(
            f"--from {from_dir}: the plan's torques are not the config's robot's: MuJoCo's "
            f"inverse dynamics of its motion differ from its tau columns by {err:.2e} of "
            f"tau_max (at most {TORQUE_FIT_TOL:g}; planned for another payload or "
            "inertia?)")


def _lines(sim) -> list[str]:
    def row(name, m):
        return (f"{name:<18}{m['max_error_mm']:>10.4f}{m['end_error_mm']:>10.4f}"
                f"{m['joint_error_max'] * 1e3:>10.4f}{m['torque_peak_ratio']:>9.4f}")

    s = sim.settings
    ctrl = (f"PD kp {s.kp or 0:.4g} N m/rad, kd {s.kd or 0:.4g} N m s/rad" if s.closed_loop
            else "open loop")
    lines = [f"replay            {sim.label}, {ctrl}, {s.rate:g} Hz {s.hold}",
             f"inverse dynamics  MuJoCo vs plan {sim.inverse_dynamics_error:.2e} tau_max",
             f"loop closure      {sim.constraint_violation_m:.2e} m at most",
             f"{'case':<18}{'max [mm]':>10}{'end [mm]':>10}{'q [mrad]':>10}{'tau/max':>9}",
             row("no mismatch", sim.metrics())]
    lines += [row(c.label, c.metrics()) for c in sim.cases]
    lines.append(f"wall time         {sim.wall_time:.2f} s")
    return lines


def _check_out(out: Path) -> None:
    """ConfigError if ``out`` cannot be made a directory (checked before any work)."""
    p = out
    while not p.exists() and p != p.parent:
        p = p.parent
    if p.exists() and not p.is_dir():
        raise ConfigError(f"--out {out}: {p} exists and is not a directory")


def _discard(out: Path) -> None:
    """Remove the simulation.json of an earlier run, so a failed run leaves no stale data."""
    p = out / "simulation.json"
    if p.exists():
        p.unlink()


def _simulate(args) -> int:
    require_mujoco()
    from ..config import load_config
    from .outputs import write_outputs
    from .replay import Settings, check_mismatch, check_settings, default_pd, mismatch_study

    try:
        check_settings(Settings(rate=args.rate, hold=args.hold, kp=args.kp, kd=args.kd))
        check_mismatch(args.payload_error, args.torque_error)
    except ConfigError as exc:   # the API's names as the command line's options
        key, _, rest = str(exc).partition(" = ")
        raise ConfigError(f"--{key.replace('_', '-')} = {rest}") from None
    problem = load_config(args.config)
    if args.method is not None:   # the option by its name, before any work (as solve's)
        from ..config import check_method

        check_method(args.method, "--method")
        if args.method == "jerk" and problem.limits.jerk_max is None:
            raise ConfigError("--method = 'jerk': needs limits.jerk_max in the config (the "
                              "path jerk limit [m/s³])")
    out = (Path(args.out) if args.out else
           Path("out") / Path(args.config).stem / "simulate")
    if args.bandwidth is not None:
        if args.kp is not None or args.kd is not None:
            raise ConfigError("--bandwidth and --kp/--kd: give one (the bandwidth sets both)")
        if not (math.isfinite(args.bandwidth) and args.bandwidth > 0):
            raise ConfigError(f"--bandwidth = {args.bandwidth!r}: must be positive [Hz]")
    _check_out(out)
    try:
        if args.from_dir:
            columns = _read_plan(args.from_dir)
            label = f"{Path(args.from_dir).name}/trajectory.csv"
        else:
            from .. import solve

            result = solve(problem, method=args.method)
            columns = result.sample(args.rate)
            label = f"{result.method} plan"
        kp, kd = args.kp, args.kd
        if args.bandwidth is not None:
            kp, kd = default_pd(problem, columns, bandwidth=args.bandwidth)
        check = (lambda nominal: _check_torques(args.from_dir, nominal)) if args.from_dir \
            else None   # before the mismatch cases' replays
        sim = mismatch_study(problem, columns, payload_error=args.payload_error,
                             torque_error=args.torque_error, rate=args.rate, hold=args.hold,
                             kp=kp, kd=kd, label=label, on_nominal=check)
        import matplotlib

        matplotlib.use("Agg")  # files only, no display
        written = write_outputs(sim, out, robot=problem.robot,
                                animation=not args.no_animation)
    except DiamondError:
        _discard(out)
        raise
    print("\n".join(_lines(sim)))
    print(f"wrote {', '.join(p.name for p in written)} to {out}/")
    return 0


def run(args) -> int:
    """Run the subcommand of parsed ``args``; returns the exit status (errors: one line)."""
    try:
        return _simulate(args)
    except DiamondError as exc:
        print(f"{_PREFIX.get(type(exc), 'error')}: {exc}", file=sys.stderr)
        return exc.exit_status
