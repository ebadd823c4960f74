"""The Mehrotra mode's iterations in one C call (fast._Run._iterate_c, kernel.py
ws_mehrotra_loop) held to the Python loop they replace (fast._Run._iterate_python, still the
loop of the line-search mode and of a solve with an observer): the same iterates to the bit,
the same iteration counts, statuses and messages, on every task and on every way a solve
ends."""

import dataclasses

import numpy as np
import pytest

from diamond_ocp.nlp import fast as F
from diamond_ocp.plan import Planner

from .conftest import kinds
from .test_fast import captured_nlp, convex, fixed

pytestmark = pytest.mark.skipif(not F.FastSolver().available, reason="no C compiler")


def _bits(a):
    return None if a is None else np.ascontiguousarray(a, dtype=float).tobytes()


def _outcome(s):
    """Everything a Solution says about the solve, floats as bits."""
    return (s.status, s.iterations, s.message, _bits(s.x), _bits([s.f]), _bits(s.lam_g),
            _bits(s.lam_x))


def _fast_solves(monkeypatch, c_loop: bool, run):
    """The outcomes of every fast solve that run() makes, with the C loop or the Python
    one, and how many runs went through the C loop."""
    monkeypatch.setattr(F._Run, "c_loop", c_loop)
    seen, in_c = [], []
    real_solve, real_c = F.FastSolver.solve, F._Run._iterate_c

    def solve(self, nlp, data, option_set="convex", max_iter=3000, warm=None, observer=None):
        s = real_solve(self, nlp, data, option_set, max_iter, warm, observer)
        seen.append((option_set, _outcome(s)))
        return s

    def iterate_c(self):
        in_c.append(1)
        return real_c(self)

    monkeypatch.setattr(F.FastSolver, "solve", solve)
    monkeypatch.setattr(F._Run, "_iterate_c", iterate_c)
    try:
        run()
    finally:
        monkeypatch.setattr(F.FastSolver, "solve", real_solve)
        monkeypatch.setattr(F._Run, "_iterate_c", real_c)
    return seen, len(in_c)


@pytest.mark.parametrize("method", ["convex", "jerk"])
@pytest.mark.parametrize("name", [
    "battery", "right_to_left", "unequal_heights", "off_centre_big_corner",
    "heavy_payload_weak_motor", "bigger_robot", "arm_through_pi", "no_velocity_limit",
    "velocity_bound", "heavy"])
def test_the_c_loop_takes_the_python_loops_iterates(battery, monkeypatch, name, method):
    """Every fast solve of a plan (the convex solves, the jerk planner's convex starts and
    its line-search solves, warm starts on refined grids) ends the same to the bit."""
    problem = kinds(battery)[name]

    def run():
        Planner(problem).solve(problem, method)

    in_c, n_c = _fast_solves(monkeypatch, True, run)
    in_py, n_py = _fast_solves(monkeypatch, False, run)
    assert n_c > 0 and n_py == 0
    assert [s[0] for s in in_c] == [s[0] for s in in_py]
    for (opt, a), (_, b) in zip(in_c, in_py):
        assert a == b, (name, method, opt, a[:3], b[:3])


def _both(monkeypatch, nlp, data, option_set, max_iter):
    out = []
    for c_loop in (True, False):
        monkeypatch.setattr(F._Run, "c_loop", c_loop)
        out.append(F.FastSolver().solve(nlp, data, option_set, max_iter))
    monkeypatch.setattr(F._Run, "c_loop", True)
    a, b = out
    assert _outcome(a) == _outcome(b), (option_set, max_iter, a.message, b.message)
    return a


def test_the_c_loop_ends_as_the_python_loop(battery, monkeypatch):
    """Each way out of the loop: converged, the iteration limit with and without an
    acceptable iterate, the acceptable-level counter, the best acceptable iterate after
    ACCEPTABLE_ITER iterations without improvement (the jerk NLP under the Mehrotra mode,
    which does not converge and corrects the inertia with δ_w and δ_c), NaN in the
    functions, no inertia correction found."""
    nlp, data = captured_nlp(fixed(convex(battery)), "convex", "convex")
    jerk_nlp, jerk_data = captured_nlp(fixed(battery), "jerk", "jerk")
    modes = {"never": {"mehrotra": True, "tol": 0.0, "acceptable_tol": 1e-30},
             "loose": {"mehrotra": True, "tol": 0.0, "acceptable_tol": 1e-3},
             "stall": {"mehrotra": True, "tol": 0.0, "acceptable_tol": 1e2}}
    for k, v in modes.items():
        monkeypatch.setitem(F.MODES, k, v)
    ends = []
    for args in [(nlp, data, "convex", 3000), (nlp, data, "convex_start", 3000),
                 (nlp, data, "convex", 0), (nlp, data, "convex", 5),
                 (nlp, data, "loose", 25), (nlp, data, "loose", 3000),
                 (jerk_nlp, jerk_data, "stall", 300), (jerk_nlp, jerk_data, "never", 40),
                 (nlp, dataclasses.replace(data, p=np.full_like(data.p, np.nan)), "convex",
                  3000)]:
        s = _both(monkeypatch, *args)
        ends.append((s.status.value, s.message))
    monkeypatch.setattr(F, "PIVOT_REL", 1.0)   # every pivot is zero: no correction helps
    s = _both(monkeypatch, nlp, data, "convex", 3000)
    ends.append((s.status.value, s.message))
    assert ("optimal", "Solve_Succeeded") in ends
    assert ("max_iter", "Maximum_Iterations_Exceeded") in ends
    assert ("failed", F.MSG_NAN_FG) in ends and ("failed", F.MSG_INERTIA) in ends
    # the acceptable ends: the counter (convex, "loose"), the iteration limit with a best
    # iterate (convex, "loose", 25) and the stalled best iterate (jerk, "stall")
    assert ends.count(("acceptable", "Solved_To_Acceptable_Level")) == 3
