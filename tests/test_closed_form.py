"""Planners against closed-form optima (double integrator) and the time-scaling law."""

import numpy as np
import pytest

from diamond_ocp.planners.convex import solve_convex
from diamond_ocp.planners.jerk import solve_jerk
from diamond_ocp.planners.phase_plane import solve_phase_plane

from .fakes import ConstantDynamics


@pytest.mark.parametrize("qd_max", [None, 6.0])
def test_convex_matches_bang_bang(battery, qd_max):
    problem = battery.replace(limits={"qd_max": qd_max, "jerk_max": None}, solver={"method": "convex"})
    dyn = ConstantDynamics(problem)
    T_exact = dyn.closed_form_time()
    r = solve_convex(problem, 200, dyn=dyn)
    # the jump of s'' at a switch is spread over one interval: O(1/N^2) relative
    assert abs(r.traversal_time / T_exact - 1) < 5e-5
    d = r.sample(2000)
    assert np.max(np.abs(d["tau1"])) <= problem.limits.tau_max * (1 + 1e-6)


@pytest.mark.parametrize("qd_max", [None, 6.0])
def test_phase_plane_matches_bang_bang(battery, qd_max):
    problem = battery.replace(limits={"qd_max": qd_max, "jerk_max": None}, solver={"method": "convex"})
    dyn = ConstantDynamics(problem)
    r = solve_phase_plane(problem, 50, dyn=dyn)
    # b is linear in s between switches here, which Heun's rule integrates exactly
    assert abs(r.traversal_time / dyn.closed_form_time() - 1) < 1e-9


def test_jerk_matches_closed_form_s_curve(battery):
    """Double integrator with |s''| <= A, |s'''| <= J, rest to rest, no speed limit.

    The optimum is the S-curve without cruise: per half, a jerk ramp of tj = A/J, a hold of
    ta at A and a release ramp; v_peak = A (tj + ta), half distance v_peak (2 tj + ta)/2.
    ta follows from the distance L by bisection (L is long enough for A to be reached).
    """
    J = 2000.0
    problem = battery.replace(limits={"qd_max": None, "jerk_max": J})
    dyn = ConstantDynamics(problem)
    A = problem.limits.tau_max / dyn.m
    # symmetric S-curve without cruise: ramps of tj = A/J, constant-acceleration time ta each
    # half; distance = 2 * v_peak * (tj + ta/2 ... ) -> solve for ta by bisection on distance
    tj = A / J

    def distance(ta):
        # accelerate: jerk tj, hold ta, release tj; v_peak = A (tj + ta); by symmetry the
        # distance of the accelerating half is v_peak * T_half / 2, T_half = 2 tj + ta
        v_peak = A * (tj + ta)
        return 2 * v_peak * (2 * tj + ta) / 2

    lo, hi = 0.0, 1.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if distance(mid) < dyn.L else (lo, mid)
    ta = 0.5 * (lo + hi)
    T_exact = 2 * (2 * tj + ta)
    r = solve_jerk(problem, 200, dyn=dyn)
    assert ta > 0  # the acceleration limit is reached
    # the corners of s''(t) fall inside intervals: 5.6e-5 measured at N = 200
    assert abs(r.traversal_time / T_exact - 1) < 2e-4
    d = r.sample(5000)
    assert np.max(np.abs(d["sddd"])) <= J * (1 + 1e-6)
    assert abs(d["sdd"][0]) < 1e-9 and abs(d["sdd"][-1]) < 1e-9


@pytest.mark.parametrize("k", [0.5, 2.0])
def test_time_scaling_law(battery, k):
    """With g = 0, scaling tau_max by k^2 and qd_max by k divides T by k exactly."""
    base = battery.replace(robot={"g": 0.0}, limits={"jerk_max": None}, solver={"method": "convex"})
    scaled = base.replace(limits={"tau_max": base.limits.tau_max * k**2,
                                  "qd_max": base.limits.qd_max * k})
    for solver in (solve_convex, solve_phase_plane):
        t0 = solver(base, 200).traversal_time
        t1 = solver(scaled, 200).traversal_time
        assert abs(t1 * k / t0 - 1) < 1e-6, solver.__name__  # solver tolerance
