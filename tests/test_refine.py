"""Accuracy to a tolerance (planners/refine.py): the estimate of T's error against the true
error on tasks of different kinds, small starting grids, the subdivision rule, and a
trajectory whose verified peaks break a limit never reported as optimal."""

import dataclasses

import numpy as np
import pytest

from diamond_ocp import SolverError
from diamond_ocp.coefficients import CORNER_SHARE, PathDynamics, make_grid
from diamond_ocp.plan import Planner
from diamond_ocp.planners import refine
from diamond_ocp.planners.phase_plane import solve_phase_plane
from diamond_ocp.status import Status

from .conftest import kinds

TOL = 1e-4          # the default solver.tol, which the battery config keeps
JERK_TARGET = TOL   # the jerk method's target against a fine-grid jerk solve (2e-4 before
                    # refine.CANCEL: no_velocity_limit ended 1.23e-4 off, unrefined)
# The converged references: the phase plane in 4000 steps (its T moves by < 1e-6 from 2000
# steps) and the jerk method on a fixed grid of 1600 intervals, 1e-7–3.4e-6 from the one
# on 3200 on the nine test task kinds of README.md's table (it was ~1e-5 from 800 intervals
# when this test was written): the estimate's check allows the latter.
PP_STEPS, JERK_REF_N, JERK_REF_FLOOR = 4000, 1600, 2e-5
# The estimate against the true error: 0.53–2.0 measured on the convex tasks below (0.8–3.2
# with the straight lines' intervals by length); held to [0.4, 8] so that it stays an error
# bar.
EST_LOW, EST_HIGH = 0.4, 8.0

CONVEX_TASKS = ["battery", "heavy_payload_weak_motor", "bigger_robot", "velocity_bound",
                "heavy", pytest.param("unequal_heights", marks=pytest.mark.slow),
                pytest.param("off_centre_big_corner", marks=pytest.mark.slow),
                pytest.param("arm_through_pi", marks=pytest.mark.slow),
                pytest.param("no_velocity_limit", marks=pytest.mark.slow)]
# no_velocity_limit: its N = 200 solve and the coarse one of the estimate are close in T
# (their local differences cancel to 1/17 of their magnitudes) where both are ~1.2e-4 off
JERK_TASKS = ["battery", "heavy_payload_weak_motor", "velocity_bound", "no_velocity_limit",
              pytest.param("bigger_robot", marks=pytest.mark.slow),
              pytest.param("heavy", marks=pytest.mark.slow)]


@pytest.fixture(scope="module")
def planner():
    return Planner()


def convex(problem):
    return problem.replace(limits={"jerk_max": None}, solver={"method": "convex"})


@pytest.mark.parametrize("name", CONVEX_TASKS)
def test_convex_estimate_against_the_true_error(battery, planner, name):
    """With the default settings the convex T is within tol of the converged phase plane,
    and the reported estimate is within [EST_LOW, EST_HIGH] of the true error."""
    problem = convex(kinds(battery)[name])
    assert problem.solver.tol == TOL
    ref = solve_phase_plane(problem, PP_STEPS).traversal_time
    r = planner.solve(problem)
    true = r.traversal_time / ref - 1
    est = r.summary()["error_estimate"]
    assert 0 <= true <= TOL, (name, true)
    assert est <= TOL and r.warnings == (), (name, est, r.warnings)
    assert EST_LOW * true <= est <= EST_HIGH * true, (name, est, true)
    assert r.info["final_N"] > r.info["initial_N"] == 200


@pytest.mark.parametrize("name", JERK_TASKS)
def test_jerk_estimate_against_a_fine_grid(battery, planner, name):
    """With the default settings the jerk T is within JERK_TARGET of a fixed fine-grid
    solve, and the estimate does not understate the error the reference resolves."""
    problem = kinds(battery)[name]
    ref = planner.solve(problem.replace(solver={"tol": None}), "jerk", JERK_REF_N)
    r = planner.solve(problem, "jerk")
    true = abs(r.traversal_time / ref.traversal_time - 1)
    est = r.summary()["error_estimate"]
    assert true <= JERK_TARGET, (name, true)
    assert est <= TOL and r.warnings == (), (name, est, r.warnings)
    assert true <= EST_HIGH * est + JERK_REF_FLOOR, (name, est, true)


@pytest.mark.parametrize("method", ["convex", "jerk"])
@pytest.mark.parametrize("N", [10, 40])
def test_a_small_starting_grid_reaches_the_tolerance(battery, planner, method, N):
    """N is only the starting grid: from 10 or 40 intervals (6 % and 2 % off alone) the
    refinement reaches the same accuracy as from the default."""
    problem = convex(battery) if method == "convex" else battery
    if method == "convex":
        ref = solve_phase_plane(problem, PP_STEPS).traversal_time
        bound = TOL
    else:
        ref = planner.solve(problem.replace(solver={"tol": None}), "jerk",
                            JERK_REF_N).traversal_time
        bound = JERK_TARGET
    alone = planner.solve(problem.replace(solver={"tol": None}), method, N)
    r = planner.solve(problem, method, N)
    assert abs(alone.traversal_time / ref - 1) > 10 * TOL  # the test means something
    assert abs(r.traversal_time / ref - 1) <= bound, (method, N, r.traversal_time / ref - 1)
    assert r.summary()["error_estimate"] <= TOL and r.warnings == ()
    assert r.info["initial_N"] == N and r.info["final_N"] > N


def test_the_back_off_counts_in_the_estimate(battery, planner):
    """Where the back-off moves bounds in (velocity_bound from N = 400: the speed exceeds
    its limit between the nodes), the time it adds is part of the error: the estimate
    compares the NLP optima and adds that time, so the result stays within tol. Compared
    with the backed-off solutions instead, the estimate read 5.8e-5 and the error was
    2.9e-4 (0.8e-4 of it the back-off's)."""
    problem = convex(kinds(battery)["velocity_bound"])
    ref = solve_phase_plane(problem, PP_STEPS).traversal_time
    alone = planner.solve(problem.replace(solver={"tol": None}), N=400)
    assert alone.info["backoff_rounds"] >= 1   # the test means something
    assert alone.nlp_profile.duration < alone.traversal_time
    r = planner.solve(problem, N=400)
    true = r.traversal_time / ref - 1
    est = r.summary()["error_estimate"]
    assert 0 <= true <= TOL and est <= TOL and r.warnings == (), (true, est, r.warnings)
    assert EST_LOW * true <= est, (est, true)


def test_the_grid_gives_the_ends_their_share(battery, planner):
    """make_grid: a node at every joint, CORNER_SHARE·N intervals per corner, the straight
    lines by √length (to the rounding), mirrored for the reverse task; on the battery task
    that puts the fixed N = 400 grid within 1e-4 of the optimum (6.4e-5; by length, 2.7e-4:
    the lift and drop starved)."""
    problem = convex(battery)
    path = PathDynamics(problem).path
    N = 400
    grid = make_grid(path, N)
    joints = np.asarray(path.joints)
    assert np.all(np.isin(joints, grid))
    n = np.diff(np.searchsorted(grid, joints))
    corner = np.array([seg.name.startswith("corner") for seg in path.segments])
    assert np.all(n[corner] == round(CORNER_SHARE * N))
    w = np.array([seg.length for seg in path.segments])[~corner] ** 0.5
    share = (N - n[corner].sum()) * w / w.sum()
    assert np.all(np.abs(n[~corner] - share) <= 1.5), (n, share)
    back = make_grid(PathDynamics(kinds(battery)["right_to_left"]).path, N)
    np.testing.assert_allclose(np.diff(back), np.diff(grid)[::-1], rtol=1e-9, atol=1e-15)
    # a traverse shorter than the lift and drop: the rounding still mirrored (the longest
    # straight line took it before, and of two equal ones the first in both directions)
    short = {"pick": [-0.02, -0.72], "place": [0.02, -0.72], "lift": 0.05, "corner": 0.005}
    rev = {**short, "pick": short["place"], "place": short["pick"]}
    for n_int in (100, 200, 333):
        there, back = (make_grid(PathDynamics(problem.replace(path=pth)).path, n_int)
                       for pth in (short, rev))
        np.testing.assert_allclose(np.diff(back), np.diff(there)[::-1], rtol=1e-9,
                                   atol=1e-15)
    ref = solve_phase_plane(problem, PP_STEPS).traversal_time
    r = planner.solve(problem.replace(solver={"tol": None}), N=N)
    assert 0 <= r.traversal_time / ref - 1 <= TOL


def test_tol_null_is_the_configured_grid(battery, planner):
    r = planner.solve(convex(battery).replace(solver={"tol": None}))
    s = r.summary()
    assert r.N == 200 and s.get("error_estimate") is None


def test_subdivision_meets_its_prediction():
    """The pieces predicted by ``subdivision`` bring Σ e/n^p to the target (where MAX_SPLIT
    allows it), add a multiple of the bucket step, and leave error-free intervals whole."""
    rng = np.random.default_rng(3)
    e = rng.lognormal(-12, 2, 300) * (rng.random(300) < 0.7)
    target = 0.2 * np.sum(e)  # reachable: MAX_SPLIT = 4 pieces bring it to 1/16
    n = refine.subdivision(e, target, 25, 10_000)
    assert np.all((1 <= n) & (n <= refine.MAX_SPLIT))
    assert np.sum(n - 1) % 25 == 0
    assert np.all(n[e == 0] == 1)
    assert np.sum(e / n**refine.ORDER) <= target
    # the fewest: one piece less on any cut interval breaks the target, unless the bucket
    # rounding added it
    assert np.sum(e / np.maximum(n - (n > 1), 1) ** refine.ORDER) > target
    # the cap holds
    assert np.sum(refine.subdivision(e, 1e-30, 1, 450)) <= 450


def test_cancelling_local_estimates_floor_the_estimate():
    """Local estimates that cancel (time moved between neighbouring intervals) count with
    at least 1/CANCEL of their magnitudes; estimates of one sign (the convex method's) count
    as their sum, and the back-off's time is added either way."""
    class Prof:
        duration = 0.5

    class Res:
        traversal_time = 0.5
        nlp_profile = Prof()

    rng = np.random.default_rng(5)
    mags = rng.uniform(1e-7, 2e-6, 200)
    one_sign = mags
    cancelling = mags * np.where(np.arange(200) % 2, 1.0, -1.0)
    cancelling[0] -= np.sum(cancelling) - 1e-9   # a net 1e-9 s of 2e-4 s of magnitudes
    assert refine.estimate(one_sign, Res()) == pytest.approx(
        refine.SAFETY * np.sum(mags) / 0.5, rel=1e-12)
    floor = refine.SAFETY * np.sum(np.abs(cancelling)) / refine.CANCEL / 0.5
    assert refine.estimate(cancelling, Res()) == pytest.approx(floor, rel=1e-12)
    assert floor > 100 * refine.SAFETY * 1e-9 / 0.5   # far above the signed sum alone
    Res.traversal_time = 0.5 + 1e-5   # the back-off added 1e-5 s
    assert refine.estimate(one_sign, Res()) == pytest.approx(
        (refine.SAFETY * np.sum(mags) + 1e-5) / (0.5 + 1e-5), rel=1e-12)


def test_subdivide_keeps_the_nodes():
    grid = np.array([0.0, 0.1, 0.3, 0.6])
    new = refine.subdivide(grid, np.array([1, 3, 2]))
    np.testing.assert_allclose(new, [0, 0.1, 0.1 + 0.2 / 3, 0.1 + 0.4 / 3, 0.3, 0.45, 0.6])
    assert np.all(np.isin(grid, new))


def test_broken_limits_are_not_reported_as_optimal(battery):
    """A trajectory whose verified peaks exceed a limit by more than LIMIT_TOL raises
    SolverError with status limits_exceeded, naming the limit (here: a solve with 2 % more
    torque checked against the configured limit, without the grid to refine)."""
    problem = convex(battery).replace(solver={"tol": None})
    lim = problem.limits
    loose = Planner().solve(problem.replace(limits={"tau_max": lim.tau_max * 1.02}))
    claimed = dataclasses.replace(loose, dynamics=PathDynamics(problem))
    with pytest.raises(SolverError) as info:
        refine.verified(claimed)
    assert info.value.result.status is Status.LIMITS_EXCEEDED
    assert "tau_max" in str(info.value) and "%" in str(info.value)
    assert refine.verified(loose) is loose  # against its own limits it keeps them


def test_the_bucket_rounding_is_the_greedy_one():
    """subdivision rounds the added pieces up to a multiple of the bucket a piece at a time,
    each where it lowers the predicted error most (the first such interval on a tie): its
    heap over the largest gains gives the pieces of that greedy loop written plainly, on
    random estimates with zeros, ties and a NaN, for every bucket size from 1 to 39."""
    rng = np.random.default_rng(6)
    p = refine.ORDER
    for trial in range(400):
        n_int = int(rng.integers(2, 120))
        e = np.abs(rng.normal(size=n_int)) ** 2 * 1e-6
        if trial % 3 == 0:
            e = np.round(e * 1e7) / 1e7   # ties
        e[rng.integers(n_int, size=2)] = 0.0
        target = 0.3 * e.sum()
        if trial % 50 == 0:
            e[rng.integers(n_int)] = np.nan   # (the plain loop itself then)
        step = int(rng.integers(1, 40))
        n = refine.subdivision(e, target, step, 10 * n_int)
        # the plain loop from the pieces before the rounding: strip it, then redo it
        assert np.sum(n - 1) % step == 0, trial
        base = refine.subdivision(e, target, 1, 10 * n_int)
        ref = base.copy()
        for _ in range((-int(np.sum(ref - 1))) % step):
            gain = np.where(ref < refine.MAX_SPLIT, e / ref**p - e / (ref + 1.0)**p, -np.inf)
            ref[np.argmax(gain)] += 1
        np.testing.assert_array_equal(n, ref, err_msg=str(trial))
