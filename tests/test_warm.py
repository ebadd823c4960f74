"""Warm starts (nlp/warm.py, the fast solver's warm start): a solution's unknowns moved onto
another grid, the fast solver's multipliers in Ipopt's signs, and warm-started refined
solves (convex and jerk) at the cold solve's optimum in fewer iterations; a failed warm
start goes on cold."""

import numpy as np
import pytest

from diamond_ocp.coefficients import PathDynamics, make_grid
from diamond_ocp.nlp import fast as F
from diamond_ocp.nlp import rows
from diamond_ocp.nlp.convex import ConvexNLP
from diamond_ocp.nlp.ipopt import IpoptSolver
from diamond_ocp.nlp.solvers import Solvers
from diamond_ocp.nlp.warm import WarmPoint
from diamond_ocp.plan import Planner
from diamond_ocp.planners import convex as C
from diamond_ocp.planners import jerk as J
from diamond_ocp.planners import refine

from .conftest import kinds
from .test_fast import captured_nlp


def convex(problem):
    return problem.replace(limits={"jerk_max": None}, solver={"method": "convex", "tol": None})


def _nlp(problem, N):
    return ConvexNLP(N, rows.shapes(C.convex_limits(problem)))


def test_a_point_on_its_own_grid_stays_as_it_is(battery):
    nlp = _nlp(battery, 40).nlp
    grid = np.sort(np.random.default_rng(1).uniform(0, 0.4, 41))
    grid[[0, -1]] = 0.0, 0.4
    x = np.random.default_rng(0).normal(size=nlp.n_x)
    np.testing.assert_allclose(WarmPoint(nlp, grid, x).onto(nlp, grid), x, rtol=0,
                               atol=1e-14)


def test_onto_a_refined_grid_the_unknowns_interpolate(battery):
    """Unknowns linear in s are reproduced exactly between the old grid's places of each
    family; beyond them (the first and last new midpoint) the end value is kept; another
    path is not moved onto."""
    coarse = np.linspace(0.0, 0.4, 41)
    fine = refine.bisect(coarse, np.arange(40))
    old, new = _nlp(battery, 40).nlp, _nlp(battery, 80).nlp

    def linear(nlp, grid):
        s = np.interp(nlp.stage, np.arange(len(grid)), grid)
        family = np.zeros(nlp.n_x)
        for j, ix in enumerate(nlp.x.values()):
            family[ix] = 10 * j
        return 1 + 2 * s + family

    moved = WarmPoint(old, coarse, linear(old, coarse)).onto(new, fine)
    want = linear(new, fine)
    inside = np.ones(new.n_x, dtype=bool)
    inside[new.x["c_mid"][[0, -1]]] = False
    np.testing.assert_allclose(moved[inside], want[inside], rtol=1e-13)
    assert moved[new.x["c_mid"][0]] == linear(old, coarse)[old.x["c_mid"][0]]
    assert WarmPoint(old, coarse, linear(old, coarse)).onto(new, fine * 1.01) is None


def test_fast_multipliers_are_ipopts(battery):
    """lam_g of the fast solver in CasADi's signs and units: Ipopt's on the same NLP, on
    the families whose multipliers are unique (the link, the torque rows, the cones inside
    the path; the joint speed is imposed twice, at the nodes and the midpoints, so its
    split between the two is not)."""
    nlp, data = captured_nlp(convex(battery), "convex", "convex")
    sf = F.FastSolver().solve(nlp, data, "convex", 400)
    si = IpoptSolver().solve(nlp, data, "convex", 3000)
    for name in ("link", "torque@mid", "torque@node", "cone@mid"):
        ix = nlp.rows[name].ravel()
        scale = np.max(np.abs(si.lam_g[ix]))
        assert scale > 0, name
        assert np.max(np.abs(sf.lam_g[ix] - si.lam_g[ix])) < 1e-3 * scale, name
    assert sf.lam_x.shape == (nlp.n_x,) and np.all(np.isfinite(sf.lam_x))


@pytest.mark.parametrize("name", ["battery", "velocity_bound", "heavy"])
def test_a_warm_refined_solve_reaches_the_cold_optimum_in_fewer_iterations(battery, name):
    """The solve on a refined grid from the N = 200 solution moved onto it: the same
    optimum as from the cold start (T to 1e-9: both stop at a scaled error of 1e-10, and
    they ended at most 5.0e-10 apart on the ten test task kinds), in fewer iterations
    (12–15 against 15–18 there)."""
    problem = convex(kinds(battery)[name])
    dyn, solvers = PathDynamics(problem), Solvers()
    grid = make_grid(dyn.path, 200)
    _, point = C._solve(problem, dyn, solvers, grid)
    assert point is not None
    fine = refine.subdivide(grid, np.where(np.arange(200) % 3 == 0, 3, 1))
    cold, _ = C._solve(problem, dyn, solvers, fine)
    warm, _ = C._solve(problem, dyn, solvers, fine, warm=point)
    assert cold.nlp_solver == warm.nlp_solver == "fast"
    assert abs(warm.traversal_time / cold.traversal_time - 1) < 1e-9, name
    assert warm.iterations < cold.iterations, (name, warm.iterations, cold.iterations)


def test_a_failed_warm_start_goes_on_cold(battery, monkeypatch):
    problem = convex(battery)
    dyn, solvers = PathDynamics(problem), Solvers()
    grid = make_grid(dyn.path, 200)
    _, point = C._solve(problem, dyn, solvers, grid)
    fine = refine.bisect(grid, np.arange(0, 200, 2))
    cold, _ = C._solve(problem, dyn, solvers, fine)

    def broken(self):
        raise F._Failure("broken on purpose", self.a["v"][:self.n_x], 0)

    monkeypatch.setattr(F._Run, "start_warm", broken)
    warm, _ = C._solve(problem, dyn, solvers, fine, warm=point)
    assert warm.nlp_solver == "fast"
    assert "cold after a warm start failed" in warm.message, warm.message
    # the cold run after the failure starts from data.x0 (the warm point moved onto the
    # grid), not from the cold solve's guess: the same optimum to 1e-9, as above
    assert abs(warm.traversal_time / cold.traversal_time - 1) < 1e-9


@pytest.mark.parametrize("name", ["battery", "velocity_bound"])
def test_a_warm_refined_jerk_solve_reaches_the_cold_optimum_in_fewer_iterations(battery,
                                                                                name):
    """The jerk NLP on a refined grid started from the jerk solution on the N = 200 grid
    (at its own speed, its check positions the expansion points): the cold start's T to
    1e-8 (the two NLPs differ by their expansion points; 1e-9 measured), in fewer
    iterations (14–29 against 37–49 measured on the test tasks)."""
    problem = kinds(battery)[name].replace(solver={"tol": None})
    dyn, solvers = PathDynamics(problem), Solvers()
    start = J.JerkStart.of(problem, 200, dyn, solvers)
    main = J.solve_jerk_on(problem, start.grid, start, dyn, solvers)
    fine = refine.subdivide(start.grid, np.where(np.arange(200) % 3 == 0, 3, 1))
    cold = J.solve_jerk_on(problem, fine, start, dyn, solvers)
    warm = J.solve_jerk_on(problem, fine, start, dyn, solvers, warm=main)
    assert cold.nlp_solver == warm.nlp_solver == "fast"
    assert abs(warm.traversal_time / cold.traversal_time - 1) < 1e-8, name
    assert warm.iterations < cold.iterations, (name, warm.iterations, cold.iterations)


def test_a_barely_binding_jerk_limit_refines_to_the_tolerance(battery):
    """jerk_max = 1e6 m/s³ on the battery task: from cold starts the fast solver failed on
    the refined grids (the result was the N = 200 grid's, with a warning, estimate
    2.9e-3); started warm they converge and the estimate meets solver.tol."""
    r = Planner().solve(battery.replace(limits={"jerk_max": 1e6}))
    assert r.nlp_solver == "fast" and r.warnings == (), r.warnings
    assert r.info["error_estimate"] <= battery.solver.tol
    assert r.info["final_N"] > 200
    assert all(a[0] == "fast" for a in r.info["attempts"])
