"""The maximum path velocity curve of scalar rows and the forward-backward start profile
(mpvc.AccelerationRows.b_max and mpvc.reachable_b) in C, one point at a time.

mpvc.py keeps the same formulas in numpy, vectorised over the points: they are the
reference of the tests (tests/test_mpvc_kernel.py) and the code wherever norm rows are present
(their bisection stays in numpy) or no C compiler works. The operations are numpy's, term
by term in the same order (no contraction: compiled.BASE_FLAGS), and the minima and maxima
numpy's NaN-propagating ones, so the values are the same (a zero's sign aside, which no
later operation reads: it is squared, clipped or added to). A new convex task at N = 200
takes these at its 401 nodes and midpoints and its 201 nodes: ~20 array operations per
pass in numpy, ~0.35 ms of the task; here ~15 µs.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from .compiled import CompiledLibrary, address

_C = r"""
#include <math.h>

/* numpy's minimum and maximum: a NaN in either operand is the result */
static inline double np_min(double a, double b) { return a != a ? a : (b != b || b < a ? b : a); }
static inline double np_max(double a, double b) { return a != a ? a : (b != b || b > a ? b : a); }

/* AccelerationRows.b_max without norm rows: per point i the half-lines K b <= E of the
   row pairs (j, k) (j the upper, k the lower end) and of the zero-inertia rows (B - g and
   B + g), b_max = max(min over K > 0 of E / K, 0) and ok = every E >= 0. al, be, ga: (n, R)
   row-major; B: (R,) */
void mp_b_max(long long n, long long R, const double* al, const double* be,
              const double* ga, const double* B, double a2_zero, double* b_max,
              unsigned char* ok)
{
    long long i, j, k;
    for (i = 0; i < n; ++i) {
        const double* a = al + i * R;
        const double* b = be + i * R;
        const double* g = ga + i * R;
        double m = INFINITY;
        int good = 1;
        for (j = 0; j < R; ++j)
            for (k = 0; k < R; ++k) {
                double E = a[k] * B[j] + a[j] * B[k] + a[j] * g[k] - a[k] * g[j];
                double K = a[k] * b[j] - a[j] * b[k];
                m = np_min(m, K > 0 ? E / K : INFINITY);
                good &= E >= 0;
            }
        for (j = 0; j < R; ++j) {   /* B - g (K = b), then B + g (K = -b), zero rows only */
            int zero = a[j] <= a2_zero;
            double E = zero ? B[j] - g[j] : 0.0, K = zero ? b[j] : 0.0;
            m = np_min(m, K > 0 ? E / K : INFINITY);
            good &= E >= 0;
        }
        for (j = 0; j < R; ++j) {
            int zero = a[j] <= a2_zero;
            double E = zero ? B[j] + g[j] : 0.0, K = zero ? -b[j] : 0.0;
            m = np_min(m, K > 0 ? E / K : INFINITY);
            good &= E >= 0;
        }
        b_max[i] = np_max(m, 0.0);
        ok[i] = (unsigned char)good;
    }
}

/* AccelerationRows.interval without norm rows at b[i]: the admissible s'' (lo, hi) */
static void interval(long long R, const double* a, const double* be, const double* g,
                     const double* B, double a2_zero, double b, double* lo, double* hi)
{
    long long j;
    double up = INFINITY, dn = -INFINITY;
    int broken = 0;
    for (j = 0; j < R; ++j) {
        int pos = a[j] > a2_zero;
        double r = be[j] * b + g[j];
        double alpha = pos ? a[j] : 1.0;
        up = np_min(up, pos ? (B[j] - r) / alpha : INFINITY);
        dn = np_max(dn, pos ? (-B[j] - r) / alpha : -INFINITY);
        broken |= !pos && fabs(r) > B[j];
    }
    *hi = broken ? -INFINITY : np_min(INFINITY, up);
    *lo = np_max(-INFINITY, dn);
}

/* mpvc.reachable_b: the forward-backward passes in closed form. grid, cap, b, lo, hi,
   fwd: (n,); the rows at the n grid nodes */
void mp_reachable(long long n, long long R, const double* al, const double* be,
                  const double* ga, const double* B, double a2_zero, const double* grid,
                  const double* cap, long long passes, double* b, double* lo, double* hi,
                  double* fwd)
{
    long long i, p;
    for (i = 0; i < n; ++i) b[i] = 0.0;
    for (p = 0; p < passes; ++p) {
        double up = 0.0, acc = 0.0, down = 0.0;
        for (i = 0; i < n; ++i)
            interval(R, al + i * R, be + i * R, ga + i * R, B, a2_zero, b[i], lo + i, hi + i);
        /* forward: up_0 = 0, up_k = cumsum of 2 Δs max(hi, 0) (the first term itself);
           fwd = minimum.accumulate(cap - up) + up */
        for (i = 0; i < n; ++i) {
            if (i == 1) up = (2 * (grid[1] - grid[0])) * np_max(hi[0], 0.0);
            else if (i > 1) up = up + (2 * (grid[i] - grid[i - 1])) * np_max(hi[i - 1], 0.0);
            acc = i == 0 ? cap[0] - up : np_min(acc, cap[i] - up);
            fwd[i] = acc + up;
        }
        /* backward: down_{n-1} = 0, down_i = down_{i+1} + 2 Δs_i (-min(lo_{i+1}, 0)) (the
           first term itself); b = max(minimum.accumulate from the end of (fwd - down)
           + down, 0) */
        for (i = n - 1; i >= 0; --i) {
            double x;
            if (i == n - 2) down = (2 * (grid[i + 1] - grid[i])) * -np_min(lo[i + 1], 0.0);
            else if (i < n - 2) down = down + (2 * (grid[i + 1] - grid[i])) * -np_min(lo[i + 1], 0.0);
            x = fwd[i] - down;
            acc = i == n - 1 ? x : np_min(acc, x);
            b[i] = np_max(acc + down, 0.0);
        }
    }
}
"""

OPT_FLAGS = ["-O2", "-fno-math-errno"]
_P = ctypes.c_void_p
_L = ctypes.c_longlong


@lru_cache(maxsize=1)
def _library():
    return CompiledLibrary("diamond_mpvc", [], extra_c=_C, opt_flags=OPT_FLAGS, warn=False)


@lru_cache(maxsize=1)
def functions() -> dict | None:
    """The C functions by name, or None where the library is not compiled."""
    return _library().c_functions((
        ("mp_b_max", [_L, _L, _P, _P, _P, _P, ctypes.c_double, _P, _P], None),
        ("mp_reachable", [_L, _L, _P, _P, _P, _P, ctypes.c_double, _P, _P, _L, _P, _P, _P, _P],
         None)))


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def b_max(alpha, beta, gamma, bound, a2_zero: float):
    """(b_max, static_ok) of AccelerationRows.b_max for scalar rows alone, or None without
    the library. alpha, beta, gamma: (n, R); bound: (R,)."""
    C = functions()
    if C is None:
        return None
    al, be, ga, B = (_f64(x) for x in (alpha, beta, gamma, bound))
    n, R = al.shape
    out = np.empty(n)
    ok = np.empty(n, dtype=np.uint8)
    C["mp_b_max"](n, R, address(al), address(be), address(ga), address(B), a2_zero,
                  address(out), address(ok))
    return out, ok.astype(bool)


def reachable(alpha, beta, gamma, bound, a2_zero: float, grid, cap, passes: int):
    """mpvc.reachable_b's b for scalar rows alone at the grid nodes, or None without the
    library."""
    C = functions()
    if C is None:
        return None
    al, be, ga, B, grid, cap = (_f64(x) for x in (alpha, beta, gamma, bound, grid, cap))
    n, R = al.shape
    if not (len(grid) == len(cap) == n >= 2):
        return None   # numpy's shapes say what is wrong
    b, lo, hi, fwd = (np.empty(n) for _ in range(4))
    C["mp_reachable"](n, R, address(al), address(be), address(ga), address(B), a2_zero,
                      address(grid), address(cap), passes, address(b), address(lo),
                      address(hi), address(fwd))
    return b
