"""Studies built from many solves: convergence in N, jerk-limit sweeps, sorting cycles.

The notebooks call these and hold no logic of their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..coefficients import PARALLEL_MARGIN, SERIAL_MARGIN, PathDynamics
from ..config import Problem
from ..errors import ConfigError, InfeasibleError, PathError, SolverError
from ..evaluate import model_functions
from ..plan import solve
from ..result import Result
from ..status import Status


def convergence(problem: Problem, method: str, Ns=(25, 50, 100, 200, 400, 800),
                reference: float | None = None) -> dict[str, np.ndarray]:
    """T and solve time against N; the error against ``reference`` (default: the phase-plane
    optimum at 100·max(N) steps when the problem has no jerk limit, else the largest N).

    Each N is the grid itself: the grid refinement (solver.tol) is off for this study. A grid
    whose trajectory breaks a limit by more than 0.5 % (the phase plane below N ≈ 200-400,
    whose s̈ is constant per step) is kept with its T; "limits_kept" says which did."""
    Ns = np.asarray(Ns, dtype=int)
    problem = problem.replace(solver={"tol": None})
    results = [_kept_or_not(problem, method, int(N)) for N in Ns]
    T = np.array([r.traversal_time for r in results])
    if reference is None:
        if method in ("convex", "phase_plane"):
            reference = solve(problem, "phase_plane", int(2 * Ns.max())).traversal_time
        else:
            reference = T[-1]
    return {"N": Ns, "T": T, "solve_time": np.array([r.solve_time for r in results]),
            "error": T / reference - 1, "reference": reference,
            "limits_kept": np.array([r.status.ok for r in results])}


def _kept_or_not(problem: Problem, method: str, N: int) -> Result:
    """solve(), or the Result of a solve whose trajectory breaks a limit (limits_exceeded):
    a convergence study wants its T too."""
    try:
        return solve(problem, method, N)
    except SolverError as exc:
        if exc.result is None or exc.result.status is not Status.LIMITS_EXCEEDED:
            raise
        return exc.result


def jerk_sweep(problem: Problem, jerk_values, N: int | None = None) -> dict[str, np.ndarray]:
    """Traversal time of the jerk method for each jerk_max [m/s³], and the convex time."""
    results = [solve(problem.replace(limits={"jerk_max": float(J)}), "jerk", N)
               for J in jerk_values]
    convex = solve(problem, "convex", N)
    return {"jerk_max": np.asarray(jerk_values, dtype=float),
            "T": np.array([r.traversal_time for r in results]),
            "results": results, "convex": convex}


def _integral(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trapezoidal ∫ y dt along the last axis."""
    return np.sum(0.5 * (y[..., 1:] + y[..., :-1]) * np.diff(t), axis=-1)


@dataclass(frozen=True)
class Cycle:
    """A pick → place → pick sorting cycle with dwell times.

    loaded: pick → place carrying the payload; empty: place → pick with payload 0.
    rms_torque: RMS of each joint torque over the whole cycle [N m], the dwells included
    (holding torque against gravity at the end points, hold_place and hold_pick [N m]).
    """

    loaded: Result
    empty: Result
    dwell_pick: float
    dwell_place: float
    cycle_time: float
    rms_torque: np.ndarray
    peak_torque: np.ndarray
    hold_place: np.ndarray
    hold_pick: np.ndarray

    @property
    def cycles_per_minute(self) -> float:
        return 60.0 / self.cycle_time


def return_problem(problem: Problem) -> Problem:
    """The empty move of a sorting cycle: the loaded path backwards (place → pick, the
    traverse at the same height, the same corners) with payload 0, all else the same."""
    p = problem.path
    return problem.replace(robot={"m_payload": 0.0},
                           path={"pick": list(p.place), "place": list(p.pick),
                                 "lift": float(f"{p.y_top - p.place[1]:.12g}")})


def _return_move(problem: Problem, method, N) -> Result:
    """Solve the empty move; its errors say that they are the return move's."""
    where = "return move (place → pick, payload 0)"
    try:
        return solve(return_problem(problem), method, N)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{where}: {exc}", s=exc.s, result=exc.result) from None
    except SolverError as exc:
        raise SolverError(f"{where}: {exc}", result=exc.result) from None
    except (ConfigError, PathError) as exc:
        raise type(exc)(f"{where}: {exc}") from None


def holding_torque(result: Result) -> np.ndarray:
    """The joint torques [N m] (2,) that hold the robot at rest at the end of the move:
    the gravity term a0 there."""
    dyn = result.dynamics
    return np.asarray(dyn.at([dyn.length]).a0[0], dtype=float)


def sorting_cycle(problem: Problem, dwell_pick: float = 0.05, dwell_place: float = 0.05,
                  method: str | None = None, N: int | None = None,
                  loaded: Result | None = None) -> Cycle:
    """Solve both moves of a cycle and the RMS torques over it (dwells [s] at each end).

    loaded: the pick → place solve of ``problem`` if already done (it is not repeated).
    The torque integrals run over the verification samples of each move (Result.dense),
    so they do not depend on an export rate; during a dwell the robot is at rest and the
    motors hold the gravity torque of the end point."""
    loaded = loaded if loaded is not None else solve(problem, method, N)
    empty = _return_move(problem, method or loaded.method, N)
    sq = np.zeros(2)
    peak = np.zeros(2)
    total = 0.0
    holds = []
    for r, dwell_after in ((loaded, dwell_place), (empty, dwell_pick)):
        d = r.dense()
        tau = np.vstack([d["tau1"], d["tau2"]])
        sq += _integral(tau**2, d["t"])
        hold = holding_torque(r)
        holds.append(hold)
        peak = np.maximum(peak, np.max(np.abs(tau), axis=1))
        if dwell_after > 0:
            peak = np.maximum(peak, np.abs(hold))
        sq += hold**2 * dwell_after
        total += r.traversal_time + dwell_after
    return Cycle(loaded=loaded, empty=empty, dwell_pick=dwell_pick, dwell_place=dwell_place,
                 cycle_time=total, rms_torque=np.sqrt(sq / total), peak_torque=peak,
                 hold_place=holds[0], hold_pick=holds[1])


def place_map(problem: Problem, place_x, dwell: float = 0.05, method: str | None = None,
              N: int | None = None) -> dict[str, np.ndarray]:
    """Cycle time over place positions x [m] (place height and everything else fixed)."""
    cycles = []
    for x in place_x:
        p = problem.replace(path={"place": [float(x), problem.path.place[1]]})
        cycles.append(sorting_cycle(p, dwell, dwell, method, N))
    return {"place_x": np.asarray(place_x, dtype=float),
            "cycle_time": np.array([c.cycle_time for c in cycles]),
            "rms_torque": np.array([c.rms_torque for c in cycles]), "cycles": cycles}


def workspace_margins(problem: Problem) -> dict:
    """How far the path stays from the workspace check's limits, without solving.

    On the workspace-check grid (coefficients.PathDynamics): per chain the smallest angle
    between arm and distal rod (the serial singularity and the reach boundary are at 0°)
    and the smallest distance to the reach boundary |C − A| ∈ [|l2 − l1|, l1 + l2]; the
    smallest angle between the distal rods (parallel singularity at 0°); each with the
    angle the check requires and where along s it occurs; the largest gravity torque |a0|
    against tau_max. Raises PathError as the check does."""

    dyn = PathDynamics(problem)
    c = dyn.fine
    r = np.ascontiguousarray(c.f)
    m = np.asarray(model_functions().conditioning(r, dyn.robot)).T  # (3, n)
    rb = problem.robot
    chains = []
    for i, sigma in enumerate((1.0, -1.0)):
        angle = np.degrees(np.arcsin(np.sqrt(np.clip(m[i], 0.0, 1.0))))
        k = int(np.argmin(angle))
        d = np.hypot(r[:, 0] - sigma * rb.e, r[:, 1])
        reach = np.minimum(rb.l1 + rb.l2 - d, d - abs(rb.l2 - rb.l1))
        kr = int(np.argmin(reach))
        chains.append({"chain": i + 1, "angle": float(angle[k]), "s": float(c.s[k]),
                       "reach": float(reach[kr]), "reach_s": float(c.s[kr])})
    rods = np.degrees(np.arcsin(np.clip(np.abs(m[2]), 0.0, 1.0)))
    kp = int(np.argmin(rods))
    a0 = np.abs(c.a0)
    kg, jg = np.unravel_index(int(np.argmax(a0)), a0.shape)
    tau_max = problem.limits.tau_max
    return {
        "path_length": dyn.length,
        "segments": len(dyn.path.segments),
        "chains": chains,
        "serial_required": float(np.degrees(np.arcsin(np.sqrt(SERIAL_MARGIN)))),
        "parallel": {"angle": float(rods[kp]), "s": float(c.s[kp])},
        "parallel_required": float(np.degrees(np.arcsin(PARALLEL_MARGIN))),
        "gravity": {"torque": float(a0[kg, jg]), "joint": int(jg) + 1, "s": float(c.s[kg]),
                    "tau_max": tau_max, "margin": tau_max - float(a0[kg, jg]),
                    "ratio": float(a0[kg, jg]) / tau_max},
        "dynamics": dyn,
    }


def compare_methods(problem: Problem) -> list[str]:
    """The methods compare runs on a task: convex, jerk where jerk_max is set, phase_plane
    (the jerk-limited one where jerk_max is set)."""
    return ["convex", *(["jerk"] if problem.limits.jerk_max is not None else []),
            "phase_plane"]


def comparison_row(result: Result) -> dict:
    """One row of compare.json/compare.md from a result."""
    s = result.summary()
    row = {"method": result.method,
           "jerk_limited": bool(result.info.get("jerk_limited") or result.enforces_jerk),
           "status": s["status"], "traversal_time": s["traversal_time"],
           "solve_time": s["solve_time"], "iterations": s["iterations"],
           "nlp_solver": s["nlp_solver"], "N": s["N"],
           "enforced_limits": s["enforced_limits"]}
    for lim in result.limits:
        row[f"peak_{lim.summary}_ratio"] = s[f"peak_{lim.summary}_ratio"]
    return row


def failed_row(method: str, exc: Exception) -> dict:
    """The row of a method whose solve failed (its status and the message)."""
    failed = getattr(exc, "result", None)
    status = failed.status.value if failed is not None else type(exc).__name__
    return {"method": method, "status": status, "traversal_time": None,
            "solve_time": failed.solve_time if failed is not None else None,
            "nlp_solver": (failed.nlp_solver or None) if failed is not None else None,
            "message": str(exc)}


def comparison_markdown(rows: list[dict], limits) -> str:
    """The table of a comparison: T and its excess over the fastest, the peak ratio of
    every configured limit, solve time and NLP solver."""
    times = [r["traversal_time"] for r in rows if r.get("traversal_time")]
    best = min(times) if times else None
    head = ["method", "status", "T [s]", "vs fastest",
            *[f"peak {lim.summary} / {lim.key}" for lim in limits], "solve time [s]",
            "NLP solver"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        T = r.get("traversal_time")
        name = r["method"] + (" (jerk-limited)" if r["method"] == "phase_plane" and
                              r.get("jerk_limited") else "")

        def ratio(lim):
            x = r.get(f"peak_{lim.summary}_ratio")
            if x is None:
                return "—"
            kept = f"limits.{lim.key}" in r.get("enforced_limits", ())
            return f"{x:.4f}" + ("" if kept else " (not kept)")

        cells = [name, r["status"], f"{T:.6f}" if T else "—",
                 f"{100 * (T / best - 1):+.2f} %" if T and best else "—",
                 *[ratio(lim) for lim in limits],
                 f"{r['solve_time']:.3f}" if r.get("solve_time") is not None else "—",
                 r.get("nlp_solver") or "—"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
