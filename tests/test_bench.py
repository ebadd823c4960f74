"""The benchmark: `bench --quick` writes its files with every section and every
target, each target judged by its own numbers. Timings are never compared with limits here."""

import json

import pytest

from diamond_ocp.cli import main
from diamond_ocp.config import load_config
from diamond_ocp.studies import bench, peers

from .conftest import BATTERY

TARGET_KEYS = {
    "convex_vs_toppra", "convex_new", "convex_repeat", "jerk_vs_toppra", "jerk_new_stretch",
    "time_to_accuracy", "sweep_convex", "sweep_jerk", "cold_start",
    "first_run_says_compiling", "exponent_convex", "exponent_jerk", "memory_jerk",
    "convex_new_moonshot", "refinement_cost_convex", "refinement_cost_jerk",
}
RULES = {"<=": lambda v, lim: v <= lim, "<": lambda v, lim: v < lim,
         ">=": lambda v, lim: v >= lim, "==": lambda v, lim: v == lim}


def check_target(t: dict) -> None:
    """A target row has a value or says why not, and its verdict follows from its numbers."""
    assert t["kind"] in ("target", "stretch", "moonshot")
    if t["value"] is None or t["limit"] is None:
        assert t["met"] is None
        assert isinstance(t["reason"], str) and t["reason"], t
        return
    assert isinstance(t["met"], bool), t
    assert t["met"] == RULES[t["rule"]](t["value"], t["limit"]), t
    if t["rule"] != "==":
        assert t["ratio"] == pytest.approx(t["value"] / t["limit"])


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert main(["bench", str(BATTERY), "--out", str(out), "--quick"]) == 0
    return out, json.loads((out / "bench.json").read_text())


def test_files_and_sections(quick):
    out, rep = quick
    assert {p.name for p in out.iterdir()} == {"bench.json", "bench.md", "bench_accuracy.png"}
    assert (out / "bench_accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for key in ("machine", "reference", "new_task", "methods", "refinement_cost", "vs_toppra",
                "saving",
                "accuracy", "time_to_accuracy", "scaling", "memory", "breakdown", "sweeps",
                "cold_start", "first_run", "targets", "bench_time"):
        assert key in rep, key
    m = rep["machine"]
    assert m["platform"] and m["cpus"] >= 1 and m["python"]
    assert rep["N"] == 200 and rep["quick"] is True
    assert rep["reference"]["no_jerk"]["T"] > 0 and rep["reference"]["jerk"]["T"] > 0


def test_every_target_has_a_value_or_a_reason(quick):
    _, rep = quick
    assert {t["key"] for t in rep["targets"]} == TARGET_KEYS
    for t in rep["targets"]:
        check_target(t)
    md = (quick[0] / "bench.md").read_text()
    for t in rep["targets"]:
        assert t["target"] in md


def test_the_same_n_targets_use_the_grid_alone(quick):
    """toppra runs on N intervals: the new-task targets take the N-interval grid alone
    (solver.tol = null) and name the figure as configured (refined) in their note."""
    _, rep = quick
    rows = {r["key"]: r for r in rep["new_task"]}
    targets = {t["key"]: t for t in rep["targets"]}
    assert rep["solver"]["tol"] is not None
    for key, row in (("convex_new", "convex_new_fixed_grid/fast"),
                     ("convex_repeat", "convex_repeat_cached/fast"),
                     ("jerk_new_stretch", "jerk_new_fixed_grid/fast")):
        assert targets[key]["value"] == rows[row]["median"], key
        assert "solver.tol = null" in targets[key]["target"]
        assert "final N" in targets[key]["note"], key
    # against toppra: the median of paired ratios (each task by both, one after the other)
    if peers.toppra_available():
        for method, factor in (("convex", 1.0), ("jerk", 5.0)):
            paired = rep["vs_toppra"][method]
            assert paired["pairs"] == len(paired["ratios"]) >= 1
            assert paired["min"] <= paired["median"] <= paired["max"]
            t = targets[f"{method}_vs_toppra"]
            assert t["value"] == paired["median"] and t["limit"] == factor
            assert t["unit"] == "×" and "paired tasks" in t["note"]
            assert "solver.tol = null" in t["target"] and "final N" in t["note"]
    assert rows["convex_repeat_fixed_grid/fast"]["final_N"] == rep["N"]
    assert rows["convex_repeat_cached/fast"]["final_N"] == rep["N"]
    # the repeated task answered by the cache says what solving it again costs
    again = rows["convex_repeat_fixed_grid/fast"]["median"]
    assert f"solved again (cache off): {1e3 * again:.2f} ms" in targets["convex_repeat"]["note"]
    for method in ("convex", "jerk"):
        paired = rep["refinement_cost"][method]
        assert paired["pairs"] == len(paired["ratios"]) >= 1
        assert paired["min"] <= paired["median"] <= paired["max"]
        assert targets[f"refinement_cost_{method}"]["value"] == paired["median"]


def test_the_target_check_can_fail():
    missed = bench.target("x", "x", 0.02, 0.01, "s")
    met = bench.target("y", "y", 150.0, 100.0, "tasks/s", ">=")
    none = bench.target("z", "z", None, 0.01, "s", reason="not installed")
    assert missed["met"] is False and missed["ratio"] == pytest.approx(2.0)
    assert met["met"] is True and none["met"] is None and none["reason"] == "not installed"
    for t in (missed, met, none):
        check_target(t)
    with pytest.raises(AssertionError):
        check_target({**missed, "met": True})
    with pytest.raises(AssertionError):
        check_target({**none, "reason": None})


def test_fast_and_ipopt_agree(quick):
    _, rep = quick
    rows = {r["key"]: r for r in rep["new_task"]}
    for kind in ("convex_new", "convex_repeat", "jerk_new", "convex_new_fixed_grid",
                 "jerk_new_fixed_grid"):
        fast, ipopt = rows[f"{kind}/fast"], rows[f"{kind}/ipopt"]
        assert fast["nlp_solver"] == "fast" and ipopt["nlp_solver"] == "ipopt"
        assert len(fast["T"]) == len(ipopt["T"]) == fast["calls"] >= 1
        for a, b in zip(fast["T"], ipopt["T"]):
            assert a == pytest.approx(b, rel=1e-6)
        assert fast["T_rel_diff_vs_ipopt"] <= 1e-6
        assert fast["median"] > 0 and ipopt["median"] > 0


def test_method_table_and_accuracy(quick):
    _, rep = quick
    methods = {r["method"]: r for r in rep["methods"]}
    expected = {"convex", "phase_plane", "jerk", "phase_plane_jerk", "s_curve"}
    if peers.toppra_available():
        expected |= {"toppra_interpolation", "toppra_collocation"}
        assert "toppra_new" in {r["key"] for r in rep["new_task"]}
    assert set(methods) == expected
    for r in methods.values():
        assert r["traversal_time"] > 0 and r["cold_time"] > 0 and r["violation"] >= 0
        assert (r["warm_time"] > 0) if r["warm_calls"] else (r["warm_time"] is None)
    assert methods["convex"]["warm_calls"] >= 1 and methods["jerk"]["warm_calls"] >= 1
    assert methods["convex"]["violation"] <= bench.LIMIT_TOL
    assert rep["saving"]["vs_s_curve_convex"] > 0 and rep["saving"]["vs_s_curve_jerk"] > 0
    tta = rep["time_to_accuracy"]
    for name in ("convex", "toppra_collocation"):
        assert tta[name]["time"] is not None or tta[name]["reason"]
    # timed in pairs wherever both points were found (the target takes the pairs' median)
    both = all(tta[name]["time"] is not None for name in ("convex", "toppra_collocation"))
    assert bool(rep["time_to_accuracy_paired"]) == both
    for method in ("convex", "convex_fixed_grid"):
        pts = [p for p in rep["accuracy"] if p["method"] == method]
        assert [p["N"] for p in pts] == rep["scaling"]["N"]


def test_scaling_breakdown_sweeps_subprocesses(quick):
    _, rep = quick
    sc = rep["scaling"]
    assert [p["N"] for p in sc["configured"]["convex"]] == sc["N"]
    for method in ("convex", "jerk"):
        pts = sc["fixed_grid"][method]
        assert [p["N"] for p in pts] == [p["final_N"] for p in pts] == sc["N"]
        assert all(p["time"] > 0 for p in pts)
        assert isinstance(sc["exponent"][method], float)
        for solver in ("fast", "ipopt"):
            b = rep["breakdown"][method][solver]
            parts = b["model"] + b["nlp_data"] + b["backoff_check"] + b["nlp_solve_total"]
            assert b["rest"] >= 0   # per task, before the median
            if b["calls"] == 1:     # one task (QUICK): the columns add up
                assert b["rest"] == pytest.approx(b["total"] - parts)
            assert b["model"] > 0 and b["nlp_solve_total"] > 0
            assert all(v["iterations"] > 0 for v in b["nlp_solve"].values())
        s = rep["sweeps"][method]
        assert s["tasks"] == s["solved"] and s["total_rate"] > 0
    # the jerk method's own solves too (its option sets in turn: Solvers.solve_in_turn)
    for solver in ("fast", "ipopt"):
        assert {"convex_start", "jerk"} <= set(rep["breakdown"]["jerk"][solver]["nlp_solve"])
    assert rep["breakdown"]["convex"]["fast"]["backoff_check"] > 0
    cold, first = rep["cold_start"], rep["first_run"]
    assert cold["error"] is None and len(cold["walls"]) >= 1
    assert first["error"] is None and isinstance(first["printed_compiling"], bool)
    assert rep["memory"]["vmhwm_mb"] > 0


def test_time_to_accuracy_is_timed_in_pairs(quick):
    """Bench.accuracy_paired times each new task by the convex method at its point and
    right after by toppra collocation at its N; the target takes the median ratio (here on
    points given to it: the quick run's grids may not reach the accuracy)."""
    if not peers.toppra_available():
        pytest.skip("toppra not installed")
    _, rep = quick
    b = bench.Bench(load_config(BATTERY), bench.QUICK, 100)
    tta = {"convex": {"time": 1.0, "variant": "convex_fixed_grid", "N": 100},
           "toppra_collocation": {"time": 2.0, "N": 100, "violation": 0.1}}
    p = b.accuracy_paired(tta)
    assert p["pairs"] == len(p["ratios"]) == len(b.tasks["convex"]) >= 1
    assert p["min"] <= p["median"] <= p["max"] and p["fast_median"] > 0
    assert b.accuracy_paired({**tta, "toppra_collocation": {"time": None}}) == {}
    t = {r["key"]: r for r in bench.targets({**rep, "time_to_accuracy": tta,
                                             "time_to_accuracy_paired": p})}
    t = t["time_to_accuracy"]
    assert t["value"] == p["median"] and t["limit"] == 1.0 and t["unit"] == "×"
    assert "paired tasks" in t["note"] and "accuracy series" in t["note"]
    check_target(t)
