"""The per-iteration linear algebra of the fast solver (nlp/fast.py), in C.

One interior-point iteration needs, besides the function evaluations: Σ and the weights
of the inequality rows, the banded Newton matrix assembled from the block Hessians and
Jacobians, its factorisation, and the Newton step for given complementarity targets,
recovered for every unknown, slack and multiplier. Done from Python with numpy these are
some hundred small array operations per iteration (~1 ms at N = 200); here one call each.

The data live in numpy arrays owned by fast._Run; ``Workspace`` is a C struct of pointers to
them, filled once per solve, so that a call passes one pointer. The formulas are those of
fast._Run (its docstrings), which keeps a numpy version of each for the tests.

Once per new grid size, ``plan`` builds the gather plans of the Newton matrix's assembly
(fast._plan_numpy's arrays, the reference of the tests) with two counting sorts.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from ..compiled import CompiledLibrary
from .band import C_SOURCE, BandKernel

MAX_BLOCKS = 4
# -O2 (gcc 12, N = 200 battery): band LDLᵀ 27 us (-O1 33, -O3 66: its vectorised loops of
# m ~ 8 terms are slower), ws_prepare 65 us (-O1 77). Without -ffast-math or contraction the
# results are the same bits at every level. Functions and loops aligned: without, an edit
# of one function moved ws_prepare (unchanged) in the library and made it 4-6 % slower
# (gcc 12, Xeon; in-process A/B); aligned it kept its time and ws_evaluate, ws_update took
# 5-10 % less. Layout only (the same code, the same bits); clang ignores the loop one if it
# does not know it (a warning).
OPT_FLAGS = ["-O2", "-fno-math-errno", "-falign-functions=64", "-falign-loops=32"]

_C = r"""
#include <math.h>
#include <string.h>
#define NB 4

/* two doubles (GCC/Clang vector extensions: SSE2 or NEON without flags), loaded from and
   stored to any 8-byte aligned address; each lane's arithmetic is the scalar IEEE
   operation (no contraction), so a loop written with them gives the scalar loop's bits.
   gcc -O2 vectorises no loop of unknown length by itself (its very-cheap cost model). */
typedef double v2d __attribute__((vector_size(16), aligned(8)));
typedef long long v2l __attribute__((vector_size(16)));
#define V2(p) (*(v2d*)(p))

typedef struct {
    long long n_x, n_g, nv, nterm, n_kkt, m, nb;
    const long long *idx; const double *sgn;
    const long long *pos_x, *pos_e, *free_idx, *diag_free, *diag_fixed, *diag_e;
    long long n_free, n_fixed, n_e;
    const unsigned char *eq, *ineq, *fixed;
    long long ncopy[NB], R[NB], nnzJ[NB], nnzH[NB], npair[NB];
    const long long *J_row[NB], *J_var[NB], *row[NB], *flatH[NB], *flatE[NB], *flatP[NB];
    const long long *pp[NB], *pq[NB], *pr[NB];
    double *J[NB], *H[NB], *Drow[NB];
    /* the block functions (compiled.py's column loops) and their buffers */
    void *fj[NB], *fo[NB], *fh[NB];
    long long nz[NB], nq[NB], ngrad[NB];
    const long long *var[NB], *G_var[NB];
    const double *q[NB], *d_blk[NB], *dJ[NB];
    double *zb[NB], *rows[NB], *lam[NB], *gob[NB], *fob[NB];
    double d_f;
    double *bnd;
    double *v, *y, *w, *gap, *g, *grad, *Jty, *b_eq;
    double *K, *A, *tiny, *sig, *sig_s, *D, *inv_gap, *inv_sig_s;
    double *rhs, *sol, *res, *tx, *tg, *rb, *c;
    double *dv, *dy, *dw, *dgap, *mu;
    double pivot_rel, refine_tol, slack_move;
    long long refine;
    /* gather plans (fast._KKT.plans): the contributions to each target of a sum, in the
       order of the scatter-add they replace, so that every sum is the same sequence of
       additions (the same bits) but accumulates in a register: a scatter-add onto repeated
       indices waits for its previous store at every term. The targets come in groups of
       the same number of terms: grp holds (count, targets) per group (ngrp of them), tgt
       the targets, then the terms of each target one after the other. buf holds the H, J,
       P values of every block (J[b], H[b], P[b] point into it). */
    /* (the indices int32: half the bytes to read; the groups long long) */
    const long long *kg_grp; const int *kg_tgt, *kg_src;           /* band entries: buf indices */
    const long long *xg_grp; const int *xg_tgt, *xg_src, *xg_row;  /* unknowns: J entries, their rows */
    const long long *rg_grp; const int *rg_tgt, *rg_src, *rg_col;  /* rows: J entries, their unknowns */
    const double *buf;
    double *P[NB];
    long long kg_ngrp, xg_ngrp, rg_ngrp;
    /* the pairs of each block in runs of the same row r and first nonzero p (the pairs are
       ordered so): run_r, run_p, run_n (the run's length) for nrun runs */
    const long long *run_r[NB], *run_p[NB], *run_n[NB];
    long long nrun[NB];
    const long long *e_rows;   /* the equality rows, ascending (n_e of them) */
} WS;

/* the gathers' inner sums with the term count N a compile-time constant (the cases of
   GATHER_CASES, else a loop): unrolled, they have no branch per term, and the targets of a
   group follow each other without mispredicted loop exits */
#define GATHER_UNROLL _Pragma("GCC unroll 48")
#define GATHER_CASES(X, S, I) X(S, I, 1) X(S, I, 2) X(S, I, 3) X(S, I, 4) X(S, I, 5) \
    X(S, I, 6) X(S, I, 7) X(S, I, 8) X(S, I, 9) X(S, I, 10) X(S, I, 11) X(S, I, 12) \
    X(S, I, 13) X(S, I, 14) X(S, I, 15) X(S, I, 16) X(S, I, 17) X(S, I, 18) X(S, I, 19) \
    X(S, I, 20) X(S, I, 21) X(S, I, 22) X(S, I, 23) X(S, I, 24) X(S, I, 25) X(S, I, 26) \
    X(S, I, 27) X(S, I, 28) X(S, I, 29) X(S, I, 30) X(S, I, 31) X(S, I, 32) X(S, I, 33) \
    X(S, I, 34) X(S, I, 35) X(S, I, 36) X(S, I, 37) X(S, I, 38) X(S, I, 39) X(S, I, 40)
#define GATHER_CASE(SUM, IDX, N) \
    case N: for (e = 0; e < ne; ++e, ++tgt, src += N, IDX += N) SUM(N) break;
/* Every target of a grouped plan (grp: (count, targets) per group, ngrp groups): SUM(N)
   sums the N terms of target *tgt, read through src and the second index array IDX (a
   spare pointer where a sum has none), and stores it; then tgt, src and IDX move on. The
   caller declares long long g, e, k and the pointers tgt, src, IDX. */
#define GROUPED_GATHER(grp, ngrp, SUM, IDX) \
    for (g = 0; g < (ngrp); ++g) { \
        long long n = (grp)[2 * g], ne = (grp)[2 * g + 1]; \
        switch (n) { \
        GATHER_CASES(GATHER_CASE, SUM, IDX) \
        default: for (e = 0; e < ne; ++e, ++tgt, src += n, IDX += n) SUM(n) \
        } \
    }

/* out = J^T v (n_x) and out = J u (n_g) through the gather plans xg and rg: each
   target's terms in the order of the scatter-add they replace (fast._KKT.plans), from 0 */
static inline __attribute__((always_inline)) void gather_dot(
    const long long* grp, long long ngrp, const int* restrict tgt,
    const int* restrict src, const int* restrict idx,
    const double* restrict buf, const double* restrict v, double* restrict out)
{
    long long g, e, k;
#define DOT_SUM(N) { double t = 0.0; \
                     GATHER_UNROLL for (k = 0; k < (N); ++k) t += buf[src[k]] * v[idx[k]]; \
                     out[*tgt] = t; }
    GROUPED_GATHER(grp, ngrp, DOT_SUM, idx)
}
#define gather_Jt(s, v, out) gather_dot((s)->xg_grp, (s)->xg_ngrp, (s)->xg_tgt, (s)->xg_src, \
                                        (s)->xg_row, (s)->buf, (v), (out))
#define gather_J(s, u, out) gather_dot((s)->rg_grp, (s)->rg_ngrp, (s)->rg_tgt, (s)->rg_src, \
                                       (s)->rg_col, (s)->buf, (u), (out))

int band_ldl(long long n, long long m, double* A, const double* tiny, long long* neg);
typedef int (*colfun)(long long, const double**, const long long*, double**, const long long*);

/* f and g (scaled) at x; with derivs also the Jacobians (scaled), the objective gradient and
   Jᵀy, with hess the Lagrangian Hessians at the multipliers y, and the gaps of v. Returns 0,
   or the failing block function's code. */
int ws_evaluate(WS* s, const double* x, double* g, double* f, int derivs, int hess)
{
    long long b, c, j, k, r;
    double total = 0.0;
    for (b = 0; b < s->nb; ++b) {
        long long nc = s->ncopy[b], nz = s->nz[b], R = s->R[b], nJ = s->nnzJ[b];
        const long long* restrict var = s->var[b];
        const long long* restrict row = s->row[b];
        const double* restrict d = s->d_blk[b];
        double* restrict zb = s->zb[b];
        double* restrict rows = s->rows[b];
        const double* in[4];
        long long in_st[4];
        double* out[2];
        long long out_st[2];
        int flag;
        for (k = 0; k < nc * nz; ++k) zb[k] = x[var[k]];
        in[0] = zb; in_st[0] = nz; in[1] = s->q[b]; in_st[1] = s->nq[b];
        out[0] = rows; out_st[0] = R; out[1] = derivs ? s->J[b] : 0; out_st[1] = nJ;
        flag = ((colfun)s->fj[b])(nc, in, in_st, out, out_st);
        if (flag) return flag;
        for (k = 0; k < nc * R; ++k) g[row[k]] = rows[k] * d[k];
        if (derivs) {
            double* restrict J = s->J[b];
            const double* restrict dJ = s->dJ[b];
            for (k = 0; k + 2 <= nc * nJ; k += 2) V2(J + k) = V2(J + k) * V2(dJ + k);
            for (; k < nc * nJ; ++k) J[k] *= dJ[k];
        }
        if (s->fo[b]) {
            out[0] = s->fob[b]; out_st[0] = 1;
            out[1] = derivs ? s->gob[b] : 0; out_st[1] = s->ngrad[b];
            flag = ((colfun)s->fo[b])(nc, in, in_st, out, out_st);
            if (flag) return flag;
            for (c = 0; c < nc; ++c) total += s->fob[b][c];
        }
        if (hess) {
            double* restrict lam = s->lam[b];
            for (k = 0; k < nc * R; ++k) lam[k] = s->y[row[k]] * d[k];
            in[2] = lam; in_st[2] = R; in[3] = &s->d_f; in_st[3] = 0;
            out[0] = s->H[b]; out_st[0] = s->nnzH[b];
            flag = ((colfun)s->fh[b])(nc, in, in_st, out, out_st);
            if (flag) return flag;
        }
    }
    *f = s->d_f * total;
    if (derivs) {
        double* restrict grad = s->grad;
        double* restrict Jty = s->Jty;
        memset(grad, 0, s->n_x * sizeof(double));
        for (b = 0; b < s->nb; ++b) {
            long long nc = s->ncopy[b];
            if (s->fo[b]) {
                const long long* restrict gv = s->G_var[b];
                const double* restrict go = s->gob[b];
                for (k = 0; k < nc * s->ngrad[b]; ++k) grad[gv[k]] += go[k] * s->d_f;
            }
        }
        gather_Jt(s, s->y, Jty);
        for (k = 0; k < s->nterm; ++k)
            s->gap[k] = s->sgn[k] * (s->v[s->idx[k]] - s->bnd[k]);
    }
    (void)j; (void)r;
    return 0;
}

/* Ipopt's error pieces at the current point: out = (dual, primal, complementarity - mu
   max, sum |y|, sum w) */
void ws_errors(WS* s, double mu, double* out)
{
    long long i, k, n_x = s->n_x, n_g = s->n_g;
    double dual = 0.0, primal = 0.0, comp = 0.0, ysum = 0.0, wsum = 0.0;
    double* restrict rd = s->rb;   /* scratch (nv) */
    memset(rd, 0, s->nv * sizeof(double));
    for (k = 0; k < s->nterm; ++k) {
        rd[s->idx[k]] -= s->sgn[k] * s->w[k];
        { double cc = fabs(s->w[k] * s->gap[k] - mu); if (cc > comp) comp = cc; }
        wsum += s->w[k];
    }
    for (i = 0; i < n_x; ++i) {
        double a = s->fixed[i] ? 0.0 : fabs(rd[i] + s->grad[i] + s->Jty[i]);
        if (a > dual) dual = a;
    }
    for (i = 0; i < n_g; ++i) {
        double p;
        ysum += fabs(s->y[i]);
        if (s->ineq[i]) {
            double a = fabs(rd[n_x + i] - s->y[i]);
            if (a > dual) dual = a;
            p = fabs(s->g[i] - s->v[n_x + i]);
        } else p = s->eq[i] ? fabs(s->g[i] - s->b_eq[i]) : 0.0;
        if (p > primal) primal = p;
    }
    out[0] = dual; out[1] = primal; out[2] = comp; out[3] = ysum; out[4] = wsum;
}

/* the filter's measures at the point v with constraint values g: theta = ||c||_1 and
   phi = f - mu sum log(gap) (inf where a gap is not positive) */
void ws_theta_phi(WS* s, const double* v, const double* g, double f, double mu, double* out)
{
    long long i, k;
    double theta = 0.0, logs = 0.0;
    int bad = 0;
    for (i = 0; i < s->n_g; ++i) {
        if (s->eq[i]) theta += fabs(g[i] - s->b_eq[i]);
        else if (s->ineq[i]) theta += fabs(g[i] - v[s->n_x + i]);
    }
    /* sum log gap as the log of their product: a running product renormalised by frexp
       every 4 factors (so that gaps down to ~1e-75 cannot underflow it) and its binary
       exponent summed, one log at the end instead of one per term (~20 ns each, ~4 % of a
       jerk solve). Its rounding (~sqrt(nterm) ulp of the product, i.e. ~1e-14 in the sum)
       is below the sum's own (~nterm ulp of its terms). */
    {
        double m = 1.0;
        long long e_sum = 0;
        int e;
        for (k = 0; k < s->nterm; ++k) {
            double gap = s->sgn[k] * (v[s->idx[k]] - s->bnd[k]);
            if (!(gap > 0)) { bad = 1; break; }
            m *= gap;
            if ((k & 3) == 3) { m = frexp(m, &e); e_sum += e; }
        }
        m = frexp(m, &e);
        e_sum += e;
        logs = log(m) + (double)e_sum * 0x1.62e42fefa39efp-1;   /* ln 2 */
    }
    out[0] = theta;
    out[1] = bad ? INFINITY : f - mu * logs;
}

/* v += ap dv, y += ay dy, w += ad dw; with clip > 0 each w[k] is then kept within
   [mu / (clip gap), clip mu / gap] at the new gaps (which are recomputed). Returns the
   number of bounds moved out (slack_move). */
long long ws_update(WS* s, double ap, double ay, double ad, double mu, double clip)
{
    long long i, k, moved = 0;
    {   /* two at a time (the same operations per lane) */
        double* restrict v = s->v;
        double* restrict y = s->y;
        const double* restrict dv = s->dv;
        const double* restrict dy = s->dy;
        for (i = 0; i + 2 <= s->nv; i += 2) V2(v + i) = V2(v + i) + ap * V2(dv + i);
        for (; i < s->nv; ++i) v[i] += ap * dv[i];
        for (i = 0; i + 2 <= s->n_g; i += 2) V2(y + i) = V2(y + i) + ay * V2(dy + i);
        for (; i < s->n_g; ++i) y[i] += ay * dy[i];
    }
    {   /* locals for the pointers: the stores would otherwise make the compiler reload the
           struct's fields in every iteration (they might alias) */
        const long long* restrict idx = s->idx;
        const double* restrict sgn = s->sgn;
        const double* restrict v = s->v;
        const double* restrict dw = s->dw;
        double* restrict w = s->w;
        double* restrict gap = s->gap;
        double* restrict bnd = s->bnd;
        double slack_move = s->slack_move;
        long long nterm = s->nterm;
        v2d num = {mu, clip * mu};
        for (k = 0; k < nterm; ++k) {
            double wk = w[k] + ad * dw[k];
            double vk = v[idx[k]], bk = bnd[k];
            double floor = slack_move * (fabs(bk) > 1.0 ? fabs(bk) : 1.0);
            double gk = sgn[k] * (vk - bk);
            /* a gap lost in the digits of its bound: the bound moves out a little (Ipopt's
               slack_move), so that the gap stays positive */
            if (gk < floor) {
                bnd[k] = vk - sgn[k] * floor;
                gk = sgn[k] * (vk - bnd[k]);
                ++moved;
            }
            gap[k] = gk;
            if (clip > 0) {
                /* lo = mu / (clip gk) and hi = clip mu / gk in the two lanes of one
                   division (the divider, not the loop, set the pace) */
                v2d den = {clip * gk, gk};
                v2d q = num / den;
                double lo = q[0], hi = q[1];
                wk = wk < lo ? lo : (wk > hi ? hi : wk);
            }
            w[k] = wk;
        }
    }
    return moved;
}
void band_solve(long long n, long long m, const double* A, double* b);

/* pivot floors: tiny[i] = rel times the largest entry of row i (its band row and the band
   column below it; a maximum, in any order; the entries outside the matrix, t > i, are
   zero), and A = K, in one pass over K. Returns 1 if K holds NaN or inf. With m a
   compile-time constant (the cases below, as band_ldl's) the rows unroll fully. */
static inline __attribute__((always_inline)) int floor_copy_m(
    long long n, const long long m, const double* restrict K, double* restrict A,
    double* restrict tiny, double rel)
{
    long long i, t, w = m + 1;
    int bad = 0;
    for (i = 0; i < n; ++i) {
        const double* restrict Ki = K + i * w;
        double* restrict Ai = A + i * w;
        double ti = 0.0;
        BAND_UNROLL for (t = 0; t <= m; ++t) Ai[t] = Ki[t];
        if (i >= m && i + m < n) {
            BAND_UNROLL for (t = 0; t <= m; ++t) {
                double a = fabs(Ki[t]);
                bad |= !isfinite(a);
                ti = a > ti ? a : ti;
            }
            BAND_UNROLL for (t = 1; t <= m; ++t) {
                double a = fabs(K[(i + t) * w + t]);
                ti = a > ti ? a : ti;
            }
        } else {
            for (t = 0; t <= m && t <= i; ++t) {
                double a = fabs(Ki[t]);
                bad |= !isfinite(a);
                ti = a > ti ? a : ti;
            }
            for (t = 1; t <= m && i + t < n; ++t) {
                double a = fabs(K[(i + t) * w + t]);
                ti = a > ti ? a : ti;
            }
        }
        tiny[i] = ti * rel;
    }
    return bad;
}

static int floor_copy_any(long long n, long long m, const double* K, double* A, double* tiny,
                          double rel)
{
    return floor_copy_m(n, m, K, A, tiny, rel);
}

static int floor_copy(long long n, long long m, const double* K, double* A, double* tiny,
                      double rel)
{
#define FLOOR_CASE(M) case M: return floor_copy_m(n, M, K, A, tiny, rel);
    switch (m) {
    BAND_CASES(FLOOR_CASE)
    default: return floor_copy_any(n, m, K, A, tiny, rel);
    }
}

/* res = rhs - K x for the symmetric band matrix K; returns max |res|. Each y_i = (K x)_i is
   band_matvec's sum in its order (the diagonal, the band row, then the column below), but
   accumulated in a register instead of scattered into y. */
static inline __attribute__((always_inline)) double band_residual_m(
    long long n, const long long m, const double* restrict K, const double* restrict x,
    const double* restrict rhs, double* restrict res)
{
    long long i, t, w = m + 1;
    double err = 0.0;
    for (i = 0; i < n; ++i) {
        const double* restrict Ki = K + i * w;
        double y = 0.0;
        y += Ki[0] * x[i];
        if (i >= m && i + m < n) {
            BAND_UNROLL for (t = 1; t <= m; ++t) y += Ki[t] * x[i - t];
            BAND_UNROLL for (t = 1; t <= m; ++t) y += K[(i + t) * w + t] * x[i + t];
        } else {
            for (t = 1; t <= m && t <= i; ++t) y += Ki[t] * x[i - t];
            for (t = 1; t <= m && i + t < n; ++t) y += K[(i + t) * w + t] * x[i + t];
        }
        y = rhs[i] - y;
        res[i] = y;
        if (fabs(y) > err) err = fabs(y);
    }
    return err;
}

static double band_residual_any(long long n, long long m, const double* K, const double* x,
                                const double* rhs, double* res)
{
    return band_residual_m(n, m, K, x, rhs, res);
}

static double band_residual(long long n, long long m, const double* K, const double* x,
                            const double* rhs, double* res)
{
#define RESIDUAL_CASE(M) case M: return band_residual_m(n, M, K, x, rhs, res);
    switch (m) {
    BAND_CASES(RESIDUAL_CASE)
    default: return band_residual_any(n, m, K, x, rhs, res);
    }
}

/* the pair products of one block row with kk Jacobian nonzeros L[0..kk) (its pairs are
   the triangle a <= b of L, in that order: fast._Blocks), into P: (d J_a) J_b, d J_a once
   per a; with kk a compile-time constant (the cases of pair_products) the J values stay in
   registers */
static inline __attribute__((always_inline)) double* row_pairs(
    const long long kk, double d, const double* restrict Jc, const long long* restrict L,
    double* restrict P)
{
    long long a, b;
    double jv[8];
    _Pragma("GCC unroll 8") for (a = 0; a < kk; ++a) jv[a] = Jc[L[a]];
    _Pragma("GCC unroll 8") for (a = 0; a < kk; ++a) {
        double dp = d * jv[a];
        _Pragma("GCC unroll 8") for (b = a; b < kk; ++b) *P++ = dp * jv[b];
    }
    return P;
}

/* ws_prepare's block part: Drow = D of each block row, and the pair products P[t] =
   D[pr[t]] J[pp[t]] J[pq[t]], (D J_p) J_q formed once per run of the same row and p. The
   runs of a block row are its triangle (fast._Blocks: the pairs (a, b), b >= a, of the
   row's nonzeros L in order): kk runs of lengths kk, kk - 1, ..., 1, the first run's q
   the row's L, done by row_pairs (the same products) */
static inline __attribute__((always_inline)) void pair_products(WS* s, const double* D)
{
    long long k, b, t, c;
    for (b = 0; b < s->nb; ++b) {
        long long nc = s->ncopy[b], R = s->R[b], nJ = s->nnzJ[b], np_ = s->npair[b];
        const long long* restrict row = s->row[b];
        const long long* restrict pq = s->pq[b];
        const double* restrict J = s->J[b];
        double* restrict Drow = s->Drow[b];
        double* restrict P = s->P[b];
        for (k = 0; k < nc * R; ++k) Drow[k] = D[row[k]];
        {
            const long long* restrict run_r = s->run_r[b];
            const long long* restrict run_n = s->run_n[b];
            long long u, nrun = s->nrun[b];
            for (c = 0; c < nc; ++c) {
                const double* restrict Jc = J + c * nJ;
                const double* restrict Dc = Drow + c * R;
                double* restrict Pc = P + c * np_;
                for (u = 0, t = 0; u < nrun; u += run_n[u]) {
                    long long kk = run_n[u];
                    double d = Dc[run_r[u]];
                    const long long* restrict L = pq + t;
                    double* restrict Pt = Pc + t;
                    switch (kk) {
                    case 1: row_pairs(1, d, Jc, L, Pt); break;
                    case 2: row_pairs(2, d, Jc, L, Pt); break;
                    case 3: row_pairs(3, d, Jc, L, Pt); break;
                    case 4: row_pairs(4, d, Jc, L, Pt); break;
                    case 5: row_pairs(5, d, Jc, L, Pt); break;
                    case 6: row_pairs(6, d, Jc, L, Pt); break;
                    case 7: row_pairs(7, d, Jc, L, Pt); break;
                    case 8: row_pairs(8, d, Jc, L, Pt); break;
                    default: {
                        long long a, e, j = 0;
                        for (a = 0; a < kk; ++a) {
                            double dp = d * Jc[L[a]];
                            for (e = a; e < kk; ++e) Pt[j++] = dp * Jc[L[e]];
                        }
                    }
                    }
                    t += kk * (kk + 1) / 2;
                }
            }
        }
    }
}

/* K[p] = 0 + its H, J_E, J_I^T D J_I terms in the order of the block scatters; the entries
   without terms (most of the band) are 0 from the allocation and never written (the
   diagonal, which the callers add to, is always in the plan) */
static inline __attribute__((always_inline)) void gather_K(WS* s, double* restrict K)
{
    long long k;
    const int* restrict tgt = s->kg_tgt;
    const int* restrict src = s->kg_src;
    const int* spare = s->kg_src;   /* no second index array */
    const double* restrict buf = s->buf;
    long long g, e;
#define K_SUM(N) { double a = 0.0; GATHER_UNROLL for (k = 0; k < (N); ++k) a += buf[src[k]]; \
                   K[*tgt] = a; }
    GROUPED_GATHER(s->kg_grp, s->kg_ngrp, K_SUM, spare)
    (void)spare;
}

/* sig = sum over bound terms of w/gap; the inequality weights; the band matrix K; its
   factorisation A. Returns the factorisation's status; *neg its negative pivots. */
int ws_prepare(WS* s, double delta_w, double delta_c, long long* neg)
{
    /* locals for every pointer: the stores into K would otherwise make the compiler reload
       the struct's fields in every iteration (they might alias) */
    long long i, k;
    long long nterm = s->nterm, n_x = s->n_x, n_g = s->n_g, n_kkt = s->n_kkt, m = s->m;
    const long long* restrict idx = s->idx;
    const unsigned char* restrict ineq = s->ineq;
    const double* restrict wv = s->w;
    const double* restrict gap = s->gap;
    double* restrict inv_gap = s->inv_gap;
    double* restrict sig = s->sig;
    double* restrict sig_s = s->sig_s;
    double* restrict inv_sig_s = s->inv_sig_s;
    double* restrict D = s->D;
    double* restrict K = s->K;
    double* restrict tiny = s->tiny;
    /* reciprocals once: divisions are the costly operation of this code */
    memset(sig, 0, s->nv * sizeof(double));
    /* two terms at a time: their reciprocals in one division of two lanes (the divider
       sets the pace), then the two additions in order */
    for (k = 0; k + 2 <= nterm; k += 2) {
        v2d inv = 1.0 / V2(gap + k);
        V2(inv_gap + k) = inv;
        sig[idx[k]] += wv[k] * inv[0];
        sig[idx[k + 1]] += wv[k + 1] * inv[1];
    }
    for (; k < nterm; ++k) {
        inv_gap[k] = 1.0 / gap[k];
        sig[idx[k]] += wv[k] * inv_gap[k];
    }
    for (i = 0; i < n_g; ++i) {
        if (ineq[i]) {
            double sg = sig[n_x + i] + delta_w;
            sig_s[i] = sg;
            inv_sig_s[i] = 1.0 / sg;
            D[i] = delta_c > 0 ? sg / (1.0 + delta_c * sg) : sg;  /* 1/(1/sg + dc) */
        } else { sig_s[i] = 1.0; inv_sig_s[i] = 1.0; D[i] = 0.0; }
    }
    pair_products(s, D);
    gather_K(s, K);
    {
        const long long* restrict df = s->diag_free;
        const long long* restrict fi = s->free_idx;
        for (k = 0; k < s->n_free; ++k) K[df[k]] += sig[fi[k]] + delta_w;
        for (k = 0; k < s->n_fixed; ++k) K[s->diag_fixed[k]] = 1.0;
        for (k = 0; k < s->n_e; ++k) K[s->diag_e[k]] -= delta_c;
    }
    if (floor_copy(n_kkt, m, K, s->A, tiny, s->pivot_rel)) return -2;   /* NaN or inf in K */
    return band_ldl(n_kkt, m, s->A, tiny, neg);
}

/* fast._Run.least_squares_multipliers (Ipopt's constraint multiplier initialisation) at
   the evaluated start, the same operations in the same order: the Newton matrix with no
   Hessian (the block H values in buf set to 0: the caller evaluates again), Σ = 1 on the
   free unknowns and D = 1 on the inequality rows, factored; then the system with the dual
   infeasibility as right-hand side and no constraint residuals, and y from its solution.
   Returns 0 with y in y_out, 1 where the matrix is singular or of the wrong inertia, 2
   where y is not finite. Overwrites D, the pair products, K, A, rb, tg, tx, rhs, sol, dv. */
int ws_ls_multipliers(WS* s, double* y_out)
{
    long long i, k, b, neg = 0;
    long long n_x = s->n_x, n_g = s->n_g, n_kkt = s->n_kkt, nterm = s->nterm;
    double* restrict K = s->K;
    double* restrict zv = s->rb;
    double* restrict b_s = s->tg;
    double* restrict rx = s->tx;
    double* restrict wx = s->dv;
    double* restrict sol = s->sol;
    for (i = 0; i < n_g; ++i) s->D[i] = s->ineq[i] ? 1.0 : 0.0;
    for (b = 0; b < s->nb; ++b) memset(s->H[b], 0, s->ncopy[b] * s->nnzH[b] * sizeof(double));
    pair_products(s, s->D);
    gather_K(s, K);
    for (k = 0; k < s->n_free; ++k) K[s->diag_free[k]] += 1.0 + 0.0;   /* Σ + δ_w */
    for (k = 0; k < s->n_fixed; ++k) K[s->diag_fixed[k]] = 1.0;
    for (k = 0; k < s->n_e; ++k) K[s->diag_e[k]] -= 0.0;
    if (floor_copy(n_kkt, s->m, K, s->A, s->tiny, s->pivot_rel)) return 1;
    if (band_ldl(n_kkt, s->m, s->A, s->tiny, &neg) != 0 || neg != s->n_e) return 1;
    /* zv: the bound multipliers' sums per unknown and slack (np.bincount's order) */
    memset(zv, 0, s->nv * sizeof(double));
    for (k = 0; k < nterm; ++k) zv[s->idx[k]] += -s->sgn[k] * s->w[k];
    for (i = 0; i < n_g; ++i) b_s[i] = s->ineq[i] ? -zv[n_x + i] : 0.0;
    /* rx = -(grad + zv) + J^T b_s (the J^T sum first, as _Eval.jt) */
    gather_Jt(s, b_s, rx);
    for (i = 0; i < n_x; ++i) rx[i] = -(s->grad[i] + zv[i]) + rx[i];
    memset(sol, 0, n_kkt * sizeof(double));
    for (i = 0; i < n_x; ++i) sol[s->pos_x[i]] = s->fixed[i] ? 0.0 : rx[i];
    band_solve(n_kkt, s->m, s->A, sol);
    for (i = 0; i < n_x; ++i) wx[i] = s->fixed[i] ? 0.0 : sol[s->pos_x[i]];
    /* y: the equality rows' from the solution, the inequality rows' J wx - b_s */
    gather_J(s, wx, y_out);
    for (i = 0; i < n_g; ++i)
        y_out[i] = s->ineq[i] ? y_out[i] - b_s[i] : (s->eq[i] ? sol[s->pos_e[i]] : 0.0);
    for (i = 0; i < n_g; ++i) if (!isfinite(y_out[i])) return 2;
    return 0;
}

/* the largest |J| of every row of g from the block Jacobian values: the rmax of
   fast._Eval.scale_from (np.maximum.reduceat over each row's entries: a maximum, the same
   in any order; a NaN stays, as np.maximum's does); rows without entries 0 */
void ws_row_max(WS* s, double* rmax)
{
    long long b, k;
    memset(rmax, 0, s->n_g * sizeof(double));
    for (b = 0; b < s->nb; ++b) {
        const long long* restrict jr = s->J_row[b];
        const double* restrict J = s->J[b];
        long long n = s->ncopy[b] * s->nnzJ[b];
        for (k = 0; k < n; ++k) {
            double a = fabs(J[k]), m = rmax[jr[k]];
            rmax[jr[k]] = (a > m || a != a) ? a : m;
        }
    }
}

/* the constraint residuals: g_E - b_E, g_I - s, 0 elsewhere (into out) */
void ws_residual(WS* s, const double* v, const double* g, double* out)
{
    long long i;
    for (i = 0; i < s->n_g; ++i)
        out[i] = s->eq[i] ? g[i] - s->b_eq[i] : (s->ineq[i] ? g[i] - v[s->n_x + i] : 0.0);
}

/* the Newton step for the targets mu (nterm) and the constraint residuals c (n_g; computed
   at the current point unless use_c): dv, dy, dw, dgap; refine: whether the solve is
   refined against K (s->refine steps at most), else the factors' solution as it is */
static void direction(WS* s, int use_c, int mu_zero, int refine);
void ws_direction(WS* s, int use_c, int refine) { direction(s, use_c, 0, refine); }

/* ws_direction; mu_zero: every mu[k] is +0 and every inv_gap[k] finite (ws_mehrotra's
   affine step, after a factorisation that succeeded: a gap without a finite reciprocal
   puts inf or NaN into K). The scatter into rb then adds only ±0 to the +0 of the memset,
   which leaves +0: it is skipped. */
static void direction(WS* s, int use_c, int mu_zero, int refine)
{
    long long i, k, b, r, n_x = s->n_x, n_g = s->n_g, n_kkt = s->n_kkt, nterm = s->nterm;
    const long long* restrict idx = s->idx;
    const double* restrict sgn = s->sgn;
    const double* restrict mu = s->mu;
    const double* restrict inv_gap = s->inv_gap;
    const double* restrict inv_sig_s = s->inv_sig_s;
    const double* restrict D = s->D;
    const double* restrict y = s->y;
    const unsigned char* restrict ineq = s->ineq;
    const unsigned char* restrict eq = s->eq;
    const unsigned char* restrict fixed = s->fixed;
    const long long* restrict pos_x = s->pos_x;
    const long long* restrict pos_e = s->pos_e;
    double* restrict rb = s->rb;
    double* restrict c = s->c;
    double* restrict tg = s->tg;
    double* restrict tx = s->tx;
    double* restrict rhs = s->rhs;
    double* restrict sol = s->sol;
    double* restrict res = s->res;
    double* restrict dv = s->dv;
    double* restrict dy = s->dy;
    double scale, err;
    memset(rb, 0, s->nv * sizeof(double));
    if (!mu_zero)
        for (k = 0; k < nterm; ++k) rb[idx[k]] += sgn[k] * mu[k] * inv_gap[k];
    if (!use_c) ws_residual(s, s->v, s->g, c);
    /* tg = D t_I, t_I = r_I + r_s / sig_s, r_I = -c, r_s = y + rb_s (inequality rows) */
    for (i = 0; i < n_g; ++i)
        tg[i] = ineq[i] ? D[i] * (-c[i] + (y[i] + rb[n_x + i]) * inv_sig_s[i]) : 0.0;
    {
        const int* restrict tgt = s->xg_tgt;
        const int* restrict src = s->xg_src;
        const int* restrict xr = s->xg_row;
        const double* restrict buf = s->buf;
        const double* restrict grad = s->grad;
        const double* restrict Jty = s->Jty;
        long long g, e;
#define TX_SUM(N) { long long j = *tgt; double t = rb[j] - grad[j] - Jty[j]; \
                    GATHER_UNROLL for (k = 0; k < (N); ++k) t += buf[src[k]] * tg[xr[k]]; \
                    tx[j] = t; }
        GROUPED_GATHER(s->xg_grp, s->xg_ngrp, TX_SUM, xr)
    }
    for (i = 0; i < n_x; ++i) rhs[pos_x[i]] = fixed[i] ? 0.0 : tx[i];
    /* the equality rows from their list, not a test of every row (the same stores) */
    for (k = 0; k < s->n_e; ++k) { i = s->e_rows[k]; rhs[pos_e[i]] = -c[i]; }
    /* solve with iterative refinement against K; scale: max |rhs| in two running maxima
       (the largest value whatever the order; a NaN is passed over by both) */
    {
        double s0 = 0.0, s1 = 0.0;
        for (i = 0; i + 2 <= n_kkt; i += 2) {
            double a0 = fabs(rhs[i]), a1 = fabs(rhs[i + 1]);
            if (a0 > s0) s0 = a0;
            if (a1 > s1) s1 = a1;
        }
        if (i < n_kkt) { double a = fabs(rhs[i]); if (a > s0) s0 = a; }
        scale = s1 > s0 ? s1 : s0;
    }
    scale = s->refine_tol * (1.0 + scale);
    memcpy(sol, rhs, n_kkt * sizeof(double));
    band_solve(n_kkt, s->m, s->A, sol);
    for (r = 0; r < (refine ? s->refine : 0); ++r) {
        err = band_residual(n_kkt, s->m, s->K, sol, rhs, res);
        if (!(err > scale)) break;
        band_solve(n_kkt, s->m, s->A, res);
        for (i = 0; i < n_kkt; ++i) sol[i] += res[i];
    }
    for (i = 0; i < n_x; ++i) dv[i] = fixed[i] ? 0.0 : sol[pos_x[i]];
    /* J dx into dy, then the multipliers and slacks of every row */
    gather_J(s, dv, dy);
    for (i = 0; i < n_g; ++i) {
        if (ineq[i]) {
            double r_s = y[i] + rb[n_x + i];
            double t_I = -c[i] + r_s * inv_sig_s[i];
            double dyi = D[i] * (dy[i] - t_I);
            dy[i] = dyi;
            dv[n_x + i] = (r_s + dyi) * inv_sig_s[i];
        } else {
            dy[i] = eq[i] ? sol[pos_e[i]] : 0.0;
            dv[n_x + i] = 0.0;
        }
    }
    {
        const double* restrict wv = s->w;
        const double* restrict gap = s->gap;
        double* restrict dgap = s->dgap;
        double* restrict dw = s->dw;
        for (k = 0; k < nterm; ++k) dgap[k] = sgn[k] * dv[idx[k]];
        /* dw[k] = (mu[k] - wv[k] gap[k] - wv[k] dgap[k]) inv_gap[k], two terms at a time */
        for (k = 0; k + 2 <= nterm; k += 2)
            V2(dw + k) = (V2(mu + k) - V2(wv + k) * V2(gap + k) - V2(wv + k) * V2(dgap + k))
                         * V2(inv_gap + k);
        for (; k < nterm; ++k) dw[k] = (mu[k] - wv[k] * gap[k] - wv[k] * dgap[k]) * inv_gap[k];
    }
}

/* numpy's pairwise summation of a[0..n) (numpy/_core/src/umath/loops_utils.h.src,
   DOUBLE_pairwise_sum), so that a mean here is np.mean's to the bit */
static double pairwise_sum(const double* a, long long n)
{
    if (n < 8) {
        long long i;
        double res = 0.0;
        for (i = 0; i < n; ++i) res += a[i];
        return res;
    } else if (n <= 128) {
        long long i;
        double r[8], res;
        /* the eight accumulators as four pairs of lanes: the same additions */
        v2d r01 = V2(a), r23 = V2(a + 2), r45 = V2(a + 4), r67 = V2(a + 6);
        for (i = 8; i < n - (n % 8); i += 8) {
            r01 += V2(a + i); r23 += V2(a + i + 2); r45 += V2(a + i + 4); r67 += V2(a + i + 6);
        }
        V2(r) = r01; V2(r + 2) = r23; V2(r + 4) = r45; V2(r + 6) = r67;
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += a[i];
        return res;
    } else {
        long long n2 = n / 2;
        n2 -= n2 % 8;
        return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
    }
}

double ws_mean(const double* a, long long n) { return n ? pairwise_sum(a, n) / (double)n : 0.0; }

void ws_alphas(WS* s, double tau, double* ap, double* ad);

/* Mehrotra's predictor-corrector step with the factorisation of ws_prepare (fast._Run.
   _mehrotra_numpy's formulas): the affine direction (targets 0) and its steps to the
   boundary, the centring sigma = (mu_aff / mu)^3, the corrector (targets sigma mu - dgap
   dw) into dv, dy, dw, dgap and its steps ap, ad with tau = min(max(tau_min, 1 - mu),
   tau_max). */
void ws_mehrotra(WS* s, double tau_min, double tau_max, double* ap, double* ad)
{
    long long k, nterm = s->nterm;
    double* restrict mu = s->mu;
    const double* restrict wv = s->w;
    const double* restrict gap = s->gap;
    const double* restrict dgap = s->dgap;
    const double* restrict dw = s->dw;
    double mu0, mu_aff, sigma, a1, d1, tau;
    /* the per-term products two at a time (the same operations per lane) */
    for (k = 0; k + 2 <= nterm; k += 2) V2(mu + k) = V2(wv + k) * V2(gap + k);
    for (; k < nterm; ++k) mu[k] = wv[k] * gap[k];
    mu0 = ws_mean(mu, nterm);
    for (k = 0; k < nterm; ++k) mu[k] = 0.0;
    /* the affine direction unrefined: it only sets sigma and the corrector's second-order
       term (the bits of every convex solve of the tests and bench tasks were the same with
       it refined: its first residual was always below the refinement's threshold) */
    direction(s, 0, 1, 0);
    ws_alphas(s, 1.0, &a1, &d1);
    for (k = 0; k + 2 <= nterm; k += 2)
        V2(mu + k) = (V2(gap + k) + a1 * V2(dgap + k)) * (V2(wv + k) + d1 * V2(dw + k));
    for (; k < nterm; ++k) mu[k] = (gap[k] + a1 * dgap[k]) * (wv[k] + d1 * dw[k]);
    mu_aff = ws_mean(mu, nterm);
    sigma = mu0 > 0 ? pow(mu_aff / mu0, 3.0) : 0.0;
    for (k = 0; k + 2 <= nterm; k += 2) V2(mu + k) = sigma * mu0 - V2(dgap + k) * V2(dw + k);
    for (; k < nterm; ++k) mu[k] = sigma * mu0 - dgap[k] * dw[k];
    direction(s, 1, 0, 1);   /* c: the residuals the affine direction computed (same point) */
    tau = 1.0 - mu0;
    if (!(tau > tau_min)) tau = tau_min;   /* max(TAU_MIN, 1 - mu) */
    if (tau_max < tau) tau = tau_max;      /* min(., TAU_MAX) */
    ws_alphas(s, tau, ap, ad);
}

/* fraction to the boundary: the largest steps <= 1 keeping gap + a dgap >= (1-tau) gap
   and w + a dw >= (1-tau) w: a = min(1, min over dgap < 0 of -tau gap / dgap), d alike.

   A term can lower the running minimum a only if its quotient x = fl(p / -dgap), p =
   fl(tau gap), is below a. Where p > fl(a (-dgap)), p exceeds the exact product a (-dgap)
   (a float above the rounded product is above the product), so p / -dgap > a and its
   rounding x >= a: the term is passed over without its division. A term with dgap >= 0
   (product <= 0 < p) is passed over too. That screen is done four terms at a time with
   vector products (GCC/Clang vector extensions of two doubles: SSE2 or NEON without
   flags), and nearly
   every group passes it whole (a falls below a term's quotient only a few times in a
   pass); a group that does not takes the original test and division term by term with
   the running a (which is <= the a of the screen, so the screen passed over nothing it
   would take). a and d are thus the same bits as the plain loop's, for ~0.5 ns instead of
   ~3 ns per term (a division and a branch on the sign of dgap taken at random). */

static inline void alpha_term(double tau, double val, double dv, double* a)
{
    if (dv < 0) { double x = -tau * val / dv; if (x < *a) *a = x; }
}

/* -1 in both lanes where terms k, k+1 pass the screen (val and dv: gap and dgap, or w and
   dw) */
#define ALPHA_SCREEN(val, dv, k, a) (tau * *(const v2d*)((val) + (k)) > \
                                     (a) * -*(const v2d*)((dv) + (k)))

void ws_alphas(WS* s, double tau, double* ap, double* ad)
{
    long long k, j, nterm = s->nterm;
    const double* restrict gap = s->gap;
    const double* restrict dgap = s->dgap;
    const double* restrict w = s->w;
    const double* restrict dw = s->dw;
    double a = 1.0, d = 1.0;
    for (k = 0; k + 4 <= nterm; k += 4) {
        v2l pass = ALPHA_SCREEN(gap, dgap, k, a) & ALPHA_SCREEN(gap, dgap, k + 2, a)
                   & ALPHA_SCREEN(w, dw, k, d) & ALPHA_SCREEN(w, dw, k + 2, d);
        if (__builtin_expect((pass[0] & pass[1]) != -1, 0))
            for (j = k; j < k + 4; ++j) {
                alpha_term(tau, gap[j], dgap[j], &a);
                alpha_term(tau, w[j], dw[j], &d);
            }
    }
    for (; k < nterm; ++k) {
        alpha_term(tau, gap[k], dgap[k], &a);
        alpha_term(tau, w[k], dw[k], &d);
    }
    *ap = a; *ad = d;
}

/* The settings and the outcome of ws_mehrotra_loop (fast._Run._iterate_c) */
typedef struct {
    /* in: fast.py's constants and the mode's tolerances */
    double tol, acc_tol, tau_min, tau_max, mu, s_max;
    double delta_w_min, delta_w_first, delta_w_max, delta_c;
    long long max_iter, acceptable_iter;
    /* the best acceptable iterate's snapshot: v[0..n_x), y, w (buffers of n_x, n_g, nterm) */
    double *best_x, *best_y, *best_w;
    /* out */
    double f, best_f;         /* f at the last iterate, and at the best one */
    long long it, best_it;    /* the iteration it stopped at; the best's (-1: none) */
    long long outcome, code;  /* LOOP_* below; code: the failing block function's */
} LOOP;

enum { LOOP_OPTIMAL, LOOP_ACCEPTABLE, LOOP_BEST, LOOP_MAX_ITER, LOOP_NAN_FG, LOOP_NAN_K,
       LOOP_INERTIA, LOOP_BLOCK };

/* The inertia correction's memory across the iterations (fast._Run.factor_with_inertia's
   state): dw_last, the δ_w of the last correction (0 before any, and after each μ decrease
   of the line-search mode); dc_last, its δ_c; needed, whether the last factorisation
   needed a δ_w; n_factor, the factorisations so far (for the tests) */
typedef struct { double dw_last, dc_last; int needed; long long n_factor; } INERTIA;

/* fast._Run.factor_with_inertia: δ_w grows until the matrix has n_e negative pivots, δ_c
   where it is singular; the same sequence of trials. While the corrections go on (the last
   factorisation needed a δ_w > 0), the trials without δ_w are skipped and δ_c is the last
   one's. Returns 0, or LOOP_NAN_K / LOOP_INERTIA. */
static int factor_with_inertia(WS* s, const LOOP* p, INERTIA* in)
{
    long long neg = 0;
    double delta_c = 0.0, dw;
    int status, first;
    if (in->needed && in->dw_last > 0.0) delta_c = in->dc_last;
    else {
        status = ws_prepare(s, 0.0, delta_c, &neg);
        ++in->n_factor;
        if (status == -2) return LOOP_NAN_K;
        if (status > 0) {
            delta_c = p->delta_c;
            status = ws_prepare(s, 0.0, delta_c, &neg);
            ++in->n_factor;
        }
        if (status == 0 && neg == s->n_e) { in->needed = 0; return 0; }
    }
    first = in->dw_last == 0.0;
    if (first) dw = p->delta_w_first;
    else { dw = in->dw_last / 3; if (!(dw > p->delta_w_min)) dw = p->delta_w_min; }
    while (dw <= p->delta_w_max) {
        status = ws_prepare(s, dw, delta_c, &neg);
        ++in->n_factor;
        if (status == -2) return LOOP_NAN_K;
        if (status > 0 && delta_c == 0.0) { delta_c = p->delta_c; continue; }
        if (status == 0 && neg == s->n_e) {
            in->dw_last = dw;
            in->dc_last = delta_c;
            in->needed = 1;
            return 0;
        }
        dw *= first ? 100.0 : 8.0;
    }
    return LOOP_INERTIA;
}

/* Python's max(a, b): b only if it is larger (a NaN first argument stays) */
static double py_max(double a, double b) { return b > a ? b : a; }

/* The state of the termination tests across the iterations of a loop */
typedef struct { long long acceptable, since_best; double best_E; } STOPS;

/* The termination tests of both loops at iteration it (fast._Run._iterate_python): NaN or
   inf in f or g, Ipopt's error E0 (fast._Run._error_of, with ws_errors' e and the scalings
   s_d, s_c returned for the caller) against tol, the acceptable-level counter, the best
   acceptable iterate (copied into best_*) and the stall after it. Returns the outcome, or
   -1 to go on. */
static int stop_test(WS* s, double f, double tol, double acc_tol, double s_max,
                     long long acceptable_iter, long long it, STOPS* st, double* e,
                     double* s_d, double* s_c, long long* best_it, double* best_f,
                     double* best_x, double* best_y, double* best_w)
{
    long long i, n_z = s->nterm > 1 ? s->nterm : 1;
    double E0;
    int finite = isfinite(f);
    for (i = 0; i < s->n_g && finite; ++i) finite = isfinite(s->g[i]);
    if (!finite) return LOOP_NAN_FG;
    ws_errors(s, 0.0, e);
    *s_d = py_max(s_max, (e[3] + e[4]) / (double)(s->n_g + n_z)) / s_max;
    *s_c = py_max(s_max, e[4] / (double)n_z) / s_max;
    E0 = py_max(py_max(e[0] / *s_d, e[1]), e[2] / *s_c);
    if (E0 <= tol) return LOOP_OPTIMAL;
    st->acceptable = E0 <= acc_tol ? st->acceptable + 1 : 0;
    if (st->acceptable >= acceptable_iter) return LOOP_ACCEPTABLE;
    if (E0 <= acc_tol && E0 < st->best_E) {
        st->best_E = E0;
        st->since_best = 0;
        *best_it = it;
        *best_f = f;
        memcpy(best_x, s->v, s->n_x * sizeof(double));
        memcpy(best_y, s->y, s->n_g * sizeof(double));
        memcpy(best_w, s->w, s->nterm * sizeof(double));
    } else ++st->since_best;
    if (*best_it >= 0 && st->since_best >= acceptable_iter) return LOOP_BEST;
    return -1;
}

/* The interior-point iterations of the Mehrotra mode from the evaluated start, as the
   Python loop of fast._Run._iterate does them without an observer (it is the reference,
   and the tests hold the two to the same bits): the termination tests on Ipopt's error
   (fast._Run._error_of), the acceptable-level counter and the best acceptable iterate
   (copied into p->best_*), the inertia-corrected factorisation, the predictor-corrector
   step, the update and the evaluation at the new point. p->outcome says how it ended. */
void ws_mehrotra_loop(WS* s, LOOP* p)
{
    long long it;
    STOPS st = {0, 0, INFINITY};
    INERTIA in = {0.0, 0.0, 0, 0};
    double f = p->f, e[5], ap, ad;
    p->best_it = -1;
    p->code = 0;
    for (it = 0; it <= p->max_iter; ++it) {
        double s_d, s_c;
        int fail;
        p->it = it;
        p->f = f;
        fail = stop_test(s, f, p->tol, p->acc_tol, p->s_max, p->acceptable_iter, it, &st, e,
                         &s_d, &s_c, &p->best_it, &p->best_f, p->best_x, p->best_y,
                         p->best_w);
        if (fail >= 0) { p->outcome = fail; return; }
        if (it == p->max_iter) break;
        fail = factor_with_inertia(s, p, &in);
        if (fail) { p->outcome = fail; return; }
        ws_mehrotra(s, p->tau_min, p->tau_max, &ap, &ad);
        /* the equality multipliers move with the dual step (fast._Run._iterate) */
        ws_update(s, ap, ad, ad, p->mu, 0.0);
        fail = ws_evaluate(s, s->v, s->g, &f, 1, 1);
        if (fail) { p->code = fail; p->outcome = LOOP_BLOCK; return; }
    }
    p->outcome = LOOP_MAX_ITER;
}

/* ---- the line-search mode's iterations (fast._Run._iterate_c_ls) ----------------------- */

/* The settings, scratch and outcome of ws_linesearch_loop (the C struct of kernel.LSLoop) */
typedef struct {
    /* in: fast.py's constants and the mode's tolerances */
    double tol, acc_tol, tau_min, tau_max, mu, s_max;
    double delta_w_min, delta_w_first, delta_w_max, delta_c;
    double kappa_eps, kappa_mu, theta_mu, kappa_sigma;
    double gamma_theta, gamma_phi, delta, s_theta, s_phi, eta_phi, alpha_min, kappa_soc;
    long long max_soc, max_iter, acceptable_iter;
    double *best_x, *best_y, *best_w;
    /* scratch: the trial point v_t (nv) and its g_t (n_g), a residual r (n_g), the
       quotients dgap / gap (nterm), the direction saved over a second-order correction
       (sdv nv, sdy n_g, sdw nterm), the filter (filt_cap pairs), the products of ∇f·dx
       (gx n_x) */
    double *v_t, *g_t, *r, *q, *sdv, *sdy, *sdw, *filt, *gx;
    long long filt_cap;
    /* out */
    double f, best_f;
    long long it, best_it, outcome, code;
    /* what the line searches did (for the tests): second-order corrections tried and
       taken, tiny steps taken, trial points, and the factorisations of the inertia
       correction */
    long long n_soc, n_soc_taken, n_tiny, n_trial, n_factor;
} LSLOOP;

enum { LOOP_LINESEARCH = LOOP_BLOCK + 1, LOOP_FILTER_FULL };

/* fast._Run._filter_step's acceptable(): the filter's verdict on a trial point (th_t, ph_t)
   reached with step alpha, with the filter's pairs in filt (*nf of them; one is added
   where the step is not an f-type step) */
static int ls_acceptable(const LSLOOP* p, double alpha, double th_t, double ph_t,
                         double theta, double phi, double dphi, double theta_max,
                         double theta_min, long long* nf, int* full)
{
    long long j;
    int switching;
    if (!(isfinite(ph_t) && isfinite(th_t)) || th_t > theta_max) return 0;
    for (j = 0; j < *nf; ++j)
        if (th_t >= p->filt[2 * j] && ph_t >= p->filt[2 * j + 1]) return 0;
    switching = dphi < 0 && alpha * pow(-dphi, p->s_phi) > p->delta * pow(theta, p->s_theta);
    if (switching && theta <= theta_min) return ph_t <= phi + p->eta_phi * alpha * dphi;
    if (th_t <= (1 - p->gamma_theta) * theta || ph_t <= phi - p->gamma_phi * theta) {
        if (!(switching && ph_t <= phi + p->eta_phi * alpha * dphi)) {
            if (*nf >= p->filt_cap) { *full = 1; return 0; }
            p->filt[2 * *nf] = (1 - p->gamma_theta) * theta;
            p->filt[2 * *nf + 1] = phi - p->gamma_phi * theta;
            ++*nf;
        }
        return 1;
    }
    return 0;
}

/* a trial point where a block function failed: f and every row NaN (fast._Run.fg), so that
   neither the filter nor the second-order correction reads the rows the blocks before it
   wrote or the last trial's */
static void trial_failed(const WS* s, LSLOOP* p, double* f)
{
    long long i;
    *f = NAN;
    for (i = 0; i < s->n_g; ++i) p->g_t[i] = NAN;
}

/* The interior-point iterations of the line-search mode from the evaluated start, as the
   Python loop of fast._Run._iterate_python does them without an observer (the reference:
   the tests hold the two to the same bits): the termination tests and the best acceptable
   iterate as ws_mehrotra_loop's, the monotone barrier update (errors_again, KAPPA_EPS,
   KAPPA_MU, THETA_MU; the filter cleared), the inertia-corrected factorisation, the
   direction and its steps to the boundary, the filter line search with the switching
   condition, Armijo, second-order corrections of a rejected full step and the tiny-step
   rule (fast._Run._filter_step, _second_order_correction), the cache of the accepted trial
   point's (mu, theta, phi), the update with Sigma clipped (kappa_sigma) and the evaluation
   at the new point. p->outcome says how it ended (LOOP_LINESEARCH: no acceptable step). */
void ws_linesearch_loop(WS* s, LSLOOP* p)
{
    long long it, i, k, j, nf = 0;
    long long nv = s->nv, n_g = s->n_g, nterm = s->nterm;
    STOPS st = {0, 0, INFINITY};
    INERTIA in = {0.0, 0.0, 0, 0};
    double f = p->f, e[5], tp[2], mu = p->mu;
    double acc_mu = 0.0, acc_th = 0.0, acc_ph = 0.0, theta_max = 0.0, theta_min = 0.0;
    int have_acc = 0, have_theta = 0, full = 0;
    LOOP lp;   /* the inertia correction's settings */
    lp.delta_w_min = p->delta_w_min; lp.delta_w_first = p->delta_w_first;
    lp.delta_w_max = p->delta_w_max; lp.delta_c = p->delta_c;
    p->best_it = -1;
    p->code = 0;
    p->n_soc = p->n_soc_taken = p->n_tiny = p->n_trial = p->n_factor = 0;
    for (it = 0; it <= p->max_iter; ++it) {
        double s_d, s_c, tau, ap_max, ap = 0.0, ad, theta, phi, dphi, alpha;
        int fail, first, accepted;
        p->it = it;
        p->f = f;
        fail = stop_test(s, f, p->tol, p->acc_tol, p->s_max, p->acceptable_iter, it, &st, e,
                         &s_d, &s_c, &p->best_it, &p->best_f, p->best_x, p->best_y,
                         p->best_w);
        if (fail >= 0) { p->outcome = fail; return; }
        if (it == p->max_iter) break;
        /* the barrier parameter: decreased while the barrier problem is solved to
           kappa_eps mu (errors_again: only the complementarity depends on mu, its maximum
           as np.max takes it, a NaN kept) */
        for (;;) {
            double comp = 0.0, E, m1, m2;
            for (k = 0; k < nterm; ++k) {
                double cc = fabs(s->w[k] * s->gap[k] - mu);
                if (cc != cc) { comp = cc; break; }
                if (cc > comp) comp = cc;
            }
            E = py_max(py_max(e[0] / s_d, e[1]), comp / s_c);
            if (!(E <= p->kappa_eps * mu && mu > p->tol / 10)) break;
            m1 = p->kappa_mu * mu;
            m2 = pow(mu, p->theta_mu);
            mu = py_max(p->tol / 10, m2 < m1 ? m2 : m1);   /* max(tol/10, min(., .)) */
            nf = 0;
            in.dw_last = 0.0;   /* a new barrier problem: delta_w from its first trial */
        }
        /* _filter_step */
        fail = factor_with_inertia(s, &lp, &in);
        p->n_factor = in.n_factor;
        if (fail) { p->outcome = fail; return; }
        for (k = 0; k < nterm; ++k) s->mu[k] = mu;
        direction(s, 0, 0, 1);
        tau = 1.0 - mu;
        if (!(tau > p->tau_min)) tau = p->tau_min;   /* max(TAU_MIN, 1 - mu) */
        if (p->tau_max < tau) tau = p->tau_max;      /* min(., TAU_MAX) */
        ws_alphas(s, tau, &ap_max, &ad);
        if (have_acc && acc_mu == mu) { theta = acc_th; phi = acc_ph; }
        else {
            ws_theta_phi(s, s->v, s->g, f, mu, tp);
            theta = tp[0]; phi = tp[1];
        }
        have_acc = 0;
        for (k = 0; k < nterm; ++k) p->q[k] = s->dgap[k] / s->gap[k];
        /* ∇f·dx as np.sum(grad * dx): numpy's pairwise sum of the products (not BLAS's
           ddot, whose threads spin on the other core above ~10000 terms) */
        for (i = 0; i < s->n_x; ++i) p->gx[i] = s->grad[i] * s->dv[i];
        dphi = pairwise_sum(p->gx, s->n_x) - mu * pairwise_sum(p->q, nterm);
        if (!have_theta) {
            theta_max = 1e4 * py_max(1.0, theta);
            theta_min = 1e-4 * py_max(1.0, theta);
            have_theta = 1;
        }
        alpha = ap_max;
        first = 1;
        accepted = 0;
        while (alpha >= p->alpha_min) {
            double f_t, th_t, ph_t, tiny = 0.0;
            ++p->n_trial;
            for (i = 0; i < nv; ++i) p->v_t[i] = s->v[i] + alpha * s->dv[i];
            if (ws_evaluate(s, p->v_t, p->g_t, &f_t, 0, 0)) trial_failed(s, p, &f_t);
            ws_theta_phi(s, p->v_t, p->g_t, f_t, mu, tp);
            th_t = tp[0]; ph_t = tp[1];
            if (ls_acceptable(p, alpha, th_t, ph_t, theta, phi, dphi, theta_max, theta_min,
                              &nf, &full)) {
                have_acc = 1; acc_mu = mu; acc_th = th_t; acc_ph = ph_t;
                ap = alpha;
                accepted = 1;
                break;
            }
            if (full) { p->outcome = LOOP_FILTER_FULL; return; }
            if (first && isfinite(th_t) && th_t >= theta) {
                /* _second_order_correction: the direction saved, the corrections with the
                   same matrix (v_t, g_t reused for the corrected points) */
                double th_old = th_t, a_soc, ad_soc, f_s, th_s, ph_s;
                double* restrict c = s->c;
                ++p->n_soc;
                memcpy(p->sdv, s->dv, nv * sizeof(double));
                memcpy(p->sdy, s->dy, n_g * sizeof(double));
                memcpy(p->sdw, s->dw, nterm * sizeof(double));
                ws_residual(s, s->v, s->g, p->r);
                ws_residual(s, p->v_t, p->g_t, c);
                for (i = 0; i < n_g; ++i) c[i] = alpha * p->r[i] + c[i];
                for (j = 0; j < p->max_soc; ++j) {
                    for (k = 0; k < nterm; ++k) s->mu[k] = mu;
                    direction(s, 1, 0, 1);
                    ws_alphas(s, tau, &a_soc, &ad_soc);
                    for (i = 0; i < nv; ++i) p->v_t[i] = s->v[i] + a_soc * s->dv[i];
                    if (ws_evaluate(s, p->v_t, p->g_t, &f_s, 0, 0)) trial_failed(s, p, &f_s);
                    ws_theta_phi(s, p->v_t, p->g_t, f_s, mu, tp);
                    th_s = tp[0]; ph_s = tp[1];
                    if (ls_acceptable(p, alpha, th_s, ph_s, theta, phi, dphi, theta_max,
                                      theta_min, &nf, &full)) {
                        have_acc = 1; acc_mu = mu; acc_th = th_s; acc_ph = ph_s;
                        ap = a_soc;
                        ad = ad_soc;
                        accepted = 2;
                        break;
                    }
                    if (full) { p->outcome = LOOP_FILTER_FULL; return; }
                    if (!isfinite(th_s) || th_s > p->kappa_soc * th_old) break;
                    th_old = th_s;
                    ws_residual(s, p->v_t, p->g_t, p->r);
                    for (i = 0; i < n_g; ++i) c[i] = a_soc * c[i] + p->r[i];
                }
                if (accepted) { ++p->n_soc_taken; break; }
                /* the step goes on with the direction d (fast._Run.step copies it back) */
                memcpy(s->dv, p->sdv, nv * sizeof(double));
                memcpy(s->dy, p->sdy, n_g * sizeof(double));
                memcpy(s->dw, p->sdw, nterm * sizeof(double));
            }
            first = 0;
            /* a step too small to matter: taken (Ipopt's tiny-step rule; the maximum as
               np.max takes it, a NaN kept) */
            for (i = 0; i < nv; ++i) {
                double t = fabs(alpha * s->dv[i]) / (1 + fabs(s->v[i]));
                if (t != t) { tiny = t; break; }
                if (t > tiny) tiny = t;
            }
            if (tiny < 1e-14) {
                have_acc = 1; acc_mu = mu; acc_th = th_t; acc_ph = ph_t;
                ap = alpha;
                accepted = 3;
                ++p->n_tiny;
                break;
            }
            alpha *= 0.5;
        }
        if (!accepted) { p->outcome = LOOP_LINESEARCH; return; }
        /* the step: y moves with the primal step (Ipopt's alpha_for_y = primal) */
        if (ws_update(s, ap, ap, ad, mu, p->kappa_sigma)) have_acc = 0;
        fail = ws_evaluate(s, s->v, s->g, &f, 1, 1);
        if (fail) { p->code = fail; p->outcome = LOOP_BLOCK; return; }
    }
    p->outcome = LOOP_MAX_ITER;
}

/* fast._plan_numpy in C (the same arrays): of the nt terms with targets tgt (>= 0), those
   with a target below n; every target that has terms, and every forced one, ordered by its
   number of terms, then by target (stable counting sorts); then the terms of each target
   in their own order. Writes ent (the targets, n_ent of them), grp ((count, number of
   targets) per distinct count, ascending) and, for each of na attached arrays att[a]
   (nt each), its values at the terms in that order into out[a]; sizes = (n_ent, number of
   groups, number of terms). count, start (n + 1) and bucket (max count + 2, at most
   nt + 2) are scratch. */
void plan_build(long long nt, const long long* tgt, long long n, long long nf,
                const long long* forced, long long na, const long long** att,
                long long** out, long long* ent, long long* grp, long long* sizes,
                long long* count, long long* start, long long* order, long long* bucket)
{
    long long i, t, a, c, j, kept = 0, n_ent = 0, maxc = 0, n_grp = 0;
    for (t = 0; t < n; ++t) count[t] = 0;
    for (i = 0; i < nt; ++i) if (tgt[i] < n) { ++count[tgt[i]]; ++kept; }
    start[0] = 0;
    for (t = 0; t < n; ++t) start[t + 1] = start[t] + count[t];
    /* the terms by target, each target's in their order (start[t] is moved along) */
    for (i = 0; i < nt; ++i) if (tgt[i] < n) order[start[tgt[i]]++] = i;
    for (t = n; t > 0; --t) start[t] = start[t - 1];
    start[0] = 0;
    /* the targets with terms or forced (count < 0 marks a forced one without terms) */
    for (j = 0; j < nf; ++j) if (count[forced[j]] == 0) count[forced[j]] = -1;
    for (t = 0; t < n; ++t) if (count[t] > maxc) maxc = count[t];
    for (c = 0; c <= maxc + 1; ++c) bucket[c] = 0;
    for (t = 0; t < n; ++t) if (count[t] != 0) ++bucket[(count[t] < 0 ? 0 : count[t]) + 1];
    for (c = 0; c <= maxc; ++c) {
        if (bucket[c + 1]) { grp[2 * n_grp] = c; grp[2 * n_grp + 1] = bucket[c + 1]; ++n_grp; }
        bucket[c + 1] += bucket[c];
    }
    for (t = 0; t < n; ++t) if (count[t] != 0) ent[bucket[count[t] < 0 ? 0 : count[t]]++] = t;
    n_ent = bucket[maxc];
    for (a = 0; a < na; ++a) {
        long long* restrict o = out[a];
        const long long* restrict v = att[a];
        long long k = 0, e;
        for (e = 0; e < n_ent; ++e) {
            long long tt = ent[e], m = count[tt] < 0 ? 0 : count[tt], b = start[tt];
            for (j = 0; j < m; ++j) o[k++] = v[order[b + j]];
        }
    }
    sizes[0] = n_ent; sizes[1] = n_grp; sizes[2] = kept;
}
"""

_PTR_FIELDS = ("idx", "sgn", "pos_x", "pos_e", "free_idx", "diag_free", "diag_fixed",
               "diag_e")
_PLAN_FIELDS = ("kg_grp", "kg_tgt", "kg_src", "xg_grp", "xg_tgt", "xg_src", "xg_row",
                "rg_grp", "rg_tgt", "rg_src", "rg_col")
_RUN_PTRS = ("run_r", "run_p", "run_n")
_BLOCK_PTRS = ("J_row", "J_var", "row", "flatH", "flatE", "flatP", "pp", "pq", "pr")
_BLOCK_FUNS = ("fj", "fo", "fh")
_BLOCK_SIZES = ("ncopy", "R", "nnzJ", "nnzH", "npair")
_BLOCK_SIZES_2 = ("nz", "nq", "ngrad")
_BLOCK_INDEX = ("var", "G_var")
_BLOCK_DATA = ("q", "d_blk", "dJ", "zb", "rows", "lam", "gob", "fob")
_STATE = ("v", "y", "w", "gap", "g", "grad", "Jty", "b_eq", "K", "A", "tiny", "sig",
          "sig_s", "D", "inv_gap", "inv_sig_s", "rhs", "sol", "res", "tx", "tg", "rb", "c", "dv", "dy", "dw",
          "dgap", "mu")

_P = ctypes.c_void_p
_L = ctypes.c_longlong


class Workspace(ctypes.Structure):
    _fields_ = ([(k, _L) for k in ("n_x", "n_g", "nv", "nterm", "n_kkt", "m", "nb")]
                + [(k, _P) for k in ("idx", "sgn", "pos_x", "pos_e", "free_idx",
                                     "diag_free", "diag_fixed", "diag_e")]
                + [(k, _L) for k in ("n_free", "n_fixed", "n_e")]
                + [(k, _P) for k in ("eq", "ineq", "fixed")]
                + [(k, _L * MAX_BLOCKS) for k in ("ncopy", "R", "nnzJ", "nnzH", "npair")]
                + [(k, _P * MAX_BLOCKS) for k in _BLOCK_PTRS]
                + [(k, _P * MAX_BLOCKS) for k in ("J", "H", "Drow")]
                + [(k, _P * MAX_BLOCKS) for k in _BLOCK_FUNS]
                + [(k, _L * MAX_BLOCKS) for k in _BLOCK_SIZES_2]
                + [(k, _P * MAX_BLOCKS) for k in _BLOCK_INDEX + _BLOCK_DATA]
                + [("d_f", ctypes.c_double), ("bnd", _P)]
                + [(k, _P) for k in _STATE]
                + [("pivot_rel", ctypes.c_double), ("refine_tol", ctypes.c_double),
                   ("slack_move", ctypes.c_double), ("refine", _L)]
                + [(k, _P) for k in _PLAN_FIELDS + ("buf",)]
                + [("P", _P * MAX_BLOCKS)]
                + [(k, _L) for k in ("kg_ngrp", "xg_ngrp", "rg_ngrp")]
                + [(k, _P * MAX_BLOCKS) for k in _RUN_PTRS]
                + [("nrun", _L * MAX_BLOCKS)]
                + [("e_rows", _P)])


class Loop(ctypes.Structure):
    """ws_mehrotra_loop's settings and outcome (the C struct LOOP)."""
    _fields_ = ([(k, ctypes.c_double) for k in ("tol", "acc_tol", "tau_min", "tau_max", "mu",
                                                 "s_max", "delta_w_min", "delta_w_first",
                                                 "delta_w_max", "delta_c")]
                + [(k, _L) for k in ("max_iter", "acceptable_iter")]
                + [(k, _P) for k in ("best_x", "best_y", "best_w")]
                + [(k, ctypes.c_double) for k in ("f", "best_f")]
                + [(k, _L) for k in ("it", "best_it", "outcome", "code")])


class LSLoop(ctypes.Structure):
    """ws_linesearch_loop's settings, scratch and outcome (the C struct LSLOOP)."""
    _fields_ = ([(k, ctypes.c_double) for k in (
        "tol", "acc_tol", "tau_min", "tau_max", "mu", "s_max", "delta_w_min", "delta_w_first",
        "delta_w_max", "delta_c", "kappa_eps", "kappa_mu", "theta_mu", "kappa_sigma",
        "gamma_theta", "gamma_phi", "delta", "s_theta", "s_phi", "eta_phi", "alpha_min",
        "kappa_soc")]
                + [(k, _L) for k in ("max_soc", "max_iter", "acceptable_iter")]
                + [(k, _P) for k in ("best_x", "best_y", "best_w", "v_t", "g_t", "r", "q",
                                     "sdv", "sdy", "sdw", "filt", "gx")]
                + [("filt_cap", _L)]
                + [(k, ctypes.c_double) for k in ("f", "best_f")]
                + [(k, _L) for k in ("it", "best_it", "outcome", "code", "n_soc",
                                     "n_soc_taken", "n_tiny", "n_trial", "n_factor")])


# the outcomes of ws_mehrotra_loop and ws_linesearch_loop (LOOP.outcome, LSLOOP.outcome), in
# the order of the C enums
(LOOP_OPTIMAL, LOOP_ACCEPTABLE, LOOP_BEST, LOOP_MAX_ITER, LOOP_NAN_FG, LOOP_NAN_K,
 LOOP_INERTIA, LOOP_BLOCK, LOOP_LINESEARCH, LOOP_FILTER_FULL) = range(10)


@lru_cache(maxsize=1)
def compiled_library():
    """The kernel's CompiledLibrary (band LDLᵀ and the iteration's linear algebra)."""
    return CompiledLibrary("diamond_kernel", [], extra_c=C_SOURCE + _C, opt_flags=OPT_FLAGS)


@lru_cache(maxsize=1)
def band() -> BandKernel:
    """The band LDLᵀ and its helpers on numpy arrays."""
    return BandKernel(compiled_library())


@lru_cache(maxsize=1)
def library():
    """The iteration's C functions by name, or None without a compiler."""
    return compiled_library().c_functions((
            ("ws_prepare", [ctypes.POINTER(Workspace), ctypes.c_double, ctypes.c_double,
                            ctypes.POINTER(_L)], ctypes.c_int),
            ("ws_direction", [ctypes.POINTER(Workspace), ctypes.c_int, ctypes.c_int], None),
            ("ws_residual", [ctypes.POINTER(Workspace), _P, _P, _P], None),
            ("ws_row_max", [ctypes.POINTER(Workspace), _P], None),
            ("ws_alphas", [ctypes.POINTER(Workspace), ctypes.c_double,
                           ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double)],
             None),
            ("ws_evaluate", [ctypes.POINTER(Workspace), _P, _P, ctypes.POINTER(ctypes.c_double),
                             ctypes.c_int, ctypes.c_int], ctypes.c_int),
            ("ws_errors", [ctypes.POINTER(Workspace), ctypes.c_double, _P], None),
            ("ws_update", [ctypes.POINTER(Workspace), ctypes.c_double, ctypes.c_double,
                           ctypes.c_double, ctypes.c_double, ctypes.c_double], _L),
            ("ws_mehrotra", [ctypes.POINTER(Workspace), ctypes.c_double, ctypes.c_double,
                             ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_double)],
             None),
            ("ws_mean", [_P, _L], ctypes.c_double),
            ("ws_ls_multipliers", [ctypes.POINTER(Workspace), _P], ctypes.c_int),
            ("ws_mehrotra_loop", [ctypes.POINTER(Workspace), ctypes.POINTER(Loop)], None),
            ("ws_linesearch_loop", [ctypes.POINTER(Workspace), ctypes.POINTER(LSLoop)],
             None),
            ("ws_theta_phi", [ctypes.POINTER(Workspace), _P, _P, ctypes.c_double,
                              ctypes.c_double, _P], None),
            ("plan_build", [_L, _P, _L, _L, _P, _L, _P, _P, _P, _P, _P, _P, _P, _P, _P],
             None)))


def address(a: np.ndarray) -> int:
    return a.ctypes.data


def _check_triangles(r, p, q, start, run_n) -> None:
    """pair_products (C) takes the runs of each block row as its triangle: kk runs of
    lengths kk, kk - 1, ..., 1, the a-th with first nonzero L[a] and second ones L[a:],
    L the first run's q (as fast._Blocks orders the pairs)."""
    u = 0
    while u < len(start):
        kk = int(run_n[u])
        t = int(start[u])
        L = q[t:t + kk]
        ok = u + kk <= len(start)
        for a in range(kk if ok else 0):
            t_a = int(start[u + a])
            ok = ok and (run_n[u + a] == kk - a and r[t_a] == r[t]
                         and p[t_a] == L[a] and np.array_equal(q[t_a:t_a + kk - a], L[a:]))
        assert ok, "the pairs of a block row are not its triangle"
        u += kk


def fill(ws: Workspace, arrays: dict, blocks: list, sizes: dict, pivot_rel: float,
         refine: int, refine_tol: float, slack_move: float) -> list:
    """Point the struct at the arrays; returns the arrays it refers to (keep them alive)."""
    keep = []

    def ptr(a, dtype):
        a = np.ascontiguousarray(a, dtype=dtype)
        keep.append(a)
        return a.ctypes.data

    for k, v in sizes.items():
        setattr(ws, k, int(v))
    for k in _PTR_FIELDS:
        setattr(ws, k, ptr(arrays[k], np.float64 if k == "sgn" else np.int64))
    for k in ("eq", "ineq", "fixed"):
        setattr(ws, k, ptr(arrays[k], np.uint8))
    for b, blk in enumerate(blocks):
        for k in _BLOCK_SIZES + _BLOCK_SIZES_2:
            getattr(ws, k)[b] = int(blk[k])
        for k in _BLOCK_PTRS + _BLOCK_INDEX:
            getattr(ws, k)[b] = ptr(blk[k], np.int64) if blk[k] is not None else 0
        for k in _BLOCK_FUNS:
            getattr(ws, k)[b] = blk[k] or 0
        # the runs of the pairs with the same row and first nonzero (ws_prepare)
        r, p = np.asarray(blk["pr"]), np.asarray(blk["pp"])
        start = np.flatnonzero(np.r_[True, (r[1:] != r[:-1]) | (p[1:] != p[:-1])]) \
            if r.size else np.zeros(0, dtype=np.int64)
        run_n = np.diff(np.r_[start, r.size])
        _check_triangles(r, p, np.asarray(blk["pq"]), start, run_n)
        for k, a in zip(_RUN_PTRS, (r[start], p[start], run_n)):
            getattr(ws, k)[b] = ptr(a, np.int64)
        ws.nrun[b] = len(start)
        for k in ("J", "H", "Drow", "P") + _BLOCK_DATA:
            a = blk[k]
            if a is None:
                getattr(ws, k)[b] = 0
                continue
            assert a.flags.c_contiguous and a.dtype == np.float64, k
            keep.append(a)
            getattr(ws, k)[b] = a.ctypes.data
    bnd = arrays["bnd"]
    assert bnd.flags.c_contiguous and bnd.dtype == np.float64
    keep.append(bnd)
    ws.bnd = bnd.ctypes.data  # written: a bound moves where its gap is lost in its digits
    for k in _STATE:
        a = arrays[k]
        assert a.flags.c_contiguous and a.dtype == np.float64, k
        keep.append(a)
        setattr(ws, k, a.ctypes.data)
    for k in _PLAN_FIELDS:   # the indices as int32 (half the bytes to read), the groups int64
        if k.endswith("_grp"):
            setattr(ws, k, ptr(arrays[k], np.int64))
        else:
            assert arrays[k].size == 0 or int(np.max(arrays[k])) < 2 ** 31, k
            setattr(ws, k, ptr(arrays[k], np.int32))
    for k in ("kg", "xg", "rg"):
        setattr(ws, k + "_ngrp", len(arrays[k + "_grp"]) // 2)
    buf = arrays["buf"]
    assert buf.flags.c_contiguous and buf.dtype == np.float64
    keep.append(buf)
    ws.buf = buf.ctypes.data
    ws.pivot_rel = pivot_rel
    ws.refine = refine
    ws.refine_tol = refine_tol
    ws.slack_move = slack_move
    ws.e_rows = ptr(np.flatnonzero(arrays["eq"]), np.int64)
    return keep


def plan(tgt: np.ndarray, n: int, forced: np.ndarray, *attached) -> list | None:
    """fast._plan_numpy's arrays, built in C (plan_build; ~10x faster on the ~1e5 terms of
    a jerk NLP at N = 700), or None without the library."""
    lib = library()
    if lib is None:
        return None
    tgt = np.ascontiguousarray(tgt, dtype=np.int64)
    forced = np.ascontiguousarray(forced, dtype=np.int64)
    nt, na = len(tgt), len(attached)
    att = [np.ascontiguousarray(a, dtype=np.int64) for a in attached]
    out = [np.empty(nt, dtype=np.int64) for _ in attached]
    att_p = (ctypes.c_void_p * max(na, 1))(*[a.ctypes.data for a in att])
    out_p = (ctypes.c_void_p * max(na, 1))(*[o.ctypes.data for o in out])
    ent = np.empty(n, dtype=np.int64)
    grp = np.empty(2 * (nt + 1), dtype=np.int64)
    sizes = np.zeros(3, dtype=np.int64)
    count, start = np.empty(n + 1, dtype=np.int64), np.empty(n + 1, dtype=np.int64)
    order, bucket = np.empty(max(nt, 1), dtype=np.int64), np.empty(nt + 2, dtype=np.int64)
    lib["plan_build"](nt, tgt.ctypes.data, n, len(forced), forced.ctypes.data, na,
                      ctypes.addressof(att_p), ctypes.addressof(out_p), ent.ctypes.data,
                      grp.ctypes.data, sizes.ctypes.data, count.ctypes.data,
                      start.ctypes.data, order.ctypes.data, bucket.ctypes.data)
    n_ent, n_grp, kept = (int(x) for x in sizes)
    return [grp[:2 * n_grp].copy(), ent[:n_ent].copy()] + [o[:kept].copy() for o in out]
