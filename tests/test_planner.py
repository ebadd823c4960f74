"""Planner acceptance: optimum against an independent reference, limits on the
1 kHz resampled trajectory, torques recomputed from the CSV, rest-to-rest, convergence."""

import numpy as np
import pytest

from diamond_ocp.errors import ConfigError
from diamond_ocp.io import read_trajectory, write_outputs
from diamond_ocp.plan import Planner, solve

from .conftest import variants

# Tolerances of the acceptance criteria
T_REF_TOL = 2e-3       # convex T within 0.2 % of the independent (phase-plane) optimum
LIMIT_TOL = 5e-3       # |tau|, |qd| within 0.5 % of their limits at every CSV row
TAU_RECOMPUTE_TOL = 5e-3  # CSV torque vs model torque from x, y, v, a: 0.5 % of tau_max


def convex(problem):
    return problem.replace(limits={"jerk_max": None}, solver={"method": "convex"})


@pytest.fixture(scope="module")
def cases(battery):
    return {name: convex(p) for name, p in variants(battery).items()}


@pytest.fixture(scope="module")
def solved(cases):
    # the phase plane on 400 intervals (40 000 steps): at 200 its constant s̈ per step
    # breaks the torque limit by 0.53 % on unequal_heights, a limits_exceeded failure
    return {name: (solve(p, "convex", 200), solve(p, "phase_plane", 400))
            for name, p in cases.items()}


def test_convex_agrees_with_phase_plane(solved):
    for name, (c, pp) in solved.items():
        err = c.traversal_time / pp.traversal_time - 1
        # the convex discretisation is conservative: never faster beyond solver tolerance
        assert -1e-6 < err < T_REF_TOL, (name, err)


def test_phase_plane_reference_is_converged(cases):
    """The reference itself: halving its step changes T by < 1e-5 (second-order Heun)."""
    for name in ("battery", "arm_through_pi"):
        t1 = solve(cases[name], "phase_plane", 200).traversal_time
        t2 = solve(cases[name], "phase_plane", 400).traversal_time
        assert abs(t1 / t2 - 1) < 1e-5, name


def _check_csv(problem, result, out_dir):
    write_outputs(result, out_dir, plots=False)
    d = read_trajectory(out_dir / "trajectory.csv")
    lim = problem.limits
    rate = problem.output.sample_rate
    # rows every 1/rate from 0, the last at T exactly (12 significant digits in the CSV)
    assert d["t"][0] == 0.0
    np.testing.assert_allclose(np.diff(d["t"][:-1]), 1 / rate, rtol=1e-9)
    assert abs(d["t"][-1] - result.traversal_time) < 1e-11
    assert 0 < d["t"][-1] - d["t"][-2] <= 1 / rate + 1e-12
    # limits at every row
    assert np.max(np.abs([d["tau1"], d["tau2"]])) <= lim.tau_max * (1 + LIMIT_TOL)
    if lim.qd_max is not None:
        assert np.max(np.abs([d["qd1"], d["qd2"]])) <= lim.qd_max * (1 + LIMIT_TOL)
    # rest to rest, pick to place
    for k, point in ((0, problem.path.pick), (-1, problem.path.place)):
        np.testing.assert_allclose([d["x"][k], d["y"][k]], point, atol=1e-9)
        assert abs(d["sd"][k]) < 1e-8 and abs(d["vx"][k]) < 1e-8 and abs(d["vy"][k]) < 1e-8
        assert abs(d["qd1"][k]) < 1e-7 and abs(d["qd2"][k]) < 1e-7
    # torques recomputed from x, y, v, a with the SPEC §2 model
    model = result.dynamics.model
    tau = np.asarray(model.inverse_dynamics(
        np.vstack([d["x"], d["y"]]), np.vstack([d["vx"], d["vy"]]),
        np.vstack([d["ax"], d["ay"]])))
    assert np.max(np.abs(tau - np.vstack([d["tau1"], d["tau2"]]))) < TAU_RECOMPUTE_TOL * lim.tau_max
    # joint angles from the positions, and continuous
    q = np.asarray(model.ik(np.vstack([d["x"], d["y"]])))
    np.testing.assert_allclose(q, np.vstack([d["q1"], d["q2"]]), atol=1e-9)
    assert np.max(np.abs(np.diff(q, axis=1))) < 0.05  # rad per ms: no 2 pi jump
    return d


def test_csv_of_every_variant(solved, cases, tmp_path):
    for name, (c, pp) in solved.items():
        for r in (c, pp):
            _check_csv(cases[name], r, tmp_path / f"{name}_{r.method}")


def test_columns_are_time_derivatives(battery, tmp_path):
    """Each column is the derivative of the one before it on the same trajectory."""
    problem = battery.replace(output={"sample_rate": 20000.0})
    for method in ("convex", "jerk"):
        r = solve(problem if method == "jerk" else convex(problem), method, 200)
        d = r.sample()
        t = d["t"][:-1]
        dt = np.diff(t)
        # a difference across a grid node compares a derivative that jumps there (the
        # convex profile's jerk): those windows are left out
        k = np.searchsorted(r.profile.t, t)
        smooth = k[1:] == k[:-1]

        def check(x, xd, scale, dt=dt, method=method, smooth=smooth):
            fd = np.diff(x[:-1]) / dt
            ref = 0.5 * (xd[:-2] + xd[1:-1])
            err = np.abs(fd - ref)[smooth]
            # central-difference error ~ h^2 x(3) / 12 at h = 5e-5 s: ~1e-6 of the scale
            assert np.max(err) <= 1e-4 * scale, (method, np.max(err) / scale)
            assert np.mean(smooth) > 0.5  # the check ran on most of the samples

        check(d["s"], d["sd"], np.max(np.abs(d["sd"])))
        check(d["sd"], d["sdd"], np.max(np.abs(d["sdd"])))
        check(d["x"], d["vx"], np.max(np.abs(d["vx"])))
        check(d["vy"], d["ay"], np.max(np.abs(d["ay"])))
        check(d["q1"], d["qd1"], np.max(np.abs(d["qd1"])))
        check(d["qd2"], d["qdd2"], np.max(np.abs(d["qdd2"])))
        if method == "jerk":
            check(d["sdd"], d["sddd"], problem.limits.jerk_max)


def test_convex_converges_with_N(cases):
    """T_N decreases towards the reference at about second order; N = 200 within 0.2 %.

    The order is the least-squares slope over four doublings (50 … 800): single doublings
    scatter (1.2 to 2.6 measured) where a switch point moves across a node or the bound
    back-off switches on at one N and not the next; a first-order scheme would give ~1.
    On fixed grids (solver.tol null: no refinement)."""
    problem = cases["battery"].replace(solver={"tol": None})
    ref = solve(problem, "phase_plane", 2000).traversal_time
    Ns = (50, 100, 200, 400, 800)
    errs = np.array([solve(problem, "convex", N).traversal_time / ref - 1 for N in Ns])
    assert np.all(errs > -1e-6)
    assert errs[2] < T_REF_TOL
    order = -np.polyfit(np.log(Ns), np.log(errs), 1)[0]
    assert order > 1.7, (order, errs)
    assert np.all(np.diff(errs) < 0), errs


def test_relaxing_a_limit_never_slows(cases):
    base = cases["battery"]
    t0 = solve(base, "convex", 200).traversal_time
    for change in ({"tau_max": 25.0}, {"qd_max": 7.0}, {"qd_max": None}):
        t1 = solve(base.replace(limits=change), "convex", 200).traversal_time
        assert t1 <= t0 * (1 + 1e-7), change


def test_a_planner_answers_a_task_planned_again_from_its_cache(battery):
    """The same task again: the same Result object, no solve; another place point, the
    same solver settings or another N: solved. The cache keeps the last `cache` tasks."""
    p = battery.replace(solver={"tol": None, "method": "convex"})
    planner = Planner(p, cache=2)
    first = planner.plan()
    assert planner.plan() is first
    assert planner.solve(p) is first                      # the same task through solve()
    other = planner.plan(place=[p.path.place[0] - 0.02, p.path.place[1]])
    assert other is not first and other.traversal_time != first.traversal_time
    assert planner.plan(N=150) is not first               # another N: another task
    assert planner.plan() is not first                    # evicted (cache = 2)
    uncached = Planner(p, cache=0)
    assert uncached.plan() is not uncached.plan()
    assert solve(p) is not solve(p)                       # solve() never caches
    with pytest.raises(ConfigError, match="cache"):
        Planner(p, cache=-1)


@pytest.mark.parametrize("shared", [False, True], ids=["a planner each", "one planner"])
def test_planners_in_threads_plan_what_they_plan_alone(battery, shared):
    """Two threads planning at once (each with its own Planner, or one shared) get the
    Results of planning one after the other, to the bit. The model's compiled functions
    are shared by every Planner of a process; before they took one caller at a time, the
    second thread's argument pointers replaced the first's and the process died of a
    corrupted heap."""
    import threading

    problem = battery.replace(limits={"jerk_max": None},
                              solver={"method": "convex", "tol": None, "N": 100})
    places = [[problem.path.place[0] + 0.004 * i, problem.path.place[1]] for i in range(12)]
    alone = [Planner(problem, cache=0).plan(place=q).traversal_time for q in places]
    common = Planner(problem, cache=0)
    got: dict = {}
    errors: list = []

    def work(k):
        try:
            planner = common if shared else Planner(problem, cache=0)
            got[k] = [planner.plan(place=q).traversal_time for q in places[k::2]]
        except Exception as exc:   # noqa: BLE001 (reported below, with the thread's task)
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert got[0] == alone[0::2] and got[1] == alone[1::2]


def test_bad_arguments_are_named_as_the_caller_gave_them(battery):
    """From Python, a bad N or method is the argument's ("N = 5"), not a command-line
    option the caller never typed ("--N"); a config value the argument would override is the
    config key's."""
    with pytest.raises(ConfigError, match=r"^N = 5: must be at least 10"):
        solve(battery, N=5)
    with pytest.raises(ConfigError, match=r"^method = 'foo': "):
        solve(battery, method="foo")
    with pytest.raises(ConfigError, match=r"^N = 5: "):
        Planner(battery).plan(N=5)
    no_jerk = battery.replace(limits={"jerk_max": None}, solver={"method": "convex"})
    with pytest.raises(ConfigError, match=r"^method = 'jerk': needs limits.jerk_max"):
        solve(no_jerk, method="jerk")
