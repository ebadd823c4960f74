"""Controller-ready samples of a result: uniform grids, the joint-space export and the
full sorting cycle (docs/reference.md, "Output files").

Rules of every grid here: rows at t = k/rate from t = 0. ``trajectory_columns`` ends, by
default, with a last row at t = T exactly (the trajectory.csv contract); with
``hold_last`` every step is exactly 1/rate and the rows after T hold the final state. The
cycle (``cycle_columns``) is always on the uniform grid, the final state held to fill the
last step. A held state is the robot at rest: the end point, every derivative zero and the
torques that hold it against gravity.
"""

from __future__ import annotations

import math

import numpy as np

from .result import COLUMNS, Result

JOINT_COLUMNS = ("t", "q1", "q2", "qd1", "qd2", "tau1", "tau2")
UNITS = {"t": "s", "s": "m", "sd": "m/s", "sdd": "m/s^2", "sddd": "m/s^3", "x": "m", "y": "m",
         "vx": "m/s", "vy": "m/s", "ax": "m/s^2", "ay": "m/s^2", "q1": "rad", "q2": "rad",
         "qd1": "rad/s", "qd2": "rad/s", "qdd1": "rad/s^2", "qdd2": "rad/s^2",
         "tau1": "N m", "tau2": "N m", "phase": "-"}
# the phases of cycle.csv, in the order of the cycle
PHASES = ("loaded", "dwell_place", "empty", "dwell_pick")
# rates and accelerations: zero in a held state (the robot at rest)
_RATES = ("sd", "sdd", "sddd", "vx", "vy", "ax", "ay", "qd1", "qd2", "qdd1", "qdd2")
_STEP_TOL = 1e-9  # relative: T·rate within this of a whole number counts as whole


def check_rate(rate) -> float:
    """A sample rate [Hz]: a finite number > 0 (ValueError otherwise)."""
    rate = float(rate)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate = {rate!r}: must be a positive number [Hz]")
    return rate


def uniform_steps(duration: float, rate: float) -> int:
    """The number of steps of 1/rate that cover ``duration`` [s]: ceil(duration·rate)."""
    x = duration * rate
    k = round(x)
    return int(k) if abs(x - k) <= _STEP_TOL * max(1.0, x) else int(math.ceil(x))


def held_state(result: Result) -> dict[str, float]:
    """The final state of a move held at rest: the end point, zero rates, the torques that
    hold the robot against gravity there (one value per column of trajectory.csv)."""
    end = result.sample_at(np.array([result.traversal_time]))
    state = {k: float(v[0]) for k, v in end.items()}
    for k in _RATES:
        state[k] = 0.0
    dyn = result.dynamics
    a0 = dyn.at([dyn.length]).a0[0]
    state["tau1"], state["tau2"] = float(a0[0]), float(a0[1])
    return state


def _sample_move(result: Result, t: np.ndarray) -> dict[str, np.ndarray]:
    """The columns at local times t [s] of a move; rows after T hold its final state."""
    T = result.traversal_time
    moving = t <= T
    cols = result.sample_at(t[moving])
    if moving.all():
        return cols
    held = held_state(result)
    n_held = int(np.count_nonzero(~moving))
    return {k: np.concatenate([cols[k], np.full(n_held, held[k])]) if k != "t" else t
            for k in COLUMNS}


def trajectory_columns(result: Result, rate: float | None = None,
                       hold_last: bool = False) -> dict[str, np.ndarray]:
    """The columns of trajectory.csv at ``rate`` Hz (default output.sample_rate).

    Default: rows at k/rate for k/rate < T, then a last row at t = T exactly. hold_last:
    rows at k/rate for k = 0 … ceil(T·rate), the final state held after T."""
    rate = check_rate(rate or result.problem.output.sample_rate)
    if not hold_last:
        return result.sample(rate)
    t = np.arange(uniform_steps(result.traversal_time, rate) + 1) / rate
    return _sample_move(result, t)


def joint_columns(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The joint-space subset a drive reads: t, q1, q2, qd1, qd2, tau1, tau2."""
    return {k: columns[k] for k in JOINT_COLUMNS}


def joints_document(columns: dict[str, np.ndarray], rate: float, hold_last: bool) -> dict:
    """joints.json: the joint columns as arrays, their units and the grid's rule."""
    cols = joint_columns(columns)
    return {
        "columns": list(JOINT_COLUMNS),
        "units": {k: UNITS[k] for k in JOINT_COLUMNS},
        "sample_rate": rate,
        "uniform": bool(hold_last),
        "rows": len(cols["t"]),
        "joints": {"1": "right chain", "2": "left chain"},
        **{k: v.tolist() for k, v in cols.items()},
    }


def cycle_columns(cycle, rate: float) -> dict[str, np.ndarray]:
    """The whole sorting cycle (analysis.Cycle) on one uniform grid: rows at k/rate for
    k = 0 … ceil(cycle_time·rate), the columns of trajectory.csv plus ``phase`` (PHASES).

    t is the time since the start of the cycle; s restarts at 0 on the empty move (its own
    path, place → pick); during a dwell the move before it is held at rest, and so are the
    rows after the end of the cycle (phase dwell_pick)."""
    rate = check_rate(rate)
    t = np.arange(uniform_steps(cycle.cycle_time, rate) + 1) / rate
    T1, T2 = cycle.loaded.traversal_time, cycle.empty.traversal_time
    starts = np.array([0.0, T1, T1 + cycle.dwell_place, T1 + cycle.dwell_place + T2])
    # the phase of a row: the last one started by its time (side="right" skips a phase of
    # zero length); the last phase runs on to hold the end of the cycle
    index = np.searchsorted(starts, t, side="right") - 1
    out = {k: np.empty(len(t)) for k in COLUMNS}
    phase = np.empty(len(t), dtype=object)
    for k, (name, move) in enumerate(zip(PHASES, (cycle.loaded, cycle.loaded, cycle.empty,
                                                  cycle.empty))):
        rows = index == k
        if not rows.any():
            continue
        if k in (0, 2):  # moving
            cols = move.sample_at(np.minimum(t[rows] - starts[k], move.traversal_time))
        else:  # at rest at the end of the move before
            cols = {c: np.full(int(rows.sum()), v) for c, v in held_state(move).items()}
        for c in COLUMNS:
            out[c][rows] = cols[c]
        phase[rows] = name
    out["t"] = t
    out["phase"] = phase
    return out


def cycle_summary(cycle) -> dict:
    """The ``cycle`` object of summary.json."""
    tau_max = cycle.loaded.problem.limits.tau_max
    return {
        "dwell_pick": cycle.dwell_pick,
        "dwell_place": cycle.dwell_place,
        "loaded_time": cycle.loaded.traversal_time,
        "empty_time": cycle.empty.traversal_time,
        "cycle_time": cycle.cycle_time,
        "cycles_per_minute": cycle.cycles_per_minute,
        "rms_torque": [float(x) for x in cycle.rms_torque],
        "rms_torque_ratio": [float(x) / tau_max for x in cycle.rms_torque],
        "peak_torque": [float(x) for x in cycle.peak_torque],
        "empty_move": {"method": cycle.empty.method, "N": cycle.empty.N,
                       "status": cycle.empty.status.value,
                       "solve_time": cycle.empty.solve_time,
                       "nlp_solver": cycle.empty.nlp_solver or None,
                       "peak_torque_ratio": cycle.empty.peak_torque_ratio,
                       "peak_velocity_ratio": cycle.empty.peak_velocity_ratio,
                       "peak_jerk_ratio": cycle.empty.peak_jerk_ratio},
        "phases": list(PHASES),
    }
