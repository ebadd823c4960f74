"""The Jacobians and Lagrangian Hessians assembled from per-interval blocks
(diamond_ocp/nlp/structured.py) against CasADi's own differentiation of the same NLP."""

import casadi as ca
import numpy as np
import pytest

from diamond_ocp import limits as L
from diamond_ocp.nlp.convex import ConvexNLP
from diamond_ocp.nlp.jerk import JerkNLP
from diamond_ocp.nlp.rows import shapes

BASE = (L.Torque(20.0), L.JointSpeed(6.0))
CARTESIAN = (L.PlatformSpeed(2.0), L.PlatformAcceleration(30.0))
JERK = (L.PathJerk(1e3),)


def build_nlp(N, extra=()):
    return ConvexNLP(N, shapes(BASE + tuple(extra))).nlp


def build_jerk_nlp(N, extra=()):
    return JerkNLP(N, shapes(BASE + JERK + tuple(extra))).nlp


def _reference(nlp):
    x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    lam = type(x).sym("lam", g.shape[0])
    lam_f = type(x).sym("lam_f")
    hess = ca.triu(ca.hessian(lam_f * f + ca.dot(lam, g), x)[0])
    return (ca.Function("ref_jac", [x, p], [g, ca.jacobian(g, x)]),
            ca.Function("ref_hess", [x, p, lam_f, lam], [hess]))


@pytest.mark.parametrize("build", [
    lambda N: build_nlp(N),
    lambda N: build_nlp(N, CARTESIAN),
    lambda N: build_jerk_nlp(N),
    lambda N: build_jerk_nlp(N, CARTESIAN),
    lambda N: build_jerk_nlp(N, (L.JointJerk(50.0),)),
    lambda N: build_jerk_nlp(N, (L.TorqueRate(500.0),)),
    lambda N: build_jerk_nlp(N, (L.JointJerk(50.0), L.TorqueRate(500.0))),
], ids=["convex", "convex+cartesian", "jerk", "jerk+cartesian", "jerk+joint_jerk",
        "jerk+tau_rate", "jerk+both"])
def test_assembled_derivatives_equal_casadi_ad(build):
    """At random points (x > 0 keeps the objective's 1/(c + c') finite), the same
    sparsity and values to rounding (1e-13 of the largest entry)."""
    problem, derivatives = build(12).ipopt_problem
    jac_ref, hess_ref = _reference(problem)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.1, 1.0, problem["x"].shape[0])
    p = rng.uniform(-1.0, 1.0, problem["p"].shape[0])
    lam = rng.uniform(-1.0, 1.0, problem["g"].shape[0])
    g_ref, J_ref = jac_ref(x, p)
    g, J = derivatives["jac_g"](x, p)
    H_ref = hess_ref(x, p, 0.7, lam)
    H = derivatives["hess_lag"](x, p, 0.7, lam)
    assert np.array_equal(np.asarray(g), np.asarray(g_ref))
    for A, B in ((J, J_ref), (H, H_ref)):
        assert B.sparsity().is_subset(A.sparsity())  # no structural nonzero left out
        dense_a, dense_b = np.asarray(ca.densify(A)), np.asarray(ca.densify(B))
        assert np.max(np.abs(dense_a - dense_b)) <= 1e-13 * np.max(np.abs(dense_b))


@pytest.mark.parametrize("build", [build_nlp, build_jerk_nlp], ids=["convex", "jerk"])
def test_nlps_of_every_grid_size_share_their_blocks_and_derivatives(build):
    """The block Functions of a transcription depend on the limit shapes only: the NLPs of
    two grid sizes share them and their derivatives (a new N builds no CasADi Function),
    and the second one's assembled Jacobian is still CasADi's of its own NLP; other shapes,
    other blocks."""
    a, b = build(20), build(33)
    assert a.n_x != b.n_x
    for ba, bb in zip(a.blocks, b.blocks):
        assert ba.fun is bb.fun and ba.objective is bb.objective
        assert ba.derivatives is bb.derivatives
    other = build(20, CARTESIAN)
    assert all(bo.fun is not ba.fun and bo.derivatives is not ba.derivatives
               for bo, ba in zip(other.blocks, a.blocks))
    problem, derivatives = b.ipopt_problem
    jac_ref, _ = _reference(problem)
    rng = np.random.default_rng(5)
    x = rng.uniform(0.1, 1.0, problem["x"].shape[0])
    p = rng.uniform(-1.0, 1.0, problem["p"].shape[0])
    (g_ref, J_ref), (g, J) = jac_ref(x, p), derivatives["jac_g"](x, p)
    assert np.array_equal(np.asarray(g), np.asarray(g_ref))
    dense_a, dense_b = np.asarray(ca.densify(J)), np.asarray(ca.densify(J_ref))
    assert np.max(np.abs(dense_a - dense_b)) <= 1e-13 * np.max(np.abs(dense_b))


def test_the_guess_gradient_is_numpys():
    """convex._gradient (the starting guess's s̈ = b'/2) is np.gradient to the bit, on
    uniform, non-uniform and piecewise-uniform grids (make_grid's)."""
    from diamond_ocp.nlp.convex import _gradient
    rng = np.random.default_rng(4)
    for n in (2, 3, 201):
        for x in (np.arange(n) * 0.37, np.cumsum(rng.uniform(0.01, 1.0, n)),
                  np.concatenate([np.linspace(0, 1, n // 2 + 1)[:-1],
                                  1 + np.linspace(0, 2, n - n // 2)])):
            f = rng.normal(size=n) * 10.0 ** rng.uniform(-8, 3)
            np.testing.assert_array_equal(_gradient(f, x), np.gradient(f, x))
