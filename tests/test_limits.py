"""Limits as objects (diamond_ocp/limits.py): the platform speed and acceleration limits in
every method against closed forms and an independent check on the CSV; the canonical rows
against the model; the one check of a sampled profile."""

import numpy as np
import pytest

from diamond_ocp import limits as L
from diamond_ocp.coefficients import PathDynamics
from diamond_ocp.io import read_trajectory, write_outputs
from diamond_ocp.mpvc import AccelerationRows
from diamond_ocp.plan import solve
from diamond_ocp.planners.convex import solve_convex
from diamond_ocp.planners.jerk import solve_jerk
from diamond_ocp.planners.phase_plane import solve_phase_plane

from .fakes import ConstantDynamics

LIMIT_TOL = 5e-3  # every limit within 0.5 % at every CSV row (the project's bar)


def _straight(battery, **limits):
    """A straight line on which only the platform limits bind: the fake's torque
    τ = 0.5 s̈ against tau_max = 1e4 allows s̈ ≤ 2e4 m/s², no joint-speed limit."""
    base = {"tau_max": 1e4, "qd_max": None, "jerk_max": None}
    problem = battery.replace(limits={**base, **limits}, solver={"method": "convex"})
    return problem, ConstantDynamics(problem)


@pytest.mark.parametrize("V", [None, 1.2])
def test_accel_and_speed_limits_match_the_closed_form(battery, V):
    """Rest to rest over L with ‖r̈‖ ≤ A and ‖ṙ‖ ≤ V on a straight line (f' a unit vector,
    f'' = 0): bang-bang T = 2 √(L/A), or bang-cruise-bang T = L/V + V/A."""
    A = 15.0
    problem, dyn = _straight(battery, accel_max=A, speed_max=V)
    L_ = dyn.L
    T_exact = 2 * np.sqrt(L_ / A) if V is None or L_ <= V * V / A else L_ / V + V / A
    # convex: the switch of s̈ is spread over one interval, O(1/N²), and the limits hold
    # between the nodes to its back-off tolerance (0.2 %); the phase plane integrates a b
    # linear in s between switches exactly and keeps the limits at every step
    for solver, N, tol, excess in ((solve_convex, 200, 5e-5, 2e-3),
                                   (solve_phase_plane, 50, 1e-9, 1e-9)):
        r = solver(problem, N, dyn=dyn)
        assert abs(r.traversal_time / T_exact - 1) < tol, (solver.__name__, r.traversal_time)
        d = r.sample(2000)
        assert np.max(np.hypot(d["ax"], d["ay"])) <= A * (1 + excess)
        if V is not None:
            assert np.max(np.hypot(d["vx"], d["vy"])) <= V * (1 + excess)


def test_accel_limit_with_a_jerk_limit_matches_the_s_curve(battery):
    """With |s⃛| ≤ J too, the optimum is the symmetric S-curve without cruise (ramps A/J,
    constant-acceleration time ta by bisection on the distance)."""
    A, J = 15.0, 2000.0
    problem, dyn = _straight(battery, accel_max=A, jerk_max=J)
    tj = A / J

    def distance(ta):
        return A * (tj + ta) * (2 * tj + ta)

    lo, hi = 0.0, 1.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if distance(mid) < dyn.L else (lo, mid)
    T_exact = 2 * (2 * tj + 0.5 * (lo + hi))
    r = solve_jerk(problem, 200, dyn=dyn)
    assert abs(r.traversal_time / T_exact - 1) < 2e-4  # as the torque S-curve test
    d = r.sample(5000)
    assert np.max(np.hypot(d["ax"], d["ay"])) <= A * (1 + 1e-5)


@pytest.fixture(scope="module")
def cartesian(battery):
    """The battery task with a gripper acceleration limit and a platform speed limit that
    both bind (the unconstrained convex optimum reaches ~45 m/s² and ~2.6 m/s)."""
    return battery.replace(limits={"accel_max": 20.0, "speed_max": 1.6})


@pytest.mark.parametrize("method", ["convex", "jerk", "phase_plane", "phase_plane_jerk"])
def test_cartesian_limits_hold_on_the_csv(cartesian, method, tmp_path):
    """Every method keeps ‖a‖ ≤ accel_max and ‖v‖ ≤ speed_max at every row of the CSV,
    measured from its own columns (ax, ay, vx, vy), and the optimal ones use them (within
    2 %; the jerk-limited phase plane, a heuristic, need not)."""
    no_jerk = cartesian.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    problem = no_jerk if method in ("convex", "phase_plane") else cartesian
    r = solve(problem, method.replace("_jerk", ""), 200)
    write_outputs(r, tmp_path, plots=False)
    d = read_trajectory(tmp_path / "trajectory.csv")
    lim = problem.limits
    acc = np.hypot(d["ax"], d["ay"])
    spd = np.hypot(d["vx"], d["vy"])
    assert np.max(acc) <= lim.accel_max * (1 + LIMIT_TOL), (method, np.max(acc))
    assert np.max(spd) <= lim.speed_max * (1 + LIMIT_TOL), (method, np.max(spd))
    if method in ("convex", "phase_plane"):  # the optimum rides both limits
        assert np.max(spd) >= 0.98 * lim.speed_max, method
        assert np.max(acc) >= 0.98 * lim.accel_max, method
    if method == "jerk":  # at jerk 1000 m/s³ the speed limit binds, not the acceleration
        assert np.max(spd) >= 0.98 * lim.speed_max, method
    # the CSV's acceleration is the model's: recomputed from the path derivatives
    c = r.dynamics.at(d["s"])
    a_model = c.f_s * d["sdd"][:, None] + c.f_ss * (d["sd"] ** 2)[:, None]
    np.testing.assert_allclose(a_model, np.column_stack([d["ax"], d["ay"]]), atol=1e-6)
    s = r.summary()
    assert abs(s["peak_acceleration"] - np.max(acc)) <= 0.01 * lim.accel_max
    assert "limits.accel_max" in s["enforced_limits"] and s["warnings"] == []


def test_cartesian_limits_cost_time_and_are_euclidean(cartesian, battery):
    """The limits slow the motion down, and the acceleration limit is on the norm, not per
    axis: in the corners both components are large at once."""
    free = battery.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    held = cartesian.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    t_free, r = solve(free).traversal_time, solve(held)
    assert r.traversal_time > t_free * 1.05
    d = r.sample(4000)
    A = held.limits.accel_max
    acc = np.hypot(d["ax"], d["ay"])
    # somewhere the norm is at the limit with both components well away from zero: a
    # per-axis limit would allow up to √2 A there (the CSV test bounds the norm by A)
    diagonal = (acc >= 0.98 * A) & (np.abs(d["ax"]) > 0.2 * A) & (np.abs(d["ay"]) > 0.2 * A)
    assert np.any(diagonal)


@pytest.mark.parametrize("kind", L.KINDS)
def test_rows_equal_the_model_quantity(battery, kind):
    """Each limit's canonical row value equals the quantity it limits, computed directly
    from the model along the path (torque from the inverse dynamics, speeds and
    accelerations from the path derivatives, jerks by finite differences in time)."""
    dyn = PathDynamics(battery)
    s = np.linspace(0.004, dyn.length - 0.004, 23)
    s = s[np.min(np.abs(s[:, None] - dyn.path.joints[None, :]), axis=1) > 1e-3]
    sd, sdd, sddd = 1.3, -7.0, 900.0
    c = dyn.at(s, third=True)
    value = kind(1.0).values(c, np.full(len(s), sd), np.full(len(s), sdd),
                             np.full(len(s), sddd))
    n = len(s)
    v = c.f_s * sd
    a = c.f_s * sdd + c.f_ss * sd**2
    if kind is L.Torque:
        tau = np.asarray(dyn.model.inverse_dynamics(c.f.T, v.T, a.T)).T
        ref = np.abs(tau)
    elif kind is L.JointSpeed:
        ref = np.abs(c.q_s * sd)
    elif kind is L.PlatformSpeed:
        ref = np.linalg.norm(v, axis=1)[:, None]
    elif kind is L.PlatformAcceleration:
        ref = np.linalg.norm(a, axis=1)[:, None]
    elif kind is L.PathJerk:
        ref = np.full((n, 1), sddd)
    else:  # joint jerk, torque rate: d/dt of q̈, τ along s(t) with constant s⃛ (FD in t)
        h = 2e-6

        def quantity(t):
            st = s + sd * t + sdd * t**2 / 2 + sddd * t**3 / 6
            sd_t, sdd_t = sd + sdd * t + sddd * t**2 / 2, sdd + sddd * t
            ct = dyn.at(st)
            if kind is L.JointJerk:
                return ct.q_s * sdd_t + ct.q_ss * sd_t**2
            return ct.torque(sdd_t, sd_t**2)

        ref = np.abs((quantity(h) - quantity(-h)) / (2 * h))
    # the central difference in t (jerk levels) errs by ~h² times the next derivative:
    # up to ~1e-6 of the value in the corners at h = 2e-6 s; the other kinds are exact to
    # rounding
    rtol = 1e-5 if kind in (L.JointJerk, L.TorqueRate) else 1e-9
    np.testing.assert_allclose(value, ref, rtol=rtol, atol=rtol * np.max(ref))


def test_check_profile_finds_an_excess_between_the_nodes(battery):
    """The one limit check (limits.check_profile) measures inside the intervals: a coarse
    convex solve keeps the torque at its nodes but breaks it in between, and the check
    sees what the nodes do not."""
    problem = battery.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    r = solve_convex(problem, 12, backoff=False)
    torque = L.Torque(problem.limits.tau_max)
    chk = L.check_profile([torque], r.dynamics, r.profile, 8)
    at_nodes = np.max(torque.values(r.dynamics.at(r.profile.s), np.sqrt(r.profile.b),
                                    r.profile.a)) / torque.bound
    inside = float(np.max(chk.ratio(torque)))
    assert at_nodes <= 1 + 1e-6 < inside
    per = chk.per_interval(torque, len(r.profile.dt))
    assert per.shape == (len(r.profile.dt), 2) and np.max(per) == inside


@pytest.mark.parametrize("accel_max", [None, 30.0])
def test_static_ok_alone_is_b_maxs(battery, accel_max):
    """AccelerationRows.static_ok (a warm solve's static check) answers as b_max's second
    output, to the point, with scalar rows only and with the platform acceleration's norm
    rows: on a torque limit at the median of gravity's torque along the path, so that b = 0
    is admissible at some points and not at others."""
    dyn = PathDynamics(battery)
    c = dyn.at(np.linspace(0.0, dyn.length, 801))
    tau = float(np.median(np.max(np.abs(c.a0), axis=1)))
    limits = [L.Torque(tau)] + ([L.PlatformAcceleration(accel_max)] if accel_max else [])
    rows = AccelerationRows.of(c, limits)
    _, ok = rows.b_max()
    assert 0 < np.sum(ok) < len(ok)
    np.testing.assert_array_equal(rows.static_ok(), ok)


def test_column_reductions_are_numpys():
    """The minima and maxima over a short axis (the MPVC's, the check's), as elementwise
    ones: numpy's reductions with an initial value, to the bit, with NaN, ±inf, one column
    and none."""
    rng = np.random.default_rng(2)
    for k in (0, 1, 2, 5):
        a = rng.normal(size=(50, k))
        if k:
            a[3, 0], a[7, -1], a[9, 0] = np.nan, np.inf, -np.inf
        for init in (np.inf, -np.inf, 0.0):
            np.testing.assert_array_equal(L.min_cols(a, init),
                                          np.min(a, axis=1, initial=init))
            np.testing.assert_array_equal(L.max_cols(a, init),
                                          np.max(a, axis=1, initial=init))


def test_check_profiles_grouping_by_interval_is_the_sorted_one(battery):
    """check_profile knows which interval each sample is in and hands the grouping to the
    Check: per_interval and worst_per_interval are those of the Check's own sort (the
    same maxima, to the bit), with and without extra sample times."""
    import dataclasses
    problem = battery.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    r = solve_convex(problem, 40, backoff=False)
    limits = [L.Torque(problem.limits.tau_max), L.JointSpeed(problem.limits.qd_max)]
    n = len(r.profile.dt)
    for extra in ((), r.profile.t[3:6] + 1e-4):
        chk = L.check_profile(limits, r.dynamics, r.profile, 8, extra_t=extra)
        assert (chk.grouping is None) == bool(len(extra))
        sorted_ = dataclasses.replace(chk, grouping=None)
        for lim in limits:
            np.testing.assert_array_equal(chk.per_interval(lim, n),
                                          sorted_.per_interval(lim, n))
            np.testing.assert_array_equal(chk.worst_per_interval(lim, n),
                                          np.max(sorted_.per_interval(lim, n), axis=1))


def test_scalar_values_are_the_general_forms(battery):
    """Limit.values of the scalar limits (on (n, m) arrays, |x| for √(x²)) to the bit of the
    general form (the sum of coefficient times monomial on (n, m, d), the norm over d), for
    every kind, with a zero and a negative zero in the path state."""
    dyn = PathDynamics(battery)
    c = dyn.at(np.linspace(0.0, dyn.length, 301), third=True)
    rng = np.random.default_rng(4)
    sd, sdd, sddd = rng.normal(size=301), 10 * rng.normal(size=301), 100 * rng.normal(size=301)
    sd[5], sdd[7] = 0.0, -0.0
    for kind in L.KINDS:
        lim = kind(1.0)
        total = 0.0
        for name, coef in lim.coefficients(c).items():
            total = total + coef * L.monomial(name, sd, sdd, sddd)[:, None, None]
        ref = np.sqrt(np.sum(np.square(total), axis=2))
        got = lim.values(c, sd, sdd, sddd)
        assert got.shape == ref.shape and np.array_equal(got.view(np.int64),
                                                         ref.view(np.int64)), kind.name


def test_squared_norms_are_numpys():
    """limits.squared_norms: Σ_d g² to the bit of numpy's sum over the last axis, for scalar
    rows (d = 1, where it skips the reduction) and vector rows, with NaN and inf."""
    rng = np.random.default_rng(5)
    for d in (1, 2, 3):
        g = rng.normal(size=(40, 2, d))
        g[3, 0, 0], g[5, 1, -1] = np.nan, np.inf
        ref = np.sum(g**2, axis=2)
        got = L.squared_norms(g)
        assert got.shape == ref.shape
        assert np.array_equal(got, ref, equal_nan=True)
