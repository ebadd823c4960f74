"""Studies built from many solves: convergence in N, jerk-limit sweeps, sorting cycles.

The notebooks call these and hold no logic of their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Problem
from ..plan import solve
from ..result import Result


def convergence(problem: Problem, method: str, Ns=(25, 50, 100, 200, 400, 800),
                reference: float | None = None) -> dict[str, np.ndarray]:
    """T and solve time against N; the error against ``reference`` (default: the phase-plane
    optimum at 100·max(N) steps when the problem has no jerk limit, else the largest N)."""
    Ns = np.asarray(Ns, dtype=int)
    results = [solve(problem, method, int(N)) for N in Ns]
    T = np.array([r.traversal_time for r in results])
    if reference is None:
        if method in ("convex", "phase_plane"):
            reference = solve(problem, "phase_plane", int(2 * Ns.max())).traversal_time
        else:
            reference = T[-1]
    return {"N": Ns, "T": T, "solve_time": np.array([r.solve_time for r in results]),
            "error": T / reference - 1, "reference": reference}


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
    (holding torque against gravity at the end points).
    """

    loaded: Result
    empty: Result
    dwell_pick: float
    dwell_place: float
    cycle_time: float
    rms_torque: np.ndarray
    peak_torque: np.ndarray

    @property
    def cycles_per_minute(self) -> float:
        return 60.0 / self.cycle_time


def sorting_cycle(problem: Problem, dwell_pick: float = 0.05, dwell_place: float = 0.05,
                  method: str | None = None, N: int | None = None) -> Cycle:
    """Solve both moves of a cycle and the RMS torques over it (dwells [s] at each end)."""
    loaded = solve(problem, method, N)
    back = problem.replace(robot={"m_payload": 0.0},
                           path={"pick": list(problem.path.place),
                                 "place": list(problem.path.pick)})
    empty = solve(back, method, N)
    sq = np.zeros(2)
    peak = np.zeros(2)
    total = 0.0
    for r, dwell_after in ((loaded, dwell_place), (empty, dwell_pick)):
        d = r.sample()
        tau = np.vstack([d["tau1"], d["tau2"]])
        sq += _integral(tau**2, d["t"])
        peak = np.maximum(peak, np.max(np.abs(tau), axis=1))
        hold = tau[:, -1]  # at rest at the end point: the gravity torque
        sq += hold**2 * dwell_after
        total += r.traversal_time + dwell_after
    return Cycle(loaded=loaded, empty=empty, dwell_pick=dwell_pick, dwell_place=dwell_place,
                 cycle_time=total, rms_torque=np.sqrt(sq / total), peak_torque=peak)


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
