"""The arithmetic of profile.LinearAccelerationProfile in C: the interval times (Newton on
u(t) = Δs) and the closed-form motion at sampled times, one element at a time.

profile.py keeps the same formulas in numpy, vectorised: they are the fallback where no C
compiler works and the reference of the tests (tests/test_profile.py). The two differ by a
few units in the last place, on intervals integrated towards their faster end (as from_nodes
does), because of three things:
- the C code takes Taylor polynomials of sinh(√z)/√z and cosh(√z) below |z| = 1 and libm's
  functions above, where numpy takes a three-term series below 1e-3 and its own functions;
- each interval's Newton iteration stops when that interval has converged, not when all
  have;
- the rest is term by term the numpy formulas, in the same order.

numpy's loops cost ~20 array operations per Newton step and per sampling: at N = 200 the
interval times took ~0.26 ms and a sampling at the back-off check's 1801 points ~0.3 ms;
here ~40 µs and ~60–100 µs.
"""

from __future__ import annotations

import ctypes
import math
from functools import lru_cache

import numpy as np

from .compiled import CompiledLibrary, address

# the formulas of profile._linear_motion and _interval_time, term by term in the same order
# (no contraction: compiled.py's flags); sinhc and cosh_r by their Taylor polynomials below
# |z| = 1
_C = r"""
#include <math.h>

/* sinh(√z)/√z = Σ z^k/(2k+1)! and cosh(√z) = Σ z^k/(2k)!: below |z| = 1 (most intervals:
   z = κt² ~ 1e-3–0.5 on the test tasks) their Taylor polynomials of degree SERIES_DEG
   (truncation below 1/22! ~ 9e-22 there), Horner; above, libm's sinh, sin, cosh, cos
   (~10x the polynomial's cost). */
#define SERIES_DEG @DEG@
/* 1/(2k)! and 1/(2k+1)!, k = 0 … SERIES_DEG, as exact hexadecimal literals (written by
   profile_kernel.py: the correctly rounded reciprocals of the exact factorials) */
static const double COSH_C[SERIES_DEG + 1] = {@COSH@};
static const double SINHC_C[SERIES_DEG + 1] = {@SINHC@};

/* the Taylor polynomial of degree 3 below |z| = 1e-3, 6 below 0.05, else SERIES_DEG: each
   truncated below 3e-17 of the sum (z⁴/8! at 1e-3 is the largest of those) */
static inline __attribute__((always_inline)) double horner(const double* c, double z)
{
    double a = fabs(z), p;
    int k, deg = a < 1e-3 ? 3 : (a < 0.05 ? 6 : SERIES_DEG);
    p = c[deg];
    for (k = deg - 1; k >= 0; --k) p = p * z + c[k];
    return p;
}

static inline __attribute__((always_inline)) double sinhc(double z)
{
    double r;
    if (fabs(z) < 1.0) return horner(SINHC_C, z);
    r = sqrt(fabs(z));
    return (z > 0 ? sinh(r) : sin(r)) / r;
}

static inline __attribute__((always_inline)) double cosh_r(double z)
{
    double r;
    if (fabs(z) < 1.0) return horner(COSH_C, z);
    r = sqrt(fabs(z));
    return z >= 0 ? cosh(r) : cos(r);
}

/* u(t), u'(t) of u'' = a0 + kappa u, u(0) = 0, u'(0) = v0 */
static inline __attribute__((always_inline)) void motion(double t, double v0, double a0, double kappa, double* u, double* ud)
{
    double z = kappa * t * t;
    double S = sinhc(z);
    double S4 = sinhc(0.25 * z);
    *u = v0 * t * S + 0.5 * a0 * t * t * (S4 * S4);
    *ud = v0 * cosh_r(z) + a0 * t * S;
}

static inline double spacing(double x) { return nextafter(x, INFINITY) - x; }

/* np.maximum: NaN if either is NaN */
static inline double npmax(double x, double y) { return (x >= y || isnan(x)) ? x : y; }

/* profile._interval_time's Newton iteration per interval (at most steps steps, stopping
   where the step is within 4 ulp of t); bad[i] = 1 where u(t) is not ds to 8 ulp or
   u'(t) is not positive (those go to the bisection). Returns the number of bad ones. */
long long lap_interval_time(long long n, const double* ds, const double* v0,
                            const double* a0, const double* kappa, long long steps,
                            double* t_out, unsigned char* bad)
{
    long long i, j, nbad = 0;
    for (i = 0; i < n; ++i) {
        double d = ds[i], v = v0[i], a = a0[i], k = kappa[i], u, ud, t, e;
        e = v * v + 2 * a * d + k * (d * d);
        t = 2 * d / npmax(v + sqrt(npmax(e, 0.0)), 1e-300);
        if (!(isfinite(t) && t > 0)) t = 1.0;
        for (j = 0; j < steps; ++j) {
            double t_new;
            motion(t, v, a, k, &u, &ud);
            t_new = ud > 0 ? npmax(t - (u - d) / npmax(ud, 1e-300), 0.5 * t) : t;
            if (fabs(t_new - t) <= 4 * spacing(t)) { t = t_new; break; }
            t = t_new;
        }
        motion(t, v, a, k, &u, &ud);
        bad[i] = !(fabs(u - d) <= 8 * spacing(d)) || !(ud > 0);
        nbad += bad[i];
        t_out[i] = t;
    }
    return nbad;
}

/* LinearAccelerationProfile.sample at the times t: the interval k of each (_locate: the
   last node time tn[k] <= t, clipped to 0 … N − 1, NaN to the last) and the time tau into
   it, clipped to [0, dt_k], then the motion there */
void lap_sample(long long n, const double* t, long long N, const double* tn,
                const double* s, const double* b, const double* a, const double* dt,
                const double* kappa, double* s_out, double* sd_out, double* sdd_out,
                double* sddd_out)
{
    long long i, lo = 0;
    for (i = 0; i < n; ++i) {
        /* lo: the count of tn[j] <= t[i]; from the last one forward where the times
           increase (the usual case: a few steps), else by bisection */
        long long k, hi = N + 1;
        double ti = t[i], tau;
        int forward;
        if (isnan(ti)) lo = N + 1;
        else if (i > 0 && ti >= t[i - 1] && lo > 0) {
            while (lo <= N && tn[lo] <= ti) ++lo;
        } else {
            lo = 0;
            while (lo < hi) {
                long long mid = (lo + hi) / 2;
                if (tn[mid] <= ti) lo = mid + 1; else hi = mid;
            }
        }
        k = lo - 1;
        if (k < 0) k = 0;
        if (k > N - 1) k = N - 1;
        tau = ti - tn[k];
        if (tau < 0.0) tau = 0.0;
        if (tau > dt[k] || isnan(dt[k])) tau = dt[k];   /* np.clip: NaN bound, NaN */
        forward = b[k] <= b[k + 1];
        double kap = kappa[k], ds = s[k + 1] - s[k];
        double tt = forward ? tau : dt[k] - tau;
        double v0 = sqrt(forward ? b[k] : b[k + 1]);
        double a0 = forward ? a[k] : -a[k + 1];
        double w, wd, u, x, sd;
        motion(tt, v0, a0, kap, &w, &wd);
        u = forward ? w : ds - w;
        x = s[k] + u;
        if (x < s[k]) x = s[k];          /* np.clip: NaN stays NaN */
        if (x > s[k + 1]) x = s[k + 1];
        sd = wd < 0.0 ? 0.0 : wd;        /* np.maximum(wd, 0): NaN stays NaN */
        s_out[i] = x;
        sd_out[i] = sd;
        sdd_out[i] = a[k] + kap * (x - s[k]);
        sddd_out[i] = kap * sd;
    }
}
"""

# -O2, the helpers inlined into the two loops (GCC/Clang attribute); the same bits at -O1
OPT_FLAGS = ["-O2", "-fno-math-errno"]
_P = ctypes.c_void_p
_L = ctypes.c_longlong
SERIES_DEG = 10   # the Taylor polynomials' largest degree (_C)


def _literals(offset: int) -> str:
    return ", ".join((1.0 / math.factorial(2 * k + offset)).hex()
                     for k in range(SERIES_DEG + 1))


_C = (_C.replace("@DEG@", str(SERIES_DEG)).replace("@COSH@", _literals(0))
      .replace("@SINHC@", _literals(1)))


@lru_cache(maxsize=1)
def _library():
    return CompiledLibrary("diamond_profile", [], extra_c=_C, opt_flags=OPT_FLAGS, warn=False)


@lru_cache(maxsize=1)
def functions() -> dict | None:
    """The C functions by name, or None where the library is not compiled."""
    return _library().c_functions((("lap_interval_time", [_L, _P, _P, _P, _P, _L, _P, _P], _L),
                                 ("lap_sample", [_L, _P, _L] + [_P] * 10, None)))


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def interval_time(ds, v0, a0, kappa, steps: int):
    """(t, bad): profile._interval_time's Newton result per interval and where it did not
    converge (bool), or None without the library."""
    C = functions()
    if C is None:
        return None
    ds, v0, a0, kappa = (_f64(x) for x in (ds, v0, a0, kappa))
    n = len(ds)
    t = np.empty(n)
    bad = np.zeros(n, dtype=np.uint8)
    C["lap_interval_time"](n, address(ds), address(v0), address(a0), address(kappa), steps,
                           address(t), address(bad))
    return t, bad.astype(bool)


def sample(t, tn, s, b, a, dt, kappa):
    """(s, ṡ, s̈, s⃛) at the times t (1-D) of the profile with node times tn, nodes s, b, a,
    interval durations dt and κ; or None without the library."""
    C = functions()
    if C is None:
        return None
    t, tn, s, b, a, dt, kappa = (_f64(x) for x in (t, tn, s, b, a, dt, kappa))
    if not (len(tn) == len(s) == len(b) == len(a) == len(dt) + 1 == len(kappa) + 1 >= 2):
        return None   # not a profile's arrays: numpy's indexing says what is wrong
    n = len(t)
    out = [np.empty(n) for _ in range(4)]
    C["lap_sample"](n, address(t), len(dt), *(address(x) for x in (tn, s, b, a, dt, kappa)),
                    *(address(o) for o in out))
    return tuple(out)
