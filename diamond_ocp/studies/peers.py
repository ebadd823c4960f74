"""Baselines the benchmark compares against: an industrial S-curve and toppra.

Both read the same path and the same torque coefficients as the planners and produce a
profile that the same Result/resampling code checks at 1 kHz.
"""

from __future__ import annotations

import time

import numpy as np

from ..coefficients import PathDynamics
from ..limits import active_limits, measure
from ..mpvc import mpvc
from ..planners.phase_plane_jerk import segment_pieces
from ..profile import ConstantAccelerationProfile, ConstantJerkProfile
from ..result import Result
from ..status import Status

PLANE_ORDERS = 2  # the peers keep the limits of order ≤ 2 (the S-curve also its own jerk)


def _plane_limits(problem):
    return tuple(lim for lim in active_limits(problem.limits) if lim.order <= PLANE_ORDERS)

# --- industrial baseline: 7-segment S-curve in s -----------------------------------------


def s_curve(L: float, v: float, a: float, j: float) -> ConstantJerkProfile:
    """The fastest rest-to-rest motion over L with |ṡ| ≤ v, |s̈| ≤ a, |s⃛| ≤ j (double S;
    the peak speed is lowered if L is too short to reach v)."""
    return ConstantJerkProfile.from_pieces(0.0, 0.0, segment_pieces(L, 0.0, 0.0, v, a, a, j), L)


def _feasible(dyn, profile, limits, rate=1000.0) -> bool:
    """Whether a profile keeps every limit at every sample at ``rate`` Hz."""
    t = np.concatenate([np.arange(0, profile.duration, 1 / rate), [profile.duration]])
    s, sd, sdd, _ = profile.sample(t)
    return measure(limits, dyn.at(s), sd, sdd).worst_ratio() <= 1.0


def solve_s_curve(problem, jerk_max: float | None = None, n_speeds: int = 24,
                  dyn: PathDynamics | None = None) -> Result:
    """What a standard controller gets: constant path-speed, -acceleration and -jerk limits,
    the fastest (v, a) for which torques and joint speeds hold at every 1 kHz sample.

    For each of n_speeds candidate speeds up to the lowest MPVC value the largest feasible
    acceleration is found by bisection; the fastest of those S-curves is returned.
    """
    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    lim = problem.limits
    limits = _plane_limits(problem)
    J = jerk_max or lim.jerk_max or 1e4
    m = mpvc(dyn.fine, limits)
    v_top = float(np.min(m.sd_max[1:-1]))
    best = None
    for v in np.linspace(v_top / n_speeds, v_top, n_speeds):
        lo, hi = 0.0, 200.0
        if _feasible(dyn, s_curve(dyn.length, v, hi, J), limits):
            lo = hi
        else:
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                if mid > 0 and _feasible(dyn, s_curve(dyn.length, v, mid, J), limits):
                    lo = mid
                else:
                    hi = mid
        if lo > 0:
            prof = s_curve(dyn.length, v, lo, J)
            if best is None or prof.duration < best[0].duration:
                best = (prof, v, lo)
    if best is None:
        raise RuntimeError("no feasible S-curve found")
    prof, v, a = best
    return Result(method="s_curve", N=len(prof.h), status=Status.OPTIMAL,
                  traversal_time=prof.duration, solve_time=time.perf_counter() - t0,
                  profile=prof, dynamics=dyn, message=f"v={v:.4g} m/s, a={a:.4g} m/s^2, j={J:g}",
                  info={"v": v, "a": a, "j": J},
                  enforced=tuple(x.name for x in limits) + ("jerk",))


# --- toppra with our path and coefficients ----------------------------------------------


def toppra_available() -> bool:
    try:
        import toppra  # noqa: F401
    except ImportError:
        return False
    return True


def solve_toppra(problem, N: int, scheme: str = "interpolation",
                 dyn: PathDynamics | None = None) -> Result:
    """toppra (seidel solver) on the joint-space path q(s) of our model, with our torque
    coefficients a2, a1, a0 as its canonical linear constraint and our q'(s) for the joint
    speed; constant-acceleration output on N uniform grid intervals."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    from toppra.interpolator import AbstractGeometricPath

    t0 = time.perf_counter()
    dyn = dyn or PathDynamics(problem)
    lim = problem.limits
    L = dyn.length

    class JointPath(AbstractGeometricPath):
        def __call__(self, ss, order=0):
            c = dyn.at(np.atleast_1d(ss))
            out = (c.q, c.q_s, c.q_ss)[order] if order < 3 else dyn.q_sss(np.atleast_1d(ss))
            return out if np.ndim(ss) else out[0]

        @property
        def dof(self):
            return 2

        @property
        def path_interval(self):
            return np.array([0.0, L])

    class Torque(constraint.LinearConstraint):
        def __init__(self, discretization):
            super().__init__()
            self.dof = 2
            self.set_discretization_type(discretization)
            self.identical = True

        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            c = dyn.at(gridpoints)
            F = np.vstack([np.eye(2), -np.eye(2)])
            g = np.full(4, lim.tau_max)
            if self.discretization_type == constraint.DiscretizationType.Collocation:
                return c.a2, c.a1, c.a0, F, g, None, None
            return constraint.canlinear_colloc_to_interpolate(
                c.a2, c.a1, c.a0, F, g, None, None, gridpoints, identical=True)

    disc = (constraint.DiscretizationType.Interpolation if scheme == "interpolation"
            else constraint.DiscretizationType.Collocation)
    cons = [Torque(disc)]
    if lim.qd_max is not None:
        cons.append(constraint.JointVelocityConstraint(np.array([[-lim.qd_max, lim.qd_max]] * 2)))
    grid = np.linspace(0.0, L, N + 1)
    instance = algo.TOPPRA(cons, JointPath(), gridpoints=grid, solver_wrapper="seidel",
                           parametrizer="ParametrizeConstAccel")
    out = instance.compute_parameterization(0, 0)
    sd = out[1]
    solve_time = time.perf_counter() - t0
    if sd is None:
        raise RuntimeError("toppra found no parametrisation")
    b = np.maximum(np.asarray(sd, dtype=float) ** 2, 0.0)
    b[[0, -1]] = 0.0
    prof = ConstantAccelerationProfile.from_nodes(grid, b)
    return Result(method=f"toppra_{scheme}", N=N, status=Status.OPTIMAL,
                  traversal_time=prof.duration, solve_time=solve_time, profile=prof,
                  dynamics=dyn, message="seidel", enforced=("torque", "joint_speed"))
