"""The reconstruction of a trajectory from node values (profile.py): the projection of the
accelerations, the interval times and the exact sampling, against closed forms."""

import numpy as np
import pytest

from diamond_ocp import profile_kernel
from diamond_ocp.profile import (LinearAccelerationProfile, _interval_time,
                                 _interval_time_numpy, _project_accelerations, _solve_121)

compiled = pytest.mark.skipif(profile_kernel.functions() is None,
                              reason="not compiled (no C compiler, or DIAMOND_OCP_NO_COMPILE): "
                                     "the profile runs in numpy only")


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


# |κ| t² spans ~1e-10 … 18 over these: the series of both codes and (at -4e4, 1e6) the
# transcendental forms of profile_kernel's
@pytest.mark.parametrize("kappa", [-4e4, -400.0, -1e-6, 0.0, 1e-6, 900.0, 1e6])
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
    # the Newton times meet u = Δs to a few ulp (measured ≤ 1.3e-15); the closed forms'
    # own rounding is of that size too: 1e-13 leaves ~500 ulp and catches any wrong term
    np.testing.assert_allclose(u, ds, rtol=1e-13)


def test_profile_passes_through_its_nodes():
    s = np.linspace(0.0, 0.05, 21)
    b = np.r_[0.0, np.linspace(0.2, 1.5, 19), 0.0]
    a = np.gradient(b, s) / 2
    prof = LinearAccelerationProfile.from_nodes(s, b, a)
    s_t, sd_t, _, _ = prof.sample(prof.t)
    np.testing.assert_allclose(s_t, s, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sd_t**2, prof.b, rtol=1e-9, atol=1e-12)


def _random_profile(seed, n=60):
    """A profile from rest to rest on uneven intervals: s̈ speeding up, then braking, with
    wiggles and noise (κ up to ~2e5/s², κt² up to ~0.4), b = ṡ² from the links and s̈
    moved so that b ends at rest."""
    rng = np.random.default_rng(seed)
    s = np.cumsum(np.r_[0.0, rng.uniform(2e-4, 5e-3, n)])
    x = s / s[-1]
    w = np.sin(np.pi * x) ** 2   # 0 at the ends: s̈ there stays ±50 m/s²
    a = 50 * np.cos(np.pi * x) * (1 + 0.5 * np.sin(6 * np.pi * x)) \
        + rng.normal(scale=20.0, size=n + 1) * w
    ds = np.diff(s)

    def b_of(a):
        return np.r_[0.0, np.cumsum(ds * (a[:-1] + a[1:]))]
    a = a - b_of(a)[-1] / np.sum(ds * (w[:-1] + w[1:])) * w
    b = b_of(a)
    b[-1] = 0.0
    assert np.all(b[1:-1] > 0)
    prof = LinearAccelerationProfile.from_nodes(s, b, a)
    assert np.all(np.isfinite(prof.dt)) and prof.duration < 1.0
    return prof


@compiled
@pytest.mark.parametrize("seed", range(12))
def test_the_c_interval_times_are_numpys(seed):
    """profile_kernel's Newton iteration against profile.py's: a few ulp apart (their
    series and transcendental functions, per-interval against all-interval convergence),
    over κt² from ~1e-9 to ~10 and starts at rest, on intervals as from_nodes integrates
    them: towards the faster end (v1² = v0² + 2 a0 Δs + κ Δs² ≥ v0²). Towards a slower end
    the time is ill-conditioned and the two can be ~40 ulp apart."""
    rng = np.random.default_rng(seed)
    n = 800
    ds = rng.uniform(1e-4, 5e-3, n)
    v0 = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0.0, 3.0, n))
    a0 = rng.uniform(1.0, 300.0, n) * np.where(v0 > 0, rng.choice([-1.0, 1.0], n), 1.0)
    kappa = rng.choice([-1.0, 1.0], n) * 10 ** rng.uniform(-4, 6.5, n)
    keep = 2 * a0 * ds + kappa * ds**2 >= 0
    ds, v0, a0, kappa = ds[keep], v0[keep], a0[keep], kappa[keep]
    n = len(ds)
    with np.errstate(all="ignore"):
        t_c = _interval_time(ds, v0, a0, kappa)
        t_n = _interval_time_numpy(ds, v0, a0, kappa)
    both = np.isfinite(t_c) & np.isfinite(t_n)
    assert np.array_equal(np.isfinite(t_c), np.isfinite(t_n))
    assert both.sum() > 0.8 * n
    assert np.all(np.abs(t_c[both] - t_n[both]) <= 16 * np.spacing(t_n[both]))


@compiled
@pytest.mark.parametrize("seed", range(4))
def test_the_c_sampling_is_numpys(seed):
    """LinearAccelerationProfile.sample (C) against its numpy formulas at increasing,
    shuffled, out-of-range and NaN times: equal to rounding and NaN at the same places. The
    bar, 1e-13 of the largest value of each output, is ~500 ulp of it: the two codes'
    sinh/cosh differ by an ulp or two, and s̈, s⃛ = κṡ carry κ up to ~2e5/s² here."""
    prof = _random_profile(seed)
    rng = np.random.default_rng(seed)
    T = prof.duration
    t = np.concatenate([np.linspace(-0.1 * T, 1.1 * T, 3001), prof.t, rng.permutation(
        rng.uniform(0, T, 500)), [np.nan, T, 0.0]])
    c = prof.sample(t)
    n = prof._sample_numpy(*prof._locate(t))
    for x, y in zip(c, n):
        assert np.array_equal(np.isnan(x), np.isnan(y))
        ok = ~np.isnan(y)
        assert np.max(np.abs(x[ok] - y[ok])) <= 1e-13 * np.max(np.abs(y[ok]))


@compiled
def test_without_the_library_the_profile_is_the_same(monkeypatch):
    """Where profile_kernel is not compiled, the profile comes from profile.py's numpy
    code: the same interval times and samples to rounding."""
    prof = _random_profile(7)
    t = np.linspace(0.0, prof.duration, 777)
    c = prof.sample(t)
    monkeypatch.setattr(profile_kernel, "functions", lambda: None)
    prof_n = LinearAccelerationProfile.from_nodes(prof.s, prof.b, prof.a)
    np.testing.assert_allclose(prof_n.dt, prof.dt, rtol=1e-14)
    for x, y in zip(c, prof_n.sample(t)):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-13 * np.max(np.abs(y)))
