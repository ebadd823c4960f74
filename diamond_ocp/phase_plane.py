"""Phase-plane planner (Bobrow 1985, Shin & McKay 1985; paper Section 3): the independent
baseline of the optimiser. Plain numpy; it shares only the path coefficients with the CasADi
transcription.

At (s, b = ṡ²) the torque limits admit s̈ ∈ [α(s, b), β(s, b)] (eq. 6–7), non-empty below the
torque part of the MPVC; the joint-speed limit caps b at the velocity part (eq. 11). With
B(s) = min(b_max^τ, b_max^v) the MPVC in b:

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

from .coefficients import Coefficients, PathDynamics
from .mpvc import A2_ZERO, torque_b_max, velocity_b_max
from .profile import ConstantAccelerationProfile
from .result import Result, Status

STEPS_PER_INTERVAL = 100  # integration steps per grid interval N of the config


@dataclass(frozen=True)
class PhasePlaneCurves:
    """What the integration produced, for the phase-plane figure (all (M+1,) on s)."""

    s: np.ndarray
    b_cap: np.ndarray      # MPVC in b = ṡ²
    b_forward: np.ndarray
    b_backward: np.ndarray
    b: np.ndarray          # min(b_forward, b_backward)
    switches: np.ndarray   # s at the switching points (m)


def _acceleration_bounds(a2, a1, a0, tau_max):
    """Per node, the callables-free data of α(b), β(b): lists of (slope, offset) pairs.

    For joint i with a2_i ≠ 0: s̈ ≤ (±τ_max − a0_i)/a2_i − (a1_i/a2_i) b (upper if a2 > 0).
    Returned as arrays (n, 2) of upper-bound offsets/slopes and lower-bound ones, with
    ±inf where a2_i = 0 (that joint bounds b only).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = a2 > A2_ZERO
        neg = a2 < -A2_ZERO
        up_off = np.where(pos, (tau_max - a0) / a2, np.where(neg, (-tau_max - a0) / a2, np.inf))
        lo_off = np.where(pos, (-tau_max - a0) / a2, np.where(neg, (tau_max - a0) / a2, -np.inf))
        slope = np.where(pos | neg, -a1 / a2, 0.0)
    return up_off, lo_off, slope


def _integrate(s, cap, off, slope, pick, direction):
    """Heun integration of b' = 2·pick_i(off_i + slope_i b) with b ≤ cap, from b = 0.

    direction +1 integrates from s[0] forwards, −1 from s[-1] backwards. Scalar loop on
    Python floats: M ~ 10⁴–10⁵ steps.
    """
    n = len(s)
    order = range(n) if direction > 0 else range(n - 1, -1, -1)
    idx = list(order)
    o0, o1 = off[:, 0].tolist(), off[:, 1].tolist()
    k0, k1 = slope[:, 0].tolist(), slope[:, 1].tolist()
    capl = cap.tolist()
    sl = s.tolist()
    out = [0.0] * n
    b = 0.0
    out[idx[0]] = 0.0

    def rate(j, bb):
        return 2.0 * pick(o0[j] + k0[j] * bb, o1[j] + k1[j] * bb)

    for m in range(1, n):
        j0, j1 = idx[m - 1], idx[m]
        h = sl[j1] - sl[j0]  # negative going backwards
        f0 = rate(j0, b)
        pred = min(b + h * f0, capl[j1])
        if pred < 0.0:
            pred = 0.0
        f1 = rate(j1, pred)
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


def phase_plane_curves(dyn: PathDynamics, steps: int) -> tuple[PhasePlaneCurves, Coefficients]:
    lim = dyn.problem.limits
    s = integration_grid(dyn, steps)
    c = dyn.at(s)
    b_tau, _ = torque_b_max(c, lim.tau_max)
    cap = np.minimum(b_tau, velocity_b_max(c, lim.qd_max))
    up_off, lo_off, slope = _acceleration_bounds(c.a2, c.a1, c.a0, lim.tau_max)
    bf = _integrate(s, cap, up_off, slope, min, +1)
    bb = _integrate(s, cap, lo_off, slope, max, -1)
    b = np.minimum(bf, bb)
    src = np.where(bf <= bb, 0, 1)
    switches = s[1:][np.diff(src) != 0]
    return PhasePlaneCurves(s=s, b_cap=cap, b_forward=bf, b_backward=bb, b=b,
                            switches=switches), c


def solve_phase_plane(problem, N: int, dyn: PathDynamics | None = None) -> Result:
    """Time-optimal profile by phase-plane integration (no jerk limit, see module doc)."""
    from .errors import InfeasibleError
    from .mpvc import check_static

    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    check_static(dyn)
    steps = STEPS_PER_INTERVAL * N
    curves, _ = phase_plane_curves(dyn, steps)
    b = curves.b
    inner = b[1:-1]
    if np.any(inner <= 0.0):
        k = int(np.argmax(inner <= 0.0)) + 1
        raise InfeasibleError(
            f"phase_plane: the path velocity drops to zero at s = {curves.s[k]:.4f} m: "
            "no motion along the path keeps the torque limits there", s=float(curves.s[k]))
    profile = ConstantAccelerationProfile.from_nodes(curves.s, b)
    solve_time = time.perf_counter() - t0
    return Result(method="phase_plane", N=N, status=Status.OPTIMAL,
                  traversal_time=profile.duration, solve_time=solve_time, profile=profile,
                  dynamics=dyn, message=f"Heun integration, {len(b) - 1} steps",
                  info={"steps": len(b) - 1, "switches": curves.switches.tolist(),
                        "curves": curves})
