"""Everyday use: controller-ready files, provenance, validate, compare, progress,
and the defects of daily use (binary configs, bad --out, stale files, umask, Ctrl-C)."""

import datetime
import hashlib
import json
import os
import re
import subprocess
import sys
import types

import numpy as np
import pytest
import yaml

import diamond_ocp
from diamond_ocp import cli, load_config, plan, provenance
from diamond_ocp.cli import main
from diamond_ocp.export import JOINT_COLUMNS, PHASES
from diamond_ocp.result import COLUMNS
from diamond_ocp.studies.results import read_results
from diamond_ocp.studies.sweep_task import INVALID, run_task

from .conftest import BATTERY, ROOT
from .test_cli import FILES, write_config

PLOTS = {"path.png", "phase_plane.png", "joints.png", "path_derivatives.png", "limits.png",
         "active_constraints.png"}


def fast(d):
    """The battery task as a quick convex solve: no jerk limit, a fixed grid."""
    d["limits"]["jerk_max"] = None
    d["solver"].update(method="convex", N=50, tol=None)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture
def quick(tmp_path):
    return write_config(tmp_path, fast, name="quick.yaml")


@pytest.fixture
def sweep_file(tmp_path):
    p = tmp_path / "sweep.yaml"
    p.write_text(yaml.safe_dump({"method": "convex", "N": 20,
                                 "vary": {"path.place[0]": [0.1525, 0.9]}}))
    return p


def no_solve(*args, **kwargs):
    raise AssertionError("the solve must not start")


# --- defects ----------------------------------------------------------------------------

def test_binary_config_or_sweep_file_is_one_line_exit_2(tmp_path, capsys, sweep_file):
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00robot")
    for args in (["solve", str(binary)], ["validate", str(binary)], ["compare", str(binary)],
                 ["sweep", str(binary), str(sweep_file)], ["sweep", str(BATTERY), str(binary)]):
        assert main([*args, "--out", str(tmp_path / "o")] if args[0] != "validate"
                    else args) == 2, args
        line = one_line(capsys.readouterr().err)
        assert "not a text (UTF-8)" in line and str(binary) in line, line


def test_out_under_a_file_fails_before_any_work(tmp_path, capsys, monkeypatch, quick,
                                                sweep_file):
    monkeypatch.setattr(plan, "solve", no_solve)
    fake_bench = types.ModuleType("diamond_ocp.studies.bench")
    fake_bench.run = no_solve
    fake_bench.markdown = no_solve
    monkeypatch.setitem(sys.modules, "diamond_ocp.studies.bench", fake_bench)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    for cmd in (["solve", str(quick)], ["compare", str(quick)], ["bench", str(quick)],
                ["sweep", str(quick), str(sweep_file)]):
        for out in (blocker, blocker / "sub"):
            assert main([*cmd, "--out", str(out)]) == 2, cmd
            line = one_line(capsys.readouterr().err)
            assert f"--out {out}:" in line and "not a directory" in line, line
    assert blocker.read_text() == "not a directory"


def test_failed_run_leaves_no_file_of_an_earlier_run(tmp_path, capsys, quick):
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--out", str(out), "--cycle"]) == 0
    assert {p.name for p in out.iterdir()} == FILES | {"cycle.csv", "cycle.png"}
    weak = write_config(tmp_path, lambda d: (fast(d), d["limits"].update(tau_max=0.5)),
                        name="weak.yaml")
    assert main(["solve", str(weak), "--out", str(out)]) == 1
    assert "cannot hold the robot" in one_line(capsys.readouterr().err)
    assert list(out.iterdir()) == []
    # a config error too, and a file of another kind stays
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0
    (out / "notes.txt").write_text("mine")
    bad = write_config(tmp_path, lambda d: d["robot"].update(l1=-1), name="bad.yaml")
    assert main(["solve", str(bad), "--out", str(out)]) == 2
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_success_removes_files_it_does_not_write(tmp_path, capsys, quick):
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--out", str(out), "--cycle"]) == 0
    assert (out / "cycle.csv").exists() and (out / "path.png").exists()
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == FILES - PLOTS


def test_written_files_follow_the_umask(tmp_path, capsys, quick, sweep_file):
    """The umask in force when the files are written (not at import)."""
    old = os.umask(0o027)
    try:
        out = tmp_path / "solve"
        assert main(["solve", str(quick), "--out", str(out), "--cycle"]) == 0
        sw = tmp_path / "sweep"
        assert main(["sweep", str(quick), str(sweep_file), "--out", str(sw),
                     "--workers", "1"]) == 0
        cmp = tmp_path / "compare"
        assert main(["compare", str(quick), "--out", str(cmp)]) == 0
        os.umask(0o022)
        plain = tmp_path / "plain"
        assert main(["solve", str(quick), "--no-plots", "--out", str(plain)]) == 0
    finally:
        os.umask(old)
    files = [*out.iterdir(), *sw.iterdir(), *cmp.iterdir()]
    assert {"summary.json", "trajectory.csv", "cycle.csv", "joints.json", "path.png",
            "results.csv", "sweep.json", "sweep.png", "compare.md"} <= {p.name for p in files}
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o640, (p.name, oct(p.stat().st_mode))
    for p in plain.iterdir():
        assert p.stat().st_mode & 0o777 == 0o644, (p.name, oct(p.stat().st_mode))


def test_ctrl_c_during_solve_and_bench_exits_130_with_one_line(tmp_path, capsys,
                                                               monkeypatch, quick):
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plan, "solve", interrupted)
    capsys.readouterr()
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 130
    assert one_line(capsys.readouterr().err) == "interrupted"
    assert list(out.iterdir()) == []  # the earlier run's files are gone with it
    fake_bench = types.ModuleType("diamond_ocp.studies.bench")
    fake_bench.run = interrupted
    fake_bench.markdown = str
    monkeypatch.setitem(sys.modules, "diamond_ocp.studies.bench", fake_bench)
    assert main(["bench", str(quick), "--out", str(tmp_path / "bench")]) == 130
    assert one_line(capsys.readouterr().err) == "interrupted"


@pytest.mark.skipif(os.name != "posix", reason="the SIGINT exit status is POSIX's")
def test_ctrl_c_during_the_imports_of_the_command_is_one_line(tmp_path):
    """Ctrl-C before the command line's own handling (while `python -m diamond_ocp` imports
    the package and its dependencies, before the command runs) ends with the one line, no
    traceback, and SIGINT's exit status; imported by a program, the package leaves its
    KeyboardInterrupt alone. The interrupt comes from a stand-in for PyYAML, first on the
    path, that raises it when the package imports it (a signal sent at a moment would
    race the imports)."""
    (tmp_path / "yaml.py").write_text("raise KeyboardInterrupt\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tmp_path), str(ROOT), os.environ.get("PYTHONPATH", "")])}
    command = subprocess.run([sys.executable, "-m", "diamond_ocp", "solve", str(BATTERY)],
                             cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert command.stderr.splitlines()[-1:] == ["interrupted"], command.stderr
    assert "Traceback" not in command.stderr and command.returncode == -2, command.returncode
    program = subprocess.run([sys.executable, "-c", "import diamond_ocp"], cwd=tmp_path,
                             env=env, capture_output=True, text=True, check=False)
    assert "Traceback" in program.stderr and "KeyboardInterrupt" in program.stderr
    # another module run with -m that imports the package: its Ctrl-C is its own
    (tmp_path / "other_tool.py").write_text("import diamond_ocp\n")
    other = subprocess.run([sys.executable, "-m", "other_tool"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, check=False)
    assert "Traceback" in other.stderr and "KeyboardInterrupt" in other.stderr


def test_phase_plane_without_jerk_limit_writes_null_peak_jerk(tmp_path, capsys, quick):
    out = tmp_path / "out"
    # (N = 200: the quick config's N = 50 gives the phase plane 100·N = 5000 steps, where its
    # constant s̈ per step breaks the torque limit by 1.3 %, a limits_exceeded failure)
    assert main(["solve", str(quick), "--method", "phase_plane", "--N", "200", "--no-plots",
                 "--out", str(out)]) == 0
    text = (out / "summary.json").read_text()
    assert '"peak_jerk": null' in text and '"peak_jerk_ratio": null' in text
    assert json.loads(text)["peak_jerk"] is None


def test_a_phase_plane_that_breaks_a_limit_is_not_optimal(tmp_path, capsys, quick):
    """The phase plane's trajectory is verified as the NLP methods' are: at N = 50 (5000
    steps of constant s̈) it breaks the torque limit by ~1.3 %, a limits_exceeded failure
    (exit 1) that says to raise N, and nothing is written."""
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--method", "phase_plane", "--no-plots",
                 "--out", str(out)]) == 1
    err = one_line(capsys.readouterr().err)
    assert "tau_max" in err and "raise solver.N" in err and "%" in err, err
    assert not out.exists() or list(out.iterdir()) == []


def test_invalid_sweep_rows_name_method_and_N(tmp_path, capsys, quick, sweep_file):
    base = load_config(quick).to_dict()
    row = run_task(base, 1, {"path.place[0]": 0.9}, None, None)
    assert row["status"] == INVALID and "out of reach" in row["message"]
    assert row["method"] == "convex" and row["N"] == 50
    row = run_task(base, 1, {"path.place[0]": 0.9}, "phase_plane", 30)
    assert (row["method"], row["N"]) == ("phase_plane", 30)
    out = tmp_path / "sweep"
    assert main(["sweep", str(quick), str(sweep_file), "--out", str(out), "--workers", "1"]) == 0
    rows = read_results(out / "results.csv")
    assert [r["status"] for r in rows] == ["optimal", INVALID]
    assert all(r["method"] == "convex" and r["N"] == 20 for r in rows)


def test_grid_and_method_arguments_get_the_config_rules(tmp_path, capsys, quick):
    rules = []
    for N in ("0", "5"):
        with pytest.raises(SystemExit) as exc:
            main(["solve", str(BATTERY), "--N", N])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        rules.append(re.search(rf"--N = {N}: (.*?)(?: \(see .* --help\))?$",
                               err.strip()).group(1))
    assert rules == ["must be at least 10 (two grid intervals per path segment)"] * 2
    assert main(["solve", str(quick), "--method", "jerk", "--out", str(tmp_path / "o")]) == 2
    line = one_line(capsys.readouterr().err)
    assert "--method = 'jerk': needs limits.jerk_max" in line and "solver.method" not in line


def test_replace_derives_a_defaulted_method_again(tmp_path):
    cfg = write_config(tmp_path, lambda d: d["solver"].pop("method"))
    problem = load_config(cfg)
    assert problem.solver.method == "jerk" and not problem.solver.method_given
    relaxed = problem.replace(limits={"jerk_max": None})
    assert relaxed.solver.method == "convex" and relaxed.limits.jerk_max is None
    assert relaxed.replace(limits={"jerk_max": 500.0}).solver.method == "jerk"
    given = load_config(BATTERY)  # an explicit method stays, and must fit the limits
    with pytest.raises(diamond_ocp.ConfigError, match="solver.method = 'jerk'"):
        given.replace(limits={"jerk_max": None})


@pytest.mark.parametrize("command", [[], ["solve"], ["validate"], ["compare"], ["bench"],
                                     ["sweep"], ["simulate"]])
def test_help_cites_only_documents_of_the_repository(capsys, command):
    with pytest.raises(SystemExit) as exc:
        main([*command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "SPEC" not in text and "§" not in text and "../" not in text
    outputs = {"compare.md", "bench.md"}  # files the commands write, not documents
    for doc in set(re.findall(r"[\w./-]+\.md\b", text)) - outputs:
        assert (ROOT / doc).is_file(), doc


def test_notebooks_clean_up_and_use_proper_units():
    def source(name):
        nb = json.loads((ROOT / "notebooks" / name).read_text())
        return "\n".join("".join(c["source"]) for c in nb["cells"])

    nb05 = source("05_sweeps.ipynb")
    assert "mkdtemp" not in nb05 and "TemporaryDirectory" in nb05 and ".cleanup()" in nb05
    nb03 = source("03_jerk_limits.ipynb")
    assert "m/s^3" not in nb03 and "suptitle" not in nb03


# --- figures ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def convex_result():
    problem = load_config(BATTERY).replace(limits={"jerk_max": None},
                                           solver={"method": "convex", "tol": None})
    return plan.solve(problem, "convex", 50)


def _legend_texts(fig):
    return [t.get_text() for ax in fig.axes for leg in [ax.get_legend()] if leg
            for t in leg.get_texts()] + [t.get_text() for leg in fig.legends
                                          for t in leg.get_texts()]


def test_path_figure_explains_the_poses_and_zooms_on_the_path(convex_result):
    from matplotlib.figure import Figure

    from diamond_ocp.plots import plot_path

    fig = plot_path(convex_result)
    texts = _legend_texts(fig)
    for pose in ("pick", "middle", "place"):
        assert any(pose in t and t.startswith("robot") for t in texts), texts
    robot, zoom = fig.axes[:2]
    f = convex_result.dynamics.path.eval(np.linspace(0, convex_result.dynamics.length, 50))
    assert np.ptp(zoom.get_xlim()) < 2 * np.ptp(f[:, 0])
    assert np.ptp(zoom.get_ylim()) < np.ptp(robot.get_ylim()) / 5
    own = Figure()
    ax = own.subplots()
    assert plot_path(convex_result, ax=ax) is own and ax.child_axes  # the zoom as an inset


def test_convergence_figure_labels_both_series(convex_result):
    from diamond_ocp.plots import plot_convergence

    conv = {"N": np.array([25, 50, 100]), "T": np.array([0.23, 0.228, 0.227]),
            "solve_time": np.array([0.02, 0.03, 0.05]), "error": np.array([1e-2, 3e-3, 8e-4]),
            "reference": 0.2264}
    fig = plot_convergence(conv)
    assert "solve time" in _legend_texts(fig)
    ax = fig.axes[0]
    assert list(ax.get_xticks()) == [25, 50, 100]
    assert not [t for t in ax.xaxis.get_minorticklabels() if t.get_text()]


def test_sweep_heat_map_legend_clear_of_the_cells_and_ticks_on_the_values():
    from diamond_ocp.plots import plot_sweep

    xs, ys = [0.0, 0.1, 0.2], [-0.78, -0.75, -0.72]
    rows = [{"task": i * 3 + j, "status": "optimal" if i + j < 4 else "invalid",
             "traversal_time": 0.25 + 0.01 * (i + j)} for i in range(3) for j in range(3)]
    fig = plot_sweep(rows, ("path.place[0]", "path.place[1]"), (xs, ys))
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.get_xticks(), xs)
    np.testing.assert_allclose(ax.get_yticks(), ys)
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.y0 >= ax.get_window_extent().y1 - 1  # above the top row
    line = plot_sweep(rows[:3], ("path.place[0]",), (xs,))
    np.testing.assert_allclose(line.axes[0].get_xticks(), xs)


# --- features ---------------------------------------------------------------------------

def test_cycle_csv_on_one_uniform_grid_with_phases(tmp_path, capsys):
    cfg = write_config(tmp_path, lambda d: (fast(d), d.update(
        cycle={"dwell_pick": 0.03, "dwell_place": 0.02})), name="cell.yaml")
    out = tmp_path / "out"
    rate = 500.0
    assert main(["solve", str(cfg), "--no-plots", "--out", str(out), "--rate", str(rate)]) == 0
    assert "cycles/min" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    cyc = summary["cycle"]
    assert summary["config"]["cycle"] == {"dwell_pick": 0.03, "dwell_place": 0.02}
    T1, T2 = cyc["loaded_time"], cyc["empty_time"]
    assert T1 == summary["traversal_time"]
    assert cyc["cycle_time"] == pytest.approx(T1 + T2 + 0.05, rel=1e-12)
    assert cyc["cycles_per_minute"] == pytest.approx(60 / cyc["cycle_time"], rel=1e-12)
    header = (out / "cycle.csv").read_text().splitlines()[0].split(",")
    assert header == [*COLUMNS, "phase"]
    data = np.genfromtxt(out / "cycle.csv", delimiter=",", names=True, dtype=None,
                         encoding="utf-8")
    t = data["t"]
    assert t[0] == 0 and np.allclose(np.diff(t), 1 / rate, rtol=0, atol=1e-12)
    assert cyc["cycle_time"] <= t[-1] < cyc["cycle_time"] + 1 / rate
    phase = list(data["phase"])
    order = [p for k, p in enumerate(phase) if k == 0 or p != phase[k - 1]]
    assert order == list(PHASES)
    place = load_config(cfg).path.place
    for name, point in (("dwell_place", place), ("dwell_pick", load_config(cfg).path.pick)):
        rows = data[data["phase"] == name]
        assert np.allclose(rows["x"], point[0]) and np.allclose(rows["y"], point[1])
        assert not np.any([rows[c] for c in ("sd", "sdd", "qd1", "qd2", "vx", "vy")])
    # the loaded move's rows are the trajectory's, sampled at the same rate
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    loaded = data[data["phase"] == "loaded"]
    np.testing.assert_allclose(loaded["tau1"], traj[: len(loaded), COLUMNS.index("tau1")],
                               atol=1e-9)
    # the RMS torque of the summary is the cycle's own
    for i in (1, 2):
        tau = data[f"tau{i}"]
        rms = np.sqrt(np.sum(0.5 * (tau[1:] ** 2 + tau[:-1] ** 2) / rate) / t[-1])
        assert rms == pytest.approx(cyc["rms_torque"][i - 1], rel=1e-2)


def test_the_return_move_is_the_loaded_path_backwards():
    from diamond_ocp.path import build_path
    from diamond_ocp.studies.analysis import return_problem

    p = load_config(BATTERY).replace(path={"pick": [-0.20, -0.70], "place": [0.10, -0.76],
                                           "lift": 0.03, "corner": 0.01})
    back = return_problem(p)
    assert (back.path.pick, back.path.place) == (p.path.place, p.path.pick)
    assert back.path.y_top == pytest.approx(p.path.y_top) and back.robot.m_payload == 0
    there, home = build_path(p.path), build_path(back.path)
    assert home.length == pytest.approx(there.length, rel=1e-12)
    s = np.linspace(0, there.length, 7)
    np.testing.assert_allclose(home.eval(s), there.eval(there.length - s), atol=1e-9)


def test_cycle_section_is_validated(tmp_path, capsys):
    for cycle, fragment in (({"dwell": 0.1}, "cycle.dwell: unknown key (allowed: dwell_pick, "
                                             "dwell_place)"),
                            ({"dwell_pick": -0.1}, "cycle.dwell_pick = -0.1: must not be "
                                                   "negative"),
                            ({"dwell_place": "1 s"}, "cycle.dwell_place = '1 s': must be a "
                                                     "number"),
                            ([0.1], "cycle = [0.1]: must be a mapping")):
        cfg = write_config(tmp_path, lambda d: d.update(cycle=cycle))
        assert main(["solve", str(cfg), "--out", str(tmp_path / "o")]) == 2
        assert fragment in one_line(capsys.readouterr().err)
    assert load_config(BATTERY).cycle is None and "cycle" not in load_config(BATTERY).to_dict()
    empty = load_config(write_config(tmp_path, lambda d: d.update(cycle=None)))
    assert (empty.cycle.dwell_pick, empty.cycle.dwell_place) == (0.05, 0.05)
    assert load_config(BATTERY).replace(cycle={"dwell_pick": 0.2}).cycle.dwell_pick == 0.2


def test_hold_last_gives_a_uniform_trajectory(tmp_path, capsys, quick):
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--no-plots", "--out", str(out), "--hold-last",
                 "--rate", "1000"]) == 0
    T = json.loads((out / "summary.json").read_text())["traversal_time"]
    d = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    t = d[:, 0]
    assert np.allclose(np.diff(t), 1e-3, rtol=0, atol=1e-12) and T <= t[-1] < T + 1e-3
    last = dict(zip(COLUMNS, d[-1]))
    assert last["sd"] == last["sdd"] == last["qd1"] == last["qd2"] == 0.0
    assert last["s"] == pytest.approx(json.loads((out / "summary.json").read_text())
                                      ["path_length"], abs=1e-9)
    joints = np.loadtxt(out / "joints.csv", delimiter=",", skiprows=1)
    assert len(joints) == len(d)
    assert json.loads((out / "joints.json").read_text())["uniform"] is True


def test_rate_and_the_joint_space_export(tmp_path, capsys, quick):
    out = tmp_path / "out"
    assert main(["solve", str(quick), "--no-plots", "--out", str(out), "--rate", "250"]) == 0
    traj = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(np.diff(traj[:-1, 0]), 1 / 250, rtol=1e-9)
    assert (out / "joints.csv").read_text().splitlines()[0] == ",".join(JOINT_COLUMNS)
    joints = np.loadtxt(out / "joints.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(joints, traj[:, [COLUMNS.index(c) for c in JOINT_COLUMNS]])
    doc = json.loads((out / "joints.json").read_text())
    assert doc["columns"] == list(JOINT_COLUMNS) and doc["sample_rate"] == 250
    assert doc["units"] == {"t": "s", "q1": "rad", "q2": "rad", "qd1": "rad/s",
                            "qd2": "rad/s", "tau1": "N m", "tau2": "N m"}
    for k, c in enumerate(JOINT_COLUMNS):
        np.testing.assert_allclose(doc[c], joints[:, k], rtol=1e-11, atol=1e-12)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["export"] == {"sample_rate": 250.0, "hold_last": False}
    for bad in ("0", "-5", "x", "nan", "inf"):
        with pytest.raises(SystemExit) as exc:
            main(["solve", str(quick), "--rate", bad])
        assert exc.value.code == 2
        assert f"--rate = '{bad}': must be a positive number [Hz]" in capsys.readouterr().err


def test_provenance_in_summary_and_version(tmp_path, capsys, quick):
    import casadi

    out = tmp_path / "out"
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    prov = summary["provenance"]
    assert prov["version"] == diamond_ocp.__version__ and prov["casadi"] == casadi.__version__
    assert prov["nlp_solver"] == summary["nlp_solver"] == "fast"
    assert set(prov["solver_versions"]) == {"fast", "ipopt"}
    stamp = datetime.datetime.fromisoformat(prov["timestamp"].replace("Z", "+00:00"))
    assert stamp.utcoffset() == datetime.timedelta(0)
    assert prov["config"] == {"path": str(quick),
                              "sha256": hashlib.sha256(quick.read_bytes()).hexdigest()}
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                         text=True)
    if git.returncode == 0:
        assert prov["git_commit"] == git.stdout.strip()
    proc = subprocess.run([sys.executable, "-m", "diamond_ocp", "--version"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0 and f"diamond_ocp {diamond_ocp.__version__}" in proc.stdout


def test_provenance_without_git_or_outside_a_checkout(tmp_path, monkeypatch):
    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    provenance.git_info.cache_clear()
    monkeypatch.setattr(provenance.subprocess, "run", no_git)
    try:
        assert provenance.git_info() is None
        assert provenance.provenance()["git_commit"] is None
    finally:
        provenance.git_info.cache_clear()
    monkeypatch.undo()
    monkeypatch.setattr(provenance, "PACKAGE_DIR", tmp_path)  # not in a git work tree
    try:
        assert provenance.git_info() is None
        assert "diamond_ocp" in provenance.version_text()
    finally:
        provenance.git_info.cache_clear()
    assert provenance.config_record(tmp_path / "gone.yaml") == {
        "path": str(tmp_path / "gone.yaml"), "sha256": None}


def test_validate_prints_the_margins_without_solving(tmp_path, capsys, monkeypatch):
    from diamond_ocp.coefficients import PathDynamics

    monkeypatch.setattr(plan, "solve", no_solve)
    monkeypatch.chdir(tmp_path)
    assert main(["validate", str(BATTERY)]) == 0
    text = capsys.readouterr().out
    length = PathDynamics(load_config(BATTERY)).length
    assert f"path length       {length:.6f} m" in text
    for fragment in ("chain 1           arm-rod angle ≥", "chain 2", "(needs ≥ 2.87°)",
                     "from parallel", "gravity torque    max |a0| =", "% of tau_max",
                     "static margin"):
        assert fragment in text, fragment
    assert list(tmp_path.iterdir()) == []  # writes nothing
    far = write_config(tmp_path, lambda d: d["path"].update(pick=[-0.6, -0.72]))
    assert main(["validate", str(far)]) == 2
    assert "out of reach of chain 1" in one_line(capsys.readouterr().err)
    weak = write_config(tmp_path, lambda d: d["limits"].update(tau_max=0.5), name="weak.yaml")
    assert main(["validate", str(weak)]) == 1
    captured = capsys.readouterr()
    assert "cannot hold the robot" in one_line(captured.err) and "gravity" in captured.out


def test_compare_every_method_one_figure_one_table(tmp_path, capsys):
    cfg = write_config(tmp_path, lambda d: d["solver"].update(N=50, tol=None))
    out = tmp_path / "cmp"
    assert main(["compare", str(cfg), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == {"compare.png", "compare.md", "compare.json"}
    rep = json.loads((out / "compare.json").read_text())
    assert [r["method"] for r in rep["methods"]] == ["convex", "jerk", "phase_plane"]
    for r in rep["methods"]:
        assert r["status"] == "optimal" and r["traversal_time"] > 0 and r["solve_time"] > 0
        assert {"peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio",
                "nlp_solver"} <= set(r)
    assert rep["provenance"]["version"] == diamond_ocp.__version__
    table = (out / "compare.md").read_text()
    assert table in text and "| jerk |" in table and "phase_plane (jerk-limited)" in table
    assert "T [s]" in table and "solve time [s]" in table and "NLP solver" in table
    quick = write_config(tmp_path, fast, name="nojerk.yaml")
    capsys.readouterr()
    assert main(["compare", str(quick), "--out", str(out)]) == 0
    rep = json.loads((out / "compare.json").read_text())
    assert [r["method"] for r in rep["methods"]] == ["convex", "phase_plane"]
    # at N = 50 the phase plane's 5000 steps of constant s̈ break the torque limit by 1.3 %:
    # its row says so, and its warning names the method once
    assert [r["status"] for r in rep["methods"]] == ["optimal", "limits_exceeded"]
    warning = one_line(capsys.readouterr().err)
    assert warning.startswith("warning: phase_plane: the trajectory breaks"), warning


def test_long_solves_report_progress_on_stderr_only(tmp_path, capsys, monkeypatch, quick):
    import time

    out = tmp_path / "out"
    for _ in range(2):  # the second one warm, whatever ran before
        assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0
        err = capsys.readouterr().err
    assert err == ""  # a fast solve is quiet
    real = plan.solve

    def slow(*args, **kwargs):
        time.sleep(0.4)
        return real(*args, **kwargs)

    monkeypatch.setattr(plan, "solve", slow)
    monkeypatch.setattr(cli, "PROGRESS_DELAY", 0.05)
    monkeypatch.setattr(cli, "PROGRESS_EVERY", 0.1)
    assert main(["solve", str(quick), "--no-plots", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "elapsed" in captured.err and "elapsed" not in captured.out
    assert re.search(r"solving \(convex\): \d+ s elapsed", captured.err)


def test_compare_that_fails_everywhere_leaves_nothing(tmp_path, capsys, quick):
    out = tmp_path / "cmp"
    assert main(["compare", str(quick), "--out", str(out)]) == 0
    weak = write_config(tmp_path, lambda d: (fast(d), d["limits"].update(tau_max=0.5)),
                        name="weak.yaml")
    capsys.readouterr()
    assert main(["compare", str(weak), "--out", str(out)]) == 1
    assert "cannot hold the robot" in one_line(capsys.readouterr().err)
    assert list(out.iterdir()) == []


def test_progress_on_a_terminal_is_one_line_erased_at_the_end(monkeypatch):
    import io
    import time

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(cli, "PROGRESS_DELAY", 0.02)
    monkeypatch.setattr(cli, "PROGRESS_TTY_EVERY", 0.02)
    term = Terminal()
    bar = cli._Progress("solving (jerk)", stream=term).start()
    time.sleep(0.15)
    bar.stop()
    text = term.getvalue()
    assert "\n" not in text and text.count("\r") >= 3
    assert "solving (jerk): 0 s elapsed" in text and text.endswith("\r")
    assert text.rstrip("\r").split("\r")[-1].strip() == ""  # erased
    quiet = Terminal()
    cli._Progress("fast", stream=quiet).start().stop()
    assert quiet.getvalue() == ""


def test_progress_names_the_nlp_its_iteration_and_objective(tmp_path, capsys, monkeypatch,
                                                            quick):
    """A long solve's progress line says which NLP runs, on how many intervals, with which
    solver, at which iteration and objective. The fast solver's iterations stay in its C
    loop (not one in Python): the line reads them from the loop (here after each loop,
    slowed down there, with the loop's last ones)."""
    import time

    from diamond_ocp.nlp import fast as F

    real_end, real_python = F._Run._loop_end, F._Run._iterate_python
    in_python = []

    def slow_end(self, *args, **kwargs):
        time.sleep(0.15)
        return real_end(self, *args, **kwargs)

    def python(self):
        in_python.append(1)
        return real_python(self)

    monkeypatch.setattr(F._Run, "_loop_end", slow_end)
    monkeypatch.setattr(F._Run, "_iterate_python", python)
    monkeypatch.setattr(cli, "PROGRESS_DELAY", 0.05)
    monkeypatch.setattr(cli, "PROGRESS_EVERY", 0.05)
    assert main(["solve", str(quick), "--no-plots", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    found = re.findall(r"solving \(convex\): \d+ s elapsed, convex (?:NLP|start) on \d+ "
                       r"intervals \(fast, iteration (\d+), objective ([0-9.e+-]+) s\)", err)
    assert found, err
    assert all(int(it) > 0 and 0.05 < float(f) < 10 for it, f in found), found
    assert not in_python
    # the observer is detached after the solve
    assert plan.shared_planner().solvers.observer is None
