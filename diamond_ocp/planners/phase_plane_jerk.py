"""Jerk-limited phase-plane planner: the project's own modification of the paper's method
(the paper's Section 5 is not available). Plain numpy; shares only the path coefficients.

Design, after the feed-rate planners of CNC practice (bidirectional scanning with
jerk-limited S-curves, e.g. Biagiotti & Melchiorri, *Trajectory Planning for Automatic
Machines and Robots*, 2008, §3.4) and in the spirit of switching points at zero path
acceleration:

1. The time-optimal profile without jerk limit, b*(s) (phase_plane.py), is the envelope:
   nothing faster is admissible.
2. Switching points are the local minima of b* (the corners' speed dips) and the two ends;
   at each the motion passes with s̈ = 0 (the ends at rest).
3. Between two switching points the motion is a jerk-limited double S-curve with s̈ = 0
   at both ends: jerk ±J ramps to an acceleration A_acc, a cruise at a peak speed v_p, jerk
   ramps to −A_dec and back to 0 — the jerk-bounded ramps of s̈.
4. Each segment's (v_p, A_acc, A_dec) is the fastest that keeps every torque and joint speed
   within its limit on a fine sampling of the segment (searched by bisection); where none
   exists, the speed at the switching points is lowered and the segment planned again;
   speeds the jerk limit cannot reach over a segment's length are lowered by forward and
   backward passes over the switching points.

The result is admissible by construction and check (never faster than the jerk-limited
optimum) but not optimal: the acceleration is constant on each ramp plateau where the
optimum would follow the torque limit, and s̈ = 0 is imposed at the switching points.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np

from ..coefficients import PathDynamics
from ..errors import InfeasibleError, SolverError
from ..limits import active_limits, by_name, measure
from ..mpvc import check_static
from ..profile import ConstantAccelerationProfile, ConstantJerkProfile
from ..result import Result, finish, raise_on_broken_limits
from ..status import Status
from .phase_plane import STEPS_PER_INTERVAL, phase_plane_curves, plane_limits

CHECK_RATE = 4000.0   # Hz: sampling of the feasibility check of each segment ...
# ... but at most this many samples per piece of constant jerk: the peak-speed bisection
# tries slow candidates whose cruise lasts seconds where the torque has little to spare
# over gravity (tau_max 4 N m on the battery task, 2.8 needed: 43 million samples, 9.7 s;
# at 3 N m it grew past 1.8 GB). A piece that long moves slowly; the verification
# (result.raise_on_broken_limits) checks the plan that is kept.
MAX_PIECE_SAMPLES = 2000
# A plan slower than this many times a lower bound of the optimum (the jerk-free optimum, or
# a rest-to-rest motion under the jerk limit alone: (32 L/J)^(1/3)) is no baseline: a
# SolverError. On the ten test task kinds the plans take 1.20–1.50 times the jerk-free
# optimum (1.57 and 1.69 at tau_max 4 and 3.5 N m on the battery task); at 3 N m (2.8
# needed against gravity) the S-curves crept to 815 s where the jerk-free optimum is 0.96 s.
COLLAPSE = 10.0
SPEED_BACKOFF = 0.97  # factor on a switching-point speed when no segment plan is feasible
A_MAX_SEARCH = 400.0  # m/s²: upper end of the acceleration bisection


def _ramp(dv: float, A: float, J: float):
    """(ramp time, plateau time, reached acceleration) to change speed by dv ≥ 0 with
    s̈ from 0 to 0 under |s̈| ≤ A, |s⃛| ≤ J."""
    if dv <= 0:
        return 0.0, 0.0, 0.0
    if dv * J >= A * A:
        return A / J, dv / A - A / J, A
    tj = np.sqrt(dv / J)
    return tj, 0.0, J * tj


def _distance(v0, vp, v1, A_acc, A_dec, J):
    tj1, tp1, _ = _ramp(vp - v0, A_acc, J)
    tj2, tp2, _ = _ramp(vp - v1, A_dec, J)
    return 0.5 * (v0 + vp) * (2 * tj1 + tp1) + 0.5 * (vp + v1) * (2 * tj2 + tp2)


def segment_pieces(D, v0, v1, v_cap, A_acc, A_dec, J):
    """Durations and jerks of the fastest double S over D from v0 to v1 (s̈ = 0 at both
    ends), peak speed ≤ v_cap; None if v0 → v1 does not fit in D."""
    lo = max(v0, v1)
    if _distance(v0, lo, v1, A_acc, A_dec, J) > D * (1 + 1e-12):
        return None
    if _distance(v0, v_cap, v1, A_acc, A_dec, J) <= D:
        vp = v_cap
    else:
        hi = v_cap
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _distance(v0, mid, v1, A_acc, A_dec, J) <= D else (lo, mid)
        vp = lo
    tj1, tp1, _ = _ramp(vp - v0, A_acc, J)
    tj2, tp2, _ = _ramp(vp - v1, A_dec, J)
    tc = max(D - _distance(v0, vp, v1, A_acc, A_dec, J), 0.0) / vp if vp > 0 else 0.0
    durations = [tj1, tp1, tj1, tc, tj2, tp2, tj2]
    jerks = [J, 0.0, -J, 0.0, -J, 0.0, J]
    return [(h, j) for h, j in zip(durations, jerks) if h > 0]


def _feasible(dyn, limits, s0, v0, pieces, s1) -> bool:
    """Whether the pieces keep every limit on a CHECK_RATE sampling."""
    prof = ConstantJerkProfile.from_pieces(s0, v0, pieces, s1)
    t = _check_times([h for h, _ in pieces], prof.duration)
    ss, sd, sdd, _ = prof.sample(t)
    return measure(limits, dyn.at(ss), sd, sdd).worst_ratio() <= 1.0


def _check_times(durations, total: float) -> np.ndarray:
    """The times of a segment's feasibility check: CHECK_RATE on each piece of constant
    jerk (at least 8 samples, at most MAX_PIECE_SAMPLES), the pieces' ends included."""
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    edges[-1] = total
    counts = [int(min(max((b - a) * CHECK_RATE, 8), MAX_PIECE_SAMPLES))
              for a, b in itertools.pairwise(edges)]
    parts = [np.linspace(a, b, n + 1)[:-1]
             for (a, b), n in zip(itertools.pairwise(edges), counts)]
    return np.concatenate(parts + [edges[-1:]])


def _plan_segment(dyn, limits, s0, s1, v0, v1, v_cap, J):
    """The fastest feasible pieces for one segment, or None."""
    D = s1 - s0

    def best_for(A_acc, A_dec):
        pieces = segment_pieces(D, v0, v1, v_cap, A_acc, A_dec, J)
        if pieces is None:
            return None
        if _feasible(dyn, limits, s0, v0, pieces, s1):
            return pieces
        # lower the peak speed until feasible (or down to the boundary speeds)
        lo, hi = max(v0, v1), _peak(pieces, v0)
        found = None
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            p = segment_pieces(D, v0, v1, mid, A_acc, A_dec, J)
            if p is not None and _feasible(dyn, limits, s0, v0, p, s1):
                found, lo = p, mid
            else:
                hi = mid
        return found

    def duration(p):
        return sum(h for h, _ in p)

    best = None
    for A in np.geomspace(A_MAX_SEARCH, 1.0, 14):
        p = best_for(A, A)
        if p is not None and (best is None or duration(p) < duration(best)):
            best = p
    return best


def _peak(pieces, v0):
    v, a, top = v0, 0.0, v0
    for h, j in pieces:
        v, a = v + a * h + j * h**2 / 2, a + j * h
        top = max(top, v)
    return top


MINIMUM_WINDOW = 0.02  # a speed dip counts if it is the lowest within ±2 % of the path


def switching_points(s, b):
    """Indices of the local minima of b* inside the path (the speed dips), ends excluded;
    a minimum counts if b* is lowest there within ±MINIMUM_WINDOW·L (integration noise
    and shallow wiggles are not switching points)."""
    inner = np.flatnonzero((b[1:-1] < b[:-2]) & (b[1:-1] <= b[2:])) + 1
    w = MINIMUM_WINDOW * (s[-1] - s[0])
    keep = [i for i in inner if b[i] > 0
            and b[i] <= np.min(b[(s >= s[i] - w) & (s <= s[i] + w)])]
    return np.array(keep, dtype=int)


def solve_phase_plane_jerk(problem, N: int, dyn: PathDynamics | None = None) -> Result:
    """The jerk-limited S-curve plan between the switching points (module docstring)."""
    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    limits = plane_limits(problem)
    check_static(dyn, limits)
    J = by_name(active_limits(problem.limits), "jerk").bound
    curves, _ = phase_plane_curves(dyn, STEPS_PER_INTERVAL * N, limits)
    s_f, b = curves.s, curves.b
    idx = switching_points(s_f, b)
    s_sw = np.concatenate([[0.0], s_f[idx], [dyn.length]])
    v_sw = np.concatenate([[0.0], np.sqrt(b[idx]), [0.0]])
    seg_cap = [float(np.sqrt(np.max(b[(s_f >= a) & (s_f <= c)])))
               for a, c in zip(s_sw[:-1], s_sw[1:])]
    plans = None
    for _ in range(200):
        # forward and backward passes: a jerk-limited change of speed must fit each segment
        for k in range(len(s_sw) - 1):
            D = s_sw[k + 1] - s_sw[k]
            while segment_pieces(D, v_sw[k], v_sw[k + 1], max(seg_cap[k], v_sw[k], v_sw[k + 1]),
                                 A_MAX_SEARCH, A_MAX_SEARCH, J) is None:
                hi_k = k + 1 if v_sw[k + 1] > v_sw[k] else k
                v_sw[hi_k] *= SPEED_BACKOFF
        plans = []
        for k in range(len(s_sw) - 1):
            cap = max(seg_cap[k], v_sw[k], v_sw[k + 1])
            p = _plan_segment(dyn, limits, s_sw[k], s_sw[k + 1], v_sw[k], v_sw[k + 1], cap, J)
            if p is None:
                # lower the faster interior end of the segment and start again
                ends = [i for i in (k, k + 1) if 0 < i < len(s_sw) - 1]
                if not ends:
                    raise InfeasibleError(
                        "phase_plane: no jerk-limited S-curve fits between s = "
                        f"{s_sw[k]:.4f} and {s_sw[k + 1]:.4f} m", s=float(s_sw[k]))
                i = max(ends, key=lambda i: v_sw[i])
                v_sw[i] *= SPEED_BACKOFF
                plans = None
                break
            plans.append(p)
        if plans is not None:
            break
    if plans is None:
        raise InfeasibleError("phase_plane: the jerk-limited planner did not find a plan")
    parts = [ConstantJerkProfile.from_pieces(s_sw[k], v_sw[k], p, s_sw[k + 1])
             for k, p in enumerate(plans)]
    v = np.concatenate([parts[0].v] + [q.v[1:] for q in parts[1:]])
    a = np.concatenate([parts[0].a] + [q.a[1:] for q in parts[1:]])
    v[-1] = a[-1] = 0.0
    prof = ConstantJerkProfile(s=np.concatenate([parts[0].s] + [q.s[1:] for q in parts[1:]]),
                               v=v, a=a, h=np.concatenate([q.h for q in parts]))
    result = finish("phase_plane", N, Status.OPTIMAL, prof, dyn, t0,
                    message=f"jerk-limited S-curves between {len(s_sw)} switching points",
                    iterations=0, enforced=[lim.name for lim in limits] + ["jerk"],
                    switches=s_sw.tolist(), switch_speeds=v_sw.tolist(), curves=curves,
                    jerk_limited=True)
    raise_on_broken_limits(result, "on its S-curves", "raise solver.N")
    bound = max(ConstantAccelerationProfile.from_nodes(s_f, b).duration,
                (32.0 * dyn.length / J) ** (1.0 / 3.0))
    if result.traversal_time > COLLAPSE * bound:
        failed = dataclasses.replace(result, status=Status.FAILED)
        raise SolverError(
            f"phase_plane: the jerk-limited S-curves found only a plan of "
            f"{result.traversal_time:.4g} s, {result.traversal_time / bound:.0f} times a lower "
            f"bound of the optimum ({bound:.4g} s: the jerk-free optimum, or the jerk alone "
            "over the path): where the limits leave little to spare its S-curves between "
            "switching points cannot follow the envelope (try the jerk method)",
            result=failed)
    return result
