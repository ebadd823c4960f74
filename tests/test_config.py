"""Config validation (SPEC §5): every key, every rule, messages naming key, value and rule."""

import pytest
import yaml

from diamond_ocp import ConfigError, load_config, problem_from_dict

from .conftest import BATTERY


def raw():
    return yaml.safe_load(BATTERY.read_text())


def test_battery_values_are_spec_values(battery):
    r = battery.robot
    assert (r.l1, r.l2, r.e_base, r.e_platform) == (0.25, 0.60, 0.10, 0.05)
    assert (r.I_arm, r.m_arm, r.l_c, r.m_dist, r.m_platform, r.m_payload, r.g) == (
        0.0608, 1.0, 0.125, 0.30, 0.40, 0.05, 9.81)
    assert (battery.limits.tau_max, battery.limits.qd_max, battery.limits.jerk_max) == (
        20.0, 6.0, 1000.0)
    assert battery.path.pick == (-0.1525, -0.72) and battery.path.place == (0.1525, -0.72)
    assert (battery.path.lift, battery.path.corner) == (0.025, 0.0125)
    assert battery.solver.method == "jerk" and battery.solver.N == 200
    assert battery.output.sample_rate == 1000


def test_problem_is_frozen(battery):
    with pytest.raises(AttributeError):
        battery.robot.l1 = 1.0


def test_defaults():
    d = raw()
    del d["robot"]["g"], d["limits"]["qd_max"], d["limits"]["jerk_max"]
    del d["solver"], d["output"]
    p = problem_from_dict(d)
    assert p.robot.g == 9.81 and p.limits.qd_max is None and p.limits.jerk_max is None
    assert p.solver.method == "convex" and p.solver.N == 200 and p.output.sample_rate == 1000


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d["robot"].update(l3=1.0), "robot.l3: unknown key"),
    (lambda d: d.update(extra={}), "config.extra: unknown key"),
    (lambda d: d["robot"].pop("l1"), "robot.l1: missing"),
    (lambda d: d["robot"].update(l1="long"), "robot.l1 = 'long': must be a number"),
    (lambda d: d["robot"].update(l2=-0.6), "robot.l2 = -0.6: must be positive"),
    (lambda d: d["robot"].update(m_payload=-0.1), "robot.m_payload = -0.1: must not be negative"),
    (lambda d: d["robot"].update(e_platform=0.2), "robot.e_platform = 0.2: must be smaller"),
    (lambda d: d["limits"].update(tau_max=0), "limits.tau_max = 0: must be positive"),
    (lambda d: d["limits"].update(jerk_max=-5), "limits.jerk_max = -5: must be positive"),
    (lambda d: d["path"].update(pick=[0.1]), "path.pick = [0.1]: must be a point"),
    (lambda d: d["path"].update(corner=0.03), "path.corner = 0.03: must not exceed path.lift"),
    (lambda d: d["path"].update(place=[-0.14, -0.72]), "2*corner <= |place.x - pick.x|"),
    (lambda d: d["path"].update(place=[-0.1525, -0.72]), "must differ from path.pick"),
    (lambda d: d["path"].update(place=[0.1525, -0.70]), "path.place[1] = -0.7"),
    (lambda d: d["solver"].update(method="fast"), "allowed: convex, jerk, phase_plane"),
    (lambda d: d["solver"].update(N=1), "solver.N = 1: must be at least 10"),
    (lambda d: d["solver"].update(N=2.5), "solver.N = 2.5: must be a whole number"),
    (lambda d: d["output"].update(sample_rate=0), "output.sample_rate = 0: must be positive"),
    (lambda d: (d["limits"].pop("jerk_max"), d["solver"].update(method="jerk")),
     "needs limits.jerk_max"),
])
def test_bad_values_name_key_and_rule(edit, fragment):
    d = raw()
    edit(d)
    with pytest.raises(ConfigError) as exc:
        problem_from_dict(d)
    assert fragment in str(exc.value)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="empty"):
        load_config(empty)
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot:\n  l1: [0.25\n")
    with pytest.raises(ConfigError, match=r"line \d+, column \d+"):
        load_config(bad)


def test_replace_revalidates(battery):
    with pytest.raises(ConfigError, match="limits.tau_max"):
        battery.replace(limits={"tau_max": -1})
    assert battery.replace(limits={"tau_max": 30}).limits.tau_max == 30
