"""Phase-plane planner (Bobrow 1985, Shin & McKay 1985; paper Section 3): the independent
baseline of the optimiser. Plain numpy; it shares only the path coefficients and the limits'
rows with the transcriptions.

At (s, b = ṡ²) the acceleration-level limits (the torques, the platform acceleration) admit
s̈ ∈ [α(s, b), β(s, b)] (eq. 6–7), non-empty below their part of the MPVC; the speed-level
limits (joint speeds, platform speed) cap b (eq. 11). With B(s) the MPVC in b (mpvc.py):

* forward curve  b_f: b_f(0) = 0,  b_f' = 2β(s, b_f) while b_f < B, else b_f = B;
* backward curve b_b: b_b(L) = 0,  b_b' = 2α(s, b_b) integrated towards s = 0, same cap;
* time-optimal profile b*(s) = min(b_f(s), b_b(s)).

Why this is the exact optimum: every admissible profile satisfies b' ≤ 2β, b ≤ B from rest,
so (comparison principle, β Lipschitz in b) it stays below b_f; by the same argument
backwards it stays below b_b. And min(b_f, b_b) is admissible: where it is b_f (or b_b) it
accelerates (decelerates) at the limit; where both are capped it follows B, and the caps
then mean that B's slope lies in [2α, 2β] — B is a feasible "sliding" arc. Switching points
are where the minimum changes curve (a forward-to-backward switch is the bang-bang point;
a backward-to-forward one is a switch point on the MPVC: tangent, discontinuity or
zero-inertia kind, or the end of a velocity-limited arc). No switch-point search and no
special case for a2,i = 0 is needed: those joints bound b only, which B contains.

The integration is Heun's method (explicit trapezoidal rule, second order) on a uniform
grid of STEPS_PER_INTERVAL·N steps, each step capped at B; the grid carries a node at every
segment joint, where a₁ has kinks. The resulting b is piecewise linear between grid nodes
(constant s̈ per step), which is the trajectory that is resampled.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..coefficients import Coefficients, PathDynamics
from ..errors import InfeasibleError
from ..limits import active_limits
from ..mpvc import A2_ZERO, AccelerationRows, b_cap, check_static
from ..profile import ConstantAccelerationProfile
from ..result import Result, finish, raise_on_broken_limits
from ..status import Status

STEPS_PER_INTERVAL = 100  # integration steps per grid interval N of the config
# s̈ is constant on each step (its trapezoidal mean), so where a limit binds and s̈ varies
# along the path the limit is exceeded at the steps' ends by O(1/N): measured on the ten
# test task kinds, the torque 0.81–2.08 % over at N = 50, 0.41–1.06 % at 100, 0.20–0.53 % at
# 200 (unequal pick and place heights: 0.53 %). A result more than result.LIMIT_TOL over an
# enforced limit is a SolverError (limits_exceeded), as the NLP methods' are.
STEP_ADVICE = (f"its s̈ is constant on each of its {STEPS_PER_INTERVAL}·N steps and the "
               "excess falls as 1/N: raise solver.N")


@dataclass(frozen=True)
class PhasePlaneCurves:
    """What the integration produced, for the phase-plane figure (all (M+1,) on s)."""

    s: np.ndarray
    b_forward: np.ndarray
    b_backward: np.ndarray
    b: np.ndarray          # min(b_forward, b_backward)
    switches: np.ndarray   # s at the switching points (m)


def plane_limits(problem):
    """The limits the phase plane keeps: every one of order ≤ 2."""
    return tuple(lim for lim in active_limits(problem.limits) if lim.order <= 2)


class _Rates:
    """β(s_j, b) and α(s_j, b) at the integration points, on Python floats (the loop is
    scalar): the scalar rows as (offset, slope) pairs, s̈ ≤ off_up + slope b and
    s̈ ≥ off_lo + slope b, and the norm rows by the roots of their quadratic in s̈."""

    def __init__(self, rows: AccelerationRows):
        al, be, ga, B = rows.alpha, rows.beta, rows.gamma, rows.bound
        with np.errstate(divide="ignore", invalid="ignore"):
            pos = al > A2_ZERO  # a row with α = 0 bounds b only, which the cap contains
            up = np.where(pos, (B - ga) / al, np.inf)
            lo = np.where(pos, (-B - ga) / al, -np.inf)
            slope = np.where(pos, -be / al, 0.0)
        self.up = up.T.tolist()
        self.lo = lo.T.tolist()
        self.slope = slope.T.tolist()
        u, w, v, QB = rows.u, rows.w, rows.v, rows.norm_bound
        self.norms = [tuple(x.tolist() for x in (
            np.sum(u[:, q] ** 2, axis=1), np.sum(u[:, q] * w[:, q], axis=1),
            np.sum(u[:, q] * v[:, q], axis=1), np.sum(w[:, q] ** 2, axis=1),
            np.sum(w[:, q] * v[:, q], axis=1), np.sum(v[:, q] ** 2, axis=1),
            np.full(u.shape[0], QB[q] ** 2))) for q in range(u.shape[1])]

    def bound(self, j: int, b: float, upper: bool) -> float:
        offs = self.up if upper else self.lo
        vals = [o[j] + k[j] * b for o, k in zip(offs, self.slope)]
        for uu, uw, uv, ww, wv, vv, B2 in self.norms:
            if uu[j] <= A2_ZERO**2:
                continue
            ur = uw[j] * b + uv[j]
            disc = ur * ur - uu[j] * (ww[j] * b * b + 2 * wv[j] * b + vv[j] - B2[j])
            root = disc**0.5 if disc > 0 else 0.0
            vals.append((-ur + root) / uu[j] if upper else (-ur - root) / uu[j])
        if not vals:
            return np.inf if upper else -np.inf
        return min(vals) if upper else max(vals)


def _integrate(s, cap, rates: _Rates, direction):
    """Heun integration of b' = 2 β(s, b) (forward) or 2 α(s, b) (backward) with b ≤ cap,
    from b = 0. direction +1 integrates from s[0] forwards, −1 from s[-1] backwards."""
    n = len(s)
    idx = list(range(n) if direction > 0 else range(n - 1, -1, -1))
    upper = direction > 0
    capl = cap.tolist()
    sl = s.tolist()
    out = [0.0] * n
    b = 0.0
    for m in range(1, n):
        j0, j1 = idx[m - 1], idx[m]
        h = sl[j1] - sl[j0]  # negative going backwards
        f0 = 2.0 * rates.bound(j0, b, upper)
        pred = min(b + h * f0, capl[j1])
        if pred < 0.0:
            pred = 0.0
        f1 = 2.0 * rates.bound(j1, pred, upper)
        b = min(b + 0.5 * h * (f0 + f1), capl[j1])
        if b < 0.0:  # the curve cannot go on (stopped): an infeasible task
            b = 0.0
        out[j1] = b
    return np.array(out)


def integration_grid(dyn: PathDynamics, steps: int) -> np.ndarray:
    """Uniform steps of about L/steps, with a node at every segment joint."""
    joints = dyn.path.joints
    parts = []
    for s0, s1 in zip(joints[:-1], joints[1:]):
        m = max(1, int(round(steps * (s1 - s0) / dyn.length)))
        parts.append(np.linspace(s0, s1, m + 1)[:-1])
    return np.concatenate(parts + [joints[-1:]])


def phase_plane_curves(dyn: PathDynamics, steps: int,
                       limits=None) -> tuple[PhasePlaneCurves, Coefficients]:
    limits = plane_limits(dyn.problem) if limits is None else limits
    s = integration_grid(dyn, steps)
    c = dyn.at(s)
    acc = AccelerationRows.of(c, limits)
    b_acc, _ = acc.b_max()
    cap = np.minimum(b_acc, b_cap(c, limits))
    rates = _Rates(acc)
    bf = _integrate(s, cap, rates, +1)
    bb = _integrate(s, cap, rates, -1)
    b = np.minimum(bf, bb)
    src = np.where(bf <= bb, 0, 1)
    switches = s[1:][np.diff(src) != 0]
    return PhasePlaneCurves(s=s, b_forward=bf, b_backward=bb, b=b, switches=switches), c


def solve_phase_plane(problem, N: int, dyn: PathDynamics | None = None) -> Result:
    """Time-optimal profile by phase-plane integration (no jerk limit, see module doc)."""
    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    limits = plane_limits(problem)
    check_static(dyn, limits)
    steps = STEPS_PER_INTERVAL * N
    curves, _ = phase_plane_curves(dyn, steps, limits)
    b = curves.b
    inner = b[1:-1]
    if np.any(inner <= 0.0):
        k = int(np.argmax(inner <= 0.0)) + 1
        raise InfeasibleError(
            f"phase_plane: the path velocity drops to zero at s = {curves.s[k]:.4f} m: "
            "no motion along the path keeps the limits there", s=float(curves.s[k]))
    profile = ConstantAccelerationProfile.from_nodes(curves.s, b)
    switch_t = np.interp(curves.switches, profile.s, profile.t)
    result = finish("phase_plane", N, Status.OPTIMAL, profile, dyn, t0,
                    message=f"Heun integration, {len(b) - 1} steps", iterations=0,
                    enforced=[lim.name for lim in limits], steps=len(b) - 1,
                    switches=curves.switches.tolist(), switch_times=switch_t.tolist(),
                    curves=curves)
    raise_on_broken_limits(result, "within its integration steps", STEP_ADVICE)
    return result
