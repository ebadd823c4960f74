"""The Diamond model (SPEC §1–2): kinematics, hybrid dynamics, path coefficients."""

import numpy as np
import pytest

from diamond_ocp.coefficients import PathDynamics
from diamond_ocp.model import SIGMA, DiamondModel

from .conftest import variants

RNG = np.random.default_rng(20261213)


def workspace_points(model, n=300):
    """Random platform positions well inside the reachable, non-singular workspace."""
    pts = []
    while len(pts) < n:
        r = np.array([RNG.uniform(-0.35, 0.35), RNG.uniform(-0.85, -0.45)])
        m = np.asarray(model.conditioning(r)).ravel()
        if m[0] > 0.05 and m[1] > 0.05 and abs(m[2]) > 0.1:
            pts.append(r)
    return np.array(pts)


@pytest.fixture(scope="module")
def model(battery):
    return DiamondModel(battery.robot)


def test_fk_of_ik_is_identity(model):
    for r in workspace_points(model):
        q = np.asarray(model.ik(r)).ravel()
        np.testing.assert_allclose(model.fk(q), r, atol=1e-12)


def test_elbows_out_and_geometry(model, battery):
    rb = battery.robot
    for r in workspace_points(model, 50):
        q = np.asarray(model.ik(r)).ravel()
        for i, sigma in enumerate(SIGMA):
            A = np.array([sigma * rb.e_base, 0.0])
            B = A + rb.l1 * np.array([np.cos(q[i]), np.sin(q[i])])
            C = r + np.array([sigma * rb.e_platform, 0.0])
            assert abs(np.linalg.norm(C - B) - rb.l2) < 1e-12  # distal length
            cross = (C - A)[0] * (B - A)[1] - (C - A)[1] * (B - A)[0]
            assert np.sign(cross) == sigma  # SPEC §1 working mode


def test_jacobian_against_finite_differences(model):
    h = 1e-6  # central differences, error ~ h^2 |q'''| ~ 1e-11
    for r in workspace_points(model, 40):
        J = np.asarray(model.jacobian(r))
        fd = np.column_stack([
            (np.asarray(model.ik(r + h * e)).ravel() - np.asarray(model.ik(r - h * e)).ravel())
            / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(J, fd, atol=1e-7 * np.max(np.abs(J)))


def test_joint_angles_continuous_through_pi(battery):
    """The left arm pointing left passes theta = -pi: no jump of 2 pi."""
    model = DiamondModel(battery.robot)
    x = np.linspace(-0.2, 0.2, 4001)
    q = np.array([np.asarray(model.ik([xi, -0.52])).ravel() for xi in x])
    assert q[:, 1].min() < -np.pi < q[:, 1].max()
    assert np.max(np.abs(np.diff(q, axis=0))) < 1e-3  # step 1e-4 m times |J| < 10 rad/m


def _trajectory(t):
    """A smooth platform motion inside the workspace: r(t), v(t), a(t)."""
    w = np.array([7.0, 11.0])
    r = np.array([0.12 * np.sin(w[0] * t), -0.66 + 0.07 * np.cos(w[1] * t)])
    v = np.array([0.12 * w[0] * np.cos(w[0] * t), -0.07 * w[1] * np.sin(w[1] * t)])
    a = np.array([-0.12 * w[0] ** 2 * np.sin(w[0] * t), -0.07 * w[1] ** 2 * np.cos(w[1] * t)])
    return r, v, a


@pytest.mark.parametrize("g", [9.81, 0.0])
def test_energy_balance(battery, g):
    """tau . qdot = dE/dt, with E from the point masses of SPEC §2 (model.energy)."""
    model = DiamondModel(battery.replace(robot={"g": g}).robot)
    h = 1e-5  # central difference of E: error ~ h^2 E''' ~ 1e-9 W
    worst = 0.0
    for t in np.linspace(0, 1.0, 60):
        r, v, a = _trajectory(t)
        tau = np.asarray(model.inverse_dynamics(r, v, a)).ravel()
        qd = np.asarray(model.jacobian(r)) @ v
        power = tau @ qd
        dE = (model.energy(*_trajectory(t + h)[:2]) - model.energy(*_trajectory(t - h)[:2])) / (2 * h)
        worst = max(worst, abs(power - dE) / (abs(power) + 1.0))
    assert worst < 1e-6


def test_energy_balance_catches_a_wrong_model(battery):
    """The check above fails for a model with a wrong platform mass (it can fail)."""
    right = DiamondModel(battery.robot)
    wrong = DiamondModel(battery.replace(robot={"m_platform": 0.6}).robot)
    r, v, a = _trajectory(0.3)
    h = 1e-5
    tau = np.asarray(wrong.inverse_dynamics(r, v, a)).ravel()
    power = tau @ (np.asarray(right.jacobian(r)) @ v)
    dE = (right.energy(*_trajectory(0.3 + h)[:2]) - right.energy(*_trajectory(0.3 - h)[:2])) / (2 * h)
    assert abs(power - dE) > 1e-2 * abs(dE)


def test_static_torque_by_virtual_work(battery):
    """At rest tau = g(r): compare with the gravity moments by finite virtual displacement."""
    model = DiamondModel(battery.robot)
    m = model.mass
    rb = battery.robot
    r = np.array([0.05, -0.7])
    tau = np.asarray(model.inverse_dynamics(r, [0, 0], [0, 0])).ravel()

    def potential(q):
        rr = model.fk(q)
        return rb.g * (m.gravity_moment * np.sin(q).sum() + m.M * rr[1])

    q = np.asarray(model.ik(r)).ravel()
    h = 1e-6
    grad = [(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(tau, grad, rtol=1e-7)


def test_path_terms_match_model_and_finite_differences(battery):
    for name, problem in variants(battery).items():
        dyn = PathDynamics(problem)
        s = np.linspace(0.002, dyn.length - 0.002, 41)
        c = dyn.at(s)
        h = 1e-6
        cp, cm = dyn.at(s + h), dyn.at(s - h)
        np.testing.assert_allclose((cp.q - cm.q) / (2 * h), c.q_s, atol=1e-6, err_msg=name)
        # q'' is smooth inside the segments and jumps with the curvature at the joints (none
        # of these points within h of one); the central difference's truncation error
        # h²/6 · q stays below 2e-5 with |q| < 1e8 in the corner arcs (measured
        # |error| ≤ 7e-6 beside |q''| up to 440)
        assert np.min(np.abs(s[:, None] - np.asarray(dyn.path.joints)[None, :])) > 2 * h
        np.testing.assert_allclose((cp.q_s - cm.q_s) / (2 * h), c.q_ss, atol=2e-5, err_msg=name)
        # tau = a2 sdd + a1 sd^2 + a0 equals D a + H v + g for v = f' sd, a = f' sdd + f'' sd^2
        for sd, sdd in ((0.7, 3.0), (2.0, -25.0)):
            tau = c.torque(sdd, sd**2)
            for k in range(len(s)):
                ref = np.asarray(dyn.model.inverse_dynamics(
                    c.f[k], c.f_s[k] * sd, c.f_s[k] * sdd + c.f_ss[k] * sd**2)).ravel()
                np.testing.assert_allclose(tau[k], ref, atol=1e-10, err_msg=name)


def test_merged_subexpressions_keep_the_models_bits(battery, model):
    """The model functions evaluated along the path are built with common subexpressions
    merged (model.generic_model); the merge must not change a value: the same bits as the
    expressions as written, in CasADi's virtual machine and compiled (evaluate.py), at
    reachable points with random path derivatives, for three robots."""
    from diamond_ocp.evaluate import model_functions
    from diamond_ocp.model import _generic_model, generic_model, robot_vector

    merged, written = generic_model(), _generic_model(cse=False)
    assert merged.path_terms.n_instructions() < 0.7 * written.path_terms.n_instructions()
    compiled = model_functions()
    r = workspace_points(model, 200)
    F = np.concatenate([r, RNG.standard_normal((len(r), 6))], axis=1)
    for problem in list(variants(battery).values())[:3]:
        th = robot_vector(problem.robot)
        for name, x in (("conditioning", r), ("path_terms", F), ("path_terms_3", F),
                        ("path_angles", F)):
            ref = getattr(written, name).map(len(x))(x.T, np.tile(th[:, None], len(x)))
            vm = getattr(merged, name).map(len(x))(x.T, np.tile(th[:, None], len(x)))
            ref, vm = ([np.asarray(o) for o in (v if isinstance(v, (list, tuple)) else [v])]
                       for v in (ref, vm))
            got = getattr(compiled, name)(np.ascontiguousarray(x), th)
            got = got if isinstance(got, (list, tuple)) else [got]
            for k, (a, b) in enumerate(zip(ref, vm)):
                assert np.array_equal(a, b), (name, k)
                assert np.array_equal(np.asarray(got[k]).T.reshape(a.shape), a), (name, k)


def test_the_workspace_checks_elbow_is_the_angles_one(battery, model):
    """model._elbow (the elbow without atan2/acos/cos/sin, for the workspace check) equals
    (σ e + l1 cos θ, l1 sin θ) with θ from the inverse kinematics, to 1e-13 m, and each
    elbow lies at l1 from its base joint and l2 from the platform joint (three robots); the
    kinematics from the loop closure (model._kinematics: J, J̇v, J⁻ᵀ and cos θ without the
    angles) equal the inverse kinematics differentiated (∂θ/∂r, (∂(J v)/∂r) v, inv(Jᵀ),
    cos θ) to 1e-12 relative, at random velocities."""
    import casadi as ca

    from diamond_ocp.model import _elbow, _ik_expr, _kinematics, _Symbols, robot_vector

    rb = _Symbols()
    r, v = ca.SX.sym("r", 2), ca.SX.sym("v", 2)
    q = _ik_expr(rb, r)
    J_ad = ca.jacobian(q, r)
    closure = _kinematics(rb, r, v)
    ad = (J_ad, ca.mtimes(ca.jacobian(ca.mtimes(J_ad, v), r), v), ca.inv(J_ad.T), ca.cos(q))
    both = ca.Function("elbows", [r, v, rb.vector],
                       [ca.horzcat(*[_elbow(rb, r, s) for s in SIGMA]),
                        ca.horzcat(*[ca.vertcat(s * rb.e + rb.l1 * ca.cos(q[i]),
                                                rb.l1 * ca.sin(q[i]))
                                     for i, s in enumerate(SIGMA)]), *closure, *ad])
    for problem in list(variants(battery).values())[:3]:
        rob = problem.robot
        e = rob.e_base - rob.e_platform
        for x in workspace_points(model, 50):
            out = [np.asarray(o) for o in both(x, RNG.standard_normal(2), robot_vector(rob))]
            new, ref = out[:2]
            np.testing.assert_allclose(new, ref, rtol=0, atol=1e-13)
            for got, want in zip(out[2:6], out[6:]):
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.max(np.abs(want)))
            for i, s in enumerate(SIGMA):
                assert np.hypot(*(new[:, i] - [s * e, 0])) == pytest.approx(rob.l1, abs=1e-12)
                assert np.hypot(*(new[:, i] - x)) == pytest.approx(rob.l2, abs=1e-12)
