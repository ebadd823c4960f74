"""What is reported about a trajectory does not depend on how it is exported: peaks and
active limits from the verification (Result.verification), warnings for the limits a method
does not enforce, and jerk solutions without chattering."""

import json

import numpy as np
import pytest

from diamond_ocp.cli import main
from diamond_ocp.limits import check_profile
from diamond_ocp.plan import solve
from diamond_ocp.result import verify_density

from .conftest import kinds
from .test_cli import write_config

RATIO_KEYS = ("peak_torque_ratio", "peak_velocity_ratio", "peak_jerk_ratio")


@pytest.fixture(scope="module")
def jerk_result(battery):
    return solve(battery, "jerk")


@pytest.mark.parametrize("rate", [100.0, 1.0])
def test_peaks_do_not_depend_on_the_export_rate(battery, jerk_result, rate):
    """At 100 Hz the old peaks read 0.990 for the torque and at 1 Hz 0.136; the verified
    peaks and active limits are the same at every output.sample_rate (the same solve), and
    the torque limit, which the jerk optimum rides, stays among the active limits."""
    r = solve(battery.replace(output={"sample_rate": rate}), "jerk")
    s, ref = r.summary(), jerk_result.summary()
    for key in RATIO_KEYS:
        assert s[key] == pytest.approx(ref[key], rel=1e-9), key
    assert s["peak_torque_ratio"] > 0.999
    frac = s["active_constraints"]["fraction_of_time"]
    assert frac == pytest.approx(ref["active_constraints"]["fraction_of_time"], rel=1e-9)
    assert frac["tau1"] > 0 and frac["tau2"] > 0
    assert len(r.sample()["t"]) < len(jerk_result.sample()["t"]) / 5  # fewer rows exported


# How closely the verification (VERIFY_SAMPLES points per interval, fewer on grids of more
# than 500 intervals, every node, the switching points) reads a peak that falls between its
# samples, as a share of the limit: on the battery task's jerk optimum (575 intervals, 7
# points each) it reads 1.000104 where the trajectory peaks at 1.000128 (216 points per
# interval), and the 1 kHz rows, which can fall nearer to that peak than any of its
# samples, at 1.000109; 50x inside the 0.5 % the limits are held to
RESOLUTION = 1e-4


def test_the_verification_is_finer_than_the_export(jerk_result):
    """The verified peak reads the continuous trajectory's peak (sampled 9 times as densely,
    the verification's points among them) to within RESOLUTION, it is never more than that
    below the largest value on the 1 kHz rows, and it is above 0.999 where the optimum
    rides the limit."""
    r = jerk_result
    d = r.sample()
    tau_max = r.problem.limits.tau_max
    csv_peak = np.max(np.abs([d["tau1"], d["tau2"]])) / tau_max
    torque = [lim for lim in r.limits if lim.name == "torque"]
    dense = 9 * verify_density(len(r.profile.dt))   # (2i+1)/2v = (2j+1)/18v at j = 9i+4
    fine = float(np.max(check_profile(torque, r.dynamics, r.profile, dense,
                                      r.info.get("switch_times", ())).ratio(torque[0])))
    verified = r.summary()["peak_torque_ratio"]
    assert verified <= fine + 1e-12          # its points are among the dense ones
    assert fine - verified <= RESOLUTION
    assert csv_peak - verified <= RESOLUTION
    assert verified > 0.999


def test_a_limit_the_method_does_not_enforce_is_warned(tmp_path, capsys):
    """joint_jerk_max with method convex: a warning on stderr and in summary.json, the
    peak ratio printed with '(not enforced by convex)'."""
    cfg = write_config(tmp_path, lambda d: d["limits"].update(joint_jerk_max=500.0))
    out = tmp_path / "out"
    assert main(["solve", str(cfg), "--method", "convex", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning: limits.joint_jerk_max = 500 rad/s³ is not enforced by method 'convex'" \
        in cap.err
    assert "warning: limits.jerk_max" in cap.err  # the path jerk neither
    summary = json.loads((out / "summary.json").read_text())
    assert any("joint_jerk_max" in w for w in summary["warnings"])
    assert summary["peak_joint_jerk_ratio"] > 1  # the convex optimum does break it
    line = next(x for x in cap.out.splitlines() if "joint_jerk_max" in x)
    assert "(not enforced by convex)" in line


def test_every_peak_that_has_a_limit_is_printed(tmp_path, capsys):
    cfg = write_config(tmp_path, lambda d: d["limits"].update(tau_rate_max=2000.0,
                                                            accel_max=40.0))
    assert main(["solve", str(cfg), "--method", "convex", "--out", str(tmp_path / "o")]) == 0
    text = capsys.readouterr().out
    for key in ("tau_max", "qd_max", "jerk_max", "tau_rate_max", "accel_max"):
        assert f"/{key}" in text, key


def _sign_changes_on_speed_arcs(result) -> int:
    """Sign changes of s⃛ at 1 kHz among the samples where |s⃛| > jerk_max / 2, counted on
    each arc where a joint-speed limit is active (|q̇_i| > 0.99 qd_max) and summed."""
    J, qd_max = result.problem.limits.jerk_max, result.problem.limits.qd_max
    d = result.sample()
    j = d["sddd"] / J
    on = np.maximum(np.abs(d["qd1"]), np.abs(d["qd2"])) / qd_max > 0.99
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    count = 0
    for a, b in zip(edges[::2], edges[1::2]):
        big = np.sign(j[a:b][np.abs(j[a:b]) > 0.5])
        count += int(np.sum(big[1:] != big[:-1]))
    return count


@pytest.mark.parametrize("name, jerks, most", [
    # the sum over the jerk limits, measured with the default settings: 29 (2, 8, 8, 7, 4)
    # and 0; without the jerk regularisation (nlp/jerk.py, SMOOTHING = 0) 42 and 2; before
    # the straight lines' intervals went by √length (coefficients.STRAIGHT_EXPONENT) 26 (2,
    # 7, 4, 9, 4) and 0, 40 without the regularisation; before the speed-level limits were
    # imposed inside the intervals ~150 and ~30 at one jerk limit over the whole motion.
    # One jerk limit alone moves by 2x with the grid: the sum over five is the measure, held
    # to 34, between the 29 measured and the 42 without the regularisation, so that the test
    # fails where the regularisation stops working but not on a grid's move of 26 -> 29
    ("velocity_bound", (2000.0, 2500.0, 3000.0, 4000.0, 6000.0), 34), ("battery", (1e4,), 1)])
def test_jerk_solutions_do_not_chatter(battery, name, jerks, most):
    """Where the joint-speed limit is active in a corner, jerk-limited solutions of nearly
    the same T alternate s⃛ between ±jerk_max (a torque ripple); a transcription that
    checked the speed only at the nodes did so everywhere on the arc, and the jerk
    regularisation picks the smooth one among the rest."""
    count = 0
    for J in jerks:
        count += _sign_changes_on_speed_arcs(solve(kinds(battery)[name].replace(
            limits={"jerk_max": J}), "jerk"))
    assert count <= most


def test_the_reused_back_off_check_is_the_enforced_check(battery):
    """The convex planner's last back-off check is the Result's enforced_check (not
    measured twice): the same points and values as the verification of the same profile,
    which measures every kind of limit on its own."""
    from diamond_ocp.limits import check_profile, every_limit
    from diamond_ocp.result import verify_density

    r = solve(battery.replace(limits={"jerk_max": None}, solver={"method": "convex"}))
    assert r._checked is not None and r._checked[0] is r.profile
    fresh = check_profile(every_limit(r.problem.limits), r.dynamics, r.profile,
                          verify_density(len(r.profile.dt)))
    reused = r.enforced_check
    assert reused is r._checked[1]
    assert {lim.name for lim in reused.limits} == set(r.enforced)
    full = r.verification
    assert full is not reused and {lim.name for lim in full.limits} == {
        lim.name for lim in fresh.limits}
    np.testing.assert_array_equal(reused.t, fresh.t)
    np.testing.assert_array_equal(full.t, fresh.t)
    for name, values in reused.values.items():
        np.testing.assert_allclose(values, fresh.values[name], rtol=1e-12, atol=0)
        np.testing.assert_allclose(full.values[name], fresh.values[name], rtol=1e-12, atol=0)
    assert r.worst_excess() == max([0.0] + [r.peak_ratio(lim) - 1 for lim in r.limits
                                            if lim.name in r.enforced])


def test_the_enforced_check_measures_as_the_verification(battery):
    """Without a planner's check (jerk), enforced_check measures the enforced limits alone,
    at the verification's points: the same values there as the verification's."""
    r = solve(battery.replace(solver={"tol": None}))
    enforced = r.enforced_check
    assert {lim.name for lim in enforced.limits} == set(r.enforced)
    full = r.verification
    assert enforced is not full and len(full.limits) > len(enforced.limits)
    np.testing.assert_array_equal(enforced.t, full.t)
    for name, values in enforced.values.items():
        np.testing.assert_allclose(values, full.values[name], rtol=1e-12, atol=0)


def test_peak_ratios_before_and_after_the_full_verification(battery):
    """The enforced limits' peak ratios read from the planner's check (before the
    verification of every kind exists) are the verification's; an unenforced limit (the
    path jerk under convex) is measured by the verification."""
    r = solve(battery.replace(solver={"method": "convex"}))
    assert "verification" not in r.__dict__
    early = (r.peak_torque_ratio, r.peak_velocity_ratio)
    assert "verification" not in r.__dict__          # the enforced check sufficed
    jerk = r.peak_jerk_ratio                          # not enforced: the verification
    assert "verification" in r.__dict__ and jerk is not None and jerk > 0
    s = r.summary()
    assert early == (s["peak_torque_ratio"], s["peak_velocity_ratio"])
    assert jerk == s["peak_jerk_ratio"]
