"""Jerk-limited solve: limits in time, rest with s'' = 0, convergence, ordering."""

import numpy as np
import pytest

from diamond_ocp.coefficients import PathDynamics
from diamond_ocp.errors import SolverError
from diamond_ocp.nlp.fast import FastSolver
from diamond_ocp.nlp.solvers import Solvers
from diamond_ocp.plan import Planner, solve
from diamond_ocp.planners import jerk as J

from .conftest import variants

from diamond_ocp.result import LIMIT_TOL  # every limit within 0.5 % at every CSV row

# The path jerk is a variable of the jerk NLP, held to jerk_max at the solver's tolerance:
# the sddd column keeps it to rounding; the difference quotient of s̈ at 1 kHz averages it.
JERK_TOL = 1e-6
JERK_FD_TOL = 1e-6


@pytest.fixture(scope="module")
def jerk_cases(battery):
    v = variants(battery)
    return {k: v[k] for k in ("battery", "right_to_left", "unequal_heights", "bigger_robot",
                              "heavy_payload_weak_motor")}


@pytest.fixture(scope="module")
def jerk_solved(jerk_cases):
    return {k: solve(p, "jerk", 200) for k, p in jerk_cases.items()}


def test_limits_on_the_resampled_trajectory(jerk_cases, jerk_solved):
    for name, r in jerk_solved.items():
        lim = jerk_cases[name].limits
        d = r.sample()
        assert np.max(np.abs([d["tau1"], d["tau2"]])) <= lim.tau_max * (1 + LIMIT_TOL), name
        assert np.max(np.abs([d["qd1"], d["qd2"]])) <= lim.qd_max * (1 + LIMIT_TOL), name
        assert np.max(np.abs(d["sddd"])) <= lim.jerk_max * (1 + JERK_TOL), name
        fd = np.diff(d["sdd"]) / np.diff(d["t"])
        assert np.max(np.abs(fd)) <= lim.jerk_max * (1 + JERK_FD_TOL), name
        # the first and last milliseconds too: the ends are at rest with s'' = 0
        for k in (0, -1):
            assert abs(d["sdd"][k]) < 1e-9 and abs(d["sd"][k]) < 1e-9, name
        assert abs(d["s"][-1] - r.dynamics.length) < 1e-12


def test_never_faster_than_convex(jerk_cases, jerk_solved):
    """The jerk optimum is slower than the convex one (both to the default tolerance), and
    its starting convex solve (the configured grid, no back-off, the tolerance of
    nlp.fast.MODES["convex_start"]) at most as long as the convex solve on the same grid,
    up to 1e-6 (2.1e-7 seen on the ten task kinds)."""
    for name, r in jerk_solved.items():
        tc = solve(jerk_cases[name], "convex", 200).traversal_time
        assert r.traversal_time >= tc * (1 - 1e-6), name
        fixed = jerk_cases[name].replace(solver={"tol": None})
        assert r.info["convex_time"] <= solve(fixed, "convex", 200).traversal_time * (1 + 1e-6)


def test_converges_with_N(battery):
    """N-convergence on fixed grids (no refinement) at the battery task: T_100 and T_200
    within 1.5e-4 and 7e-5 of T_800 (measured 1.1e-4 and 5.1e-5: the time grid resolves
    the jerk ramps, so the error is second order in the interval duration), and T
    decreasing with N."""
    fixed = battery.replace(solver={"tol": None})
    T = {N: solve(fixed, "jerk", N).traversal_time for N in (100, 200, 800)}
    assert 0 < T[200] / T[800] - 1 < 7e-5, T
    assert 0 < T[100] / T[800] - 1 < 1.5e-4, T


def test_monotone_in_jerk_max_and_convex_limit(battery):
    """T does not increase as jerk_max grows (up to the ~1e-4 discretisation noise at
    N = 200) and reaches the convex time within 0.2 % when jerk_max is very large."""
    Js = [500.0, 1000.0, 3000.0, 1e4, 1e5, 1e7]
    T = [solve(battery.replace(limits={"jerk_max": J}), "jerk", 200).traversal_time for J in Js]
    assert all(t2 <= t1 * (1 + 3e-4) for t1, t2 in zip(T[:-1], T[1:])), T
    tc = solve(battery, "convex", 200).traversal_time
    assert abs(T[-1] / tc - 1) < 2e-3


@pytest.mark.parametrize("name", ["battery",
                                  pytest.param("unequal_heights", marks=pytest.mark.slow)])
def test_agrees_with_time_domain_transcription(battery, name):
    """An independent formulation (tests/time_domain.py: uniform time grid, free T, states
    s, ṡ, s̈, coefficients at the symbolic s) gives the same optimum to solver.tol: the
    jerk method is held to tol = 1e-4, the time-domain solve at M = 400 is within 2e-5 of
    its M = 800 value (measured 1.1e-5 and 2.0e-5 apart on these tasks)."""
    from .time_domain import solve_time_domain

    problem = variants(battery)[name]
    r = solve(problem, "jerk", 200)
    T_td, status = solve_time_domain(r.dynamics, 400, r)
    assert status == "Solve_Succeeded"
    assert abs(r.traversal_time / T_td - 1) < problem.solver.tol, (r.traversal_time, T_td)


def test_optional_joint_jerk_and_torque_rate_limits(battery):
    """limits.joint_jerk_max and limits.tau_rate_max hold at the verified peaks (LIMIT_TOL)."""
    free = solve(battery, "jerk", 200)
    peaks = free.summary()
    for key, peak_key in (("joint_jerk_max", "peak_joint_jerk"),
                          ("tau_rate_max", "peak_torque_rate")):
        bound = 0.3 * peaks[peak_key]  # well below what the unconstrained solution uses
        r = solve(battery.replace(limits={key: bound}), "jerk", 200)
        s = r.summary()
        assert s[peak_key] <= bound * (1 + LIMIT_TOL), (key, s[peak_key], bound)
        assert r.traversal_time > free.traversal_time
        assert s["peak_torque_ratio"] <= 1 + LIMIT_TOL
        assert s["peak_jerk_ratio"] <= 1 + JERK_TOL


def test_third_derivatives_against_finite_differences(battery):
    from diamond_ocp.coefficients import PathDynamics

    dyn = PathDynamics(battery)
    s = np.linspace(0.003, dyn.length - 0.003, 37)
    far = np.min(np.abs(s[:, None] - dyn.path.joints[None, :]), axis=1) > 1e-4
    s = s[far]
    h = 1e-6
    fd = (dyn.at(s + h).q_ss - dyn.at(s - h).q_ss) / (2 * h)
    np.testing.assert_allclose(dyn.q_sss(s), fd, rtol=1e-4, atol=1e-2)
    a2_s, a1_s, a0_s = dyn.torque_terms_s(s)
    cp, cm = dyn.at(s + h), dyn.at(s - h)
    for exact, name in ((a2_s, "a2"), (a1_s, "a1"), (a0_s, "a0")):
        fd = (getattr(cp, name) - getattr(cm, name)) / (2 * h)
        np.testing.assert_allclose(exact, fd, rtol=1e-4, atol=1e-4 * np.max(np.abs(exact)))


def test_summary_reports_active_constraints(battery):
    r = solve(battery, "jerk", 200)
    act = r.summary()["active_constraints"]
    frac = act["fraction_of_time"]
    assert set(frac) == {"tau1", "tau2", "qd1", "qd2", "jerk"}
    assert frac["jerk"] > 0.5  # a jerk-dominated motion at jerk_max = 1000 m/s^3
    for run in act["intervals"]:
        assert 0 <= run["t_start"] <= run["t_end"] <= r.traversal_time
        assert run["constraint"] in frac


def test_jerk_start_inside_the_limits_keeps_the_solve_short(jerk_cases):
    """The slowed-down convex start (planners.jerk.START_TIME_SCALE) lets the fast solver
    finish on the configured grid without falling back to Ipopt, in few iterations (25–42
    on these tasks; Ipopt needs 23–37, and 108 on the battery task from the convex solution
    itself); a deterministic count, not a timing."""
    for name, problem in jerk_cases.items():
        r = solve(problem.replace(solver={"tol": None}), "jerk", 200)
        assert r.info["attempts"] == [("fast", "Solve_Succeeded", r.iterations)], name
        assert r.iterations < 60, (name, r.iterations)


@pytest.fixture(scope="module")
def sequenced(battery):
    """The battery task and the heavy-payload variant on fixed grids of 800 and 400
    intervals, the fast solver's sequenced solves (planners.jerk.solve_jerk_sequenced)."""
    tasks = {"battery": (battery, 800),
             "heavy_payload_weak_motor": (variants(battery)["heavy_payload_weak_motor"], 400)}
    return {k: (p.replace(solver={"tol": None}), n, Planner(nlp_solver="fast", cache=0)
                .solve(p.replace(solver={"tol": None}), "jerk", n)) for k, (p, n) in tasks.items()}


def test_grid_sequencing_reaches_the_cold_solves_optimum(sequenced):
    """A jerk solve on N ≥ SEQUENCE_MIN_N intervals starts warm from the solve on every
    SEQUENCE_FACTOR-th node of its grid: the same NLP from another start, so the same T as
    the cold solve on the same grid from the same convex start (measured ≤ 2.6e-10 apart
    at N ≥ 800 on twenty tasks; at N = 400 up to 9.1e-9, where the cold T was the one
    8.7e-9 from Ipopt's), in fewer iterations on the grid (deterministic counts)."""
    for name, (problem, n, r) in sequenced.items():
        assert r.info["coarse_start"]["N"] == n // J.SEQUENCE_FACTOR, name
        assert r.info["attempts"] == [("fast", "Solve_Succeeded", r.iterations)], name
        solvers, dyn = Solvers("fast"), PathDynamics(problem)
        start = J.JerkStart.of(problem, n, dyn, solvers)
        assert start.convex.N == n // J.SEQUENCE_FACTOR and len(start.grid) == n + 1
        seq = J.solve_jerk_sequenced(problem, start.grid, start, dyn, solvers)
        cold = J.solve_jerk_on(problem, start.grid, start, dyn, solvers)
        assert seq.traversal_time == r.traversal_time, name   # the planner's own path
        assert "coarse_start" not in cold.info
        assert abs(seq.traversal_time / cold.traversal_time - 1) < 2e-8, name
        assert seq.iterations < cold.iterations, (name, seq.iterations, cold.iterations)


def test_grid_sequencing_places_the_grid_as_well(sequenced, monkeypatch):
    """The sequenced solve's convex start on N / SEQUENCE_FACTOR intervals places the
    N-interval time grid as well as one on N: T within 2e-5 of the unsequenced planner's
    (convex start on N, cold jerk solve; measured up to 3.9e-6 apart at N = 800 and 1.3e-5
    at 400 on twenty tasks, where the fixed grids' own errors are 7e-6 and 3e-5 in the
    median), and within the jerk limit and torques on the resampled trajectory."""
    monkeypatch.setattr(J, "SEQUENCE_MIN_N", 10**9)
    for name, (problem, n, r) in sequenced.items():
        plain = Planner(nlp_solver="fast", cache=0).solve(problem, "jerk", n)
        assert plain.info["convex_time"] != r.info["convex_time"], name   # another start
        assert abs(r.traversal_time / plain.traversal_time - 1) < 2e-5, name
        d, lim = r.sample(), problem.limits
        assert np.max(np.abs(d["sddd"])) <= lim.jerk_max * (1 + JERK_TOL), name
        assert np.max(np.abs([d["tau1"], d["tau2"]])) <= lim.tau_max * (1 + LIMIT_TOL), name


def test_grid_sequencing_falls_back_to_the_cold_solve(sequenced, monkeypatch):
    """Where the coarse solve fails, the grid's solve is the cold one, and where the
    convex start fails on the coarse grid it is solved on the grid's N; Ipopt, the
    reference, always solves cold, also where it solves for a fast solver without its C
    kernel."""
    problem, n, r = sequenced["heavy_payload_weak_motor"]
    real = J.solve_jerk_on

    failed = []

    def coarse_fails(problem, grid, *args, **kwargs):
        if len(grid) - 1 < n:
            failed.append(len(grid) - 1)
            raise SolverError("forced coarse failure")
        return real(problem, grid, *args, **kwargs)

    monkeypatch.setattr(J, "solve_jerk_on", coarse_fails)
    cold = Planner(nlp_solver="fast", cache=0).solve(problem, "jerk", n)
    assert failed == [n // J.SEQUENCE_FACTOR] and "coarse_start" not in cold.info
    assert abs(cold.traversal_time / r.traversal_time - 1) < 2e-8
    seen = []
    monkeypatch.setattr(J, "solve_jerk_on", lambda problem, grid, *a, **k: (
        seen.append(len(grid) - 1), real(problem, grid, *a, **k))[1])
    ipopt = Planner(nlp_solver="ipopt", cache=0).solve(problem, "jerk", n)
    assert seen == [n] and "coarse_start" not in ipopt.info
    # a convex start that fails on the coarse grid is solved on the grid's N instead
    real_convex, tried = J.solve_convex, []

    def convex_fails_coarse(problem, N, *args, **kwargs):
        tried.append(N)
        if N < n:
            raise SolverError("forced coarse convex failure")
        return real_convex(problem, N, *args, **kwargs)

    monkeypatch.setattr(J, "solve_convex", convex_fails_coarse)
    r2 = Planner(nlp_solver="fast", cache=0).solve(problem, "jerk", n)
    assert tried == [n // J.SEQUENCE_FACTOR, n] and r2.info["coarse_start"]["N"] == n // 8
    monkeypatch.setattr(J, "solve_convex", real_convex)
    # nor where the fast solver has no C kernel (Ipopt then solves every NLP)
    seen.clear()
    monkeypatch.setattr(FastSolver, "available", property(lambda self: False))
    r = Planner(nlp_solver="fast", cache=0).solve(problem, "jerk", n)
    assert seen == [n] and r.nlp_solver == "ipopt" and "coarse_start" not in r.info


def test_grid_sequencing_solves_fine_grids_with_a_joint_jerk_limit(battery):
    """A joint-jerk limit at 0.3 times the peak of the solution without it (the 1 kHz
    difference quotient of θ̈ at N = 800: 50 855 rad/s³) on a fixed grid of 1600 intervals:
    sequenced, the fast solver's first attempt converges (24 iterations after 70 on the
    coarse grid, 0.3 s); cold, both of its option sets failed (the line search, 163 and
    176 iterations) and Ipopt needed 400 + 1772 iterations, 501 s. max_iter caps a
    regression's Ipopt attempts."""
    problem = battery.replace(limits={"joint_jerk_max": 0.3 * 50855.0},
                              solver={"tol": None, "max_iter": 300})
    r = Planner(nlp_solver="fast", cache=0).solve(problem, "jerk", 1600)
    assert r.info["attempts"] == [("fast", "Solve_Succeeded", r.iterations)]
    assert r.info["coarse_start"]["N"] == 200
    d = r.sample()
    for k in (1, 2):   # the joint jerk held between the nodes too (the 1 kHz quotient)
        jj = np.abs(np.diff(d[f"qdd{k}"]) / np.diff(d["t"]))
        assert np.max(jj) <= problem.limits.joint_jerk_max * (1 + LIMIT_TOL)
