"""The structure-exploiting solver (diamond_ocp/nlp/fast.py, kernel.py) held to Ipopt: the
same optimum on the same NLPs, its Newton steps against Ipopt's own derivatives, its
failures falling back to Ipopt, infeasible tasks reported as such."""

import ctypes

import casadi as ca
import numpy as np
import pytest

from diamond_ocp import InfeasibleError
from diamond_ocp.nlp import fast as F
from diamond_ocp.nlp import solvers as S
from diamond_ocp.nlp.ipopt import IpoptSolver
from diamond_ocp.plan import Planner
from diamond_ocp.status import Status

from .conftest import variants

# Both solvers stop at a scaled KKT error of ~1e-10 (fast) and 1e-14 (Ipopt, convex); T
# then agrees to ~1e-10: 1e-8 is the bar.
T_TOL = 1e-8
SD_TOL = 1e-5  # ṡ at the nodes, relative to its maximum (where s̈ may be flat, ṡ is not)


def convex(problem):
    return problem.replace(limits={"jerk_max": None}, solver={"method": "convex"})


def fixed(problem):
    """On the configured grid (no refinement: its choices follow the solutions, so two
    solvers that agree to 1e-10 may refine a little differently)."""
    return problem.replace(solver={"tol": None})


@pytest.fixture(scope="module")
def planners():
    return Planner(nlp_solver="fast"), Planner(nlp_solver="ipopt")


@pytest.mark.parametrize("name", [
    "battery", "right_to_left", "unequal_heights", "off_centre_big_corner",
    "heavy_payload_weak_motor", "bigger_robot", "arm_through_pi", "no_velocity_limit"])
def test_convex_reaches_ipopts_optimum(battery, planners, name):
    problem = fixed(convex(variants(battery)[name]))
    fast, ipopt = planners
    rf, ri = fast.solve(problem), ipopt.solve(problem)
    assert rf.nlp_solver == "fast" and ri.nlp_solver == "ipopt"
    assert [a[0] for a in rf.info["attempts"]] == ["fast"] * len(rf.info["attempts"]), name
    assert abs(rf.traversal_time / ri.traversal_time - 1) < T_TOL, name
    sd_f, sd_i = np.sqrt(rf.profile.b), np.sqrt(ri.profile.b)
    assert np.max(np.abs(sd_f - sd_i)) < SD_TOL * np.max(sd_i), name


@pytest.mark.parametrize("N", [100, 101, 150, 200, 400])
def test_norm_rows_solve_on_every_grid(battery, planners, N):
    """With the Cartesian limits (norm rows ‖a‖ ≤ accel_max, ‖v‖ ≤ speed_max) both solvers
    reach the same optimum on every grid: unscaled, the squared rows (~400 m²/s⁴) carried
    rounding above the solvers' tolerances and both failed on some N (rows.py)."""
    problem = fixed(convex(battery)).replace(limits={"accel_max": 20.0, "speed_max": 1.6},
                                             solver={"N": N})
    fast, ipopt = planners
    rf, ri = fast.solve(problem), ipopt.solve(problem)
    assert rf.nlp_solver == "fast" and ri.nlp_solver == "ipopt"
    assert abs(rf.traversal_time / ri.traversal_time - 1) < T_TOL, N


def captured_nlp(problem, method: str, option_set: str):
    """The NLP and its data of the first solve with option_set on the configured grid
    (problem.solver.N intervals) as the planner of method builds them (fast pipeline): a
    jerk solve on N ≥ planners.jerk.SEQUENCE_MIN_N intervals is preceded by one on a
    coarser grid, and with solver.tol set finer grids follow."""
    seen = {}
    real = S.Solvers.solve_in_turn   # every solve goes through it

    def spy(self, nlp, data, tries, fallback=True):
        for t in tries:
            seen.setdefault((t[0], len(data.grid) - 1), (nlp, data))
        return real(self, nlp, data, tries, fallback)

    S.Solvers.solve_in_turn = spy
    try:
        Planner(nlp_solver="fast").solve(problem, method)
    finally:
        S.Solvers.solve_in_turn = real
    return seen[(option_set, problem.solver.N)]


def _captured_jerk_nlp(problem):
    """The jerk NLP and its data as the jerk planner builds them."""
    return captured_nlp(problem, "jerk", "jerk")


@pytest.mark.parametrize("name", ["battery", "right_to_left", "unequal_heights",
                                  "bigger_robot", "heavy_payload_weak_motor"])
def test_jerk_nlp_reaches_ipopts_optimum(battery, name):
    """The same jerk NLP (same grid, same start) solved by both: the same local optimum.
    (End to end the two pipelines differ by their convex starts, whose tolerances are the
    solvers' own: the grid moves and T with it by ~1e-8.)"""
    nlp, data = _captured_jerk_nlp(variants(battery)[name])
    sf = F.FastSolver().solve(nlp, data, "jerk", 400)
    si = IpoptSolver().solve(nlp, data, "jerk", 3000)
    assert sf.status is Status.OPTIMAL and si.status is Status.OPTIMAL, name
    h = nlp.x["h"]
    T_f, T_i = np.sum(data.physical(sf.x)[h]), np.sum(data.physical(si.x)[h])
    # the jerk NLP converges to tol 1e-10 (both): T agrees to ~1e-9
    assert abs(T_f / T_i - 1) < T_TOL, (name, T_f, T_i)
    c = nlp.x["c"]
    assert np.max(np.abs(sf.x[c] - si.x[c])) < SD_TOL * np.max(si.x[c]), name


def test_newton_steps_solve_ipopts_linearised_kkt(battery, monkeypatch):
    """The C kernel's Newton step at the start of a jerk solve satisfies the primal-dual
    equations built from Ipopt's own Jacobian and Hessian of the same NLP (an independent
    assembly): to rounding where no regularisation is active. (The steps are watched in the
    Python loop, which calls _Run.direction; the C loop takes the same steps,
    test_fast_loop.py.)"""
    monkeypatch.setattr(F._Run, "c_loop", False)
    nlp, data = _captured_jerk_nlp(battery)
    problem, der = nlp.ipopt_problem
    fg = ca.Function("fg", [problem["x"], problem["p"]],
                     [problem["g"], ca.gradient(problem["f"], problem["x"])])
    checked = []
    real = F._Run.direction

    def check(self, mu, c=None, copy=True):
        d = real(self, mu, c, copy)
        if d is None or c is not None or len(checked) >= 2:
            return d
        ev, kkt, n_x = self.ev, self.kkt, self.n_x
        a = self.a
        x, s = a["v"][:n_x], a["v"][n_x:]
        g, grad = (np.asarray(v).ravel() for v in fg(x, data.p))
        g, grad = g * ev.d_g, grad * ev.d_f
        J = np.asarray(ca.densify(der["jac_g"](x, data.p)[1])) * ev.d_g[:, None]
        Hu = np.asarray(ca.densify(der["hess_lag"](x, data.p, ev.d_f, a["y"] * ev.d_g)))
        H = Hu + Hu.T - np.diag(np.diag(Hu))
        dx, ds = d["v"][:n_x], d["v"][n_x:]
        zv = np.bincount(self.idx, weights=-self.sgn * a["w"], minlength=self.nv)
        dz = np.bincount(self.idx, weights=-self.sgn * d["w"], minlength=self.nv)
        free = ~kkt.fixed
        r1 = H @ dx + J.T @ d["y"] + dz[:n_x] + grad + J.T @ a["y"] + zv[:n_x]
        r2 = (-d["y"] + dz[n_x:] - a["y"] + zv[n_x:])[kkt.ineq]
        r3 = (J @ dx + g - self.b_eq)[kkt.eq]
        r4 = (J @ dx - ds + g - s)[kkt.ineq]
        r5 = a["w"] * d["gap"] + a["gap"] * d["w"] - (mu - a["w"] * a["gap"])
        scale = 1 + np.max(np.abs(grad)) + np.max(np.abs(J)) * (1 + np.max(np.abs(d["y"])))
        checked.append(max(np.max(np.abs(r1[free])), np.max(np.abs(r2)), np.max(np.abs(r3)),
                           np.max(np.abs(r4)), np.max(np.abs(r5))) / scale)
        return d

    F._Run.direction = check
    try:
        F.FastSolver().solve(nlp, data, "jerk", 3)
    finally:
        F._Run.direction = real
    assert len(checked) == 2
    # first step: no regularisation (δ_c = 1e-8 where the matrix is singular moves the
    # equality rows by δ_c Δy ~ 1e-5 relative at most)
    assert max(checked) < 1e-4, checked


def test_a_failing_fast_solve_falls_back_to_ipopt_and_says_so(battery, monkeypatch):
    def fail(self, nlp, data, option_set="convex", max_iter=3000, warm=None, observer=None):
        return F.Solution(status=Status.FAILED, x=data.x0, f=np.nan, iterations=7,
                          message="forced failure", solver="fast")

    monkeypatch.setattr(F.FastSolver, "solve", fail)
    r = Planner(nlp_solver="fast").solve(convex(battery))
    assert r.nlp_solver == "ipopt"
    assert r.info["attempts"][0] == ("fast", "forced failure", 7)
    assert r.info["attempts"][1][0] == "ipopt"
    assert r.summary()["nlp_solver"] == "ipopt"


class _Recorder:
    """A stand-in for either solver: records (its name, option set, max_iter) and succeeds
    on the option sets in ``ok``."""

    available = True

    def __init__(self, name, calls, ok=(), fails=Status.FAILED):
        self.name, self.calls, self.ok, self.fails = name, calls, ok, fails

    def solve(self, nlp, data, option_set, max_iter, warm=None, observer=None):
        self.calls.append((self.name, option_set, max_iter))
        status = Status.OPTIMAL if (self.name, option_set) in self.ok else self.fails
        return F.Solution(status=status, x=data.x0, f=0.0, iterations=1, message="",
                          solver=self.name)


FAIL, OUT = Status.FAILED, Status.MAX_ITER


@pytest.mark.parametrize("nlp_solver, fallback, ok, fast_fails, expected", [
    ("fast", True, (), FAIL, [("fast", "jerk", 400), ("fast", "jerk_fallback", 400),
                              ("ipopt", "jerk", 400), ("ipopt", "jerk_fallback", 3000)]),
    ("fast", True, (), OUT, [("fast", "jerk", 400), ("ipopt", "jerk", 400),
                             ("ipopt", "jerk_fallback", 3000)]),
    ("fast", True, (("fast", "jerk_fallback"),), FAIL,
     [("fast", "jerk", 400), ("fast", "jerk_fallback", 400)]),
    ("fast", True, (("ipopt", "jerk"),), FAIL,
     [("fast", "jerk", 400), ("fast", "jerk_fallback", 400), ("ipopt", "jerk", 400)]),
    ("fast", False, (), FAIL, [("fast", "jerk", 400)]),
    ("ipopt", True, (), FAIL, [("ipopt", "jerk", 400), ("ipopt", "jerk_fallback", 3000)]),
    ("ipopt", False, (), FAIL, [("ipopt", "jerk", 400)]),
])
def test_option_sets_are_tried_in_turn_on_the_fast_solver_then_on_ipopt(
        nlp_solver, fallback, ok, fast_fails, expected):
    """solve_in_turn: the fast solver on each option set until one converges, then Ipopt on
    each; without fallback the first option set alone; each with its own iteration limit;
    the attempts listed in that order; a fast attempt out of iterations (fast_fails
    MAX_ITER) goes to Ipopt at once."""
    calls = []
    solvers = S.Solvers(nlp_solver, ipopt=_Recorder("ipopt", calls, ok),
                        fast=_Recorder("fast", calls, ok, fast_fails))
    data = type("Data", (), {"grid": np.zeros(3), "x0": np.zeros(2)})()
    sol, attempts = solvers.solve_in_turn(
        None, data, [("jerk", 400, 400, None), ("jerk_fallback", 400, 3000, None)], fallback)
    assert calls == expected
    assert [a[0] for a in attempts] == [c[0] for c in expected]
    assert sol.status.ok == bool(ok)


def test_a_failing_fast_jerk_solve_tries_the_fast_fallback_option_set_before_ipopt(
        battery, monkeypatch):
    """Where the fast solver's "jerk" attempt fails, its "jerk_fallback" attempt comes
    next (not Ipopt) and reaches the optimum of the first (1e-8: the two option sets'
    tolerances, as against Ipopt)."""
    p = fixed(battery)
    reference = Planner(p).solve(p)
    real = F.FastSolver.solve

    def jerk_fails(self, nlp, data, option_set="convex", max_iter=3000, warm=None,
                   observer=None):
        if option_set == "jerk":
            return F.Solution(status=Status.FAILED, x=data.x0, f=np.nan, iterations=5,
                              message="forced failure", solver="fast")
        return real(self, nlp, data, option_set, max_iter, warm, observer)

    monkeypatch.setattr(F.FastSolver, "solve", jerk_fails)
    r = Planner(p).solve(p)
    assert r.nlp_solver == "fast"
    assert r.info["attempts"][0] == ("fast", "forced failure", 5)
    assert [a[0] for a in r.info["attempts"]] == ["fast", "fast"]
    assert r.traversal_time == pytest.approx(reference.traversal_time, rel=T_TOL)


def test_a_failed_line_search_solve_is_restarted_once_before_the_fallback(battery,
                                                                          monkeypatch):
    """A jerk solve whose first run fails is run again from a start pushed the mode's
    restart_push inside its bounds (not handed to Ipopt), and says so; the restart reaches
    the same T (the optimum does not depend on the start: 1e-9 is the fast solver's bar
    against Ipopt)."""
    p = fixed(battery)
    reference = Planner(p).solve(p)
    real, pushes = F.FastSolver._run, []
    first, again = F.MODES["jerk"]["bound_push"], F.MODES["jerk"]["restart_push"]

    def first_fails(self, kkt, blocks, data, mode, max_iter, observer, push=None):
        pushes.append(push)
        if not mode["mehrotra"] and push == first:
            return (Status.FAILED, data.x0, float("nan"), 5, "forced failure", None)
        return real(self, kkt, blocks, data, mode, max_iter, observer, push)

    monkeypatch.setattr(F.FastSolver, "_run", first_fails)
    r = Planner(p).solve(p)
    assert r.nlp_solver == "fast"
    assert first != again and again in pushes
    jerk_attempts = [a for a in r.info["attempts"] if "restarted" in a[1]]
    assert jerk_attempts and "forced failure" in jerk_attempts[0][1]
    assert r.traversal_time == pytest.approx(reference.traversal_time, rel=1e-9)


def test_gravity_infeasible_is_infeasible_error(battery):
    for method in ("convex", "jerk"):
        problem = battery if method == "jerk" else convex(battery)
        with pytest.raises(InfeasibleError) as exc:
            Planner().solve(problem.replace(limits={"tau_max": 1.0}), method)
        assert exc.value.s is not None


def test_an_infeasible_nlp_is_infeasible_error_not_a_crash(battery, monkeypatch):
    """Where the fast solver fails and Ipopt finds the problem infeasible, the planner
    raises InfeasibleError (Ipopt's verdict), never a crash."""
    def fail(self, nlp, data, option_set="convex", max_iter=3000, warm=None, observer=None):
        return F.Solution(status=Status.FAILED, x=data.x0, f=np.nan, iterations=1,
                          message="forced failure", solver="fast")

    def infeasible(self, nlp, data, option_set="convex", max_iter=3000, warm=None):
        return F.Solution(status=Status.INFEASIBLE, x=data.x0, f=np.nan, iterations=3,
                          message="Infeasible_Problem_Detected", solver="ipopt")

    monkeypatch.setattr(F.FastSolver, "solve", fail)
    monkeypatch.setattr(IpoptSolver, "solve", infeasible)
    with pytest.raises(InfeasibleError) as exc:
        Planner().solve(convex(battery))
    assert "Infeasible_Problem_Detected" in str(exc.value)


def test_ipopt_reproduces_the_reference_figures(battery):
    """solver.nlp_solver: ipopt gives the battery task's figures on the N = 200 grid alone
    (6 digits), which the fast solver gives too (the bench's ΔT)."""
    p = fixed(battery.replace(solver={"nlp_solver": "ipopt"}))
    assert round(Planner(p).solve(convex(p)).traversal_time, 6) == 0.226489
    assert round(Planner(p).solve(p).traversal_time, 6) == 0.296769


def test_planner_plans_a_loop_of_picks(battery):
    """The reusable planner: one task per pick, the template's robot and limits."""
    planner = Planner(convex(battery))
    results = [planner.plan(pick=(-0.15, -0.72), place=(x, -0.72)) for x in (0.10, 0.15)]
    assert results[0].traversal_time < results[1].traversal_time  # a longer traverse
    for r, x in zip(results, (0.10, 0.15)):
        assert r.problem.path.place == (x, -0.72)
        assert r.status.ok and r.nlp_solver == "fast"


def test_the_c_predictor_corrector_takes_the_numpy_steps(battery, monkeypatch):
    """ws_mehrotra (one C call) and _mehrotra_numpy (its formulas in numpy) give the same
    iterations and optimum on the battery convex NLP: the C step is the documented one
    (1e-12: rounding of the means, see the next test)."""
    p = convex(fixed(battery))
    c_step = Planner(p).solve(p)
    monkeypatch.setattr(F._Run, "_mehrotra", F._Run._mehrotra_numpy)
    numpy_step = Planner(p).solve(p)
    assert numpy_step.iterations == c_step.iterations
    assert numpy_step.traversal_time == pytest.approx(c_step.traversal_time, rel=1e-12)


def test_kernel_mean_is_numpys():
    """ws_mehrotra's mean (numpy's pairwise summation) equals np.mean, so that the C
    predictor-corrector takes the steps of _mehrotra_numpy: to the bit with numpy's
    summation order today; the bound is pairwise summation's rounding error (another
    summation order in a future numpy), which moves an iterate by as little."""
    from diamond_ocp.nlp import kernel as K
    lib = K.library()
    if lib is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(1)
    for n in [0, 1, 7, 8, 9, 127, 128, 129, 1000, 3399, 8193, 20001]:
        a = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)
        want = float(np.mean(a)) if n else 0.0
        got = lib["ws_mean"](a.ctypes.data, n)
        bound = (2 + np.log2(n + 1)) * np.finfo(float).eps * (np.mean(np.abs(a)) if n else 0)
        assert abs(got - want) <= bound, n   # pairwise summation's rounding bound


@pytest.mark.parametrize("m", [1, 3, 8, 24, 30])
def test_band_cases_agree_with_the_numpy_reference(m):
    """band_ldl / band_solve, specialised for m <= 24 and general above, agree with the
    numpy reference and solve the system."""
    from diamond_ocp.nlp import band as B
    from diamond_ocp.nlp import kernel as K
    bk = K.band()
    if not bk.compiled:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(m)
    n = 3 * m + 7
    A = rng.standard_normal((n, m + 1))
    A[:, 0] = np.abs(A[:, 0]) + 2.0 * m
    tiny = np.full(n, 1e-12)
    F1, F2 = A.copy(), A.copy()
    assert bk.ldl(F1, tiny) == B._ldl_numpy(F2, tiny)
    assert np.allclose(F1, F2, rtol=1e-10, atol=1e-12)
    b = rng.standard_normal(n)
    x1 = bk.solve(F1, b.copy())
    x2 = B._solve_numpy(F1, b.copy())
    assert np.allclose(x1, x2, rtol=1e-10, atol=1e-14)
    K_ = A.copy()
    for t in range(1, m + 1):
        K_[:t, t] = 0.0
    r = bk.matvec(K_, x1) - b
    assert np.max(np.abs(r)) < 1e-9 * (1 + np.max(np.abs(b)))


def test_a_reused_frame_gives_the_same_bits_as_a_fresh_one(battery):
    """Runs on one structure reuse its arrays and C workspace (fast._Frame): a task solved
    after others gives the same bits as in a new planner, convex and jerk, also with the
    arrays that _Frame.zero leaves (the matrix factor, the block buffers and scratch)
    filled with NaN in between: every run writes them before it reads them."""
    p = fixed(battery)
    place = [p.path.place[0] - 0.03, p.path.place[1]]
    for method in ("convex", "jerk"):
        fresh = Planner(p, cache=0).plan(place=place, method=method)
        planner = Planner(p, cache=0)
        planner.plan(method=method)
        frames = [fr for kkt in planner.solvers.fast._kkts.values()
                  for pool in kkt.frames.values() for fr in pool]
        assert frames
        for fr in frames:
            fr.a["A"].fill(np.nan)
            fr.buf.fill(np.nan)
            for blk in fr.blocks:
                for k in ("Drow", "zb", "rows", "lam", "gob", "fob"):
                    if blk[k] is not None:
                        blk[k].fill(np.nan)
        again = planner.plan(place=place, method=method)
        assert again.traversal_time == fresh.traversal_time, method
        assert again.iterations == fresh.iterations, method
        np.testing.assert_array_equal(again.profile.a, fresh.profile.a)


def test_run_frames_are_kept_for_the_last_layouts_only(battery):
    """The refinement meets a new grid size at about every task: only the FRAME_LAYOUTS
    layouts used last keep their run frames (memory bounded over a long run of tasks)."""
    planner = Planner(convex(fixed(battery)), cache=0)
    for N in range(100, 100 + 2 * F.FRAME_LAYOUTS):
        planner.plan(N=N)
    solver = planner.solvers.fast
    held = [k for k in solver._kkts.values() if k.frames]
    assert len(held) == F.FRAME_LAYOUTS
    assert len(solver._kkts) >= 2 * F.FRAME_LAYOUTS


def test_the_c_gather_plans_are_numpys(battery, monkeypatch):
    """kernel.plan (the Newton matrix's gather plans in C) builds _plan_numpy's arrays: on
    random targets (some past n, some targets forced, none or several attached arrays) and
    on every plan of the convex and jerk NLPs of a task."""
    from diamond_ocp.nlp import kernel as K
    rng = np.random.default_rng(0)
    for _ in range(200):
        n, nt = int(rng.integers(1, 200)), int(rng.integers(0, 600))
        tgt = rng.integers(0, n + 20, nt)
        forced = rng.choice(n, int(rng.integers(0, n + 1)), replace=False)
        att = [rng.integers(-5, 10**6, nt) for _ in range(int(rng.integers(0, 3)))]
        a, b = F._plan_numpy(tgt, n, forced, *att), K.plan(tgt, n, forced, *att)
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
    calls = []
    real = F._plan

    def spy(*args):
        calls.append((args, real(*args)))
        return calls[-1][1]

    monkeypatch.setattr(F, "_plan", spy)
    p = fixed(battery)
    Planner(p, cache=0).solve(p, "jerk")   # the convex start's NLP and the jerk NLP
    assert len(calls) >= 6
    for args, got in calls:
        for x, y in zip(got, F._plan_numpy(*args)):
            np.testing.assert_array_equal(x, y)


def test_a_watching_observer_keeps_the_c_loop_and_reads_it(battery):
    """An observer with watch(reader) leaves the iterations in C (the same bits as without
    an observer, none in Python) and is given a reader of the loop's iteration and
    objective: after the run, the solve's own (convex and line-search modes). A plain
    callable is called at every iteration (the Python loop)."""

    class Watch:
        def __init__(self):
            self.readers = []

        def __call__(self, iteration, objective):
            raise AssertionError("called per iteration: the Python loop ran")

        def watch(self, reader):
            self.readers.append(reader)

    for method, option_set in (("convex", "convex"), ("jerk", "jerk")):
        nlp, data = captured_nlp(fixed(battery), method, option_set)
        plain = F.FastSolver().solve(nlp, data, option_set)
        w = Watch()
        watched = F.FastSolver().solve(nlp, data, option_set, observer=w)
        assert watched.status.ok and watched.iterations == plain.iterations
        assert watched.x.tobytes() == plain.x.tobytes()
        assert len(w.readers) == 1
        assert w.readers[0]() == (watched.iterations, watched.f)
        calls = []   # a plain callable: every iteration, in Python, the same bits
        called = F.FastSolver().solve(nlp, data, option_set,
                                      observer=lambda it, f, c=calls: c.append(it))
        assert called.x.tobytes() == plain.x.tobytes()
        assert calls == list(range(plain.iterations + 1))


def test_the_c_row_maxima_are_scale_froms(battery, monkeypatch):
    """_Run._scale takes each row's largest |J| from ws_row_max (C): the row maxima of
    _Eval.scale_from's numpy reductions bit for bit, so the same scaling, on the convex
    start's NLP and the jerk NLP; a NaN in the Jacobian stays a NaN, as in
    np.maximum."""
    from diamond_ocp.nlp import kernel as K
    checked = []
    real = F._Run._scale

    def numpy_rows(ev, jac):
        want = np.zeros(ev.n_g)
        for it, J in zip(ev.blocks.items, jac):
            order, starts, rows = it["row_groups"]
            want[rows] = np.maximum.reduceat(np.abs(J).ravel()[order], starts)
        return want

    def scale(self, ev):
        real(self, ev)
        jac = [blk["J"] for blk in self.blocks]   # still the unscaled evaluation's
        ref = F._Eval(ev.blocks, ev._p, ev.band)
        ref.scale_from(self.a["grad"], jac)
        assert ref.d_f == ev.d_f and ref.d_g.tobytes() == ev.d_g.tobytes()
        for nan in (False, True):
            keep = jac[0][0, 0]
            if nan:
                jac[0][0, 0] = np.nan
            rmax = np.empty(ev.n_g)
            K.library()["ws_row_max"](ctypes.byref(self.ws), rmax.ctypes.data)
            want = numpy_rows(ev, jac)
            jac[0][0, 0] = keep
            assert np.isnan(rmax).sum() == nan and np.any(rmax > 0)
            assert rmax.tobytes() == want.tobytes()
        checked.append(1)

    monkeypatch.setattr(F._Run, "_scale", scale)
    p = fixed(battery)
    Planner(p, cache=0).solve(p, "jerk")
    assert len(checked) >= 2


def test_the_c_least_squares_multipliers_are_numpys(battery, monkeypatch):
    """ws_ls_multipliers (one C call) gives _least_squares_numpy's multipliers to the bit:
    the same cold-start iterations and optimum on the convex and jerk tasks."""
    seen = {"c": [], "numpy": []}
    real = F._Run.least_squares_multipliers

    def spy(kind, fn):
        def call(self):
            y = fn(self)
            seen[kind].append(None if y is None else y.copy())
            return y
        return call

    for name in ("battery", "heavy_payload_weak_motor", "arm_through_pi"):
        for method in ("convex", "jerk"):
            p = fixed(variants(battery)[name])
            monkeypatch.setattr(F._Run, "least_squares_multipliers", spy("c", real))
            c = Planner(p, cache=0).solve(p, method)
            monkeypatch.setattr(F._Run, "least_squares_multipliers",
                                spy("numpy", F._Run._least_squares_numpy))
            ref = Planner(p, cache=0).solve(p, method)
            assert c.traversal_time == ref.traversal_time and c.iterations == ref.iterations
    assert len(seen["c"]) == len(seen["numpy"]) >= 6
    for yc, yn in zip(seen["c"], seen["numpy"]):
        assert (yc is None) == (yn is None)
        if yc is not None:
            np.testing.assert_array_equal(yc, yn)


def test_a_cold_mehrotra_start_is_on_the_central_path(battery, monkeypatch):
    """A cold convex run starts every bound multiplier at MEHROTRA_MU_START / gap (one
    complementarity, to rounding: w gap is one product of a quotient), a warm one at
    WARM_MU / gap; the jerk method's convex start and its line-search (jerk) runs at w = 1
    (Ipopt's bound_mult_init_val)."""
    seen = []
    real = F._Run.start

    def spy(self):
        real(self)
        seen.append((self.mode, self.warm, self.a["w"] * self.gap(self.a["v"]),
                     self.a["w"].copy()))

    monkeypatch.setattr(F._Run, "start", spy)
    p = fixed(battery)
    Planner(p, cache=0).solve(p, "jerk")                       # convex start, then jerk
    Planner(p, cache=0).solve(p.replace(solver={"tol": 1e-4}), "convex")  # cold, then warm
    convex, start = F.MODES["convex"], F.MODES["convex_start"]
    cold = [c for m, w, c, _ in seen if m is convex and not w]
    warm = [c for m, w, c, _ in seen if m is convex and w]
    at_one = [w0 for m, w, _, w0 in seen if (m is start or not m["mehrotra"]) and not w]
    assert len(cold) == 1 and warm and len(at_one) >= 2
    for comp in cold:
        np.testing.assert_allclose(comp, F.MEHROTRA_MU_START, rtol=4e-16)
    for comp in warm:
        np.testing.assert_allclose(comp, F.WARM_MU, rtol=4e-16)
    for w0 in at_one:
        assert np.all(w0 == 1.0)


def test_a_start_reuses_the_scalings_evaluation_only_where_it_is_the_scaled_one(
        battery, monkeypatch):
    """Where the gradient-based scaling is the identity (the convex NLP's rows come in
    units of their bounds), a run's start takes g, ∇f and J from the scaling's evaluation:
    the start state (x, slacks, multipliers, g, ∇f, J) is the one of evaluating again, to
    the bit, cold and warm; where the scaling is not the identity it evaluates again."""
    states = []
    real_start, real_scale = F._Run.start, F._Run._scale

    def scale(self, ev):
        real_scale(self, ev)
        if force_again:
            self._at_start = False

    def start(self):
        real_start(self)
        a = self.a
        states.append((self._at_start, self.warm, [a[k].copy() for k in ("v", "w", "y", "g",
                                                                            "grad")],
                       [blk["J"].copy() for blk in self.blocks]))

    monkeypatch.setattr(F._Run, "_scale", scale)
    monkeypatch.setattr(F._Run, "start", start)
    p = convex(battery).replace(solver={"tol": 1e-4})
    runs = {}
    for force_again in (False, True):
        states.clear()
        Planner(p, cache=0).solve(p, "convex")
        runs[force_again] = list(states)
    assert [s[0] for s in runs[False]] == [True] * len(runs[False])
    assert {s[1] for s in runs[False]} == {False, True}   # cold and warm starts
    for (_, _, arrays, jac), (again, _, arrays2, jac2) in zip(runs[False], runs[True]):
        assert not again
        for x, y in zip(arrays + jac, arrays2 + jac2):
            np.testing.assert_array_equal(x, y)
    # a scaling that is not the identity: evaluated again
    monkeypatch.setattr(F, "SCALING_GRADIENT", 1e-3)
    force_again = False
    states.clear()
    Planner(p.replace(solver={"tol": None}), cache=0).solve(p.replace(solver={"tol": None}),
                                                            "convex")
    assert states and not any(s[0] for s in states)


def test_the_c_scaling_is_the_python_one(battery, monkeypatch):
    """A run scales its NLP (Ipopt's gradient-based scaling) from ∇f and the Jacobian
    evaluated in C (_Run._scale); _Eval.set_scaling evaluates them in Python: the same d_f
    and d_g to the bit on the convex, convex-start and jerk NLPs of three tasks, with rows
    and f scaled: the tasks' gradients stay below SCALING_GRADIENT (no scaling at all), so
    it is lowered here to 0.05 to make both scale most rows (and f, on the jerk NLPs)."""
    monkeypatch.setattr(F, "SCALING_GRADIENT", 0.05)
    seen = []
    real = F._Run._scale

    def spy(self, ev):
        real(self, ev)
        ref = F._Eval(ev.blocks, ev._p, ev.band)
        ref.set_scaling(self.a["v"][:self.n_x].copy())
        seen.append((ev.d_f, ev.d_g.copy(), ref.d_f, ref.d_g))

    monkeypatch.setattr(F._Run, "_scale", spy)
    for name in ("battery", "heavy_payload_weak_motor", "arm_through_pi"):
        p = fixed(variants(battery)[name])
        for method in ("convex", "jerk"):
            Planner(p, cache=0).solve(p, method)
    assert len(seen) >= 9
    assert all(np.mean(d_g < 1) > 0.5 for _, d_g, _, _ in seen)
    assert any(d_f < 1 for d_f, _, _, _ in seen)
    for d_f, d_g, ref_f, ref_g in seen:
        assert d_f == ref_f
        np.testing.assert_array_equal(d_g, ref_g)


def test_the_filters_barrier_function_is_the_sum_of_logs(battery, monkeypatch):
    """ws_theta_phi: θ = ‖c‖₁ and φ = f − μ Σ log gap, the sum taken as the log of a
    renormalised running product: against numpy's θ and f − μ np.sum(np.log(gap)) at the
    jerk NLP's start (to 1e-13 relative: the two round differently, ~1e-14 seen), at gaps
    spread over 1e-60..1e8 (no underflow of the product), and inf where a gap is not
    positive."""
    seen = []
    real = F._Run.start

    def spy(self):
        real(self)
        if self.mode is F.MODES["jerk"]:
            seen.append(self)

    monkeypatch.setattr(F._Run, "start", spy)
    monkeypatch.setattr(F._Run, "c_loop", True)
    p = fixed(battery)
    Planner(p, cache=0).solve(p, "jerk")
    run = seen[0]
    a, mu, f = run.a, 1e-3, 0.37
    v, g = a["v"].copy(), a["g"].copy()

    def reference(v):
        gap = run.sgn * (v[run.idx] - run.bnd)
        theta = float(np.sum(np.abs(run.residual(v, g))))
        return theta, (f - mu * float(np.sum(np.log(gap)))) if np.all(gap > 0) else np.inf

    rng = np.random.default_rng(7)
    spread = v.copy()
    # bounds at 0 of unknowns with one bound (a tiny gap is representable there)
    once = np.flatnonzero((np.bincount(run.idx)[run.idx] == 1) & (run.bnd == 0))
    assert len(once) > 200
    k = rng.choice(once, len(once) // 2, replace=False)
    spread[run.idx[k]] = run.bnd[k] + run.sgn[k] * 10.0 ** rng.uniform(-60, 8, len(k))
    for point in (v, spread):
        theta, phi = run._theta_phi(point, g, f, mu)
        ref_theta, ref_phi = reference(point)
        assert np.isfinite(ref_phi)
        assert theta == pytest.approx(ref_theta, rel=1e-13)
        assert phi == pytest.approx(ref_phi, rel=1e-13)
    bad = v.copy()
    bad[run.idx[3]] = run.bnd[3] - run.sgn[3] * 1e-9   # a gap below zero
    assert run._theta_phi(bad, g, f, mu)[1] == np.inf
