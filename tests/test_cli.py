"""Command line: in-process runs writing every file, exit codes, no tracebacks."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from diamond_ocp.cli import main
from diamond_ocp.result import COLUMNS

from .conftest import BATTERY, ROOT

FILES = {"summary.json", "trajectory.csv", "joints.csv", "joints.json", "path.png",
         "phase_plane.png", "joints.png", "path_derivatives.png", "limits.png",
         "active_constraints.png"}


def write_config(tmp_path, edit=None, name="task.yaml"):
    d = yaml.safe_load(BATTERY.read_text())
    if edit:
        edit(d)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


def test_solve_writes_every_file(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["solve", str(BATTERY), "--method", "convex", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "traversal time" in text and " s\n" in text
    assert {p.name for p in out.iterdir()} == FILES
    summary = json.loads((out / "summary.json").read_text())
    for key in ("method", "N", "traversal_time", "solve_time", "status", "peak_torque_ratio",
                "peak_velocity_ratio", "peak_jerk_ratio", "config"):
        assert key in summary
    assert summary["method"] == "convex" and summary["status"] == "optimal"
    assert summary["config"]["robot"]["l1"] == 0.25
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == ",".join(COLUMNS)
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert rows.shape[1] == 19
    assert abs(rows[-1, 0] - summary["traversal_time"]) < 1e-11


def test_default_method_and_out_dir(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cfg = write_config(tmp_path, name="cell.yaml")
    assert main(["solve", str(cfg)]) == 0
    summary = json.loads((tmp_path / "out" / "cell" / "summary.json").read_text())
    assert summary["method"] == "jerk" and summary["peak_jerk_ratio"] <= 1 + 1e-6  # a variable


def test_bad_config_exit_2_and_no_output(tmp_path, capsys):
    cfg = write_config(tmp_path, lambda d: d["robot"].update(l1=-1))
    out = tmp_path / "out"
    assert main(["solve", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "robot.l1 = -1: must be positive" in err and "Traceback" not in err
    assert not (out / "trajectory.csv").exists()


def test_infeasible_exit_1_and_stale_csv_removed(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["solve", str(BATTERY), "--method", "convex", "--out", str(out)]) == 0
    assert (out / "trajectory.csv").exists()
    weak = write_config(tmp_path, lambda d: d["limits"].update(tau_max=0.5))
    assert main(["solve", str(weak), "--method", "convex", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "cannot hold the robot" in err and "s = " in err
    assert not (out / "trajectory.csv").exists()


def test_bad_arguments_exit_2_with_one_line():
    for args in (["solve", str(BATTERY), "--method", "fast"], ["solve", str(BATTERY), "--N", "x"],
                 ["solve", str(BATTERY), "--N", "1"], ["solve", str(BATTERY), "--rate", "0"],
                 ["compare", str(BATTERY), "--N", "5"], ["frobnicate"], []):
        proc = subprocess.run([sys.executable, "-m", "diamond_ocp", *args], cwd=ROOT,
                              capture_output=True, text=True)
        assert proc.returncode == 2, args
        assert "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, (args, proc.stderr)
        assert "error:" in proc.stderr and "--help" in proc.stderr, args


def test_missing_file_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "diamond_ocp", "solve",
                           str(tmp_path / "nope.yaml")], capture_output=True, text=True)
    assert proc.returncode == 2 and "not found" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unreachable_point_exit_2(tmp_path, capsys):
    cfg = write_config(tmp_path, lambda d: d["path"].update(pick=[-0.6, -0.72]))
    assert main(["solve", str(cfg), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "out of reach of chain 1" in err and "s = 0.0000 m" in err


def test_figures_drawn_by_a_failed_child_are_drawn_again(tmp_path, monkeypatch):
    """write_outputs without a drawer draws plots.FORKED in a forked child; where the
    child fails, the parent draws them itself: every figure is written either way."""
    import os

    from diamond_ocp import load_config, plots
    from diamond_ocp.io import write_outputs
    from diamond_ocp.plan import solve

    parent = os.getpid()
    real = plots.save_figure

    def failing_in_the_child(fig, path, **kw):
        if os.getpid() != parent:
            raise RuntimeError("child failure")
        return real(fig, path, **kw)

    monkeypatch.setattr(plots, "save_figure", failing_in_the_child)
    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    r = solve(load_config(BATTERY).replace(solver={"tol": None}), "convex", 40)
    written = write_outputs(r, tmp_path)
    for name in plots.PLOT_FILES:
        assert (tmp_path / name).stat().st_size > 1000, name
    assert {p.name for p in written} >= set(plots.PLOT_FILES)


def _solved_small():
    from diamond_ocp import load_config
    from diamond_ocp.plan import solve

    return solve(load_config(BATTERY).replace(solver={"tol": None}), "convex", 40)


def test_a_result_pickles_before_its_third_order_terms_are_loaded():
    """Drawer.draw pickles the Result for the figures' process: a convex Result, whose
    checks hold the model's terms with the third-order ones not loaded yet, pickles (it
    did not while their loader was a closure, and the figures were then drawn here), and
    the terms loaded after the round trip are the same numbers."""
    import pickle

    import numpy as np

    from diamond_ocp import load_config
    from diamond_ocp.coefficients import PathDynamics

    r = pickle.loads(pickle.dumps(_solved_small()))
    assert r.traversal_time > 0
    dyn = PathDynamics(load_config(BATTERY))
    s = np.linspace(0.0, dyn.length, 50)
    c = dyn.at(s)
    back = pickle.loads(pickle.dumps(c))
    for name in ("q_sss", "a2_s", "a1_s", "a0_s", "f_sss", "q"):
        np.testing.assert_array_equal(getattr(back, name), getattr(c, name))
    # the joint angles, loaded on first use too, and those of every other point
    odd = pickle.loads(pickle.dumps(dyn.at(s).every_other(1)))
    np.testing.assert_array_equal(odd.q, c.q[1::2])
    np.testing.assert_array_equal(odd.a2, c.a2[1::2])


def test_drawer_writes_the_figures_of_this_process(tmp_path, monkeypatch):
    """plots.Drawer (the command line's, forked before the solve) writes every figure,
    the same bytes as drawn in this process, and its processes are gone after."""
    import os

    from diamond_ocp import plots
    from diamond_ocp.io import write_outputs

    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    drawer = plots.Drawer.start()
    assert drawer is not None
    pid = drawer.pid
    r = _solved_small()
    parent = os.getpid()
    real = plots._save

    def counted(result, out, name):   # the figures this process draws (in a file: forks)
        if os.getpid() == parent:
            with (tmp_path / "here.txt").open("a") as fh:
                fh.write(name + "\n")
        return real(result, out, name)

    monkeypatch.setattr(plots, "_save", counted)
    write_outputs(r, tmp_path / "a", drawer=drawer)
    assert not (tmp_path / "here.txt").exists()   # all drawn by the drawer
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)
    monkeypatch.setattr(plots, "_fork", lambda run: None)   # no child: all drawn here
    write_outputs(r, tmp_path / "b")
    assert len((tmp_path / "here.txt").read_text().split()) == len(plots.PLOT_FILES)
    for name in plots.PLOT_FILES:
        a, b = ((tmp_path / d / name).read_bytes() for d in ("a", "b"))
        assert len(a) > 1000 and a == b, name


def test_figures_a_failed_drawer_left_are_drawn_here(tmp_path, monkeypatch):
    """A figure failing in the drawer's second process: this process draws the figures
    again (stale files of an earlier run are never taken for the drawer's)."""
    import os

    from diamond_ocp import plots
    from diamond_ocp.io import write_outputs

    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    (tmp_path / "limits.png").write_bytes(b"stale")
    parent = os.getpid()
    real = plots.save_figure

    def failing(fig, path, **kw):
        if os.getpid() != parent and path.name == "limits.png":
            raise RuntimeError("drawer failure")
        return real(fig, path, **kw)

    monkeypatch.setattr(plots, "save_figure", failing)
    drawer = plots.Drawer.start()
    write_outputs(_solved_small(), tmp_path, drawer=drawer)
    for name in plots.PLOT_FILES:
        assert (tmp_path / name).stat().st_size > 1000, name


def test_a_drawer_cancelled_while_it_draws_stops_both_processes(tmp_path, monkeypatch):
    """cancel() while both drawing processes are at their figures: both stopped and
    reaped when it returns (the drawer waits for its child), no figure written."""
    import os
    import pickle
    import time

    from diamond_ocp import plots

    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    parent = os.getpid()
    real = plots._save

    def slow(result, out, name):
        if os.getpid() != parent:
            (tmp_path / f"pid{os.getpid()}").write_text(name)
            time.sleep(30)
        return real(result, out, name)

    monkeypatch.setattr(plots, "_save", slow)
    r = _solved_small()
    r.dense()
    out = tmp_path / "out"
    out.mkdir()
    drawer = plots.Drawer.start()
    with os.fdopen(drawer._fd, "wb") as pipe:   # the job, as Drawer.draw sends it
        drawer._fd = None
        pipe.write(pickle.dumps((r, str(out))))
    pids = []
    for _ in range(600):   # both at a figure (the drawer imports matplotlib first)
        pids = [int(p.name[3:]) for p in tmp_path.glob("pid*")]
        if len(pids) == 2:
            break
        time.sleep(0.05)
    assert len(pids) == 2 and drawer.pid in pids
    drawer.cancel()
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert list(out.iterdir()) == []


def test_a_cancelled_drawer_leaves_no_process_and_no_file(tmp_path, monkeypatch):
    """A solve that fails before its figures: the drawer stops (cancel) and is reaped;
    the command line's exit status 2 with no file."""
    import os

    from diamond_ocp import plots

    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    drawer = plots.Drawer.start()
    pid = drawer.pid
    drawer.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)
    drawer.cancel()   # again: nothing to do
    started = []
    real = plots.Drawer.start

    def start():
        d = real()
        started.append(d.pid)
        return d

    monkeypatch.setattr(plots.Drawer, "start", staticmethod(start))
    cfg = write_config(tmp_path, lambda d: d["limits"].update(tau_max=-1.0))
    assert main(["solve", str(cfg), "--out", str(tmp_path / "out")]) == 2
    out = tmp_path / "out"
    assert started and not (out.exists() and any(out.iterdir()))
    with pytest.raises(ChildProcessError):
        os.waitpid(started[0], os.WNOHANG)


def test_every_peak_line_has_its_number_apart(tmp_path, capsys):
    """The peak lines of `solve` keep a column for the longest limit name: with the joint
    jerk and torque-rate limits ("peak |dtau/dt|/tau_rate_max") the number once followed
    the name without a space."""

    def third_order(d):
        d["limits"].update(jerk_max=None, joint_jerk_max=1e5, tau_rate_max=1e4)
        d["solver"].update(method="convex", N=50, tol=None)

    assert main(["solve", str(write_config(tmp_path, third_order)), "--no-plots",
                 "--out", str(tmp_path / "out")]) == 0
    peaks = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("peak ")]
    assert any("tau_rate_max" in ln for ln in peaks) and any("joint_jerk_max" in ln
                                                             for ln in peaks)
    for line in peaks:   # "peak |tau|/tau_max    1.0001", a note after it or not
        parts = line.split()
        assert parts[0] == "peak" and float(parts[2]) > 0, line
