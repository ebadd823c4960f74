"""A structure-exploiting interior-point solver for the project's StructuredNLPs.

It evaluates the same CasADi blocks as Ipopt does (structured.Block.derivatives), generated
to C and compiled once (compiled.py), column-wise over the grid. Its Newton systems are
Ipopt's primal-dual systems (Wächter & Biegler 2006, eq. 11) with the inequality slacks and
their multipliers eliminated; with the unknowns and the equality multipliers ordered stage by
stage along the grid the matrix is banded, and a banded LDLᵀ (band.py) factors it in
O(n m²) — ~0.1 ms at N = 200 — instead of a general sparse factorisation.

    min f(x)  s.t.  g_E(x) = b_E,  g_I(x) − s = 0,  l_s ≤ s ≤ u_s,  l_x ≤ x ≤ u_x

Two modes, as Ipopt's option sets (ipopt.OPTION_SETS) ask:
- convex problems ("convex", "convex_start"): Mehrotra's predictor-corrector, full
  fraction-to-the-boundary steps, no line search (as Ipopt's mehrotra_algorithm); without an
  observer the whole iteration loop is one C call (_Run._iterate_c);
- non-convex problems ("jerk", "jerk_fallback"): the monotone barrier strategy with a filter
  line search (Wächter & Biegler 2006, §2.3–2.4) and inertia correction (§3.1): the
  Hessian is regularised by δ_w until the matrix has exactly as many negative pivots as
  equality constraints. Without an observer its loop is one C call too (_Run._iterate_c_ls).
There is no restoration phase: where the line search fails (or a NaN appears) in the
line-search mode, the solve is restarted once from the same start pushed otherwise inside
its bounds (the mode's bound_push first, then its restart_push: MODES, LOW_PUSH); where
that fails too, or the iteration limit is reached, the solve reports failure and the caller
falls back: the jerk planner to the "jerk_fallback" option set first, then Ipopt.
"""

from __future__ import annotations

import ctypes
import time
from collections import OrderedDict

import numpy as np

from ..compiled import CompiledLibrary
from ..status import Status
from . import kernel as K
from .ipopt import Solution

# Ipopt's defaults where the algorithm is Ipopt's (names as in its options)
BOUND_PUSH = 1e-2        # initial point at least this far inside a bound (relative)
BOUND_FRAC = 1e-2        # and at most this share of the range from a bound
# A cold start of the convex method's NLP is pushed this far inside its bounds instead (its
# MODES bound_push). The convex NLP's starting guess tapers b, c to 0 at the path
# ends; at 1e-2 the objective's gradient there (~1/c²) makes the first dual infeasibility
# ~30 (~1 at 1e-1) and the predictor-corrector then drives μ down to ~1e-5 while the cones'
# residuals c² − b grow to ~0.5, which its steps (α 0.1–0.4) remove over ~6–20 iterations.
# Measured on the nine distinct test tasks, N = 200 (tests/conftest.py kinds): 265 → 210
# iterations (off_centre_big_corner 46 → 24, unequal_heights 39 → 26, arm_through_pi
# 38 → 24, none more than before), T the same to 1e-11; 207–213 for any push in 0.05–0.5,
# 437 at 1e-3; N = 400: 288 → 250, N = 1000: 314 → 281. (Measured with the guess before
# the forward-backward one, planners/convex.START_SCALE; from that one the push matters
# less: 185–198 iterations on the ten test task kinds at N = 200 for 1e-2–3e-1.)
MEHROTRA_PUSH = 1e-1
# The bound multipliers of a cold Mehrotra start: w = MEHROTRA_MU_START / gap, every term
# on one complementarity (a start on the central path at μ = 1e-3 of the scaled problem)
# instead of w = 1 (Ipopt's bound_mult_init_val; μ then ~10 at the first iteration, and
# the steps stall for two or three iterations where it falls to ~1e-5). Mehrotra
# iterations of the convex method (every solve of a plan, back-offs included) on the ten
# bench tasks and the ten test task kinds, w = 1 -> this: N = 100 551 -> 505, 200 381 ->
# 328, 400 444 -> 384, 800 469 -> 396, 1600 479 -> 430, 3200 510 -> 448; T the same to
# 1.1e-11. μ = 1e-2: 339 / 419 at N = 200 / 800; 3e-3: 333 / 404 (470 at 3200); 3e-4:
# 324 / 397 (545 at 3200); 1e-4: 359 / 393. With it, bound_push 3e-2 / 3e-1 and
# START_SCALE 0.7 / 0.9 (planners/convex.py) gave 322–330 at N = 200, 398–420 at 800.
MEHROTRA_MU_START = 1e-3
# How far a cold solve pushes its start inside the bounds (bound_push = bound_frac): the
# mode's "bound_push" (default BOUND_PUSH); where a line-search run fails it is restarted
# once from the same start pushed by the mode's "restart_push" (default LOW_PUSH). The jerk
# NLP's b = ṡ² near the path ends is ~1e-7–1e-4 (and c = ṡ ~1e-4–1e-2) on the short ramp
# intervals; pushed to 1e-2 they break the kinematic links at every node of the ramps, and
# at N = 3200 the monotone barrier then drives b, c at a few nodes next to the ends onto
# their bound until the line search fails (a restoration phase would be needed). So the
# jerk mode pushes LOW_PUSH first and BOUND_PUSH on the restart (jerk_fallback the other
# way round): at N = 3200, 47–50 iterations and no restart on the first five bench tasks,
# where two of five failed their first run before.
LOW_PUSH = 1e-8
# A warm start (data.x0 is a solution of the same task, on this grid or moved onto it) is
# pushed only WARM_PUSH inside the bounds, its bound multipliers are μ / gap with μ =
# WARM_MU (Mehrotra) or WARM_MU_BARRIER (line search, also the barrier parameter it starts
# with) and its equality multipliers 0. Measured on the ten test tasks, N = 200 refined:
# - convex, refined grids of 325–550 intervals: 16–18 iterations from the solve on the grid
#   before, 27–59 cold, at the same optimum (T to 1e-11). Pushed 1e-6 or 1e-8 it took more
#   than cold, 1e-2 no fewer than 1e-3; the multipliers of the solution moved along (as
#   densities along the grid) saved no iteration. Since the cold start's MEHROTRA_MU_START,
#   on the grid of tests/test_warm.py (N = 334): 13–16 warm, 15–18 cold (143 and 162 in
#   all); push 1e-4–1e-2 by μ 1e-6–1e-3 took 140–228 (1e-3, 1e-3: 140);
# - jerk, refined grids of 375–750 intervals: 14–29 iterations, 37–49 cold (the coarse
#   solve of the estimate 8–22, 21–37 cold), the same T to 1e-9. The barrier at 1e-4 drew
#   the start 30 % away from the optimum first (T 0.297 → 0.386 s on the battery task) and
#   saved nothing; 1e-6 and 1e-8 saved less than 1e-7.
WARM_PUSH = 1e-3
WARM_MU = 1e-4
WARM_MU_BARRIER = 1e-7
TAU_MIN = 0.99           # fraction to the boundary, max(TAU_MIN, 1 − μ) ...
TAU_MAX = 0.995          # ... but no closer: gaps of slacks ~20 lose their digits below ~1e-14
KAPPA_SIGMA = 1e10       # bound multipliers kept within [μ/(κ s), κ μ/s]
KAPPA_EPS = 10.0         # barrier subproblem solved to κ_ε μ before μ decreases
# ... but the jerk mode's barrier problems only to κ_ε = JERK_KAPPA_EPS (its MODES entry)
JERK_KAPPA_EPS = 1e3
KAPPA_MU, THETA_MU = 0.2, 1.5
S_MAX = 100.0            # error scaling threshold
GAMMA_THETA, GAMMA_PHI, DELTA, S_THETA, S_PHI, ETA_PHI = 1e-5, 1e-8, 1.0, 1.1, 2.3, 1e-4
ALPHA_MIN = 1e-12        # smallest step of the line search before it gives up
MAX_SOC, KAPPA_SOC = 4, 0.99  # second-order corrections per step, and the decrease they need
DELTA_W_MIN, DELTA_W_FIRST, DELTA_W_MAX = 1e-20, 1e-4, 1e40
# the jerk mode's first δ_w (its MODES entry); in the line-search modes every decrease of
# μ forgets the last δ_w, so each barrier problem's first correction starts from here
JERK_DELTA_W_FIRST = 1e-8
DELTA_C = 1e-8           # dual regularisation where the matrix is singular
# a pivot below this share of the largest entry of its row is taken as zero: the factors
# of a nearly singular matrix (without pivoting) are worthless, so the matrix is
# regularised instead
PIVOT_REL = 1e-13
REFINE_STEPS = 3         # iterative refinement of each Newton solve (not of Mehrotra's affine
#                          predictor: it only sets the centring), at most, ...
REFINE_TOL = 1e-12       # ... until its residual is below this share of the right-hand side
SLACK_MOVE = 2.2e-16 ** 0.75  # Ipopt's slack_move: a gap kept at least this, relative

# tolerances of each option set (Ipopt's counterparts in ipopt.OPTION_SETS)
MODES = {
    # convex tol 1e-10: 1e-11 took 4 % more iterations at N = 200, 7 % at 800, 9 % at 3200
    # and 6 % more iteration work to 1e-4 (the ten test task kinds and ten bench tasks),
    # for T within 1.5e-10 of this one's; the bar against Ipopt is 1e-8, and 1e-9
    # missed it (a warm and a cold solve of one refined grid 2.1e-8 apart)
    "convex": {"mehrotra": True, "tol": 1e-10, "acceptable_tol": 1e-8,
               "bound_push": MEHROTRA_PUSH, "mu_start": MEHROTRA_MU_START},
    # the jerk method's start keeps BOUND_PUSH: its loose solution lays out the jerk grid,
    # and from MEHROTRA_PUSH's the jerk solves at N = 3200 took 48–90 iterations on the
    # first five bench tasks (47–50 from BOUND_PUSH's), the jerk T 7e-9 from Ipopt's on one
    # test task (7e-12)
    # tol 1e-8: the start lays out the jerk grid, and the jerk T follows the grid. From the
    # forward-backward guess (planners/convex.py) 1e-5 is reached in ~10 iterations, up to
    # 1.8e-5 short in T (off_centre_big_corner; the error bounds each term's
    # complementarity, not their sum), and the jerk T then ended 3.4e-8 from Ipopt's end to
    # end (6 bench tasks; Ipopt's own start to its 1e-6); at 1e-6 9.0e-8 on
    # off_centre_big_corner, at 1e-7 2e-8 on one of 15 bench tasks (its start 3.5e-6 short);
    # at 1e-8 at most 1.5e-10 on the 15 bench tasks and the ten test task kinds, in 14-17
    # iterations (23 velocity_bound; 19 from the guess before at 1e-5)
    # Without mu_start (MEHROTRA_MU_START): with it, on six bench tasks and the ten test
    # task kinds, its iterations fell (N = 200 259 -> 231, 800 290 -> 276, 1600 292 -> 278,
    # 3200 302 -> 277) and the jerk solves' stayed (391, 502, 647 -> 649), but at N = 3200
    # velocity_bound's failing first jerk attempt ran 81 iterations instead of 62 before
    # the fallback, and at N = 4800 it failed both fast option sets (five kinds of ten
    # handed to Ipopt instead of four)
    "convex_start": {"mehrotra": True, "tol": 1e-8, "acceptable_tol": 1e-4},
    # jerk: κ_ε JERK_KAPPA_EPS and the first δ_w JERK_DELTA_W_FIRST (each μ decrease forgets
    # the last δ_w in the line-search modes). Near the optimum at N = 3200 the b pivots fall
    # below PIVOT_REL and δ_w ~1e-7 is needed; δ_w from 1e-4 (or the last one of an earlier
    # barrier problem, /3 per iteration) slowed the last barrier problem to 11–26
    # iterations. First 16 bench tasks (new_tasks), jerk iterations, sum: N = 200
    # 306 -> 244, N = 800 419 -> 326 (12 tasks), N = 3200 1100 -> 773 (one failure of both
    # runs and Ipopt's 290 iterations, one restart left); N = 100 254 -> 264. κ_ε 100 / 300:
    # 3200 336 / 384 (8 tasks, 314 at 1e3), 300 erratic (57–63 on three tasks).
    # mu_init_intervals: mu_init × 200/N on grids of N > 200 intervals: the barrier's
    # weight against T grows with the bound terms, and at μ 1e-3 the N = 3200 solves first
    # slowed the trajectory down 2x (T 0.45 -> 1.0). N = 3200 (16 tasks) 773 -> 583 (the
    # restart gone), 580 at 3e-5, 672 at 1e-4, 675 at 1e-5; N = 800 flat over
    # 1e-3..2.5e-4 (330, 326), 355 at 1e-4; N = 200 1e-3 best (326; 366 at 3e-4, 416 at 3e-5)
    "jerk": {"mehrotra": False, "tol": 1e-11, "acceptable_tol": 1e-7, "mu_init": 1e-3,
             "mu_init_intervals": 200, "bound_push": LOW_PUSH, "restart_push": BOUND_PUSH,
             "kappa_eps": JERK_KAPPA_EPS, "delta_w_first": JERK_DELTA_W_FIRST},
    "jerk_fallback": {"mehrotra": False, "tol": 1e-11, "acceptable_tol": 1e-7,
                      "mu_init": 1e-1},
}
FRAME_LAYOUTS = 8         # Newton-matrix layouts whose run frames are kept (FastSolver)
ACCEPTABLE_ITER = 15     # iterations at the acceptable level before stopping there, or
                         # without improving on the best iterate at that level (a solve
                         # that reached ~1e-10 and then only rounds: that iterate is kept)
SCALING_GRADIENT = 100.0  # Ipopt's nlp_scaling_max_gradient
MULTIPLIER_INIT_MAX = 1e3  # least-squares equality multipliers larger than this: start at 0


# _block_pattern by the derivative Functions it reads (Block.derivatives, shared by the NLPs
# of every grid size); each entry holds them, so that their ids are never reused
_PATTERNS: dict = {}


def _block_pattern(d: dict) -> tuple:
    """The sparsity of one block's derivatives, the same for every N: the Jacobian's and
    the Hessian's (row, column) triplets, the pairs of Jacobian nonzeros in the same block
    row (the entries of J_Iᵀ D J_I: pair_p, pair_q, pair_r) and the objective gradient's
    rows (None without objective)."""
    hit = _PATTERNS.get(id(d))
    if hit is not None and hit[0] is d:
        return hit[1]
    jr, jc = (np.asarray(v, dtype=np.int64)
              for v in d["rows_jac"].sparsity_out(1).get_triplet())
    hr, hc = (np.asarray(v, dtype=np.int64) for v in d["hess"].sparsity_out(0).get_triplet())
    R = d["rows_jac"].sparsity_out(0).size1()
    pairs = [(a, b, r) for r in range(R) for ia, a in
             enumerate(np.flatnonzero(jr == r)) for b in np.flatnonzero(jr == r)[ia:]]
    pairs = tuple(np.array([x[k] for x in pairs], dtype=np.int64) for k in range(3))
    gr = None
    if "objective_grad" in d:
        gr, _ = (np.asarray(v, dtype=np.int64)
                 for v in d["objective_grad"].sparsity_out(1).get_triplet())
    out = (jr, jc, hr, hc, pairs, gr)
    for a in (jr, jc, hr, hc, *pairs, *(() if gr is None else (gr,))):
        a.flags.writeable = False
    if len(_PATTERNS) >= 256:
        _PATTERNS.clear()
    _PATTERNS[id(d)] = (d, out)
    return out


def _plan_numpy(tgt, n, forced, *attached):
    """The targets (< n) with terms, and the forced ones, grouped by their number
    of terms (then by target): grp = (count, targets) per group, tgt the targets,
    the attached arrays per term, each target's terms in their original order. A
    gather loop over one group has the same trip count for every target, which the
    branch predictor follows (varying counts mispredicted at about every target).
    The reference of kernel.plan, which builds the same arrays in C."""
    keep = tgt < n
    tgt = tgt[keep]
    order = np.argsort(tgt, kind="stable")
    count = np.bincount(tgt, minlength=n)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    has = count > 0
    has[forced] = True
    ent = np.flatnonzero(has)
    ent = ent[np.argsort(count[ent], kind="stable")]
    cnt = count[ent]
    first = np.repeat(start[ent] - (np.cumsum(cnt) - cnt), cnt) + np.arange(cnt.sum())
    terms = order[first]
    vals, lens = np.unique(cnt, return_counts=True)
    grp = np.stack([vals, lens], 1).ravel().astype(np.int64)
    return [grp, ent.astype(np.int64)] + [
        np.ascontiguousarray(a[keep][terms], dtype=np.int64) for a in attached]


def _plan(tgt, n, forced, *attached) -> list:
    """_plan_numpy's arrays, from the kernel where it is compiled."""
    out = K.plan(tgt, n, forced, *attached)
    return _plan_numpy(tgt, n, forced, *attached) if out is None else out


class _Blocks:
    """The compiled block functions of one structure and the index maps of its copies."""

    def __init__(self, nlp, lib):
        self.nlp = nlp
        self.items = []
        for blk in nlp.blocks:
            d = blk.derivatives
            jr, jc, hr, hc, pairs, gr = _block_pattern(d)
            it = {"fj": lib[d["rows_jac"].name()], "fh": lib[d["hess"].name()],
                  "fo": lib[d["objective_grad"].name()] if "objective_grad" in d else None,
                  "var": blk.var.T.copy(), "row": blk.row.T.copy(),
                  "param": blk.param.T.copy(), "R": blk.row.shape[0]}
            # global (row, var) of every Jacobian / Hessian nonzero of every copy: (n, nnz)
            it["J_row"] = np.ascontiguousarray(blk.row[jr].T)
            it["J_var"] = np.ascontiguousarray(blk.var[jc].T)
            it["H_i"], it["H_j"] = blk.var[hr].T.copy(), blk.var[hc].T.copy()
            it["pair_p"], it["pair_q"], it["pair_r"] = pairs
            if it["fo"] is not None:
                it["G_var"] = np.ascontiguousarray(blk.var[gr].T)
            it["rows_buf"] = np.zeros(it["row"].shape)
            flat = it["J_row"].ravel()
            order = np.argsort(flat, kind="stable")
            starts = np.flatnonzero(np.r_[True, np.diff(flat[order]) != 0])
            it["row_groups"] = (order, starts, flat[order][starts])
            self.items.append(it)


class _KKT:
    """The reduced Newton matrix of one structure and row/bound classification: the order
    of the unknowns (x and the equality multipliers, stage by stage), its half bandwidth
    and the flat band positions of every entry (a position past the end collects what
    belongs to nobody: entries of fixed unknowns, of rows that are not equalities)."""

    def __init__(self, blocks: _Blocks, eq: np.ndarray, ineq: np.ndarray, fixed: np.ndarray):
        nlp = blocks.nlp
        n_x, n_g = nlp.n_x, nlp.n_g
        self.eq, self.ineq, self.fixed = eq, ineq, fixed
        stage = np.asarray(nlp.stage, dtype=float)
        lo = np.full(n_g, np.inf)
        hi = np.full(n_g, -np.inf)
        for it in blocks.items:  # an equality row's multiplier comes after its unknowns
            st = stage[it["J_var"]]
            np.minimum.at(lo, it["J_row"].ravel(), st.ravel())
            np.maximum.at(hi, it["J_row"].ravel(), st.ravel())
        rows_e = np.flatnonzero(eq)
        keys = np.concatenate([stage, hi[rows_e]])
        kind = np.concatenate([np.zeros(n_x), np.ones(len(rows_e))])
        order = np.lexsort((np.arange(len(keys)), kind, keys))
        pos = np.empty(len(keys), dtype=np.int64)
        pos[order] = np.arange(len(keys))
        self.n = len(keys)
        self.pos_x = pos[:n_x]
        self.pos_e = np.full(n_g, -1, dtype=np.int64)
        self.pos_e[rows_e] = pos[n_x:]
        self.n_eq = len(rows_e)
        m = 0
        pairs = []
        for it in blocks.items:
            keep_h = ~(fixed[it["H_i"]] | fixed[it["H_j"]])
            pa, pb = it["J_var"][:, it["pair_p"]], it["J_var"][:, it["pair_q"]]
            keep_p = ~(fixed[pa] | fixed[pb]) & ineq[it["row"][:, it["pair_r"]]]
            keep_e = eq[it["J_row"]] & ~fixed[it["J_var"]]
            e_pos = np.where(keep_e, self.pos_e[it["J_row"]], 0)
            srcs = [(self.pos_x[it["H_i"]], self.pos_x[it["H_j"]], keep_h),
                    (self.pos_x[pa], self.pos_x[pb], keep_p),
                    (e_pos, self.pos_x[it["J_var"]], keep_e)]
            for a, b, keep in srcs:
                if keep.any():
                    m = max(m, int(np.max(np.abs(a - b)[keep])))
            pairs.append(srcs)
        self.m = m
        w = m + 1
        self.dump = self.n * w
        self.flat = []
        for srcs in pairs:
            flats = []
            for a, b, keep in srcs:
                hi_, lo_ = np.maximum(a, b), np.minimum(a, b)
                flats.append(np.ascontiguousarray(
                    np.where(keep, hi_ * w + (hi_ - lo_), self.dump).astype(np.int64)))
            self.flat.append(flats)
        free = ~fixed
        self._plans = None
        self.frames: dict = {}   # idle _Frames of runs on this layout, by bound terms
        self.diag_free = self.pos_x[free] * w
        self.diag_fixed = self.pos_x[fixed] * w
        self.diag_e = self.pos_e[rows_e] * w

    def plans(self, blocks: _Blocks) -> dict:
        """The kernel's gather plans (kernel.py, WS) and the layout of its value buffer: per
        block H (ncopy nnzH), J (ncopy nnzJ) and the J_Iᵀ D J_I pair products P (ncopy
        npair), one after the other. For each target of a scatter-add of the kernel (a band
        entry of K, an unknown of Jᵀy, a row of J u), the buffer indices of its terms in the
        scatter's order (a stable sort by target), so that the gathered sums are the same
        additions in the same order."""
        if self._plans is not None:
            return self._plans
        layout, off = [], 0
        k_tgt, k_src, j_src, j_row, j_var = [], [], [], [], []
        for it, (fh, fp, fe) in zip(blocks.items, self.flat):
            nc = it["row"].shape[0]
            sizes = {"H": fh.size, "J": it["J_row"].size, "P": fp.size}
            starts = {}
            for name in ("H", "J", "P"):
                starts[name] = off
                off += sizes[name]
            layout.append(starts)
            # the order of ws_prepare's scatters: H, then J_E, then the pairs, block by block
            k_tgt += [fh.ravel(), fe.ravel(), fp.ravel()]
            k_src += [starts[n] + np.arange(sizes[n]) for n in ("H", "J", "P")]
            j_src.append(starts["J"] + np.arange(sizes["J"]))
            j_row.append(it["J_row"].ravel())
            j_var.append(it["J_var"].ravel())
            assert it["J_row"].shape[0] == nc
        size = self.dump

        k_tgt, k_src = np.concatenate(k_tgt), np.concatenate(k_src)
        j_src, j_row, j_var = (np.concatenate(a) for a in (j_src, j_row, j_var))
        n_x, n_g = blocks.nlp.n_x, blocks.nlp.n_g
        # K: the entries without terms stay 0 from the allocation, except the diagonal
        # (ws_prepare adds to it); Jᵀy and J u: every target
        kg_grp, kg_tgt, kg_src = _plan(k_tgt, size, np.arange(self.n) * (self.m + 1), k_src)
        xg_grp, xg_tgt, xg_src, xg_row = _plan(j_var, n_x, np.arange(n_x), j_src, j_row)
        rg_grp, rg_tgt, rg_src, rg_col = _plan(j_row, n_g, np.arange(n_g), j_src, j_var)
        self._plans = {"layout": layout, "buf_size": off,
                       "kg_grp": kg_grp, "kg_tgt": kg_tgt, "kg_src": kg_src,
                       "xg_grp": xg_grp, "xg_tgt": xg_tgt, "xg_src": xg_src, "xg_row": xg_row,
                       "rg_grp": rg_grp, "rg_tgt": rg_tgt, "rg_src": rg_src, "rg_col": rg_col}
        return self._plans

    def assemble(self, band, items, H, J, D_rows, sig_free, delta_w, delta_c) -> np.ndarray:
        """The band matrix (n, m+1): block Hessians H, J_Iᵀ D J_I from the Jacobian values J
        and the row weights D_rows (per block (n, R)), the equality Jacobian, Σ on the
        diagonal of the free unknowns, the regularisations."""
        K = np.zeros(self.dump + 1)
        for it, (fh, fp, fe), Hb, Jb, Db in zip(items, self.flat, H, J, D_rows):
            band.scatter_add(fh, Hb, K)
            band.jdj(it["pair_p"], it["pair_q"], it["pair_r"], Jb, Db, fp, K)
            band.scatter_add(fe, Jb, K)
        K[self.diag_free] += sig_free + delta_w
        K[self.diag_fixed] = 1.0
        K[self.diag_e] -= delta_c
        return K[:-1].reshape(self.n, self.m + 1)


class _Eval:
    """One solve's numbers on a structure: parameters per copy and the evaluations of the
    scaled problem d_f f, d_g g (Ipopt's gradient-based scaling: every function whose
    gradient at the start exceeds SCALING_GRADIENT is scaled down to it)."""

    def __init__(self, blocks: _Blocks, p: np.ndarray, band):
        self.blocks, self.band = blocks, band
        self._p = p
        nlp = blocks.nlp
        self.n_x, self.n_g = nlp.n_x, nlp.n_g
        self.q = [np.ascontiguousarray(p[it["param"]]) for it in blocks.items]
        self.set_scale(1.0, np.ones(self.n_g))

    def set_scale(self, d_f, d_g):
        self.d_f, self.d_g = d_f, d_g
        self._per_block = None   # d_g per block row and per Jacobian entry, on first use

    def _scales(self):
        if self._per_block is None:
            items = self.blocks.items
            self._per_block = ([np.ascontiguousarray(self.d_g[it["row"]]) for it in items],
                               [self.d_g[it["J_row"]] for it in items])
        return self._per_block

    @property
    def _d_blk(self) -> list:
        """d_g of each block's rows, (ncopy, R) per block (gathered on first use: a run
        whose scaling is the identity never needs them)."""
        return self._scales()[0]

    @property
    def _dJ(self) -> list:
        """d_g of each block's Jacobian entries, (ncopy, nnzJ) per block."""
        return self._scales()[1]

    def set_scaling(self, x):
        """Scale f and every row of g from their gradients at x (evaluated here; _Run
        evaluates them in C and calls scale_from)."""
        self.set_scale(1.0, np.ones(self.n_g))
        _, _, grad, jac, _ = self.all(x, None)
        self.scale_from(grad, jac)

    def scale_from(self, grad, jac):
        """Scale f and every row of g from their unscaled gradient ∇f and Jacobian values
        per block (n, nnz)."""
        rmax = np.zeros(self.n_g)
        for it, J in zip(self.blocks.items, jac):
            # the largest |J| of each of the block's rows (no other block has them), from
            # the Jacobian entries grouped by row once per structure
            order, starts, rows = it["row_groups"]
            rmax[rows] = np.maximum.reduceat(np.abs(J).ravel()[order], starts)
        self.scale_from_rows(grad, rmax)

    def scale_from_rows(self, grad, rmax):
        """scale_from with the largest |J| of each row given (rmax, n_g; kernel.py's
        ws_row_max)."""
        gmax = float(np.max(np.abs(grad), initial=0.0))
        d_f = min(1.0, SCALING_GRADIENT / gmax) if gmax > 0 else 1.0
        d_g = np.where(rmax > SCALING_GRADIENT, SCALING_GRADIENT / np.maximum(rmax, 1e-300),
                       1.0)
        self.set_scale(d_f, d_g)

    def fg(self, x):
        f, g = 0.0, np.empty(self.n_g)
        for it, q, d in zip(self.blocks.items, self.q, self._d_blk):
            z = x[it["var"]]
            rows, _ = it["fj"](z, q)
            g[it["row"]] = rows * d
            if it["fo"] is not None:
                f += float(np.sum(it["fo"](z, q)[0]))
        return self.d_f * f, g

    def all(self, x, y):
        """f, g, ∇f, the Jacobian values per block (n, nnz) and, with multipliers y, the
        Hessian values of the Lagrangian f + yᵀ g per block (n, nnzH), all scaled."""
        f, g, grad = 0.0, np.empty(self.n_g), np.zeros(self.n_x)
        jac, hess = [], []
        for it, q, d, dJ in zip(self.blocks.items, self.q, self._d_blk, self._dJ):
            z = x[it["var"]]
            rows, J = it["fj"](z, q)
            g[it["row"]] = rows * d
            J *= dJ
            jac.append(J)
            if it["fo"] is not None:
                fo, go = it["fo"](z, q)
                f += float(np.sum(fo))
                go *= self.d_f
                self.band.scatter_add(it["G_var"], go, grad)
            if y is not None:
                lam = np.ascontiguousarray(y[it["row"]] * d)
                (H,) = it["fh"](z, q, lam, np.full(1, self.d_f))
                hess.append(H)
        return self.d_f * f, g, grad, jac, hess

    def all_into(self, x, y, g, grad, jac, hess) -> float:
        """As all(), into the arrays g (n_g,), grad (n_x,) and the per-block Jacobian and
        Hessian value arrays; returns f."""
        f = 0.0
        grad[:] = 0.0
        for it, q, d, dJ, J, H in zip(self.blocks.items, self.q, self._d_blk, self._dJ,
                                      jac, hess):
            z = x[it["var"]]
            it["fj"].into([it["rows_buf"], J], z, q)
            g[it["row"]] = it["rows_buf"] * d
            J *= dJ
            if it["fo"] is not None:
                fo, go = it["fo"](z, q)
                f += float(np.sum(fo))
                go *= self.d_f
                self.band.scatter_add(it["G_var"], go, grad)
            lam = np.ascontiguousarray(y[it["row"]] * d)
            it["fh"].into([H], z, q, lam, np.full(1, self.d_f))
        return self.d_f * f

    def jt(self, jac, v):
        """Jᵀ v (n_x,) for v (n_g,)."""
        out = np.zeros(self.n_x)
        for it, J in zip(self.blocks.items, jac):
            self.band.tmv(it["J_row"], it["J_var"], J, v, out)
        return out

    def jv(self, jac, u):
        """J u (n_g,) for u (n_x,)."""
        out = np.zeros(self.n_g)
        for it, J in zip(self.blocks.items, jac):
            self.band.mv(it["J_row"], it["J_var"], J, u, out)
        return out


class FastSolver:
    """The structure-exploiting interior-point solver (module docstring). One instance
    compiles each structure's block functions once and keeps its Newton-matrix layout."""

    name = "fast"

    def __init__(self):
        self._libs: dict = {}
        self._blocks: dict = {}
        self._kkts: dict = {}
        self._framed: OrderedDict = OrderedDict()   # the layouts holding idle frames, LRU
        self.band = K.band()

    @property
    def available(self) -> bool:
        """Whether its C kernel could be compiled (it needs a C compiler, and
        DIAMOND_OCP_NO_COMPILE unset): the iteration's linear algebra has no other form."""
        return bool(K.compiled_library().compiled)

    def _structure(self, nlp):
        if nlp.key not in self._blocks:
            kind = nlp.key[0]
            shapes_key = (kind,) + tuple(nlp.key[2:])
            if shapes_key not in self._libs:
                funs = []
                for blk in nlp.blocks:
                    funs += list(blk.derivatives.values())
                self._libs[shapes_key] = CompiledLibrary(f"diamond_nlp_{kind}", funs)
            self._blocks[nlp.key] = _Blocks(nlp, self._libs[shapes_key])
        return self._blocks[nlp.key]

    def _kkt(self, blocks, eq, ineq, fixed):
        key = (blocks.nlp.key, np.packbits(eq).tobytes(), np.packbits(ineq).tobytes(),
               np.packbits(fixed).tobytes())
        if key not in self._kkts:
            self._kkts[key] = _KKT(blocks, eq, ineq, fixed)
        return self._kkts[key]

    def solve(self, nlp, data, option_set: str = "convex", max_iter: int = 3000,
              warm=None, observer=None) -> Solution:
        """Solve; warm: None, or the solution of the same task data.x0 comes from (a
        Solution on this grid, a warm.WarmPoint or a Result moved onto it): the solve then
        starts warm (WARM_PUSH, WARM_MU, WARM_MU_BARRIER), and where that fails, cold;
        observer: None or observer(iteration, objective), called every iteration (the
        iterations then run in Python, _Run._iterate_python); an observer with a method
        watch(reader) is given reader() -> (iteration, objective) of each run's C loop
        instead, to read from another thread while the loop runs."""
        t0 = time.perf_counter()
        mode = MODES[option_set]
        blocks = self._structure(nlp)
        fixed = data.lbx == data.ubx
        # rows of fixed unknowns only are constants: left out (their multipliers would be
        # undetermined)
        depends = np.zeros(nlp.n_g, dtype=bool)
        for it in blocks.items:
            depends[it["J_row"].ravel()[~fixed[it["J_var"]].ravel()]] = True
        eq = np.isfinite(data.lbg) & (data.lbg == data.ubg) & depends
        ineq = ~eq & (np.isfinite(data.lbg) | np.isfinite(data.ubg)) & depends
        kkt = self._kkt(blocks, eq, ineq, fixed)
        restart = None
        warm_start = warm is not None
        if warm_start:
            status, x, f, iters, message, lam = self._run(kkt, blocks, data, mode, max_iter,
                                                          observer, warm=True)
            if not status.ok:
                # a warm start that did not converge: the cold start with the iterations left
                restart = {"first_message": message, "first_iterations": max(iters, 0),
                           "warm": True}
                status, x, f, more, message, lam = self._run(
                    kkt, blocks, data, mode, max(max_iter - max(iters, 0), 1), observer)
                iters = max(iters, 0) + more
                message = (f"{message} (cold after a warm start failed after "
                           f"{restart['first_iterations']} iterations: "
                           f"{restart['first_message']})")
        else:
            status, x, f, iters, message, lam = self._run(kkt, blocks, data, mode, max_iter,
                                                          observer, mode.get("bound_push"))
        if status == Status.FAILED and not mode["mehrotra"] and iters < max_iter:
            # the line-search mode's failures: once more from the start, pushed by the
            # mode's restart_push (default LOW_PUSH) inside the bounds, with the iterations
            # left
            iters = max(iters, 0)
            push = mode.get("restart_push", LOW_PUSH)
            restart = {"first_message": message, "first_iterations": iters,
                       "bound_push": push}
            status, x, f, more, message, lam = self._run(
                kkt, blocks, data, mode, max_iter - iters, observer, push)
            iters += more
            message = (f"{message} (restarted with bound_push {push:g} after "
                       f"{restart['first_iterations']} iterations: {restart['first_message']})")
        lam_g, lam_x = lam if lam is not None else (None, None)
        return Solution(status=status, x=x, f=f, iterations=iters, message=message,
                        solver=self.name, lam_g=lam_g, lam_x=lam_x,
                        stats={"time": time.perf_counter() - t0, "bandwidth": kkt.m,
                               "kkt_size": kkt.n, "restart": restart,
                               "warm": warm_start})

    @staticmethod
    def frame(kkt, ev, idx, sgn, fixed) -> _Frame:
        """An idle frame of this layout and bound terms, zeroed, or a new one."""
        idle = kkt.frames.get(_Frame.key_of(idx, sgn))
        if idle:
            fr = idle.pop()
            fr.zero()
            return fr
        return _Frame(kkt, ev, idx, sgn, fixed)

    def give_back(self, fr: _Frame) -> None:
        """Keep fr for the next run on its layout; only the FRAME_LAYOUTS layouts used last
        keep theirs (a frame of the jerk NLP at N ~ 700 holds ~4 MB, and the refinement
        meets a new grid size at about every task)."""
        kkt = fr.kkt
        kkt.frames.setdefault(fr.key, []).append(fr)
        self._framed.pop(id(kkt), None)   # (re)inserted last; each step one dict operation,
        self._framed[id(kkt)] = kkt       # so runs in other threads cannot break it
        while len(self._framed) > FRAME_LAYOUTS:
            try:
                _, old = self._framed.popitem(last=False)
            except KeyError:
                break
            old.frames.clear()

    def _run(self, kkt, blocks, data, mode, max_iter, observer, push=None,
             warm: bool = False):
        """One interior-point run from data.x0, pushed inside the bounds by push (Ipopt's
        bound_push and bound_frac; default the mode's bound_push, else BOUND_PUSH and
        BOUND_FRAC), or with warm=True as a warm start (WARM_PUSH, WARM_MU): its
        outcome (status, x, f, iterations, message, (lam_g, lam_x))."""
        ev = _Eval(blocks, data.p, self.band)
        if push is None:
            push = mode.get("bound_push")
        pf = {} if push is None else {"push": push, "frac": push}
        if warm:
            pf = {"push": WARM_PUSH, "frac": WARM_PUSH, "warm": True}
        run = None
        try:
            with np.errstate(all="ignore"):
                run = _Run(self, kkt, ev, data, mode, max_iter, observer, **pf)
                return run.run()   # its arrays are copies: the frame can go back
        except _Failure as exc:
            return (Status.FAILED, exc.x, float("nan"), exc.iterations, str(exc), None)
        finally:
            if run is not None:
                self.give_back(run.frame)



class _Failure(Exception):
    def __init__(self, message, x, iterations):
        super().__init__(message)
        # a copy: x is a view into the run's frame, which the next run reuses
        self.x, self.iterations = np.array(x, dtype=float), iterations


# the failures' messages (both loops of _Run)
MSG_NAN_FG = "the functions returned NaN or inf"
MSG_NAN_K = "the Newton matrix holds NaN or inf"
MSG_INERTIA = "no inertia correction gave a descent direction"
MSG_BLOCK = "a block function failed (code {})"
# what the line searches of a run did (_Run.ls_counts, both loops; for the tests):
# second-order corrections tried and taken, tiny steps taken, trial points, and the
# factorisations of the inertia correction
_LS_COUNTS = ("n_soc", "n_soc_taken", "n_tiny", "n_trial", "n_factor")
MSG_LINESEARCH = ("the line search found no acceptable step (a restoration phase would "
                  "be needed)")


class _Frame:
    """What a run on one structure and bound pattern allocates: the state and scratch
    arrays, the block buffers and the C workspace pointing at them (kernel.fill), built
    once. A run takes a frame from its solver's pool (FastSolver.frame) and gives it back
    at its end, so two runs at the same time never share one; its state arrays are zeroed
    when it is taken, so a run starts from the same numbers as with fresh arrays (those
    every run writes before it reads them are left as they are: zero). Pointing the
    workspace at ~50 arrays and planning the blocks cost ~0.6 ms a run at N = 200."""

    def __init__(self, kkt, ev, idx, sgn, fixed):
        n_x, n_g = ev.n_x, ev.n_g
        self.kkt, self.key = kkt, _Frame.key_of(idx, sgn)
        nv = n_x + n_g
        nt, nk, w = len(idx), kkt.n, kkt.m + 1
        z = np.zeros
        self.a = {"v": z(nv), "y": z(n_g), "w": z(nt), "gap": z(nt), "g": z(n_g),
                  "grad": z(n_x), "Jty": z(n_x), "b_eq": z(n_g),
                  "K": z(nk * w + 1), "A": z(nk * w), "tiny": z(nk), "sig": z(nv),
                  "sig_s": z(n_g), "D": z(n_g), "inv_gap": z(nt), "inv_sig_s": z(n_g),
                  "rhs": z(nk), "sol": z(nk), "res": z(nk),
                  "tx": z(n_x), "tg": z(n_g), "rb": z(nv), "c": z(n_g),
                  "dv": z(nv), "dy": z(n_g), "dw": z(nt), "dgap": z(nt), "mu": z(nt)}
        self.bnd = z(nt)
        self.blocks = []

        def address(colfun):
            return None if colfun is None else ctypes.cast(colfun._cfun, ctypes.c_void_p).value

        plans = kkt.plans(ev.blocks)
        self.buf = z(plans["buf_size"])

        def view(start, shape):
            return self.buf[start:start + shape[0] * shape[1]].reshape(shape)

        for it, q, (fh, fp, fe), lay in zip(ev.blocks.items, ev.q, kkt.flat,
                                            plans["layout"]):
            nc, R = it["row"].shape
            nz = it["var"].shape[1]
            ng = it["G_var"].shape[1] if it["fo"] is not None else 0
            self.blocks.append({
                "ncopy": nc, "R": R, "nnzJ": it["J_row"].shape[1], "nnzH": fh.shape[1],
                "npair": len(it["pair_p"]), "J_row": it["J_row"], "J_var": it["J_var"],
                "row": it["row"], "flatH": fh, "flatE": fe, "flatP": fp, "pp": it["pair_p"],
                "pq": it["pair_q"], "pr": it["pair_r"],
                "J": view(lay["J"], (nc, it["J_row"].shape[1])),
                "H": view(lay["H"], (nc, fh.shape[1])), "P": view(lay["P"], (nc, fp.shape[1])),
                "Drow": z((nc, R)), "fj": address(it["fj"]), "fo": address(it["fo"]),
                "fh": address(it["fh"]), "nz": nz, "nq": q.shape[1], "ngrad": ng,
                "var": it["var"], "G_var": it["G_var"] if ng else None,
                # the run's numbers: none kept here (set_data points the workspace at each
                # run's own before anything reads them)
                "q": None, "d_blk": None, "dJ": None,
                "zb": z((nc, nz)), "rows": z((nc, R)), "lam": z((nc, R)),
                "gob": z((nc, ng)) if ng else None, "fob": z(nc) if ng else None})
        self.ws = K.Workspace()
        free = ~fixed
        sizes = {"n_x": n_x, "n_g": n_g, "nv": nv, "nterm": nt, "n_kkt": nk,
                 "m": kkt.m, "nb": len(self.blocks), "n_free": int(free.sum()),
                 "n_fixed": int(fixed.sum()), "n_e": kkt.n_eq}
        arrays = dict(self.a, idx=idx, sgn=sgn, bnd=self.bnd, pos_x=kkt.pos_x,
                      pos_e=np.where(kkt.pos_e >= 0, kkt.pos_e, 0),
                      free_idx=np.flatnonzero(free),
                      diag_free=kkt.diag_free, diag_fixed=kkt.diag_fixed, diag_e=kkt.diag_e,
                      eq=kkt.eq, ineq=kkt.ineq, fixed=fixed, buf=self.buf,
                      **{k: v for k, v in plans.items() if k not in ("layout", "buf_size")})
        self._keep = K.fill(self.ws, arrays, self.blocks, sizes, PIVOT_REL, REFINE_STEPS,
                            REFINE_TOL, SLACK_MOVE)
        self.ls = None   # the line-search C loop's scratch (_iterate_c_ls), made on first use
        self._ones = None   # set_data's unit scaling, made on first use

    @staticmethod
    def key_of(idx, sgn) -> tuple:
        """A frame serves runs on one Newton-matrix layout (its _KKT keeps them) with the
        same bound terms."""
        return idx.tobytes(), sgn.tobytes()

    # what zero() leaves as it is, because every run writes it before it reads it: the
    # Newton matrix K (its entries off the gather plan stay the 0 of the allocation, those
    # on it are assigned by every assembly before the diagonal is added to) and its factor
    # A (floor_copy copies all of K into it before every factorisation), both in ``a``;
    # and, outside ``a``, the value buffer (the block J and H, written by each evaluation
    # before an assembly reads them, H zeroed by the least squares' assembly, which has
    # none; the pair products written by each assembly) and the blocks' scratch (gathered
    # unknowns and multipliers, the functions' outputs, the row weights). About half of a
    # frame's numbers: ~0.2 ms of a new jerk task at N = 200, the same bits
    # (tests/test_fast.py fills them with NaN between runs)
    _WRITTEN_FIRST = ("K", "A")

    def zero(self) -> None:
        for name, arr in self.a.items():
            if name not in self._WRITTEN_FIRST:
                arr.fill(0.0)
        self.bnd.fill(0.0)

    def set_data(self, ev, unscaled: bool = False) -> list:
        """The workspace pointed at this run's parameters and scaling (ev), or with
        unscaled=True at its parameters and no scaling (the frame's own arrays of ones);
        returns them (keep them alive while the run lasts)."""
        keep = []
        if unscaled and self._ones is None:
            self._ones = [(np.ones(blk["row"].shape), np.ones(blk["J_row"].shape))
                          for blk in self.blocks]
        scales = self._ones if unscaled else zip(ev._d_blk, ev._dJ)
        for b, (q, (d_blk, dJ)) in enumerate(zip(ev.q, scales)):
            for name, arr in (("q", q), ("d_blk", d_blk), ("dJ", dJ)):
                arr = np.ascontiguousarray(arr, dtype=np.float64)
                keep.append(arr)
                getattr(self.ws, name)[b] = arr.ctypes.data
        self.ws.d_f = 1.0 if unscaled else ev.d_f
        return keep


class _Run:
    """One interior-point run. The unknowns and slacks are v = (x, s) (s has an entry per
    row of g, used on the inequality rows); every finite bound is a term k with the index
    idx[k] into v, a sign sgn[k] (+1 lower, −1 upper), the value bnd[k], its gap
    sgn (v[idx] − bnd) > 0 and its multiplier w[k] ≥ 0. The state lives in arrays that a C
    workspace (kernel.py) points to; they are updated in place."""

    # the iterations in C (_iterate_c, _iterate_c_ls) where no observer watches them;
    # False: in Python (_iterate_python, the reference the tests compare with)
    c_loop = True

    def __init__(self, solver, kkt, ev, data, mode, max_iter, observer=None,
                 push: float = BOUND_PUSH, frac: float = BOUND_FRAC, warm: bool = False):
        self.kkt, self.ev, self.mode, self.max_iter = kkt, ev, mode, max_iter
        self.observer = observer
        self.push, self.frac = push, frac
        self.warm = warm
        # the barrier parameter a line-search run starts with (mu_init, less on grids of more
        # than mu_init_intervals intervals: MODES)
        self.mu0 = WARM_MU_BARRIER if warm else mode.get("mu_init", 0.1)
        if not warm and "mu_init_intervals" in mode and getattr(data, "grid", None) is not None:
            self.mu0 *= min(1.0, mode["mu_init_intervals"] / max(len(data.grid) - 1, 1))
        self.band = solver.band
        self.C = K.library()
        n_x, n_g = ev.n_x, ev.n_g
        self.n_x = n_x
        fixed = kkt.fixed
        lx, ux = data.lbx.astype(float), data.ubx.astype(float)
        x = self._push(np.asarray(data.x0, dtype=float).copy(), lx, ux,
                       np.isfinite(lx) & ~fixed, np.isfinite(ux) & ~fixed, push, frac)
        x[fixed] = lx[fixed]
        # the bound terms (which bounds are finite does not depend on the scaling, d > 0)
        terms = [(np.flatnonzero(np.isfinite(lx) & ~fixed), 1.0),
                 (np.flatnonzero(np.isfinite(ux) & ~fixed), -1.0),
                 (np.flatnonzero(kkt.ineq & np.isfinite(data.lbg)), 1.0),
                 (np.flatnonzero(kkt.ineq & np.isfinite(data.ubg)), -1.0)]
        self.idx = np.concatenate([terms[0][0], terms[1][0], n_x + terms[2][0],
                                   n_x + terms[3][0]]).astype(np.int64)
        self.sgn = np.concatenate([np.full(len(t[0]), t[1]) for t in terms])
        self.nv = n_x + n_g
        self.free = ~fixed
        # the arrays and the C workspace of this structure and bound pattern (a frame of the
        # solver's pool, zeroed: the same start as fresh arrays), with this run's numbers
        self.frame = solver.frame(kkt, ev, self.idx, self.sgn, fixed)
        fr = self.frame
        self.a, self.blocks, self.buf, self.ws = fr.a, fr.blocks, fr.buf, fr.ws
        self.a["v"][:n_x] = x
        self._f = ctypes.c_double(0.0)
        self._scale(ev)
        d = ev.d_g
        ls, us = data.lbg * d, data.ubg * d
        bounds = (lx, ux, ls, us)
        fr.bnd[:] = np.concatenate([bounds[i][t[0]] for i, t in enumerate(terms)])
        self.bnd = fr.bnd   # ws_update moves a bound whose gap is lost in its digits
        self.lo_s = np.where(kkt.ineq, ls, -np.inf)
        self.hi_s = np.where(kkt.ineq, us, np.inf)
        self.a["b_eq"][:] = np.where(kkt.eq, ls, 0.0)
        self.b_eq = self.a["b_eq"]
        self._neg = ctypes.c_longlong(0)
        self._ap, self._ad = ctypes.c_double(0.0), ctypes.c_double(0.0)
        self._err = np.zeros(5)
        self._accepted = None   # (μ, θ, φ) of the trial point the last step accepted
        self.ls_counts = None   # what the loop did (_LS_COUNTS), set by the loops
        self._g_trial = np.zeros(n_g)

    def _scale(self, ev):
        """Ipopt's gradient-based scaling (_Eval.scale_from) from ∇f and the Jacobian at
        the start x (in v), evaluated in C without scaling; the workspace then points at
        the scaled problem's numbers (the same bits as _Eval.set_scaling: the same block
        functions, ∇f summed in the same order, the Jacobian times 1)."""
        self._keep = self.frame.set_data(ev, unscaled=True)
        a = self.a
        flag = self.C["ws_evaluate"](ctypes.byref(self.ws), a["v"].ctypes.data,
                                     a["g"].ctypes.data, ctypes.byref(self._f), 1, 0)
        if flag:
            raise _Failure(MSG_BLOCK.format(flag), a["v"][:self.n_x], -1)
        rmax = np.empty(ev.n_g)   # ev.scale_from's row maxima, in C (~0.15 ms a jerk run)
        self.C["ws_row_max"](ctypes.byref(self.ws), rmax.ctypes.data)
        ev.scale_from_rows(a["grad"], rmax)
        # where every factor is 1 (the convex NLP's rows come in units of their bounds: on
        # every test task), this evaluation is the scaled problem's, bit for bit: the start
        # takes g, ∇f and J from it instead of evaluating again (~40 µs at N = 200)
        self._at_start = ev.d_f == 1.0 and not np.any(ev.d_g != 1.0)
        if not self._at_start:
            self._keep = self.frame.set_data(ev)

    @staticmethod
    def _push(v, lo, hi, has_lo, has_hi, push=BOUND_PUSH, frac=BOUND_FRAC):
        """v moved inside its bounds as Ipopt's bound_push / bound_frac do."""
        both = has_lo & has_hi
        rng = np.where(both, hi - lo, np.inf)
        pl = np.minimum(push * np.maximum(1.0, np.abs(lo)), frac * rng)
        pu = np.minimum(push * np.maximum(1.0, np.abs(hi)), frac * rng)
        v = np.where(has_lo, np.maximum(v, lo + pl), v)
        v = np.where(has_hi, np.minimum(v, hi - pu), v)
        return v

    # --- evaluation and errors ------------------------------------------------------------

    def gap(self, v):
        return self.sgn * (v[self.idx] - self.bnd)

    def evaluate(self, hess: bool = True):
        """f, g, ∇f, Jacobians, Hessians (unless hess=False), Jᵀy and the gaps at the
        current point (C)."""
        a = self.a
        flag = self.C["ws_evaluate"](ctypes.byref(self.ws), a["v"].ctypes.data,
                                     a["g"].ctypes.data, ctypes.byref(self._f), 1, int(hess))
        if flag:
            raise _Failure(MSG_BLOCK.format(flag), a["v"][:self.n_x], -1)
        self.f = self._f.value

    def fg(self, v):
        """(f, g) at the point v (scaled), g a new array; NaN, NaN where a block function
        fails there (the blocks before it have written their rows: none is kept)."""
        g = np.empty(self.ev.n_g)
        flag = self.C["ws_evaluate"](ctypes.byref(self.ws), v.ctypes.data, g.ctypes.data,
                                     ctypes.byref(self._f), 0, 0)
        if flag:
            g.fill(np.nan)
            return np.nan, g
        return self._f.value, g

    def errors(self, mu):
        """(E_μ, dual infeasibility, primal infeasibility, complementarity), Ipopt's error."""
        e = self._err
        self.C["ws_errors"](ctypes.byref(self.ws), mu, e.ctypes.data)
        return self._error_of(*e)

    def errors_again(self, mu):
        """errors(mu) at the point of the last errors() call: only the complementarity
        depends on μ (max |w gap − μ|, as ws_errors computes it)."""
        a = self.a
        comp = float(np.max(np.abs(a["w"] * a["gap"] - mu), initial=0.0))
        dual, primal, _, ysum, zsum = self._err
        return self._error_of(dual, primal, comp, ysum, zsum)

    def _error_of(self, dual, primal, comp, ysum, zsum):
        n_z = max(len(self.idx), 1)
        s_d = max(S_MAX, (ysum + zsum) / (self.ev.n_g + n_z)) / S_MAX
        s_c = max(S_MAX, zsum / n_z) / S_MAX
        return max(dual / s_d, primal, comp / s_c), dual, primal, comp

    def residual(self, v, g):
        """g_E − b_E on the equality rows, g_I − s on the inequality rows, 0 elsewhere."""
        kkt = self.kkt
        return np.where(kkt.eq, g - self.b_eq, np.where(kkt.ineq, g - v[self.n_x:], 0.0))

    # --- the Newton step (kernel.py) ------------------------------------------------------

    def factor(self, delta_w, delta_c):
        if self.ls_counts is not None:
            self.ls_counts["n_factor"] += 1
        status = self.C["ws_prepare"](ctypes.byref(self.ws), delta_w, delta_c,
                                      ctypes.byref(self._neg))
        return int(status), int(self._neg.value)

    def factor_with_inertia(self, state):
        """Factor with inertia correction (Ipopt §3.1): δ_w grows until the matrix has
        exactly n_eq negative pivots; δ_c where it is singular. While the corrections go on
        (the last factorisation needed a δ_w > 0), the trials without δ_w are skipped and δ_c
        is the last one's: measured on six bench tasks (jerk, N = 200–3200), every such
        trial failed, so the iterates are the same and the jerk factorisations fewer
        (N = 1600 361 -> 269, 3200 344 -> 262 for 230 and 222 iterations)."""
        delta_c = 0.0
        if state.get("needed") and state["dw_last"] > 0.0:
            delta_c = state["dc_last"]
        else:
            status, neg = self.factor(0.0, delta_c)
            if status == -2:
                raise _Failure(MSG_NAN_K, self.a["v"][:self.n_x], state["it"])
            if status > 0:
                delta_c = DELTA_C
                status, neg = self.factor(0.0, delta_c)
            if status == 0 and neg == self.kkt.n_eq:
                state["needed"] = False
                return
        first = state["dw_last"] == 0.0
        dw = (self.mode.get("delta_w_first", DELTA_W_FIRST) if first
              else max(DELTA_W_MIN, state["dw_last"] / 3))
        while dw <= DELTA_W_MAX:
            status, neg = self.factor(dw, delta_c)
            if status == -2:
                raise _Failure(MSG_NAN_K, self.a["v"][:self.n_x], state["it"])
            if status > 0 and delta_c == 0.0:
                delta_c = DELTA_C
                continue
            if status == 0 and neg == self.kkt.n_eq:
                state.update(dw_last=dw, dc_last=delta_c, needed=True)
                return
            dw *= 100.0 if first else 8.0
        raise _Failure(MSG_INERTIA, self.a["v"][:self.n_x], state["it"])

    def direction(self, mu, c=None, copy: bool = True, refine: bool = True) -> dict | None:
        """The Newton step for the complementarity targets mu (per bound term); c: the
        constraint residuals to remove (default those at the point); refine: the solve
        refined against the matrix (REFINE_STEPS at most). A copy, or None with copy=False
        (then last_direction() has it)."""
        a = self.a
        a["mu"][:] = mu
        if c is not None:
            a["c"][:] = c
        self.C["ws_direction"](ctypes.byref(self.ws), 0 if c is None else 1, int(refine))
        if copy:
            return {k: a["d" + k].copy() for k in ("v", "y", "w", "gap")}
        return None

    def last_direction(self) -> dict:
        """The arrays of the last direction (not copies: the next one overwrites them)."""
        a = self.a
        return {k: a["d" + k] for k in ("v", "y", "w", "gap")}

    def alphas(self, d, tau):
        """Fraction to the boundary for the primal (gaps) and the dual (w) step of the
        direction d (the last one computed unless d is a copy of another)."""
        a = self.a
        if d["gap"] is not a["dgap"]:
            a["dgap"][:] = d["gap"]
            a["dw"][:] = d["w"]
        self.C["ws_alphas"](ctypes.byref(self.ws), tau, ctypes.byref(self._ap),
                            ctypes.byref(self._ad))
        return self._ap.value, self._ad.value

    # --- the iteration ------------------------------------------------------------------

    def start(self):
        if self.warm:
            return self.start_warm()
        a, kkt = self.a, self.kkt
        # g, J and ∇f at x (the slacks start at g; the least squares need J and ∇f only:
        # no Hessian, and the gaps are evaluated again below with the slacks in place),
        # unless the scaling's evaluation left them (_scale)
        if not self._at_start:
            self.evaluate(hess=False)
        lo, hi = self.lo_s, self.hi_s
        a["v"][self.n_x:] = np.where(kkt.ineq, self._push(a["g"], lo, hi, np.isfinite(lo),
                                                          np.isfinite(hi), self.push,
                                                          self.frac), 0.0)
        mu_start = self.mode.get("mu_start")
        if mu_start is None:
            a["w"][:] = 1.0
        else:   # on the central path at μ = mu_start (MEHROTRA_MU_START)
            a["w"][:] = mu_start / self.gap(a["v"])
        y = self.least_squares_multipliers()
        if y is not None and np.max(np.abs(y), initial=0.0) <= MULTIPLIER_INIT_MAX:
            a["y"][:] = y
        self.evaluate()   # the Hessian at y (and ws_ls_multipliers zeroed the one in buf)

    def start_warm(self):
        """The warm start: x = data.x0 (pushed WARM_PUSH inside its bounds in __init__),
        the slacks at g(x) pushed as far inside theirs, every bound multiplier μ / gap
        (WARM_MU, or WARM_MU_BARRIER in the line-search mode), the equality multipliers
        0."""
        a, kkt, n_x = self.a, self.kkt, self.n_x
        g = a["g"] if self._at_start else self.fg(a["v"])[1]   # g at x (_scale, start)
        lo, hi = self.lo_s, self.hi_s
        a["v"][n_x:] = np.where(kkt.ineq, self._push(g, lo, hi, np.isfinite(lo),
                                                          np.isfinite(hi), self.push,
                                                          self.frac), 0.0)
        a["y"][:] = 0.0
        mu = WARM_MU if self.mode["mehrotra"] else WARM_MU_BARRIER
        a["w"][:] = mu / (self.sgn * (a["v"][self.idx] - self.bnd))
        self.evaluate()

    def least_squares_multipliers(self):
        """y minimising the dual infeasibility at the start (Ipopt's constraint multiplier
        initialisation), or None: _least_squares_numpy's formulas in one C call
        (kernel.py, ws_ls_multipliers; ~0.45 -> ~0.05 ms at N = 200), to the bit. It sets the
        block Hessian values to 0: evaluate() after it."""
        y = np.empty(self.ev.n_g)
        flag = self.C["ws_ls_multipliers"](ctypes.byref(self.ws), y.ctypes.data)
        return None if flag else y

    def _least_squares_numpy(self):
        """least_squares_multipliers in numpy: the Newton system with W = 0, Σ = I and no
        constraint residuals (the reference of the tests)."""
        a, kkt, ev, n_x = self.a, self.kkt, self.ev, self.n_x
        D = np.where(kkt.ineq, 1.0, 0.0)
        items = ev.blocks.items
        Db = [np.ascontiguousarray(D[it["row"]]) for it in items]
        J = [b["J"] for b in self.blocks]
        zeros = [np.zeros_like(b["H"]) for b in self.blocks]
        Kb = kkt.assemble(self.band, items, zeros, J, Db, np.ones(int(self.free.sum())),
                          0.0, 0.0)
        A = Kb.copy()
        status, neg = self.band.ldl(A, _pivot_floor(Kb))
        if status != 0 or neg != kkt.n_eq:
            return None
        zv = np.bincount(self.idx, weights=-self.sgn * a["w"], minlength=self.nv)
        b_x = -(a["grad"] + zv[:n_x])
        b_s = np.where(kkt.ineq, -zv[n_x:], 0.0)
        rx = b_x + ev.jt(J, b_s)
        rx[kkt.fixed] = 0.0
        rhs = np.zeros(kkt.n)
        rhs[kkt.pos_x] = rx
        sol = self.band.solve(A, rhs.copy())
        wx = sol[kkt.pos_x]
        wx[kkt.fixed] = 0.0
        y = np.zeros(ev.n_g)
        y[kkt.eq] = sol[kkt.pos_e[kkt.eq]]
        y = np.where(kkt.ineq, ev.jv(J, wx) - b_s, y)
        return y if np.all(np.isfinite(y)) else None

    def run(self):
        """The iterations; the best iterate at the acceptable level is returned as
        acceptable where the solve stalls or fails after it."""
        self.best, self.it = None, 0
        try:
            return self._iterate()
        except _Failure:
            if self.best is None:
                raise
            return self._best()

    def _best(self):
        """The best acceptable iterate, with the iterations done in all."""
        status, x, f, _, message, lam = self.best
        return status, x, f, self.it, message, lam

    def _iterate(self):
        self.start()
        if self.c_loop and (self.observer is None or hasattr(self.observer, "watch")):
            if self.mode["mehrotra"]:
                return self._iterate_c()
            return self._iterate_c_ls()
        return self._iterate_python()

    def _iterate_python(self):
        """The iterations from the evaluated start (the reference of _iterate_c and
        _iterate_c_ls, and the loop of every solve with an observer)."""
        a, mode = self.a, self.mode
        tol, acc_tol = mode["tol"], mode["acceptable_tol"]
        state = {"dw_last": 0.0, "dc_last": 0.0, "needed": False, "it": 0}
        mu = self.mu0
        kappa_eps = mode.get("kappa_eps", KAPPA_EPS)
        acceptable = since_best = 0
        best_E = np.inf
        filt = []
        self.ls_counts = dict.fromkeys(_LS_COUNTS, 0)
        for it in range(self.max_iter + 1):
            state["it"] = self.it = it
            if not (np.isfinite(self.f) and np.all(np.isfinite(a["g"]))):
                raise _Failure(MSG_NAN_FG, a["v"][:self.n_x], it)
            if self.observer is not None:
                self.observer(it, float(self.f) / self.ev.d_f)
            E0 = self.errors(0.0)[0]
            if E0 <= tol:
                return self._done(Status.OPTIMAL, it, "Solve_Succeeded")
            acceptable = acceptable + 1 if E0 <= acc_tol else 0
            if acceptable >= ACCEPTABLE_ITER:
                return self._done(Status.ACCEPTABLE, it, "Solved_To_Acceptable_Level")
            if E0 <= acc_tol and E0 < best_E:
                best_E, since_best = E0, 0
                self.best = self._done(Status.ACCEPTABLE, it, "Solved_To_Acceptable_Level")
            else:
                since_best += 1
            if self.best is not None and since_best >= ACCEPTABLE_ITER:
                return self._best()
            if it == self.max_iter:
                break
            if mode["mehrotra"]:
                d, alpha_p, alpha_d = self._mehrotra(state)
                # the equality multipliers move with the dual step in the predictor-corrector
                # (as in LP codes; with the primal step the dual residual stalls)
                alpha_y = alpha_d
            else:
                while self.errors_again(mu)[0] <= kappa_eps * mu and mu > tol / 10:
                    mu = max(tol / 10, min(KAPPA_MU * mu, mu**THETA_MU))
                    filt.clear()
                    state["dw_last"] = 0.0   # a new barrier problem: δ_w from its first
                d, alpha_p, alpha_d = self._filter_step(state, mu, filt)
                alpha_y = alpha_p  # Ipopt's alpha_for_y = primal
            # Σ kept close to the primal one (Ipopt eq. 16) in the line-search mode
            self.step(d, alpha_p, alpha_y, alpha_d, mu, 0.0 if mode["mehrotra"] else KAPPA_SIGMA)
            self.evaluate()
        if self.best is not None:
            return self._best()
        return self._done(Status.MAX_ITER, self.max_iter, "Maximum_Iterations_Exceeded")

    def step(self, d, alpha_p, alpha_y, alpha_d, mu, clip):
        """v, y, w moved by the direction d (C); w clipped around μ/gap if clip > 0."""
        a = self.a
        for k in ("v", "y", "w"):
            if d[k] is not a["d" + k]:
                a["d" + k][:] = d[k]
        moved = self.C["ws_update"](ctypes.byref(self.ws), alpha_p, alpha_y, alpha_d, mu, clip)
        if moved:
            self._accepted = None   # a bound moved out: φ there is not the trial's

    def _done(self, status, it, message):
        """The outcome at the current iterate (_outcome)."""
        a = self.a
        return self._outcome(status, it, message, a["v"][:self.n_x], self.f, a["y"], a["w"])

    def _outcome(self, status, it, message, x, f, y, w):
        """The outcome at the iterate x, f (scaled), y, w: its multipliers in CasADi's
        signs (lam_g = y, lam_x = Σ of the upper minus the lower bound multipliers of each
        unknown), unscaled."""
        ev, n_x = self.ev, self.n_x
        on_x = self.idx < n_x
        lam_x = np.bincount(self.idx[on_x], weights=-self.sgn[on_x] * w[on_x],
                            minlength=n_x) / ev.d_f
        return (status, x.copy(), float(f) / ev.d_f, it, message,
                (y * ev.d_g / ev.d_f, lam_x))

    def _iterate_c(self):
        """The iterations of the Mehrotra mode in one C call (kernel.py, ws_mehrotra_loop):
        _iterate_python's tests, inertia correction, steps and evaluations, the same
        arithmetic in the same order (tests/test_fast.py holds the two to the same bits);
        ~40 us of Python and ctypes per iteration saved. The best acceptable iterate is
        copied in C (its x, y, w, f) and turned into an outcome here."""
        mode, a, n_x = self.mode, self.a, self.n_x
        best_x, best_y, best_w = np.empty(n_x), np.empty_like(a["y"]), np.empty_like(a["w"])
        p = K.Loop(tol=mode["tol"], acc_tol=mode["acceptable_tol"], tau_min=TAU_MIN,
                   tau_max=TAU_MAX, mu=WARM_MU_BARRIER if self.warm else mode.get("mu_init", 0.1),
                   s_max=S_MAX, delta_w_min=DELTA_W_MIN, delta_w_first=DELTA_W_FIRST,
                   delta_w_max=DELTA_W_MAX, delta_c=DELTA_C, max_iter=self.max_iter,
                   acceptable_iter=ACCEPTABLE_ITER, best_x=best_x.ctypes.data,
                   best_y=best_y.ctypes.data, best_w=best_w.ctypes.data, f=self.f)
        self._watch(p)
        self.C["ws_mehrotra_loop"](ctypes.byref(self.ws), ctypes.byref(p))
        return self._loop_end(p, best_x, best_y, best_w)

    def _watch(self, p) -> None:
        """The observer's reader of the C loop p (kernel.Loop or LSLoop, which writes its
        iteration and objective at the top of every iteration; ctypes lets the other
        threads run during the call), if it watches."""
        if self.observer is not None:
            d_f = self.ev.d_f
            self.observer.watch(lambda: (int(p.it), float(p.f) / d_f))

    def _loop_end(self, p, best_x, best_y, best_w):
        """The outcome of a C loop (p: its kernel.Loop or kernel.LSLoop after the call), as
        _iterate_python ends: the best acceptable iterate kept, then the outcome or the
        failure."""
        self.it, self.f, out = p.it, p.f, p.outcome
        if p.best_it >= 0:
            self.best = self._outcome(Status.ACCEPTABLE, p.best_it,
                                      "Solved_To_Acceptable_Level", best_x, p.best_f, best_y,
                                      best_w)
        if out == K.LOOP_OPTIMAL:
            return self._done(Status.OPTIMAL, p.it, "Solve_Succeeded")
        if out == K.LOOP_ACCEPTABLE:
            return self._done(Status.ACCEPTABLE, p.it, "Solved_To_Acceptable_Level")
        if out == K.LOOP_BEST or (out == K.LOOP_MAX_ITER and self.best is not None):
            return self._best()
        if out == K.LOOP_MAX_ITER:
            return self._done(Status.MAX_ITER, self.max_iter, "Maximum_Iterations_Exceeded")
        assert out != K.LOOP_FILTER_FULL, "the filter outgrew its buffer"
        x = self.a["v"][:self.n_x]
        if out == K.LOOP_BLOCK:
            raise _Failure(MSG_BLOCK.format(p.code), x, -1)
        raise _Failure({K.LOOP_NAN_FG: MSG_NAN_FG, K.LOOP_NAN_K: MSG_NAN_K,
                        K.LOOP_INERTIA: MSG_INERTIA, K.LOOP_LINESEARCH: MSG_LINESEARCH}[out],
                       x, p.it)

    def _iterate_c_ls(self):
        """The iterations of the line-search mode in one C call (kernel.py,
        ws_linesearch_loop): _iterate_python's tests, barrier updates, inertia correction,
        filter line searches with their second-order corrections, steps and evaluations, the
        same arithmetic in the same order (tests/test_fast_loop.py holds the two to the same
        bits). The best acceptable
        iterate is copied in C and turned into an outcome here, as in _iterate_c."""
        mode, a, n_x, fr = self.mode, self.a, self.n_x, self.frame
        nv, n_g, nt = self.nv, self.ev.n_g, len(self.idx)
        cap = self.max_iter + 2   # the filter gains at most one pair per iteration
        ls = fr.ls
        if ls is None or len(ls["filt"]) < 2 * cap:
            ls = fr.ls = {"v_t": np.zeros(nv), "g_t": np.zeros(n_g), "r": np.zeros(n_g),
                          "q": np.zeros(nt), "sdv": np.zeros(nv), "sdy": np.zeros(n_g),
                          "sdw": np.zeros(nt), "filt": np.zeros(2 * cap), "gx": np.zeros(n_x)}
        best_x, best_y, best_w = np.empty(n_x), np.empty_like(a["y"]), np.empty_like(a["w"])
        p = K.LSLoop(tol=mode["tol"], acc_tol=mode["acceptable_tol"], tau_min=TAU_MIN,
                     tau_max=TAU_MAX,
                     mu=self.mu0,
                     s_max=S_MAX, delta_w_min=DELTA_W_MIN,
                     delta_w_first=mode.get("delta_w_first", DELTA_W_FIRST),
                     delta_w_max=DELTA_W_MAX, delta_c=DELTA_C,
                     kappa_eps=mode.get("kappa_eps", KAPPA_EPS),
                     kappa_mu=KAPPA_MU, theta_mu=THETA_MU, kappa_sigma=KAPPA_SIGMA,
                     gamma_theta=GAMMA_THETA, gamma_phi=GAMMA_PHI, delta=DELTA,
                     s_theta=S_THETA, s_phi=S_PHI, eta_phi=ETA_PHI, alpha_min=ALPHA_MIN,
                     kappa_soc=KAPPA_SOC, max_soc=MAX_SOC, max_iter=self.max_iter,
                     acceptable_iter=ACCEPTABLE_ITER, best_x=best_x.ctypes.data,
                     best_y=best_y.ctypes.data, best_w=best_w.ctypes.data,
                     filt_cap=len(ls["filt"]) // 2, f=self.f,
                     **{k: ls[k].ctypes.data for k in ("v_t", "g_t", "r", "q", "sdv", "sdy",
                                                       "sdw", "filt", "gx")})
        self._watch(p)
        self.C["ws_linesearch_loop"](ctypes.byref(self.ws), ctypes.byref(p))
        self.ls_counts = {k: getattr(p, k) for k in _LS_COUNTS}
        return self._loop_end(p, best_x, best_y, best_w)

    def _mehrotra(self, state):
        """Predictor-corrector step (Mehrotra 1992) with one factorisation: the formulas of
        _mehrotra_numpy in one C call (kernel.py, ws_mehrotra), to the bit."""
        self.factor_with_inertia(state)
        self.C["ws_mehrotra"](ctypes.byref(self.ws), TAU_MIN, TAU_MAX, ctypes.byref(self._ap),
                              ctypes.byref(self._ad))
        return self.last_direction(), self._ap.value, self._ad.value

    def _mehrotra_numpy(self, state):
        """Predictor-corrector step (Mehrotra 1992) with one factorisation."""
        a = self.a
        comp = a["w"] * a["gap"]
        mu = float(np.mean(comp)) if comp.size else 0.0
        self.factor_with_inertia(state)
        aff = self.direction(0.0, refine=False)   # only sets σ and the corrector's term
        ap, ad = self.alphas(aff, 1.0)
        new = (a["gap"] + ap * aff["gap"]) * (a["w"] + ad * aff["w"])
        mu_aff = float(np.mean(new)) if new.size else 0.0
        sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
        self.direction(sigma * mu - aff["gap"] * aff["w"], copy=False)
        d = self.last_direction()
        tau = min(max(TAU_MIN, 1.0 - mu), TAU_MAX)
        ap, ad = self.alphas(d, tau)
        return d, ap, ad

    # --- the filter line search (non-convex problems) -------------------------------------

    def _theta_phi(self, v, g, f, mu):
        """The filter's measures: θ = ‖c‖₁ and the barrier function φ (inf outside)."""
        out = self._err
        self.C["ws_theta_phi"](ctypes.byref(self.ws), v.ctypes.data, g.ctypes.data, f, mu,
                               out.ctypes.data)
        return float(out[0]), float(out[1])

    def _filter_step(self, state, mu, filt):
        """Direction and step by the filter line search (Wächter & Biegler 2006, Alg. A),
        with second-order corrections of a rejected full step (§2.4)."""
        a = self.a
        self.factor_with_inertia(state)
        d = self.direction(mu)
        tau = min(max(TAU_MIN, 1.0 - mu), TAU_MAX)
        ap_max, ad = self.alphas(d, tau)
        # θ, φ here: those of the trial point the last step accepted, at the same μ
        if self._accepted is not None and self._accepted[0] == mu:
            theta, phi = self._accepted[1:]
        else:
            theta, phi = self._theta_phi(a["v"], a["g"], self.f, mu)
        self._accepted = None
        # ∇f·dx as a pairwise sum (np.sum), which the C loop reproduces without BLAS
        dphi = (float(np.sum(a["grad"] * d["v"][:self.n_x]))
                - mu * float(np.sum(d["gap"] / a["gap"])))
        theta_max = state.setdefault("theta_max", 1e4 * max(1.0, theta))
        theta_min = state.setdefault("theta_min", 1e-4 * max(1.0, theta))

        def acceptable(alpha, th_t, ph_t):
            """The filter's verdict on a trial point reached with step alpha."""
            if not (np.isfinite(ph_t) and np.isfinite(th_t)) or th_t > theta_max:
                return False
            if _dominated(filt, th_t, ph_t):
                return False
            switching = dphi < 0 and alpha * (-dphi) ** S_PHI > DELTA * theta**S_THETA
            if switching and theta <= theta_min:
                return ph_t <= phi + ETA_PHI * alpha * dphi
            if th_t <= (1 - GAMMA_THETA) * theta or ph_t <= phi - GAMMA_PHI * theta:
                if not (switching and ph_t <= phi + ETA_PHI * alpha * dphi):
                    filt.append(((1 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta))
                return True
            return False

        alpha = ap_max
        first = True
        counts = self.ls_counts
        while alpha >= ALPHA_MIN:
            counts["n_trial"] += 1
            v_t = a["v"] + alpha * d["v"]
            f_t, g_t = self.fg(v_t)
            th_t, ph_t = self._theta_phi(v_t, g_t, f_t, mu)
            if acceptable(alpha, th_t, ph_t):
                self._accepted = (mu, th_t, ph_t)
                return d, alpha, ad
            if first and np.isfinite(th_t) and th_t >= theta:
                counts["n_soc"] += 1
                soc = self._second_order_correction(mu, alpha, v_t, g_t, th_t, tau,
                                                    acceptable)
                if soc is not None:
                    counts["n_soc_taken"] += 1
                    return soc
            first = False
            # a step too small to matter: take it (Ipopt's tiny-step rule)
            if np.max(np.abs(alpha * d["v"]) / (1 + np.abs(a["v"]))) < 1e-14:
                counts["n_tiny"] += 1
                self._accepted = (mu, th_t, ph_t)
                return d, alpha, ad
            alpha *= 0.5
        raise _Failure(MSG_LINESEARCH, a["v"][:self.n_x], state["it"])

    def _second_order_correction(self, mu, alpha, v_t, g_t, th_t, tau, acceptable):
        """Up to MAX_SOC corrections of the full step's constraint residual with the same
        matrix (Ipopt §2.4); the corrected step if the filter accepts one."""
        a = self.a
        c_soc = alpha * self.residual(a["v"], a["g"]) + self.residual(v_t, g_t)
        th_old = th_t
        for _ in range(MAX_SOC):
            d_soc = self.direction(mu, c_soc)
            a_soc, ad_soc = self.alphas(d_soc, tau)
            v_s = a["v"] + a_soc * d_soc["v"]
            f_s, g_s = self.fg(v_s)
            th_s, ph_s = self._theta_phi(v_s, g_s, f_s, mu)
            if acceptable(alpha, th_s, ph_s):
                self._accepted = (mu, th_s, ph_s)
                return d_soc, a_soc, ad_soc
            if not np.isfinite(th_s) or th_s > KAPPA_SOC * th_old:
                return None
            th_old = th_s
            c_soc = a_soc * c_soc + self.residual(v_s, g_s)
        return None


def _pivot_floor(K: np.ndarray) -> np.ndarray:
    """PIVOT_REL times the largest entry of each row of the band matrix K (n, m+1)."""
    a = np.abs(K)
    row = np.max(a, axis=1)
    for t in range(1, K.shape[1]):  # the upper part of row i is column i of the band
        row[:-t] = np.maximum(row[:-t], a[t:, t])
    return PIVOT_REL * row


def _bounds(run, lower: bool) -> np.ndarray:
    """The (scaled) bounds of the inequality rows, (n_g,), ±inf where none."""
    out = np.full(run.ev.n_g, -np.inf if lower else np.inf)
    sel = (run.sgn > 0) if lower else (run.sgn < 0)
    sel &= run.idx >= run.n_x
    out[run.idx[sel] - run.n_x] = run.bnd[sel]
    return out


def _dominated(filt, theta, phi) -> bool:
    return any(theta >= t and phi >= p for t, p in filt)
