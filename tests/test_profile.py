"""The reconstruction of a trajectory from node values (profile.py): the projection of the
accelerations, the interval times and the exact sampling, against closed forms."""

import numpy as np
import pytest

from diamond_ocp.profile import (LinearAccelerationProfile, _interval_time,
                                 _project_accelerations, _solve_121)


def _T(n):
    return np.diag(np.full(n, 2.0)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 200, 1600])
def test_tridiagonal_solve_matches_the_dense_solve(n):
    r = np.random.default_rng(n).normal(size=n)
    y = _solve_121(r)
    exact = np.linalg.solve(_T(n), r)
    # T's condition number is ~(n+1)²/π²·4: the error of any backward-stable solve is
    # ε·cond·‖y‖; 50 ε cond bounds what LAPACK itself gets here
    cond = 4 * (n + 1) ** 2 / np.pi**2 + 1
    assert np.max(np.abs(y - exact)) <= 50 * np.finfo(float).eps * cond * np.max(np.abs(exact))
    assert np.max(np.abs(_T(n) @ y - r)) <= 50 * np.finfo(float).eps * 4 * np.max(np.abs(y))


def test_projection_is_the_least_change_onto_the_links():
    rng = np.random.default_rng(3)
    s = np.cumsum(np.r_[0.0, rng.uniform(0.5e-3, 2e-3, 40)])
    b = rng.uniform(0.1, 4.0, 41)
    a = rng.normal(scale=30.0, size=41)
    p = _project_accelerations(s, b, a)
    ds = np.diff(s)
    # the links hold to rounding ...
    np.testing.assert_allclose(ds * (p[:-1] + p[1:]), np.diff(b), rtol=0, atol=1e-12)
    # ... and p is the orthogonal projection: a - p is in the row space of M = [1 1]
    M = np.zeros((40, 41))
    M[np.arange(40), np.arange(40)] = 1.0
    M[np.arange(40), np.arange(1, 41)] = 1.0
    d = np.diff(b) / ds
    expected = a - np.linalg.lstsq(M, M @ a - d, rcond=None)[0]
    np.testing.assert_allclose(p, expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kappa", [-400.0, -1e-6, 0.0, 1e-6, 900.0])
def test_interval_time_against_the_closed_form(kappa):
    ds = np.array([1e-3, 2e-3, 5e-4])
    v0 = np.array([0.0, 0.7, 2.0])
    a0 = np.array([30.0, -5.0, 12.0])
    t = _interval_time(ds, v0, a0, np.full(3, kappa))
    # u(t) = v0 sinh(√κ t)/√κ + a0 (cosh(√κ t) − 1)/κ (cosh x − 1 = 2 sinh²(x/2), no
    # cancellation at small κ), the trigonometric forms for κ < 0, a0 t²/2 + v0 t at κ = 0
    if kappa > 0:
        r = np.sqrt(kappa)
        u = v0 * np.sinh(r * t) / r + a0 * 2 * np.sinh(r * t / 2) ** 2 / kappa
    elif kappa < 0:
        r = np.sqrt(-kappa)
        u = v0 * np.sin(r * t) / r + a0 * 2 * np.sin(r * t / 2) ** 2 / -kappa
    else:
        u = v0 * t + 0.5 * a0 * t**2
    np.testing.assert_allclose(u, ds, rtol=1e-9)


def test_profile_passes_through_its_nodes():
    s = np.linspace(0.0, 0.05, 21)
    b = np.r_[0.0, np.linspace(0.2, 1.5, 19), 0.0]
    a = np.gradient(b, s) / 2
    prof = LinearAccelerationProfile.from_nodes(s, b, a)
    s_t, sd_t, _, _ = prof.sample(prof.t)
    np.testing.assert_allclose(s_t, s, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sd_t**2, prof.b, rtol=1e-9, atol=1e-12)
