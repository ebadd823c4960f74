"""Path coefficients: the model evaluated along the path (paper eqs. 2–4), and the grid.

Like toppra's constraints, this stage turns (robot, path, points) into plain arrays and knows
nothing about solvers: the limits (limits.py) build their rows from these arrays, and the
transcriptions, the maximum path velocity curve and the phase-plane baseline read them.

The path is evaluated in numpy (piecewise polynomials) and the robot model by the CasADi
functions of model.generic_model(), which take the robot's parameters as an input: nothing
is built per robot or per path, so a new task costs only the evaluation.
"""

from __future__ import annotations

from functools import cached_property, lru_cache, partial

import casadi as ca
import numpy as np

from .config import Problem
from .errors import PathError
from .evaluate import model_functions
from .model import DiamondModel, generic_model, robot_vector
from .path import Path, build_path

# Share of the grid intervals each corner gets, whatever its size: the coefficients vary on
# the corner's own scale there (curvature ~ 1/corner), so the interpolation error between
# nodes depends on the number of intervals per corner, not on their length.
CORNER_SHARE = 0.2
# The straight lines share the other intervals in proportion to length**STRAIGHT_EXPONENT.
# The lift and the drop start and end at rest, where the time per metre is largest (from
# rest under a bounded acceleration, t ∝ √length) and the discretisation error of T
# concentrates: in proportion to their length (exponent 1) the 12.5 mm lift of the battery
# task got 5 of 200 intervals and carried 54 % of the error estimate, the drop 24 %.
# Fixed-grid error of T against N = 6400 on the ten test task kinds (tests/conftest.py),
# median / largest: exponent 1: N = 200 5.9e-4 / 1.3e-3, 400 2.2e-4 / 6.2e-4, 800 4.7e-5 /
# 1.5e-4; 0.5: 2.6e-4 / 3.9e-4, 6.5e-5 / 2.9e-4, 1.6e-5 / 5.0e-5; 1/3 and 2/3 in between
# (2.8e-4 / 3.4e-4 median at 200); corners given less than CORNER_SHARE did worse.
STRAIGHT_EXPONENT = 0.5
# Singularity margins of the workspace check (dimensionless sines, see model.conditioning).
SERIAL_MARGIN = 0.05 ** 2   # sin²α: arm and distal rod closer than ~3° to aligned
PARALLEL_MARGIN = 0.05      # distal rods closer than ~3° to parallel
WORKSPACE_CHECK_STEP = 2e-4  # m, spacing of the workspace check along s

BASE_FIELDS = ("f", "f_s", "f_ss", "q", "q_s", "q_ss", "a2", "a1", "a0")
THIRD_FIELDS = ("f_sss", "f_ssss", "q_sss", "a2_s", "a1_s", "a0_s")
# d/ds of each field, where it is a field too
_DERIVATIVE = {"f": "f_s", "f_s": "f_ss", "f_ss": "f_sss", "f_sss": "f_ssss", "q": "q_s",
               "q_s": "q_ss", "q_ss": "q_sss", "a2": "a2_s", "a1": "a1_s", "a0": "a0_s"}


class Coefficients:
    """Model terms at the path parameters ``s`` (n,); every other array is (n, 2).

    f, f_s, f_ss, f_sss, f_ssss: platform position [m] and its s-derivatives.
    q, q_s, q_ss, q_sss: joint angles [rad] and s-derivatives [rad/m^k].
    a2, a1, a0: torque coefficients of τ = a2 s̈ + a1 ṡ² + a0 (eq. 4) [N m s²/m, N m s²/m²,
    N m]; a2_s, a1_s, a0_s their s-derivatives.
    The third-order fields (THIRD_FIELDS) are computed on first use when a loader is given,
    and so are the joint angles q when ``angles`` is given (the planners read only their
    derivatives; the angles cost the model's only atan2, acos).
    """

    def __init__(self, s, loader=None, angles=None, **fields):
        self.s = np.asarray(s, dtype=float)
        self._loader = loader
        self._angles = angles
        self.__dict__.update(fields)

    def __getattr__(self, name):
        loader = self.__dict__.get("_loader")
        if name in THIRD_FIELDS and loader is not None:
            self.__dict__.update(loader())
            self.__dict__["_loader"] = None
            return self.__dict__[name]
        angles = self.__dict__.get("_angles")
        if name == "q" and angles is not None:
            self.__dict__["q"] = angles()
            self.__dict__["_angles"] = None
            return self.__dict__["q"]
        raise AttributeError(f"Coefficients has no field {name!r} here")

    def every_other(self, start: int) -> Coefficients:
        """The base fields (BASE_FIELDS) at every other point, from ``start``; the angles
        still on first use where they are not computed yet."""
        d = self.__dict__
        sl = slice(start, None, 2)
        fields = {k: d[k][sl] for k in BASE_FIELDS if k in d}
        if "q" not in fields:
            fields["angles"] = partial(_every_other_field, self, "q", start)
        return Coefficients(self.s[sl], **fields)

    def derivative(self) -> "Coefficients":
        """The s-derivatives of the fields, as Coefficients (f is f_s, q_s is q_ss, …); a
        field whose derivative is not known is absent."""
        out = {}
        for field, d in _DERIVATIVE.items():
            try:
                out[field] = getattr(self, d)
            except AttributeError:
                continue
        return Coefficients(self.s, **out)

    def torque(self, sdd, sd2) -> np.ndarray:
        """τ = a2 s̈ + a1 ṡ² + a0 [N m], shape (n, 2); sdd, sd2 broadcast against (n,)."""
        sdd = np.asarray(sdd, dtype=float)[..., None]
        sd2 = np.asarray(sd2, dtype=float)[..., None]
        return self.a2 * sdd + self.a1 * sd2 + self.a0


def evaluate(path: Path, robot: np.ndarray, s, side: str = "right") -> Coefficients:
    """The model along ``path`` at the path parameters s [m] for the robot parameters
    ``robot`` (model.ROBOT_PARAMETERS); at a segment joint the terms of the segment after
    it, or before it with side="left" (f''' jumps at the joints)."""
    s = np.atleast_1d(np.asarray(s, dtype=float))
    F = path.derivatives(s, 5, side)  # (n, 5, 2): f … f_ssss
    model = model_functions()
    flat = np.ascontiguousarray(F[:, :4].reshape(len(s), 8))
    q_s, q_ss, a2, a1, a0 = model.path_terms(flat, robot)
    # the loaders partials of module functions, not closures, so that Coefficients (and
    # the Results and Checks that hold them) pickle before their lazy fields are loaded
    # (plots.Drawer sends a Result to the figures' process)
    return Coefficients(s, loader=partial(_third_fields, F, flat, robot),
                        angles=partial(_angles, flat, robot), f=F[:, 0], f_s=F[:, 1],
                        f_ss=F[:, 2], q_s=q_s, q_ss=q_ss, a2=a2, a1=a1, a0=a0)


def _angles(flat: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """The joint angles of evaluate's Coefficients (their angles loader), read-only (the
    Coefficients of _fine are shared)."""
    q = model_functions().path_angles(flat, robot)
    q.flags.writeable = False
    return q


def _every_other_field(c: Coefficients, name: str, start: int) -> np.ndarray:
    return getattr(c, name)[start::2]


def _third_fields(F: np.ndarray, flat: np.ndarray, robot: np.ndarray) -> dict:
    """The third-order fields of evaluate's Coefficients (their loader)."""
    q_sss, a2_s, a1_s, a0_s = model_functions().path_terms_3(flat, robot)
    return {"f_sss": F[:, 3], "f_ssss": F[:, 4], "q_sss": q_sss, "a2_s": a2_s,
            "a1_s": a1_s, "a0_s": a0_s}


def _check_grid(path: Path) -> np.ndarray:
    n = max(int(np.ceil(path.length / WORKSPACE_CHECK_STEP)), 200)
    return np.unique(np.concatenate([np.linspace(0, path.length, n + 1), path.joints]))


@lru_cache(maxsize=64)
def _fine(robot, path_spec) -> Coefficients:
    path = build_path(path_spec)
    c = evaluate(path, robot_vector(robot), _check_grid(path))
    for name in BASE_FIELDS:  # shared by every PathDynamics of this task
        if name in c.__dict__:  # (the angles on first use: read-only too, _angles)
            c.__dict__[name].flags.writeable = False
    return c


class PathDynamics:
    """The robot model along one path: r = f(s) composed with the model."""

    def __init__(self, problem: Problem):
        self.problem = problem
        self.path = build_path(problem.path)
        self.robot = robot_vector(problem.robot)
        self.check_workspace()

    @property
    def length(self) -> float:
        return self.path.length

    @cached_property
    def model(self) -> DiamondModel:
        """The model's CasADi Functions bound to this robot (plots, tests)."""
        return DiamondModel(self.problem.robot)

    def at(self, s, side: str = "right", third: bool = False) -> Coefficients:
        """Every term at the path parameters s [m], (n,); third: compute the third-order
        fields now (else on first use)."""
        c = evaluate(self.path, self.robot, s, side)
        if third:
            c.q_sss  # noqa: B018  (loads the third-order fields)
        return c

    def torque_terms_s(self, s):
        """d/ds of a2, a1, a0 at s [m]: three arrays (n, 2)."""
        c = self.at(s)
        return c.a2_s, c.a1_s, c.a0_s

    def q_sss(self, s) -> np.ndarray:
        """Third s-derivative of q at s [m], (n, 2) [rad/m^3]."""
        return self.at(s).q_sss

    @property
    def fine(self) -> Coefficients:
        """Terms on the dense workspace-check grid (checks, the MPVC plot); computed once per
        (robot, path), read-only."""
        return _fine(self.problem.robot, self.problem.path)

    @cached_property
    def terms(self):
        """CasADi Function s -> (f, f_s, f_ss, q, q_s, q_ss, a2, a1, a0), each (2, 1), with
        the path symbolic too (for an independent time-domain transcription in the tests)."""
        s = ca.SX.sym("s")
        f, f_s, f_ss, f_sss = self.path.casadi_function()(s)
        F, robot = ca.vertcat(f, f_s, f_ss, f_sss), ca.DM(self.robot)
        out = generic_model().path_terms(F, robot)
        q = generic_model().path_angles(F, robot)
        return ca.Function("terms", [s], [f, f_s, f_ss, q, *out])

    def check_workspace(self) -> None:
        """Raise PathError where the path leaves the workspace or nears a singularity."""
        n = max(int(np.ceil(self.length / WORKSPACE_CHECK_STEP)), 200)
        s = np.linspace(0.0, self.length, n + 1)
        r = self.path.eval(s)
        if np.any(r[:, 1] >= 0):
            k = int(np.argmax(r[:, 1] >= 0))
            raise PathError(
                f"path point r = ({r[k, 0]:.4f}, {r[k, 1]:.4f}) m at s = {s[k]:.4f} m is not "
                "below the base (y < 0 required)")
        m = model_functions().conditioning(np.ascontiguousarray(r), self.robot).T  # (3, n+1)
        # the usual answer (every point well inside) from a few reductions; anything else
        # (a NaN included) goes through the tests below, which name the point that fails
        serial, par = m[:2].min(axis=1), m[2]
        lo, hi, mag = par.min(), par.max(), np.abs(par).min()
        if (serial.min() >= SERIAL_MARGIN and mag >= PARALLEL_MARGIN
                and (lo > 0 or hi < 0)):
            return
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
    proportion to length**STRAIGHT_EXPONENT; at least one per segment, uniform within a
    segment. The rounding is mirror-symmetric, so a task and its reverse get mirrored
    grids: the middle segment absorbs it where it is a straight line (the traverse of the
    pick-and-place path, its own mirror image), else the longest straight line. (The
    longest alone tied where the lift and drop outgrow a short traverse, and the first of
    the two took the rounding in both directions.)
    """
    segs = path.segments
    if N < 2 * len(segs):
        # Too few intervals to give every segment one: a uniform grid instead.
        return np.linspace(0.0, path.length, N + 1)
    corner = np.array([seg.name.startswith("corner") for seg in segs])
    straight_len = np.array([0.0 if c else seg.length for seg, c in zip(segs, corner)])
    n_corner = int(round(CORNER_SHARE * N))
    rest = N - n_corner * corner.sum()
    weight = straight_len**STRAIGHT_EXPONENT
    share = np.where(corner, n_corner, rest * weight / max(weight.sum(), 1e-300))
    n = np.maximum(1, np.round(share).astype(int))
    mid = len(segs) // 2
    if len(segs) % 2 and not corner[mid]:
        absorb = mid
    else:
        absorb = int(np.argmax(np.where(corner, -1.0, straight_len))) if (~corner).any() else 0
    n[absorb] += N - n.sum()
    if n[absorb] < 1:  # pathological shares: fall back to a uniform grid
        return np.linspace(0.0, path.length, N + 1)
    # np.linspace(s0, s0 + length, k + 1)[:-1] to the bit (numpy's arange · step + start),
    # without its ~10 µs of checks per segment
    nodes = [np.arange(k) * ((seg.s0 + seg.length - seg.s0) / k) + seg.s0
             for seg, k in zip(segs, n)]
    return np.concatenate(nodes + [np.array([path.length])])
