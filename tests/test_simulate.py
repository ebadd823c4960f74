"""MuJoCo replay of planned trajectories: the model, tracking, mismatch, the CLI."""

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from diamond_ocp import solve  # noqa: E402
from diamond_ocp.errors import ConfigError  # noqa: E402
from diamond_ocp.io import write_trajectory  # noqa: E402
from diamond_ocp.simulate import (PIP, MujocoDiamond, Numerics, add_parser,  # noqa: E402
                                  default_pd, mismatch_study, run, simulate, write_outputs)
from diamond_ocp.simulate.model import plan_states  # noqa: E402

from .conftest import BATTERY, variants  # noqa: E402

ID_TASKS = ("battery", "right_to_left", "heavy_payload_weak_motor", "bigger_robot",
            "small_arm_inertia", "massless_platform")
# MuJoCo's inverse dynamics and the lumped model are two exact computations of the same
# mechanics (both ~1e-15 τ_max apart, rounding); 1e-6 τ_max is the bar, far below any
# modelling mistake (a 50 g payload error is ~5e-2 τ_max).
ID_TOL = 1e-6


@pytest.fixture(scope="module")
def plans(battery):
    """(problem, columns at 1 kHz) per (task, method), solved once on first use."""
    tasks = variants(battery)
    # m_arm l_c² > I_arm/2: the MuJoCo arm carries its gravity moment on a shorter lever
    tasks["small_arm_inertia"] = battery.replace(robot={"I_arm": 0.02})
    # all the platform's mass is the parallelograms': no body of the loops may be massless
    tasks["massless_platform"] = battery.replace(robot={"m_platform": 0.0, "m_payload": 0.0})
    cache = {}

    def get(task="battery", method=None):
        key = (task, method)
        if key not in cache:
            problem = tasks[task]
            cache[key] = (problem, solve(problem, method=method).sample(1000))
        return cache[key]

    return get


def _id_error(problem, columns, robot=None):
    md = MujocoDiamond(robot or problem.robot)
    tau = md.inverse_dynamics(plan_states(problem.robot, columns))
    plan = np.column_stack([columns["tau1"], columns["tau2"]])
    return float(np.max(np.abs(tau - plan))) / problem.limits.tau_max


# --- the model ----------------------------------------------------------------------------

@pytest.mark.parametrize("task", ID_TASKS)
def test_mujoco_inverse_dynamics_matches_the_plan(plans, task):
    problem, columns = plans(task)
    assert _id_error(problem, columns) < ID_TOL


def test_mujoco_inverse_dynamics_of_the_convex_plan(plans):
    problem, columns = plans("battery", "convex")
    assert _id_error(problem, columns) < ID_TOL


@pytest.mark.parametrize("change", [{"m_payload": 0.10}, {"I_arm": 0.065}, {"m_dist": 0.35}],
                         ids=lambda c: next(iter(c)))
def test_a_wrong_mass_breaks_the_agreement(plans, change):
    # the plan was made for the config's masses; a MuJoCo model with one mass changed by
    # 5–50 g (or 7 % of the arm inertia) disagrees by ~1e-2 τ_max: 10⁴ times the tolerance
    problem, columns = plans()
    assert _id_error(problem, columns, problem.replace(robot=change).robot) > 1e-3


def test_the_plan_states_close_the_loops(plans):
    # plan_states builds the rods from the plan: the MuJoCo loops are closed there to rounding
    problem, columns = plans()
    md = MujocoDiamond(problem.robot)
    st = plan_states(problem.robot, columns)
    for k in (0, len(st.qpos) // 2, len(st.qpos) - 1):
        md.set_state(st.qpos[k], st.qvel[k])
        mujoco.mj_forward(md.model, md.data)
        assert np.max(np.abs(md.loop_residual())) < 1e-12  # m
        assert np.max(np.abs(md.loop_jacobian() @ md.data.qvel)) < 1e-10  # m/s


def test_a_plan_for_another_robot_is_refused(plans, battery):
    _, columns = plans("bigger_robot")
    with pytest.raises(ConfigError, match="does not fit the config's robot"):
        simulate(battery, columns)


# --- the replay ---------------------------------------------------------------------------

def test_the_loops_stay_closed_for_any_mass_split(plans):
    # the platform's mass split between platform body and rod ends is free (the same
    # dynamics); the default keeps the loops closed to nm even without platform mass (a
    # massless body in a loop lets MuJoCo's soft constraints drift by ~0.1 mm)
    problem, columns = plans("massless_platform")
    sim = simulate(problem, columns)
    assert sim.constraint_violation_m < 1e-7
    assert sim.inverse_dynamics_error < ID_TOL


def test_the_timestep_is_converged(plans):
    # RK4 at 1e-4 s: halving the step moves the open-loop errors by well under a micrometre
    # (measured ~1e-5 mm), so the figures are MuJoCo's mechanics, not its integration error
    problem, columns = plans()
    a = simulate(problem, columns)
    b = simulate(problem, columns, numerics=Numerics(timestep=5e-5, solref=(1e-4, 1.0)))
    assert abs(a.max_error_mm - b.max_error_mm) < 1e-3
    assert abs(a.end_error_mm - b.end_error_mm) < 1e-3
    # the loops stay closed: nm, against mm of tracking error
    assert a.constraint_violation_m < 1e-7


def test_default_pd_tracks_the_jerk_plan(plans):
    # measured 0.23 mm (ZOH's half-period delay at 2.7 m/s is most of it); 0.5 mm is the
    # issue's bar, twice the measured value
    problem, columns = plans()
    kp, kd = default_pd(problem, columns)
    sim = simulate(problem, columns, kp=kp, kd=kd)
    assert sim.max_error_mm < 0.5
    assert sim.end_error_mm < 0.5
    assert sim.inverse_dynamics_error < ID_TOL
    # a weak PD: a few per cent of tau_max on top of the plan's peak (measured 1.024)
    assert sim.torque_peak_ratio < 1.1


def test_linear_hold_is_better_than_zoh_for_the_jerk_plan(plans):
    # ZOH delays the torque by half a period (1.4 mm at the top speed); linear interpolation
    # of the smooth jerk-limited torques leaves ~0.2 mm at the end, open loop
    problem, columns = plans()
    zoh = simulate(problem, columns)
    lin = simulate(problem, columns, hold="linear")
    assert lin.max_error_mm < 0.5 * zoh.max_error_mm
    assert lin.end_error_mm < 0.5


def test_torque_and_payload_errors_are_detected(plans):
    # open loop the zero-mismatch end error is 0.2 mm; a 5 % torque error gives ~16 mm, a
    # +/-50 % payload ~6 mm: ten times the nominal is "clearly" and still a wide margin
    problem, columns = plans()
    study = mismatch_study(problem, columns, payload_error=0.5, torque_error=0.05)
    assert [c.label for c in study.cases] == ["payload +50 %", "payload -50 %", "torque x1.05",
                                               "torque x0.95"]
    for case in study.cases:
        assert case.end_error_mm > 10 * study.end_error_mm, case.label
        assert case.max_error_mm > 3 * study.max_error_mm, case.label
    # the torque-constant error leaves the model right, the payload error does not
    assert study.cases[2].inverse_dynamics_error < ID_TOL
    assert study.cases[0].inverse_dynamics_error > 1e-3


@pytest.mark.parametrize("bad", [{"rate": -5.0}, {"payload_error": -1.5}, {"hold": "cubic"},
                                 {"kp": -1.0}, {"torque_scale": 0.0}], ids=lambda b: next(iter(b)))
def test_bad_arguments_raise_config_error(plans, bad):
    problem, columns = plans()
    with pytest.raises(ConfigError):
        simulate(problem, columns, **bad)


def test_missing_columns_raise_config_error(plans):
    problem, columns = plans()
    with pytest.raises(ConfigError, match="missing columns tau1"):
        simulate(problem, {k: v for k, v in columns.items() if k != "tau1"})


def test_write_outputs_leaves_nothing_half_written(plans, tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    from diamond_ocp.simulate import outputs

    problem, columns = plans()
    sim = simulate(problem, columns)

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(outputs, "save_gif", broken)
    with pytest.raises(RuntimeError):
        write_outputs(sim, tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["simulation.png"]  # complete (renamed into place); no json, no temp


# --- the command line ---------------------------------------------------------------------

def _run(argv):
    parser = argparse.ArgumentParser(prog="python -m diamond_ocp")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return run(parser.parse_args(["simulate", *argv]))


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_cli_writes_the_files(tmp_path, capsys):
    out = tmp_path / "sim"
    assert _run([str(BATTERY), "--bandwidth", "8", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["simulation.gif", "simulation.json",
                                                    "simulation.png"]
    data = json.loads((out / "simulation.json").read_text())
    for key in ("max_error_mm", "end_error_mm", "joint_error_max", "torque_peak_ratio",
                "inverse_dynamics_error", "constraint_violation_m", "settings", "mismatch"):
        assert key in data
    assert data["max_error_mm"] < 0.5 and data["inverse_dynamics_error"] < ID_TOL
    assert len(data["mismatch"]) == 4
    assert (out / "simulation.gif").stat().st_size < 1_000_000  # a few hundred kB
    assert "no mismatch" in capsys.readouterr().out


def test_cli_from_a_trajectory_csv(plans, tmp_path, capsys):
    problem, columns = plans()
    write_trajectory(tmp_path / "trajectory.csv", columns)
    out = tmp_path / "sim"
    argv = [str(BATTERY), "--from", str(tmp_path), "--out", str(out), "--no-animation",
            "--payload-error", "0", "--torque-error", "0"]
    assert _run(argv) == 0
    data = json.loads((out / "simulation.json").read_text())
    direct = simulate(problem, columns)
    # the CSV holds 12 significant digits: the replay of the file is the replay of the plan
    assert data["end_error_mm"] == pytest.approx(direct.end_error_mm, abs=1e-6)
    assert data["inverse_dynamics_error"] < ID_TOL
    assert "mismatch" not in data


def test_cli_from_a_plan_for_another_payload_or_cut_short(plans, tmp_path, capsys):
    """A plan whose geometry fits the config's robot but whose torques do not (made for a
    0.5 kg payload, the config's is 0.05 kg: MuJoCo's inverse dynamics of its motion 0.27
    tau_max off its tau columns), and a plan cut short (not at rest at its last row), are
    refused with exit 2 and leave no outputs."""
    _, columns = plans("heavy_payload_weak_motor")
    write_trajectory(tmp_path / "trajectory.csv", columns)
    out = tmp_path / "sim"
    base = ["--no-animation", "--payload-error", "0", "--torque-error", "0"]
    assert _run([str(BATTERY), "--from", str(tmp_path), "--out", str(out), *base]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "torques are not the config's robot's" in line and "payload" in line, line
    assert not (out / "simulation.json").exists()
    _, columns = plans()
    cut = {k: np.asarray(v)[:50] for k, v in columns.items()}
    write_trajectory(tmp_path / "trajectory.csv", cut)
    assert _run([str(BATTERY), "--from", str(tmp_path), "--out", str(out), *base]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "not at rest at its last row" in line, line
    assert not (out / "simulation.json").exists()


def test_cli_method_is_checked_as_the_option(tmp_path, capsys):
    """--method is the option's, checked before any work: an unknown one, and jerk without a
    jerk limit, are named --method (not the Python argument's name)."""
    assert _run([str(BATTERY), "--method", "foo", "--out", str(tmp_path / "o")]) == 2
    assert "--method = 'foo'" in _one_line(capsys.readouterr().err)
    cfg = tmp_path / "nojerk.yaml"
    cfg.write_text(BATTERY.read_text().replace("jerk_max: 1000.0", "jerk_max: null")
                   .replace("method: jerk", "method: convex"))
    assert _run([str(cfg), "--method", "jerk", "--out", str(tmp_path / "o")]) == 2
    assert "--method = 'jerk': needs limits.jerk_max" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_cli_from_a_trajectory_with_a_header_only(tmp_path, capsys, plans):
    _, columns = plans()
    write_trajectory(tmp_path / "trajectory.csv", {k: np.asarray(v)[:0] for k, v in
                                                   columns.items()})
    assert _run([str(BATTERY), "--from", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no rows after the header" in _one_line(capsys.readouterr().err)


def test_cli_from_a_directory_without_trajectory(tmp_path, capsys):
    out = tmp_path / "sim"
    assert _run([str(BATTERY), "--from", str(tmp_path), "--out", str(out)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "no trajectory.csv" in line
    assert not out.exists()


def test_cli_from_a_malformed_trajectory(tmp_path, capsys):
    (tmp_path / "trajectory.csv").write_text("t,x,y\n0,1,2\n")
    assert _run([str(BATTERY), "--from", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "trajectory.csv cannot be read" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("argv", [["--rate", "-5"], ["--payload-error", "1.5"],
                                  ["--kp", "10", "--bandwidth", "8"]])
def test_cli_bad_arguments(tmp_path, capsys, argv):
    assert _run([str(BATTERY), "--out", str(tmp_path / "o"), *argv]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("config error:")
    assert f"{argv[0]}" in line or "--bandwidth" in line, line   # the option, by its name


def test_cli_out_is_a_file(tmp_path, capsys):
    (tmp_path / "taken").write_text("")
    assert _run([str(BATTERY), "--out", str(tmp_path / "taken" / "sim")]) == 2
    assert "is not a directory" in _one_line(capsys.readouterr().err)


def test_cli_without_mujoco(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    assert _run([str(BATTERY), "--out", str(tmp_path / "o")]) == 2
    assert PIP in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_importing_the_package_does_not_import_mujoco():
    code = ("import sys, diamond_ocp, diamond_ocp.simulate; "
            "assert 'mujoco' not in sys.modules and 'matplotlib' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
