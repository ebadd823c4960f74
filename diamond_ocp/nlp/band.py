"""Banded symmetric LDLᵀ factorisation with an inertia count, in C (compiled once, cached).

The Newton (KKT) matrices of the project's NLPs, ordered stage by stage, are banded: an
entry (i, j) is nonzero only for |i − j| ≤ m, m ~ 10 for n ~ 1000. Storage: lower band
rows, ``A[i, t]`` = A(i, i − t) for t = 0 … m (row i, t-th diagonal below), an (n, m + 1)
float64 C-contiguous array. The factorisation is done without pivoting, which is stable for
the quasi-definite matrices an interior-point method builds once its regularisation (δ_w on
the primal, −δ_c on the dual block) is in place; the number of negative pivots is the
matrix's number of negative eigenvalues (Sylvester's law of inertia), which the solver
checks against the number of equality constraints.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

_C = r"""
/* A (n x (m+1)) lower band, A[i*(m+1)+t] = A(i, i-t). In place: L (unit lower) below the
   diagonal, D on it. Returns 0, or 1 + the index of the first pivot with |d| <= tiny
   (the factorisation stops there). *neg: number of negative pivots. */
int band_ldl(long long n, long long m, double* A, double tiny, long long* neg)
{
    long long i, j, k, w = m + 1;
    double work[1024];
    double* wk = work;            /* wk[k - j0] = L(i,k) d_k for k < current j */
    *neg = 0;
    if (m + 1 > 1024) return -1;
    for (i = 0; i < n; ++i) {
        long long j0 = i - m > 0 ? i - m : 0;
        double* Ai = A + i * w;
        for (j = j0; j < i; ++j) {
            double s = Ai[i - j];
            double* Aj = A + j * w;
            long long k0 = j - m > j0 ? j - m : j0;
            for (k = k0; k < j; ++k) s -= wk[k - j0] * Aj[j - k];
            wk[j - j0] = s;                      /* L(i,j) d_j */
            Ai[i - j] = s / Aj[0];               /* L(i,j) */
        }
        {
            double d = Ai[0];
            for (k = j0; k < i; ++k) d -= wk[k - j0] * Ai[i - k];
            if (!(d > tiny || d < -tiny)) { Ai[0] = d; return (int)(i + 1); }
            if (d < 0) ++*neg;
            Ai[0] = d;
        }
    }
    return 0;
}

/* Solve (L D L^T) x = b in place, b (n,) */
void band_solve(long long n, long long m, const double* A, double* b)
{
    long long i, k, w = m + 1;
    for (i = 0; i < n; ++i) {
        long long k0 = i - m > 0 ? i - m : 0;
        const double* Ai = A + i * w;
        double s = b[i];
        for (k = k0; k < i; ++k) s -= Ai[i - k] * b[k];
        b[i] = s;
    }
    for (i = 0; i < n; ++i) b[i] /= A[i * w];
    for (i = n - 1; i >= 0; --i) {
        long long k1 = i + m < n - 1 ? i + m : n - 1;
        double s = b[i];
        for (k = i + 1; k <= k1; ++k) s -= A[k * w + (k - i)] * b[k];
        b[i] = s;
    }
}

/* y = A x for the symmetric band matrix A (unfactored), y (n,) */
void band_matvec(long long n, long long m, const double* A, const double* x, double* y)
{
    long long i, t, w = m + 1;
    for (i = 0; i < n; ++i) y[i] = 0.0;
    for (i = 0; i < n; ++i) {
        const double* Ai = A + i * w;
        y[i] += Ai[0] * x[i];
        for (t = 1; t <= m && t <= i; ++t) {
            y[i] += Ai[t] * x[i - t];
            y[i - t] += Ai[t] * x[i];
        }
    }
}

/* out[idx[k]] += val[k] for k < nnz (idx >= 0) */
void scatter_add(long long nnz, const long long* idx, const double* val, double* out)
{
    long long k;
    for (k = 0; k < nnz; ++k) out[idx[k]] += val[k];
}
"""

_P = ctypes.c_void_p
_L = ctypes.c_longlong


class BandKernel:
    """ldl, solve, matvec and scatter_add on numpy arrays (C, or numpy without a compiler)."""

    def __init__(self):
        from ..compiled import CompiledLibrary

        lib = CompiledLibrary("diamond_band", [], extra_c=_C, verbose=True)
        self.compiled = lib.compiled
        if lib.compiled:
            self._ldl = lib.symbol("band_ldl")
            self._ldl.argtypes = [_L, _L, _P, ctypes.c_double, ctypes.POINTER(_L)]
            self._ldl.restype = ctypes.c_int
            self._solve = lib.symbol("band_solve")
            self._solve.argtypes = [_L, _L, _P, _P]
            self._mv = lib.symbol("band_matvec")
            self._mv.argtypes = [_L, _L, _P, _P, _P]
            self._sc = lib.symbol("scatter_add")
            self._sc.argtypes = [_L, _P, _P, _P]
        self._neg = _L(0)

    def ldl(self, A: np.ndarray, tiny: float) -> tuple[int, int]:
        """Factor A in place; (status, negative pivots): status 0, or 1 + the index of a
        zero pivot."""
        n, w = A.shape
        if self.compiled:
            st = self._ldl(n, w - 1, A.ctypes.data, tiny, ctypes.byref(self._neg))
            return int(st), int(self._neg.value)
        return _ldl_numpy(A, tiny)

    def solve(self, A: np.ndarray, b: np.ndarray) -> np.ndarray:
        """x with L D Lᵀ x = b (A factored by ldl); b is overwritten and returned."""
        n, w = A.shape
        if self.compiled:
            self._solve(n, w - 1, A.ctypes.data, b.ctypes.data)
            return b
        return _solve_numpy(A, b)

    def matvec(self, A: np.ndarray, x: np.ndarray) -> np.ndarray:
        n, w = A.shape
        y = np.empty(n)
        if self.compiled:
            self._mv(n, w - 1, A.ctypes.data, np.ascontiguousarray(x).ctypes.data,
                     y.ctypes.data)
            return y
        y[:] = A[:, 0] * x
        for t in range(1, w):
            y[t:] += A[t:, t] * x[:-t]
            y[:-t] += A[t:, t] * x[t:]
        return y


@lru_cache(maxsize=1)
def kernel() -> BandKernel:
    return BandKernel()


def _ldl_numpy(A, tiny):
    """Reference implementation (no compiler): the same algorithm in Python."""
    n, w = A.shape
    m = w - 1
    neg = 0
    for i in range(n):
        j0 = max(0, i - m)
        wk = np.zeros(i - j0)
        for j in range(j0, i):
            k0 = max(j - m, j0)
            s = A[i, i - j] - sum(wk[k - j0] * A[j, j - k] for k in range(k0, j))
            wk[j - j0] = s
            A[i, i - j] = s / A[j, 0]
        d = A[i, 0] - sum(wk[k - j0] * A[i, i - k] for k in range(j0, i))
        A[i, 0] = d
        if not abs(d) > tiny:
            return i + 1, neg
        neg += d < 0
    return 0, neg


def _solve_numpy(A, b):
    n, w = A.shape
    m = w - 1
    for i in range(n):
        for k in range(max(0, i - m), i):
            b[i] -= A[i, i - k] * b[k]
    b /= A[:, 0]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, min(n - 1, i + m) + 1):
            b[i] -= A[k, k - i] * b[k]
    return b
