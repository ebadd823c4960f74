"""Banded symmetric LDLᵀ factorisation with an inertia count, in C (compiled once, cached).

The Newton (KKT) matrices of the project's NLPs, ordered stage by stage, are banded: an
entry (i, j) is nonzero only for |i − j| ≤ m, m ~ 10 for n ~ 1000. Storage: lower band
rows, ``A[i, t]`` = A(i, i − t) for t = 0 … m (row i, t-th diagonal below), an (n, m + 1)
float64 C-contiguous array. The factorisation (1/d on the diagonal of the factored array) is done without pivoting, which
is stable for
the quasi-definite matrices an interior-point method builds once its regularisation (δ_w on
the primal, −δ_c on the dual block) is in place; the number of negative pivots is the
matrix's number of negative eigenvalues (Sylvester's law of inertia), which the solver
checks against the number of equality constraints.
"""

from __future__ import annotations

import ctypes

import numpy as np

C_SOURCE = r"""
/* band_ldl and band_solve (below) for any m */
static int band_ldl_any(long long n, long long m, double* A, const double* tiny, long long* neg)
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
            const double* Aj = A + j * w;
            for (k = j0; k < j; ++k) s -= wk[k - j0] * Aj[j - k];
            wk[j - j0] = s;                      /* L(i,j) d_j */
            Ai[i - j] = s * Aj[0];               /* L(i,j) = s / d_j */
        }
        {
            double d = Ai[0];
            for (k = j0; k < i; ++k) d -= wk[k - j0] * Ai[i - k];
            if (!(d > tiny[i] || d < -tiny[i])) { Ai[0] = d; return (int)(i + 1); }
            if (d < 0) ++*neg;
            Ai[0] = 1.0 / d;
        }
    }
    return 0;
}

static void band_solve_any(long long n, long long m, const double* A, double* b)
{
    long long i, k, w = m + 1;
    for (i = 0; i < n; ++i) {
        long long k0 = i - m > 0 ? i - m : 0;
        const double* Ai = A + i * w;
        double s = b[i];
        for (k = k0; k < i; ++k) s -= Ai[i - k] * b[k];
        b[i] = s;
    }
    for (i = n - 1; i >= 0; --i) {
        long long k1 = i + m < n - 1 ? i + m : n - 1;
        double s = b[i] * A[i * w];
        for (k = k1; k > i; --k) s -= A[k * w + (k - i)] * b[k];
        b[i] = s;
    }
}


/* The same arithmetic, in the same order, with the half bandwidth m a compile-time constant
   (the cases of band_ldl and band_solve): the loops of the rows away from the top unroll
   fully and wk stays in registers (N = 200 battery, m = 8, gcc -O2: LDLᵀ 25 -> 14 us, solve
   14.5 -> 10.5 us, the same bits). Both passes of the solve subtract the newest unknown
   last (b[i-1], b[i+1]): a row waits on the row before through one product and one
   subtraction, not a chain of m (the backward pass reordered so: 12.7 -> 6.4 us at
   n = 1003, m = 8); the scaling by 1/d_i is the start of the backward pass's row. */
#define BAND_UNROLL _Pragma("GCC unroll 16")
static inline __attribute__((always_inline)) int band_ldl_m(long long n, const long long m,
                                                            double* A, const double* tiny,
                                                            long long* neg)
{
    long long i, j, k, w = m + 1, ng = 0;
    double wk[32];
    for (i = 0; i < n; ++i) {
        long long j0 = i - m > 0 ? i - m : 0;
        double* Ai = A + i * w;
        double d;
        if (i >= m) {
            BAND_UNROLL for (j = 0; j < m; ++j) {   /* column j0 + j */
                double s = Ai[m - j];
                const double* Aj = A + (j0 + j) * w;
                BAND_UNROLL for (k = 0; k < j; ++k) s -= wk[k] * Aj[j - k];
                wk[j] = s;
                Ai[m - j] = s * Aj[0];
            }
            d = Ai[0];
            BAND_UNROLL for (k = 0; k < m; ++k) d -= wk[k] * Ai[m - k];
        } else {
            for (j = j0; j < i; ++j) {
                double s = Ai[i - j];
                const double* Aj = A + j * w;
                for (k = j0; k < j; ++k) s -= wk[k - j0] * Aj[j - k];
                wk[j - j0] = s;
                Ai[i - j] = s * Aj[0];
            }
            d = Ai[0];
            for (k = j0; k < i; ++k) d -= wk[k - j0] * Ai[i - k];
        }
        if (!(d > tiny[i] || d < -tiny[i])) { Ai[0] = d; *neg = ng; return (int)(i + 1); }
        if (d < 0) ++ng;
        Ai[0] = 1.0 / d;
    }
    *neg = ng;
    return 0;
}

static inline __attribute__((always_inline)) void band_solve_m(long long n, const long long m,
                                                               const double* A, double* b)
{
    long long i, k, w = m + 1;
    for (i = 0; i < m && i < n; ++i) {
        const double* Ai = A + i * w;
        double s = b[i];
        for (k = 0; k < i; ++k) s -= Ai[i - k] * b[k];
        b[i] = s;
    }
    for (; i < n; ++i) {
        const double* Ai = A + i * w;
        double s = b[i];
        BAND_UNROLL for (k = m; k >= 1; --k) s -= Ai[k] * b[i - k];
        b[i] = s;
    }
    for (i = n - 1; i >= n - m && i >= 0; --i) {
        double s = b[i] * A[i * w];
        for (k = n - 1; k > i; --k) s -= A[k * w + (k - i)] * b[k];
        b[i] = s;
    }
    for (; i >= 0; --i) {
        double s = b[i] * A[i * w];
        BAND_UNROLL for (k = m; k >= 1; --k) s -= A[(i + k) * w + k] * b[i + k];
        b[i] = s;
    }
}

#define BAND_CASES(X) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) X(12) \
    X(13) X(14) X(15) X(16) X(17) X(18) X(19) X(20) X(21) X(22) X(23) X(24)

/* A (n x (m+1)) lower band, A[i*(m+1)+t] = A(i, i-t). In place: L (unit lower) below the
   diagonal and 1/d_i on it (products instead of divisions in the loops and the solves).
   Returns 0, or 1 + the index of the first pivot with |d_i| <= tiny[i] (the factorisation
   stops there). *neg: number of negative pivots. */
int band_ldl(long long n, long long m, double* A, const double* tiny, long long* neg)
{
#define BAND_LDL_CASE(M) case M: return band_ldl_m(n, M, A, tiny, neg);
    switch (m) {
    BAND_CASES(BAND_LDL_CASE)
    default: return band_ldl_any(n, m, A, tiny, neg);
    }
}

/* Solve (L D L^T) x = b in place, b (n,), A factored by band_ldl */
void band_solve(long long n, long long m, const double* A, double* b)
{
#define BAND_SOLVE_CASE(M) case M: band_solve_m(n, M, A, b); return;
    switch (m) {
    BAND_CASES(BAND_SOLVE_CASE)
    default: band_solve_any(n, m, A, b);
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

/* out[idx[k]] += val[k] for k < nnz */
void scatter_add(long long nnz, const long long* idx, const double* val, double* out)
{
    long long k;
    for (k = 0; k < nnz; ++k) out[idx[k]] += val[k];
}

/* Sparse products with the nonzeros (row[k], col[k], val[k]):
   tmv: y[col] += val * v[row] (y += J^T v);  mv: y[row] += val * u[col] (y += J u) */
void sp_tmv(long long nnz, const long long* row, const long long* col, const double* val,
            const double* v, double* y)
{
    long long k;
    for (k = 0; k < nnz; ++k) y[col[k]] += val[k] * v[row[k]];
}

void sp_mv(long long nnz, const long long* row, const long long* col, const double* val,
           const double* u, double* y)
{
    long long k;
    for (k = 0; k < nnz; ++k) y[row[k]] += val[k] * u[col[k]];
}

/* J^T D J of block copies into a band matrix: for copy c and pair t of Jacobian nonzeros
   (p[t], q[t]) in the same block row r[t]: K[flat[c*npair + t]] += D[c*R + r[t]] *
   J[c*nnz + p[t]] * J[c*nnz + q[t]] */
void jdj(long long ncopy, long long npair, const long long* p, const long long* q,
         const long long* r, long long nnz, long long R, const double* J, const double* D,
         const long long* flat, double* K)
{
    long long c, t;
    for (c = 0; c < ncopy; ++c) {
        const double* Jc = J + c * nnz;
        const double* Dc = D + c * R;
        const long long* fc = flat + c * npair;
        for (t = 0; t < npair; ++t) K[fc[t]] += Dc[r[t]] * Jc[p[t]] * Jc[q[t]];
    }
}
"""

_P = ctypes.c_void_p
_L = ctypes.c_longlong


class BandKernel:
    """ldl, solve, matvec and the sparse helpers on numpy arrays, from a compiled library
    holding C_SOURCE (numpy without a compiler)."""

    def __init__(self, lib):
        self.compiled = lib is not None and lib.compiled
        if lib.compiled:
            self._ldl = lib.symbol("band_ldl")
            self._ldl.argtypes = [_L, _L, _P, _P, ctypes.POINTER(_L)]
            self._ldl.restype = ctypes.c_int
            self._solve = lib.symbol("band_solve")
            self._solve.argtypes = [_L, _L, _P, _P]
            self._bmv = lib.symbol("band_matvec")
            self._bmv.argtypes = [_L, _L, _P, _P, _P]
            self._sc = lib.symbol("scatter_add")
            self._sc.argtypes = [_L, _P, _P, _P]
            self._tmv = lib.symbol("sp_tmv")
            self._tmv.argtypes = [_L, _P, _P, _P, _P, _P]
            self._mv = lib.symbol("sp_mv")
            self._mv.argtypes = [_L, _P, _P, _P, _P, _P]
            self._jdj = lib.symbol("jdj")
            self._jdj.argtypes = [_L, _L, _P, _P, _P, _L, _L, _P, _P, _P, _P]
        self._neg = _L(0)

    def scatter_add(self, idx: np.ndarray, val: np.ndarray, out: np.ndarray) -> None:
        """out[idx] += val (repeated indices accumulate); idx int64, all contiguous."""
        if self.compiled:
            self._sc(idx.size, idx.ctypes.data, val.ctypes.data, out.ctypes.data)
        else:
            np.add.at(out, idx, val)

    def tmv(self, row, col, val, v, y) -> None:
        """y[col] += val * v[row] (Jᵀ v for the nonzeros (row, col, val))."""
        if self.compiled:
            self._tmv(val.size, row.ctypes.data, col.ctypes.data, val.ctypes.data,
                      v.ctypes.data, y.ctypes.data)
        else:
            np.add.at(y, col, val * v[row])

    def mv(self, row, col, val, u, y) -> None:
        """y[row] += val * u[col] (J u)."""
        if self.compiled:
            self._mv(val.size, row.ctypes.data, col.ctypes.data, val.ctypes.data,
                     u.ctypes.data, y.ctypes.data)
        else:
            np.add.at(y, row, val * u[col])

    def jdj(self, p, q, r, J, D, flat, K) -> None:
        """K[flat[c, t]] += D[c, r[t]] J[c, p[t]] J[c, q[t]] (JᵀDJ of block copies)."""
        ncopy, nnz = J.shape
        if self.compiled:
            self._jdj(ncopy, p.size, p.ctypes.data, q.ctypes.data, r.ctypes.data, nnz,
                      D.shape[1], J.ctypes.data, D.ctypes.data, flat.ctypes.data,
                      K.ctypes.data)
        else:
            np.add.at(K, flat, D[:, r] * J[:, p] * J[:, q])

    def ldl(self, A: np.ndarray, tiny) -> tuple[int, int]:
        """Factor A in place; (status, negative pivots): status 0, or 1 + the index of the
        first pivot d_i with |d_i| ≤ tiny_i (tiny: a number or an (n,) array)."""
        n, w = A.shape
        tiny = np.ascontiguousarray(np.broadcast_to(np.asarray(tiny, dtype=float), (n,)))
        if self.compiled:
            st = self._ldl(n, w - 1, A.ctypes.data, tiny.ctypes.data, ctypes.byref(self._neg))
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
            self._bmv(n, w - 1, A.ctypes.data, np.ascontiguousarray(x).ctypes.data,
                      y.ctypes.data)
            return y
        y[:] = A[:, 0] * x
        for t in range(1, w):
            y[t:] += A[t:, t] * x[:-t]
            y[:-t] += A[t:, t] * x[t:]
        return y




def _ldl_numpy(A, tiny):
    """Reference implementation (no compiler): the same algorithm in Python."""
    n, w = A.shape
    m = w - 1
    neg = 0
    for i in range(n):
        j0 = max(0, i - m)
        wk = np.zeros(i - j0)
        for j in range(j0, i):
            s = A[i, i - j] - sum(wk[k - j0] * A[j, j - k] for k in range(j0, j))
            wk[j - j0] = s
            A[i, i - j] = s * A[j, 0]
        d = A[i, 0] - sum(wk[k - j0] * A[i, i - k] for k in range(j0, i))
        if not abs(d) > tiny[i]:
            A[i, 0] = d
            return i + 1, neg
        neg += d < 0
        A[i, 0] = 1.0 / d
    return 0, neg


def _solve_numpy(A, b):
    n, w = A.shape
    m = w - 1
    for i in range(n):
        for k in range(max(0, i - m), i):
            b[i] -= A[i, i - k] * b[k]
    for i in range(n - 1, -1, -1):
        b[i] *= A[i, 0]
        for k in range(min(n - 1, i + m), i, -1):
            b[i] -= A[k, k - i] * b[k]
    return b
