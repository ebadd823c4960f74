"""Path coefficients: the model evaluated along the path (paper eqs. 2–4), and the grid.

Like toppra's constraints, this stage turns (robot, path, grid) into plain arrays and knows
nothing about solvers: the convex transcription, the jerk transcription, the maximum path
velocity curve and the phase-plane baseline all read the same arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from .config import Problem
from .errors import PathError
from .model import DiamondModel
from .path import Path, build_path

# Share of the grid intervals each corner gets, whatever its size: the coefficients vary on
# the corner's own scale there (curvature ~ 1/corner), so the interpolation error between
# nodes depends on the number of intervals per corner, not on their length.
CORNER_SHARE = 0.2
# Singularity margins of the workspace check (dimensionless sines, see model.conditioning).
SERIAL_MARGIN = 0.05 ** 2   # sin²α: arm and distal rod closer than ~3° to aligned
PARALLEL_MARGIN = 0.05      # distal rods closer than ~3° to parallel
WORKSPACE_CHECK_STEP = 2e-4  # m, spacing of the workspace check along s


@dataclass(frozen=True)
class Coefficients:
    """Model terms at path parameters ``s`` (shape (n,)); every other array is (n, 2).

    f, f_s, f_ss: platform position [m] and its s-derivatives [-, 1/m].
    q, q_s, q_ss: joint angles [rad] and s-derivatives [rad/m, rad/m^2].
    a2, a1, a0: torque coefficients of τ = a2 s̈ + a1 ṡ² + a0 (eq. 4) [N s^2, N, N m]
    (a2 in N m/(m/s^2), a1 in N m/(m/s)^2, a0 in N m).
    """

    s: np.ndarray
    f: np.ndarray
    f_s: np.ndarray
    f_ss: np.ndarray
    q: np.ndarray
    q_s: np.ndarray
    q_ss: np.ndarray
    a2: np.ndarray
    a1: np.ndarray
    a0: np.ndarray

    def torque(self, sdd, sd2) -> np.ndarray:
        """τ = a2 s̈ + a1 ṡ² + a0 [N m], shape (n, 2); sdd, sd2 broadcast against (n,)."""
        sdd = np.asarray(sdd, dtype=float)[..., None]
        sd2 = np.asarray(sd2, dtype=float)[..., None]
        return self.a2 * sdd + self.a1 * sd2 + self.a0


@lru_cache(maxsize=16)
def _model_along_path(robot, path_spec):
    """The model, the path and the CasADi Functions of them for one (robot, path): built
    once per process for repeated solves of the same task (a model and path are immutable;
    building them is ~15 ms of a 90 ms convex solve)."""
    model = DiamondModel(robot)
    path = build_path(path_spec)
    s = ca.SX.sym("s")
    f, f_s, f_ss, _ = path.casadi_function()(s)
    q, q_s, q_ss, a2, a1, a0, _ = model.path_terms(f, f_s, f_ss)
    # CasADi Function s -> (f, f_s, f_ss, q, q_s, q_ss, a2, a1, a0), each (2, 1);
    # usable symbolically (e.g. in a time-domain transcription)
    terms = ca.Function("terms", [s], [f, f_s, f_ss, q, q_s, q_ss, a2, a1, a0])
    torque_terms_s = ca.Function(
        "torque_terms_s", [s], [ca.jacobian(x, s) for x in (a2, a1, a0)])
    q_sss = ca.Function("q_sss", [s], [ca.jacobian(q_ss, s)])
    cond = ca.Function("cond", [s], [model.conditioning(f)])
    return model, path, terms, torque_terms_s, q_sss, cond


def _evaluate(terms: ca.Function, s) -> Coefficients:
    s = np.atleast_1d(np.asarray(s, dtype=float))
    outs = terms(s.reshape(1, -1))
    return Coefficients(s, *[np.asarray(o).T for o in outs])  # each (n, 2)


@lru_cache(maxsize=16)
def _fine(robot, path_spec) -> Coefficients:
    _, path, terms, *_ = _model_along_path(robot, path_spec)
    n = max(int(np.ceil(path.length / WORKSPACE_CHECK_STEP)), 200)
    c = _evaluate(terms, np.unique(np.concatenate([np.linspace(0, path.length, n + 1),
                                                   path.joints])))
    for array in vars(c).values():  # shared by every PathDynamics of this task
        array.flags.writeable = False
    return c


class PathDynamics:
    """The robot model along one path: r = f(s) composed with the CasADi model."""

    def __init__(self, problem: Problem):
        self.problem = problem
        (self.model, self.path, self.terms, self._torque_terms_s, self._q_sss,
         self._cond) = _model_along_path(problem.robot, problem.path)
        self.check_workspace()

    @property
    def length(self) -> float:
        return self.path.length

    def at(self, s) -> Coefficients:
        """Evaluate every term at the path parameters s (m), shape (n,)."""
        return _evaluate(self.terms, s)

    def torque_terms_s(self, s):
        """d/ds of a2, a1, a0 at s (m): three arrays (n, 2), by CasADi AD (through f_sss)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return tuple(np.asarray(o).T for o in self._torque_terms_s(s.reshape(1, -1)))

    def q_sss(self, s) -> np.ndarray:
        """Third s-derivative of q at s (m), (n, 2) [rad/m^3], by CasADi AD."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return np.asarray(self._q_sss(s.reshape(1, -1))).T

    @property
    def fine(self) -> Coefficients:
        """Terms on the dense workspace-check grid (used for checks and the MPVC plot);
        computed once per (robot, path), read-only."""
        return _fine(self.problem.robot, self.problem.path)

    def check_workspace(self) -> None:
        """Raise PathError where the path leaves the workspace or nears a singularity."""
        n = max(int(np.ceil(self.length / WORKSPACE_CHECK_STEP)), 200)
        s = np.linspace(0.0, self.length, n + 1)
        r = self.path.eval(s)
        if np.any(r[:, 1] >= 0):
            k = int(np.argmax(r[:, 1] >= 0))
            raise PathError(
                f"path point r = ({r[k, 0]:.4f}, {r[k, 1]:.4f}) m at s = {s[k]:.4f} m is not "
                "below the base (y < 0 required, SPEC §1)")
        m = np.asarray(self._cond(s.reshape(1, -1)))  # (3, n+1)
        for i in range(2):
            if np.any(m[i] < 0):
                k = int(np.argmax(m[i] < 0))
                raise PathError(
                    f"path point r = ({r[k, 0]:.4f}, {r[k, 1]:.4f}) m at s = {s[k]:.4f} m is "
                    f"out of reach of chain {i + 1} (|C - A| must lie within "
                    "[|l2 - l1|, l1 + l2])")
            if np.any(m[i] < SERIAL_MARGIN):
                k = int(np.argmin(m[i]))
                raise PathError(
                    f"path passes near a serial singularity of chain {i + 1} at s = "
                    f"{s[k]:.4f} m, r = ({r[k, 0]:.4f}, {r[k, 1]:.4f}) m: arm and distal rod "
                    f"{np.degrees(np.arcsin(np.sqrt(max(m[i, k], 0)))):.2f}° from aligned "
                    f"(at least {np.degrees(np.arcsin(np.sqrt(SERIAL_MARGIN))):.1f}° needed)")
        if np.any(np.abs(m[2]) < PARALLEL_MARGIN) or np.any(np.sign(m[2]) != np.sign(m[2, 0])):
            k = int(np.argmin(np.abs(m[2])))
            raise PathError(
                f"path passes near a parallel singularity at s = {s[k]:.4f} m, "
                f"r = ({r[k, 0]:.4f}, {r[k, 1]:.4f}) m: distal rods "
                f"{np.degrees(np.arcsin(min(abs(m[2, k]), 1))):.2f}° from parallel "
                f"(at least {np.degrees(np.arcsin(PARALLEL_MARGIN)):.1f}° needed)")


def make_grid(path: Path, N: int) -> np.ndarray:
    """N+1 grid nodes on [0, L], with a node at every segment joint.

    Each corner gets CORNER_SHARE·N intervals, the straight lines share the rest in
    proportion to their length; at least one per segment, uniform within a segment. The
    rounding is mirror-symmetric (the longest straight line absorbs it), so a task and its
    reverse get mirrored grids.
    """
    segs = path.segments
    if N < 2 * len(segs):
        # Too few intervals to give every segment one: a uniform grid instead.
        return np.linspace(0.0, path.length, N + 1)
    corner = np.array([seg.name.startswith("corner") for seg in segs])
    straight_len = np.array([0.0 if c else seg.length for seg, c in zip(segs, corner)])
    n_corner = int(round(CORNER_SHARE * N))
    rest = N - n_corner * corner.sum()
    share = np.where(corner, n_corner, rest * straight_len / max(straight_len.sum(), 1e-300))
    n = np.maximum(1, np.round(share).astype(int))
    absorb = int(np.argmax(np.where(corner, -1.0, straight_len))) if (~corner).any() else 0
    n[absorb] += N - n.sum()
    if n[absorb] < 1:  # pathological shares: fall back to a uniform grid
        return np.linspace(0.0, path.length, N + 1)
    nodes = [np.linspace(seg.s0, seg.s0 + seg.length, k + 1)[:-1] for seg, k in zip(segs, n)]
    return np.concatenate(nodes + [np.array([path.length])])
