"""Bad input, infeasible tasks, solver failures, and property-based tests."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from diamond_ocp import (ConfigError, InfeasibleError, PathError, SolverError,
                         Status)
from diamond_ocp.cli import main
from diamond_ocp.coefficients import PathDynamics
from diamond_ocp.plan import solve
from diamond_ocp.result import LIMIT_TOL

from .test_cli import write_config


@pytest.mark.parametrize("edit, status, fragment", [
    (lambda d: d["path"].update(pick=[-0.6, -0.72]), 2, "out of reach of chain 1"),
    (lambda d: d["path"].update(pick=[-0.15, 0.05], place=[0.15, 0.05]), 2, "not below the base"),
    (lambda d: d["path"].update(pick=[0.15, -0.78], place=[0.236, -0.80], lift=0.02,
                                corner=0.005), 2, "serial singularity of chain 2"),
    (lambda d: d["limits"].update(tau_max=1.0), 1, "cannot hold the robot at s ="),
    (lambda d: d["solver"].update(max_iter=3), 1, "status max_iter"),
    (lambda d: d["solver"].update(method="simplex"), 2, "allowed: convex, jerk, phase_plane"),
    (lambda d: d["path"].update(lift=0.01), 2, "must not exceed path.lift"),
    (lambda d: d["path"].update(corner=0.2, lift=0.3), 2, "2*corner <= |place.x - pick.x|"),
    (lambda d: d["path"].update(place=[0.1525, -0.70]), 2, "below the horizontal segment"),
    (lambda d: d["path"].update(place=[-0.1525, -0.72]), 2, "must differ from path.pick"),
    (lambda d: d["path"].update(pick=[0.05, -0.30], place=[0.2, -0.30], lift=0.01,
                                corner=0.005), 2, "out of reach of chain"),  # too close
    (lambda d: d["robot"].pop("m_arm"), 2, "robot.m_arm: missing"),
    (lambda d: d["robot"].update(colour="red"), 2, "robot.colour: unknown key"),
    (lambda d: d["robot"].update(l1="0.25 m"), 2, "robot.l1 = '0.25 m': must be a number"),
    (lambda d: d["robot"].update(I_arm=0), 2, "robot.I_arm = 0: must be positive"),
    (lambda d: d["limits"].update(jerk_max=-1000), 2, "limits.jerk_max = -1000: must be positive"),
    (lambda d: d["solver"].update(N=0), 2, "solver.N = 0: must be at least 10"),
    (lambda d: d["solver"].update(N=7), 2, "solver.N = 7: must be at least 10"),
])
def test_cli_failures(tmp_path, capsys, edit, status, fragment):
    cfg = write_config(tmp_path, edit)
    out = tmp_path / "out"
    assert main(["solve", str(cfg), "--out", str(out)]) == status
    err = capsys.readouterr().err
    assert fragment in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (out / "trajectory.csv").exists()


@pytest.mark.parametrize("text, fragment", [
    ("robot:\n  l1: [0.25\n", "YAML does not parse at line"),
    ("", "the config file is empty"),
    ("- just\n- a list\n", "config = ['just', 'a list']: must be a mapping"),
])
def test_cli_unreadable_config(tmp_path, capsys, text, fragment):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    assert main(["solve", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "trajectory.csv").exists()


def test_solver_error_carries_the_failed_result(battery):
    with pytest.raises(SolverError) as exc:
        solve(battery.replace(solver={"max_iter": 3}), "convex")
    r = exc.value.result
    assert r.status is Status.MAX_ITER and r.iterations == 3 and np.isnan(r.traversal_time)


def test_infeasible_says_where(battery):
    with pytest.raises(InfeasibleError) as exc:
        solve(battery.replace(limits={"tau_max": 1.0}), "convex")
    assert exc.value.s is not None and 0 <= exc.value.s <= 0.35


def test_parallel_singularity_is_reported(battery):
    """Long arms, short rods: the rods become parallel just below the base at x = 0."""
    p = battery.replace(robot={"l1": 0.4, "l2": 0.45},
                        path={"pick": [-0.003, -0.045], "place": [0.003, -0.045], "lift": 0.025,
                              "corner": 0.002})
    with pytest.raises(PathError, match=r"parallel singularity at s = 0\.0[0-9]+ m.*from parallel"):
        solve(p, "convex")


# --- property-based tests ---------------------------------------------------------------

@st.composite
def tasks(draw):
    """Valid tasks inside the reachable workspace of the battery robot."""
    x0 = draw(st.floats(-0.22, 0.22))
    span = draw(st.floats(0.06, 0.30))
    direction = draw(st.sampled_from([-1.0, 1.0]))
    x1 = float(np.clip(x0 + direction * span, -0.25, 0.25))
    if abs(x1 - x0) < 0.04:
        x1 = x0 - direction * span
    y0 = draw(st.floats(-0.80, -0.62))
    y1 = y0 + draw(st.floats(-0.05, 0.02))
    lift = draw(st.floats(0.015, 0.05))
    corner = draw(st.floats(0.003, 1.0)) * min(lift, abs(x1 - x0) / 2, y0 + lift - y1) * 0.95
    return {
        "path": {"pick": [x0, y0], "place": [x1, y1], "lift": lift, "corner": max(corner, 1e-3)},
        "robot": {"m_payload": draw(st.floats(0.0, 0.3))},
        "limits": {"tau_max": draw(st.floats(8.0, 30.0)), "qd_max": draw(st.floats(3.0, 10.0)),
                   "jerk_max": None},
        "solver": {"method": "convex", "N": 100},
    }


# Mirror images and reversed tasks are the same problem in exact arithmetic, but their
# grids are refined independently (the estimates round differently), each to tol = 1e-4 of
# the optimum: their T may differ by up to twice that.
SYMMETRY_TOL = 2e-4


def _assert_cannot_hold(problem, s):
    """At s no s̈ keeps |a2_i s̈ + a0_i| ≤ tau_max for both arms (at ṡ = 0): the intervals
    of s̈ that each arm allows do not meet."""
    c = PathDynamics(problem).at(np.array([s]))
    tau = problem.limits.tau_max
    lo, hi = -np.inf, np.inf
    for i in range(2):
        a2, a0 = c.a2[0, i], c.a0[0, i]
        if abs(a2) < 1e-12:
            assert abs(a0) > tau * (1 - 1e-6)
            return
        ends = sorted(((-tau - a0) / a2, (tau - a0) / a2))
        lo, hi = max(lo, ends[0]), min(hi, ends[1])
    assert lo > hi * (1 - 1e-9) - 1e-9, (s, lo, hi)


def _check_task(battery, task):
    try:
        problem = battery.replace(**task)
    except ConfigError:
        return  # e.g. the drawn geometry breaks a path rule: a documented error
    try:
        r = solve(problem)
    except PathError as exc:   # the geometry: the message names the key or the place
        assert "path" in str(exc) or "singularity" in str(exc) or "reach" in str(exc), exc
        return
    except InfeasibleError as exc:   # only where no path acceleration holds the robot
        assert exc.s is not None, exc
        _assert_cannot_hold(problem, exc.s)
        return
    lim = problem.limits
    d = r.sample()
    assert np.max(np.abs([d["tau1"], d["tau2"]])) <= lim.tau_max * (1 + LIMIT_TOL)
    assert np.max(np.abs([d["qd1"], d["qd2"]])) <= lim.qd_max * (1 + LIMIT_TOL)
    # relaxing a limit never increases T
    for change in ({"tau_max": lim.tau_max * 1.2}, {"qd_max": lim.qd_max * 1.2}):
        assert solve(problem.replace(limits=change)).traversal_time <= r.traversal_time * (1 + 1e-6)
    # the mirror image x -> -x takes the same time (the robot is symmetric)
    mirror = problem.replace(path={"pick": [-problem.path.pick[0], problem.path.pick[1]],
                                   "place": [-problem.path.place[0], problem.path.place[1]]})
    assert abs(solve(mirror).traversal_time / r.traversal_time - 1) < SYMMETRY_TOL
    # on a level path the reversed task (pick and place swapped) takes the same time
    if problem.path.pick[1] == problem.path.place[1]:
        rev = problem.replace(path={"pick": list(problem.path.place),
                                    "place": list(problem.path.pick)})
        assert abs(solve(rev).traversal_time / r.traversal_time - 1) < SYMMETRY_TOL


@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(task=tasks())
def test_random_tasks(battery, task):
    _check_task(battery, task)


@st.composite
def level_tasks(draw):
    task = draw(tasks())
    task["path"]["place"][1] = task["path"]["pick"][1]
    return task


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(task=level_tasks())
def test_random_level_tasks(battery, task):
    _check_task(battery, task)


@pytest.mark.slow
@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(task=tasks())
def test_random_tasks_many(battery, task):
    _check_task(battery, task)


@pytest.mark.parametrize("method", ["convex", "jerk", "phase_plane"])
def test_coarsest_grid_gives_a_trajectory_within_the_limits(battery, method):
    """N = 10 (the minimum) once gave a convex solution resting inside the path and a
    hanging jerk solve; now a trajectory that keeps every limit it enforces at the verified
    peaks, as fast as from the default N to the tolerance (the NLP methods refine N = 10
    to it; the phase plane's N is its step count: 10 steps of the S-curve search)."""
    r = solve(battery, method, 10)
    assert r.status.ok and np.isfinite(r.traversal_time)
    assert r.worst_excess() <= LIMIT_TOL, r.worst_excess()
    T_default = solve(battery, method).traversal_time
    bound = 2 * battery.solver.tol if method != "phase_plane" else 0.01
    assert abs(r.traversal_time / T_default - 1) <= bound, (r.traversal_time, T_default)
