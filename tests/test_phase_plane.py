"""Phase-plane baseline: switching-point logic on a built case, and the
jerk-limited variant against the jerk-limited optimum."""

import numpy as np
import pytest

from diamond_ocp.coefficients import Coefficients, PathDynamics
from diamond_ocp.limits import JointSpeed, Torque, active_limits
from diamond_ocp.mpvc import AccelerationRows, reachable_b, speed_b_max
from diamond_ocp.plan import solve
from diamond_ocp.result import LIMIT_TOL
from diamond_ocp.planners.convex import solve_convex
from diamond_ocp.planners.phase_plane import phase_plane_curves, solve_phase_plane

from .conftest import kinds
from .fakes import ConstantDynamics


class BuiltCase(ConstantDynamics):
    """Coefficients built to have a zero-inertia point (a2_1 = 0 at s = 0.5) where a bump of
    a1_1 makes the torque MPVC dip so that the profile must touch it (a singular/tangent
    switching point), and a joint-speed limit that binds near s = 0.25.
    """

    def at(self, s, side="right", third=False):
        s = np.atleast_1d(np.asarray(s, dtype=float))
        n = len(s)
        a2 = np.column_stack([np.cos(np.pi * s / self.L), np.full(n, 0.8)])
        g = lambda c, w: np.exp(-(((s - c * self.L) / (w * self.L)) ** 2))  # noqa: E731
        a1 = np.column_stack([0.6 + 3 * g(0.5, 0.05),
                              0.3 * np.sin(2 * np.pi * s / self.L) + 4 * g(0.75, 0.03)])
        a0 = np.column_stack([0.1 * np.ones(n), -0.1 * np.ones(n)])
        bump = 1 + 3 * np.exp(-(((s - 0.25 * self.L) / (0.04 * self.L)) ** 2))
        q_s = np.column_stack([bump, np.ones(n)])
        f = np.column_stack([s, np.full(n, -0.7)])
        z = np.zeros((n, 2))
        # d/ds of a2, a1 (a0 and the path are constant or linear; q_ss is taken as 0)
        dg = lambda c, w: -2 * (s - c * self.L) / (w * self.L) ** 2 * g(c, w)  # noqa: E731
        a2_s = np.column_stack([-np.pi / self.L * np.sin(np.pi * s / self.L), np.zeros(n)])
        a1_s = np.column_stack([3 * dg(0.5, 0.05), 0.6 * np.pi / self.L
                                * np.cos(2 * np.pi * s / self.L) + 4 * dg(0.75, 0.03)])
        return Coefficients(s=s, f=f, f_s=np.tile([1.0, 0.0], (n, 1)), f_ss=z, q=z,
                            q_s=q_s, q_ss=z, a2=a2, a1=a1, a0=a0, f_sss=z, f_ssss=z,
                            q_sss=z, a2_s=a2_s, a1_s=a1_s, a0_s=z)


@pytest.fixture(scope="module")
def built(battery):
    problem = battery.replace(limits={"tau_max": 1.0, "qd_max": 1.5, "jerk_max": None},
                              solver={"method": "convex"})
    return problem, BuiltCase(problem, L=1.0, m=1.0, k=1.0)


def test_built_case_has_the_three_features(built):
    problem, dyn = built
    c = dyn.at(np.linspace(0, 1, 20001))
    torque = Torque(problem.limits.tau_max)
    b_tau, ok = AccelerationRows.of(c, [torque]).b_max()
    assert np.all(ok)
    assert np.any(np.abs(c.a2[:, 0]) < 1e-3)  # zero inertia of joint 1 at s = 0.5
    assert np.isfinite(b_tau[10000]) and b_tau[10000] > 0  # a2_1 = 0 still bounds b there
    curves, cc = phase_plane_curves(dyn, 20000)
    b = curves.b
    b_vel = speed_b_max(cc, JointSpeed(problem.limits.qd_max))
    b_tau_pp, _ = AccelerationRows.of(cc, [torque]).b_max()
    on_vel = np.abs(b / b_vel - 1) < 1e-9
    assert np.any(on_vel[(curves.s > 0.2) & (curves.s < 0.3)])  # rides the speed limit
    # around the zero-inertia point the profile touches the torque MPVC and switches
    near = (curves.s > 0.45) & (curves.s < 0.55)
    assert np.max(b[near] / b_tau_pp[near]) > 1 - 1e-6
    assert np.min(np.abs(np.asarray(curves.switches) - 0.5)) < 0.01


def test_switching_logic_against_the_optimiser(built):
    """The phase-plane minimum of forward and backward curves agrees with the convex NLP on
    the built case, and its profile keeps the limits at every step."""
    problem, dyn = built
    pp = solve_phase_plane(problem, 200, dyn=dyn)
    cx = solve_convex(problem, 800, dyn=dyn)
    assert abs(pp.traversal_time / cx.traversal_time - 1) < 2e-3
    d = pp.sample(20000)
    assert np.max(np.abs([d["tau1"], d["tau2"]])) <= 1 + LIMIT_TOL
    assert np.max(np.abs([d["qd1"], d["qd2"]])) <= 1.5 * (1 + LIMIT_TOL)


# The jerk-limited phase plane (one plateau acceleration per segment between S-curves) is
# a heuristic: on tasks where the torque limit leaves room above gravity it is within 2.2 %
# of the jerk optimum (measured 2.1, 1.0, 1.3 % on the three below; the README's table);
# GAP bounds them with a margin. Where little torque is left over gravity (heavy payload
# on weak motors) one plateau per segment cannot follow the torque limit: measured 40.7 %
# and 28-35 %, the README says so; WEAK_GAP bounds those.
GAP, WEAK_GAP = 0.03, 0.5


@pytest.fixture(scope="module")
def jerk_cases(battery):
    v = kinds(battery)
    return {k: v[k] for k in ("battery", "unequal_heights", "arm_through_pi",
                              "heavy_payload_weak_motor")}


def test_jerk_limited_phase_plane(jerk_cases):
    """Every limit at every 1 kHz row, s'' = 0 at the ends, and T between the jerk-limited
    optimum (minus its tolerance) and GAP above it (WEAK_GAP where little torque is left
    over gravity)."""
    for name, problem in jerk_cases.items():
        r = solve(problem, "phase_plane", 200)
        assert r.info.get("jerk_limited")
        opt = solve(problem, "jerk", 200).traversal_time
        gap = WEAK_GAP if name == "heavy_payload_weak_motor" else GAP
        assert opt * (1 - problem.solver.tol) <= r.traversal_time <= opt * (1 + gap), \
            (name, r.traversal_time, opt)
        d = r.sample()
        lim = problem.limits
        assert np.max(np.abs([d["tau1"], d["tau2"]])) <= lim.tau_max * (1 + LIMIT_TOL), name
        assert np.max(np.abs([d["qd1"], d["qd2"]])) <= lim.qd_max * (1 + LIMIT_TOL), name
        # the S-curves' jerk is ±jerk_max exactly (piecewise constant); the difference
        # quotient of s̈ at 1 kHz averages it over the samples: no excess either
        assert np.max(np.abs(d["sddd"])) <= lim.jerk_max * (1 + 1e-9), name
        fd = np.diff(d["sdd"]) / np.diff(d["t"])
        assert np.max(np.abs(fd)) <= lim.jerk_max * (1 + 1e-6), name
        assert abs(d["sdd"][0]) < 1e-9 and abs(d["sdd"][-1]) < 1e-9
        assert abs(d["sd"][0]) < 1e-9 and abs(d["sd"][-1]) < 1e-9
        np.testing.assert_allclose([d["x"][-1], d["y"][-1]], problem.path.place, atol=1e-9)


def _scalar_rows(alpha, beta, gamma, bound):
    n = alpha.shape[0]
    return AccelerationRows(alpha, beta, gamma, bound, np.zeros((n, 0, 1)),
                            np.zeros((n, 0, 1)), np.zeros((n, 0, 1)), np.zeros(0))


def test_reachable_b_under_constant_bounds_is_the_triangle():
    """|s̈| ≤ A everywhere and no velocity curve: the forward-backward profile is the
    bang-bang one, b = 2 A min(s, L - s), on any grid (here a random one)."""
    rng = np.random.default_rng(3)
    grid = np.concatenate([[0.0], np.sort(rng.uniform(0, 1.3, 57)), [1.3]])
    n, A = len(grid), 7.0
    rows = _scalar_rows(np.ones((n, 1)), np.zeros((n, 1)), np.zeros((n, 1)), np.array([A]))
    cap = np.full(n, 1e6)
    cap[[0, -1]] = 0.0
    b = reachable_b(rows, grid, cap)
    np.testing.assert_allclose(b, 2 * A * np.minimum(grid, 1.3 - grid), rtol=1e-13,
                               atol=1e-13)


def test_reachable_b_is_the_sequential_forward_backward_pass():
    """The closed form of each pass (running minima of cap - S) equals the recursion
    b_k+1 = min(cap_k+1, b_k + 2 Δs_k max(s̈_max,k, 0)) forward and its mirror backward,
    with the s̈ bounds of the last pass's b: torque-like rows with velocity terms, a
    velocity curve that binds in the middle, two and three passes."""
    rng = np.random.default_rng(5)
    n = 81
    grid = np.cumsum(np.concatenate([[0.0], rng.uniform(0.5, 1.5, n - 1)])) / n
    alpha = rng.uniform(0.5, 2.0, (n, 2))
    beta = rng.uniform(-1.0, 1.0, (n, 2))
    gamma = rng.uniform(-0.3, 0.3, (n, 2))
    rows = _scalar_rows(alpha, beta, gamma, np.array([10.0, 8.0]))
    cap = 2.0 + np.cos(6 * grid)
    cap[[0, -1]] = 0.0
    ds2 = 2 * np.diff(grid)
    for passes in (2, 3):
        ref = np.zeros(n)
        for _ in range(passes):
            lo, hi = rows.interval(ref)
            fw = np.zeros(n)
            for k in range(n - 1):
                fw[k + 1] = min(cap[k + 1], fw[k] + ds2[k] * max(hi[k], 0.0))
            bw = fw.copy()
            for k in range(n - 1, 0, -1):
                bw[k - 1] = min(bw[k - 1], bw[k] - ds2[k - 1] * min(lo[k], 0.0))
            ref = np.maximum(bw, 0.0)
        b = reachable_b(rows, grid, cap, passes)
        np.testing.assert_allclose(b, ref, rtol=1e-12, atol=1e-14)
        # (cap - S) + S rounds: the curve holds to the last bits
        assert np.all(b <= cap * (1 + 1e-13)) and b[0] == b[-1] == 0.0
        assert np.any(np.isclose(b[20:60], cap[20:60], rtol=1e-13))   # the curve binds


def test_every_other_row_is_the_rows_of_every_other_point(battery):
    """AccelerationRows.every_other (the convex planner's start guess takes the node rows
    from the rows at the nodes and midpoints): the rows built at those points alone, with
    norm rows too (Cartesian acceleration)."""
    problem = battery.replace(limits={"accel_max": 20.0})
    dyn = PathDynamics(problem)
    limits = [lim for lim in active_limits(problem.limits) if lim.order == 2]
    s = np.linspace(0.0, dyn.length, 41)
    both = AccelerationRows.of(dyn.at(s), limits)
    for start in (0, 1):
        want = AccelerationRows.of(dyn.at(s[start::2]), limits)
        got = both.every_other(start)
        assert got.u.shape[1] == 1   # the norm row is there
        for name in ("alpha", "beta", "gamma", "bound", "u", "w", "v", "norm_bound"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), name)


def test_jerk_limited_phase_plane_bounds_its_checks_and_its_collapse(battery):
    """The feasibility check of an S-curve samples CHECK_RATE on each piece but at most
    MAX_PIECE_SAMPLES (a slow candidate's cruise of seconds once took tens of millions of
    samples: tau_max 4 N m, 9.7 s), and a plan many times slower than a lower bound of the
    optimum is a SolverError, not an "optimal" 815 s plan (tau_max 3 N m, 2.8 needed
    against gravity: the jerk-free optimum is 0.96 s)."""
    from diamond_ocp import SolverError
    from diamond_ocp.planners import phase_plane_jerk as pj

    t = pj._check_times([0.01, 30.0, 0.01], 30.02)
    assert t[0] == 0.0 and t[-1] == 30.02 and np.all(np.diff(t) > 0)
    assert len(t) <= 2 * 40 + pj.MAX_PIECE_SAMPLES + 1   # 4 kHz on the ramps, capped cruise
    assert np.any(np.isclose(t, 0.01)) and np.any(np.isclose(t, 30.01))   # pieces' ends
    with pytest.raises(SolverError, match="jerk-limited S-curves found only a plan") as info:
        solve(battery.replace(limits={"tau_max": 3.0}), "phase_plane")
    assert info.value.result.traversal_time > pj.COLLAPSE * 0.96
    r = solve(battery.replace(limits={"tau_max": 4.0}), "phase_plane")
    jerk_free = solve(battery.replace(limits={"tau_max": 4.0, "jerk_max": None},
                                      solver={"method": "convex"}), "phase_plane", 400)
    assert r.status.ok and 1 < r.traversal_time / jerk_free.traversal_time < 2


def test_a_convergence_study_keeps_grids_that_break_a_limit(battery):
    """studies.analysis.convergence of the phase plane from N = 25: the coarse grids break
    the torque limit by more than 0.5 % (limits_exceeded) and are kept with their T, marked
    in limits_kept; the fine one keeps the limits."""
    from diamond_ocp.studies.analysis import convergence

    no_jerk = battery.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    c = convergence(no_jerk, "phase_plane", Ns=(25, 50, 400))
    assert list(c["limits_kept"]) == [False, False, True]
    assert np.all(np.isfinite(c["T"])) and abs(c["error"][-1]) < 1e-5
