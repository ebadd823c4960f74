"""The interior-point iterations in one C call held to the Python loop they replace
(fast._Run._iterate_python, the loop of a solve with an observer): the Mehrotra mode's
(fast._Run._iterate_c, kernel.py ws_mehrotra_loop) and the line-search mode's
(fast._Run._iterate_c_ls, kernel.py ws_linesearch_loop). The same iterates to the bit, the
same iteration counts, statuses and messages, the same line searches (second-order
corrections tried and taken, tiny steps, trial points), on every task and on every way a
solve ends."""

import dataclasses

import numpy as np
import pytest

from diamond_ocp import load_config
from diamond_ocp.nlp import fast as F
from diamond_ocp.plan import Planner

from .conftest import BATTERY, kinds
from .test_fast import captured_nlp, convex, fixed

pytestmark = pytest.mark.skipif(not F.FastSolver().available, reason="no C compiler")


def _bits(a):
    return None if a is None else np.ascontiguousarray(a, dtype=float).tobytes()


def _outcome(s):
    """Everything a Solution says about the solve, floats as bits."""
    return (s.status, s.iterations, s.message, _bits(s.x), _bits([s.f]), _bits(s.lam_g),
            _bits(s.lam_x))


def _fast_solves(monkeypatch, c_loop: bool, run):
    """The outcomes of every fast solve that run() makes, with the C loops or the Python
    one, the line-search counts of every line-search run (in order), and how many runs
    went through each C loop."""
    monkeypatch.setattr(F._Run, "c_loop", c_loop)
    seen, counts, in_c, in_c_ls = [], [], [], []
    real_solve, real_run = F.FastSolver.solve, F._Run.run
    real_c, real_c_ls = F._Run._iterate_c, F._Run._iterate_c_ls

    def solve(self, nlp, data, option_set="convex", max_iter=3000, warm=None, observer=None):
        s = real_solve(self, nlp, data, option_set, max_iter, warm, observer)
        seen.append((option_set, _outcome(s)))
        return s

    def run_(self):
        try:
            return real_run(self)
        finally:
            if not self.mode["mehrotra"]:
                counts.append(dict(self.ls_counts))

    def iterate_c(self):
        in_c.append(1)
        return real_c(self)

    def iterate_c_ls(self):
        in_c_ls.append(1)
        return real_c_ls(self)

    monkeypatch.setattr(F.FastSolver, "solve", solve)
    monkeypatch.setattr(F._Run, "run", run_)
    monkeypatch.setattr(F._Run, "_iterate_c", iterate_c)
    monkeypatch.setattr(F._Run, "_iterate_c_ls", iterate_c_ls)
    try:
        run()
    finally:
        monkeypatch.setattr(F.FastSolver, "solve", real_solve)
        monkeypatch.setattr(F._Run, "run", real_run)
        monkeypatch.setattr(F._Run, "_iterate_c", real_c)
        monkeypatch.setattr(F._Run, "_iterate_c_ls", real_c_ls)
    return seen, counts, len(in_c), len(in_c_ls)


@pytest.mark.parametrize("method,grid", [("convex", "refined"), ("jerk", "refined"),
                                         ("jerk", "fixed")])
@pytest.mark.parametrize("name", list(kinds(load_config(BATTERY))))
def test_the_c_loop_takes_the_python_loops_iterates(battery, monkeypatch, name, method, grid):
    """Every fast solve of a plan (the convex solves, the jerk planner's convex starts and
    its line-search solves, warm starts on refined grids; refined and fixed grids) ends the
    same to the bit, after the same line searches; every task of kinds() (which holds
    variants())."""
    problem = kinds(battery)[name]
    if grid == "fixed":
        problem = problem.replace(solver={"tol": None})

    def run():
        Planner(problem).solve(problem, method)

    in_c, counts_c, n_c, n_c_ls = _fast_solves(monkeypatch, True, run)
    in_py, counts_py, n_py, n_py_ls = _fast_solves(monkeypatch, False, run)
    assert n_c > 0 and n_py == 0 and n_py_ls == 0
    assert (n_c_ls > 0) == (method == "jerk") and n_c_ls == len(counts_c)
    assert [s[0] for s in in_c] == [s[0] for s in in_py]
    for (opt, a), (_, b) in zip(in_c, in_py):
        assert a == b, (name, method, opt, a[:3], b[:3])
    assert counts_c == counts_py
    # (no task kind takes a second-order correction since the jerk mode's κ_ε and δ_w and
    # the banded solve's order: test_the_c_line_search_loop_ends_as_the_python_loop provokes
    # them, taken and rejected)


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


def _both_ls(monkeypatch, nlp, data, option_set, max_iter, **constants):
    """A line-search solve with the C loop and with the Python one, fast.py's constants
    patched: the same outcome and line searches; the outcome and the runs' counts."""
    out = []
    for c_loop in (True, False):
        with monkeypatch.context() as m:
            for k, v in constants.items():
                m.setattr(F, k, v)
            m.setattr(F._Run, "c_loop", c_loop)
            seen, counts, _, n_c_ls = _fast_solves(
                m, c_loop, lambda: F.FastSolver().solve(nlp, data, option_set, max_iter))
        assert n_c_ls == (len(counts) if c_loop else 0)
        out.append((seen, counts))
    (a, ca), (b, cb) = out
    assert a == b, (option_set, max_iter, constants, a[0][1][:3], b[0][1][:3])
    assert ca == cb, (option_set, max_iter, constants)
    return a[0][1], ca


def test_the_c_line_search_loop_ends_as_the_python_loop(battery, monkeypatch):
    """Each way out of the line-search loop and each path through its line search, on the
    jerk NLP (fixed grid), with fast.py's constants patched to provoke them: converged (the
    jerk and jerk_fallback modes, the jerk mode with its μ_init lowered for a grid of more
    than mu_init_intervals; second-order corrections tried, taken and rejected), the
    iteration limit (0, 7 and beyond convergence), the acceptable-level counter, the
    iteration limit with an acceptable iterate, the stalled best iterate, NaN in the
    functions, no inertia correction, the line search failing (ALPHA_MIN; a stricter filter)
    with the restart after it, up to MAX_SOC corrections of one step (KAPPA_SOC 10),
    the tiny-step rule (a strict filter with ALPHA_MIN ~ 0), Σ
    clipped hard (KAPPA_SIGMA)."""
    nlp, data = captured_nlp(fixed(battery), "jerk", "jerk")
    modes = {"ls_never": {"mehrotra": False, "tol": 0.0, "acceptable_tol": 1e-30,
                          "mu_init": 1e-3},
             "ls_loose": {"mehrotra": False, "tol": 0.0, "acceptable_tol": 1e-5,
                          "mu_init": 1e-3},
             "ls_stall": {"mehrotra": False, "tol": 0.0, "acceptable_tol": 1e2,
                          "mu_init": 1e-3},
             "ls_scaled": {**F.MODES["jerk"], "mu_init_intervals": 50}}
    for k, v in modes.items():
        monkeypatch.setitem(F.MODES, k, v)
    nan = dataclasses.replace(data, p=np.full_like(data.p, np.nan))
    ends, total = [], dict.fromkeys(F._LS_COUNTS, 0)
    soc_rejected = 0
    for args, constants in [
            ((data, "jerk", 3000), {}), ((data, "jerk_fallback", 3000), {}),
            ((data, "jerk", 0), {}), ((data, "jerk", 7), {}), ((data, "ls_never", 60), {}),
            ((data, "ls_scaled", 3000), {}),
            ((data, "ls_loose", 3000), {}), ((data, "ls_loose", 25), {}),
            ((data, "ls_stall", 300), {}), ((nan, "jerk", 3000), {}),
            ((data, "jerk", 3000), {"PIVOT_REL": 1.0}),
            ((data, "jerk", 3000), {"ALPHA_MIN": 0.3}),
            ((data, "jerk", 3000), {"GAMMA_THETA": 0.5, "GAMMA_PHI": 0.5}),
            ((data, "jerk", 3000), {"ETA_PHI": 0.5, "KAPPA_SOC": 0.0}),
            ((data, "jerk", 3000), {"ETA_PHI": 0.5, "KAPPA_SOC": 10.0}),
            ((data, "jerk", 3000), {"MAX_SOC": 0}),
            ((data, "jerk", 12), {"GAMMA_THETA": 0.5, "GAMMA_PHI": 0.5, "ALPHA_MIN": 1e-300}),
            ((data, "jerk", 3000), {"KAPPA_SIGMA": 1.5})]:
        out, counts = _both_ls(monkeypatch, nlp, *args, **constants)
        ends.append((out[0].value, out[2]))
        for c in counts:
            for k in total:
                total[k] += c[k]
            soc_rejected += c["n_soc"] - c["n_soc_taken"]
    assert ("optimal", "Solve_Succeeded") in ends
    assert ("max_iter", "Maximum_Iterations_Exceeded") in ends
    assert ends.count(("acceptable", "Solved_To_Acceptable_Level")) == 3
    failures = [m for s, m in ends if s == "failed"]
    for msg in (F.MSG_NAN_FG, F.MSG_INERTIA, F.MSG_LINESEARCH):
        assert any(m.startswith(msg) and "restarted" in m for m in failures), msg
    assert total["n_soc_taken"] > 0 and soc_rejected > 0 and total["n_tiny"] > 0


def test_the_inertia_correction_skips_the_unperturbed_trial_while_corrections_go_on(
        battery, monkeypatch):
    """While the corrections go on from one iteration to the next (the last factorisation
    needed a δ_w), the next starts at the last δ_w / 3 without the trial at δ_w = 0 (every
    other iteration tries δ_w = 0 first); the C loop does the same (the same outcome to the
    bit, and as many factorisations: _LS_COUNTS). The jerk NLP at N = 800, where the b
    pivots need δ_w near the optimum."""
    nlp, data = captured_nlp(fixed(battery).replace(solver={"N": 800}), "jerk", "jerk")
    iterations = []
    real_factor, real_fwi = F._Run.factor, F._Run.factor_with_inertia

    def factor_with_inertia(self, state):
        iterations.append((state["dw_last"], bool(state.get("needed")), []))
        return real_fwi(self, state)

    def factor(self, delta_w, delta_c):
        iterations[-1][2].append(delta_w)
        return real_factor(self, delta_w, delta_c)

    monkeypatch.setattr(F._Run, "factor_with_inertia", factor_with_inertia)
    monkeypatch.setattr(F._Run, "factor", factor)
    monkeypatch.setattr(F._Run, "c_loop", False)
    python = F.FastSolver().solve(nlp, data, "jerk", 3000)
    monkeypatch.setattr(F._Run, "factor_with_inertia", real_fwi)
    monkeypatch.setattr(F._Run, "factor", real_factor)
    monkeypatch.setattr(F._Run, "c_loop", True)
    c_counts = []
    real_c_ls = F._Run._iterate_c_ls

    def iterate_c_ls(self):
        out = real_c_ls(self)
        c_counts.append(self.ls_counts["n_factor"])
        return out

    monkeypatch.setattr(F._Run, "_iterate_c_ls", iterate_c_ls)
    c = F.FastSolver().solve(nlp, data, "jerk", 3000)
    assert python.status is c.status and _outcome(python) == _outcome(c)
    assert c_counts == [sum(len(it[2]) for it in iterations)]
    going_on = [it for it in iterations if it[1] and it[0] > 0]
    assert going_on   # the skip was taken (twice here)
    for dw_last, needed, tried in iterations:
        if needed and dw_last > 0:
            assert tried[0] == max(F.DELTA_W_MIN, dw_last / 3)
        else:
            assert tried[0] == 0.0
