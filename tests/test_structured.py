"""The Jacobians and Lagrangian Hessians assembled from per-interval blocks
(diamond_ocp/structured.py) against CasADi's own differentiation of the same NLP."""

import casadi as ca
import numpy as np
import pytest

from diamond_ocp.jerk_transcription import build_jerk_nlp
from diamond_ocp.transcription import build_nlp


def _reference(nlp):
    x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    lam = type(x).sym("lam", g.shape[0])
    lam_f = type(x).sym("lam_f")
    hess = ca.triu(ca.hessian(lam_f * f + ca.dot(lam, g), x)[0])
    return (ca.Function("ref_jac", [x, p], [g, ca.jacobian(g, x)]),
            ca.Function("ref_hess", [x, p, lam_f, lam], [hess]))


@pytest.mark.parametrize("build", [
    lambda N: build_nlp(N),
    lambda N: build_jerk_nlp(N),
    lambda N: build_jerk_nlp(N, ("joint_jerk",)),
    lambda N: build_jerk_nlp(N, ("tau_rate",)),
    lambda N: build_jerk_nlp(N, ("joint_jerk", "tau_rate")),
], ids=["convex", "jerk", "jerk+joint_jerk", "jerk+tau_rate", "jerk+both"])
def test_assembled_derivatives_equal_casadi_ad(build):
    """At random points (x > 0 keeps the objective's 1/(c + c') finite), the same
    sparsity and values to rounding (1e-13 of the largest entry)."""
    nlp = build(12)
    jac_ref, hess_ref = _reference(nlp.nlp)
    rng = np.random.default_rng(3)
    x = rng.uniform(0.1, 1.0, nlp.nlp["x"].shape[0])
    p = rng.uniform(-1.0, 1.0, nlp.nlp["p"].shape[0])
    lam = rng.uniform(-1.0, 1.0, nlp.nlp["g"].shape[0])
    g_ref, J_ref = jac_ref(x, p)
    g, J = nlp.derivatives["jac_g"](x, p)
    H_ref = hess_ref(x, p, 0.7, lam)
    H = nlp.derivatives["hess_lag"](x, p, 0.7, lam)
    assert np.array_equal(np.asarray(g), np.asarray(g_ref))
    for A, B in ((J, J_ref), (H, H_ref)):
        assert B.sparsity().is_subset(A.sparsity())  # no structural nonzero left out
        dense_a, dense_b = np.asarray(ca.densify(A)), np.asarray(ca.densify(B))
        assert np.max(np.abs(dense_a - dense_b)) <= 1e-13 * np.max(np.abs(dense_b))
