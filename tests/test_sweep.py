"""Sweeps: the same rows whichever executor runs them, resume after an
interruption or a killed worker, failed tasks as rows, clear errors for a bad sweep file."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from diamond_ocp.cli import main
from diamond_ocp.result import LIMIT_TOL
from diamond_ocp.studies.sweep import (INVALID, RESULTS, load_sweep, read_results, run_sweep,
                                       sweep_from_dict)

ROOT = Path(__file__).resolve().parents[1]
BATTERY = ROOT / "configs" / "battery.yaml"

# 2 × 3 convex tasks at N = 40 (fast): one place point out of reach (invalid) and one
# torque limit below what gravity needs (infeasible) among them.
SMALL = {
    "method": "convex",
    "N": 40,
    "vary": {
        "path.place[0]": [0.1525, 0.60],   # 0.60 m: out of reach
        "limits.tau_max": [20.0, 12.0, 0.5],  # 0.5 N m: cannot hold the payload
    },
}


def _same(rows):
    """Rows by task, without the wall-clock solve time (the only executor-dependent
    column); NaN made comparable."""
    return {r["task"]: {k: "nan" if isinstance(v, float) and math.isnan(v) else v
                        for k, v in r.items() if k != "solve_time"} for r in rows}


def _write(tmp_path, spec, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory, battery):
    out = tmp_path_factory.mktemp("serial")
    run = run_sweep(battery, sweep_from_dict(SMALL), out, workers=1, progress=False)
    assert run.computed == 6 and not run.interrupted
    return run.rows


def test_rows_and_statuses(serial_rows):
    """One row per task, in grid order; failures are rows with their status and message."""
    assert [r["task"] for r in serial_rows] == list(range(6))
    by = {(r["path.place[0]"], r["limits.tau_max"]): r for r in serial_rows}
    ok = by[(0.1525, 20.0)]
    assert ok["status"] == "optimal" and 0.2 < ok["traversal_time"] < 0.3
    assert ok["peak_torque_ratio"] <= 1 + LIMIT_TOL and ok["N"] == 40 and ok["method"] == "convex"
    assert by[(0.1525, 12.0)]["traversal_time"] > ok["traversal_time"]  # weaker motors
    assert by[(0.1525, 0.5)]["status"] == "infeasible"
    assert "gravity" in by[(0.1525, 0.5)]["message"] or "torque" in by[(0.1525, 0.5)]["message"]
    for tau in (20.0, 12.0, 0.5):
        bad = by[(0.60, tau)]
        assert bad["status"] == INVALID and "out of reach" in bad["message"]
        assert math.isnan(bad["traversal_time"])


def test_two_local_workers_give_the_same_rows(serial_rows, tmp_path, battery):
    run = run_sweep(battery, sweep_from_dict(SMALL), tmp_path, workers=2, progress=False)
    assert _same(run.rows) == _same(serial_rows)


def test_dask_local_cluster_gives_the_same_rows(serial_rows, tmp_path, battery):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        run = run_sweep(battery, sweep_from_dict(SMALL), tmp_path,
                        scheduler=cluster.scheduler_address, progress=False)
    assert _same(run.rows) == _same(serial_rows)


def test_a_worker_builds_its_transcription_once_per_N(battery, monkeypatch):
    """Tasks of the same (method, N) in one process share one built transcription; with
    the refinement on, every grid size is built once however many tasks use it."""
    from diamond_ocp import plan
    from diamond_ocp.nlp import solvers
    from diamond_ocp.studies.sweep_task import run_task

    built = []
    real = solvers.ConvexNLP
    monkeypatch.setattr(plan, "_shared", {})
    monkeypatch.setattr(solvers, "ConvexNLP", lambda N, sh: built.append(N) or real(N, sh))
    base = battery.to_dict()
    base["solver"]["tol"] = None   # on the configured grid only
    rows = [run_task(base, i, {"path.place[0]": x}, "convex", 40)
            for i, x in enumerate((0.12, 0.15, 0.18))]
    assert [r["status"] for r in rows] == ["optimal"] * 3
    assert built == [40]
    run_task(base, 3, {"path.place[0]": 0.15}, "convex", 50)
    assert built == [40, 50]
    built.clear()
    base["solver"]["tol"] = 1e-4   # refined: grids of other sizes, each built once
    rows = [run_task(base, i, {"path.place[0]": x}, "convex", 40)
            for i, x in enumerate((0.12, 0.15, 0.18, 0.15))]
    assert [r["status"] for r in rows] == ["optimal"] * 4
    assert len(built) > 0 and len(built) == len(set(built)), built


def test_unreachable_scheduler_is_an_input_error(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    from diamond_ocp.studies import executors

    monkeypatch.setattr(executors, "CONNECT_TIMEOUT", "1s")
    out = tmp_path / "out"
    assert main(["sweep", str(BATTERY), str(_write(tmp_path, SMALL)), "--out", str(out),
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in err
    assert not out.exists()


def test_resume_skips_done_tasks_and_loses_none(serial_rows, tmp_path, battery):
    """Stopped after 2 tasks, with a half-written third line (a kill mid-write), then
    resumed: 6 rows, each task once, the first two untouched."""
    sweep = sweep_from_dict(SMALL)
    first = run_sweep(battery, sweep, tmp_path, workers=1, progress=False, limit=2)
    assert first.computed == 2 and len(first.rows) == 2
    before = (tmp_path / RESULTS).read_text()
    with open(tmp_path / RESULTS, "a") as fh:
        fh.write("2,0.1525,0.5,convex,40,opti")  # no newline: the process died here
    again = run_sweep(battery, sweep, tmp_path, workers=1, progress=False)
    assert again.skipped == 2 and again.computed == 4
    text = (tmp_path / RESULTS).read_text()
    assert text.startswith(before)
    rows = read_results(tmp_path / RESULTS)
    assert sorted(r["task"] for r in rows) == list(range(6))
    assert _same(rows) == _same(serial_rows)
    assert run_sweep(battery, sweep, tmp_path, workers=1, progress=False).computed == 0


def test_a_different_sweep_in_the_same_directory_is_refused(tmp_path, battery, capsys):
    sweep_file = _write(tmp_path, SMALL)
    out = tmp_path / "out"
    run_sweep(battery, load_sweep(sweep_file), out, workers=1, progress=False, limit=1)
    other = _write(tmp_path, {**SMALL, "N": 50}, "other.yaml")
    assert main(["sweep", str(BATTERY), str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "different sweep" in err and "--out" in err
    assert len(read_results(out / RESULTS)) == 1


@pytest.mark.parametrize("spec, words", [
    ({"vary": {"robot.l3": [1.0]}}, ["sweep.vary.robot.l3", "allowed"]),
    ({"vary": {"path.place": [0.1]}}, ["path.place", "[0]"]),
    ({"vary": {"path.place[2]": [0.1]}}, ["path.place[2]", "[1]"]),
    ({"vary": {"robot.l1": {"start": 0.2, "stop": 0.3}}}, ["robot.l1", "num"]),
    ({"vary": {"robot.l1": []}}, ["robot.l1", "at least one"]),
    ({"vary": {"robot.l1": ["long"]}}, ["robot.l1[0]", "number"]),
    ({"vary": {"robot.l1": [0.2]}, "method": "fast"}, ["sweep.method", "allowed"]),
    ({"vary": {}}, ["sweep.vary"]),
    ({"vary": {"robot.l1": [0.2]}, "repeat": 2}, ["sweep.repeat", "unknown"]),
    ({"vary": {"solver.N": [5]}}, ["solver.N", "at least"]),
])
def test_bad_sweep_file_exit_2_and_nothing_written(tmp_path, capsys, spec, words):
    out = tmp_path / "out"
    assert main(["sweep", str(BATTERY), str(_write(tmp_path, spec)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


def test_cli_sweep_writes_rows_and_a_plot(tmp_path, capsys):
    spec = {"method": "convex", "N": 40,
            "vary": {"path.place[0]": {"start": 0.10, "stop": 0.20, "num": 3}}}
    out = tmp_path / "out"
    assert main(["sweep", str(BATTERY), str(_write(tmp_path, spec)), "--out", str(out),
                 "--workers", "1"]) == 0
    assert {p.name for p in out.iterdir()} == {"results.csv", "sweep.json", "sweep.png"}
    rows = read_results(out / RESULTS)
    assert [r["path.place[0]"] for r in rows] == [0.1, 0.15, 0.2]
    T = [r["traversal_time"] for r in rows]
    assert T[0] < T[1] < T[2]  # a longer traverse takes longer
    assert "3 of 3 done" in capsys.readouterr().out


def _children(pid):
    """PIDs of the live child processes of pid (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(d.name))
    return out


def _wait_rows(path, n, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and len(read_results(path)) >= n:
            return
        if proc.poll() is not None:
            return
        time.sleep(0.05)
    raise AssertionError("the sweep made no progress")


SLOWER = {"method": "convex", "N": 100,
          "vary": {"path.place[0]": {"start": 0.05, "stop": 0.30, "num": 12}}}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_ctrl_c_and_a_killed_worker_lose_nothing(tmp_path):
    """The CLI with 2 workers: a worker killed with SIGKILL mid-sweep (its tasks are
    retried), then SIGINT to the sweep (exit 130, finished rows kept), then the same command
    again completes the sweep with every task exactly once and no crashed row."""
    sweep_file = _write(tmp_path, SLOWER)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "diamond_ocp", "sweep", str(BATTERY), str(sweep_file),
           "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        _wait_rows(out / RESULTS, 2, proc)
        workers = _children(proc.pid)
        assert workers, "no worker processes found"
        os.kill(max(workers), signal.SIGKILL)
        _wait_rows(out / RESULTS, 6, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = read_results(out / RESULTS)
    print("first run:", proc.returncode, len(rows), "rows;", err.strip().splitlines()[-1:])
    if proc.returncode == 130:
        assert "resume" in err
        assert len(rows) < 12
    else:  # it finished before the SIGINT arrived
        assert proc.returncode == 0, err
    assert "Traceback" not in err
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = read_results(out / RESULTS)
    assert sorted(r["task"] for r in rows) == list(range(12))
    assert all(r["status"] == "optimal" or r["status"] == "acceptable" for r in rows), rows


def test_progress_reports_rate_and_eta():
    """Without a terminal the bar writes a line per tenth of the sweep, with rate and ETA."""
    import io

    from diamond_ocp.studies.progress import Progress

    out = io.StringIO()
    bar = Progress(total=20, already=5, stream=out)
    for _ in range(15):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert 5 <= len(lines) <= 10
    assert lines[-1].startswith("sweep [") and "20/20" in lines[-1]
    assert "tasks/s" in lines[-1] and "ETA" in lines[-1]
