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
  fraction-to-the-boundary steps, no line search (as Ipopt's mehrotra_algorithm);
- non-convex problems ("jerk", "jerk_fallback"): the monotone barrier strategy with a filter
  line search (Wächter & Biegler 2006, §2.3–2.4) and inertia correction (§3.1): the
  Hessian is regularised by δ_w until the matrix has exactly as many negative pivots as
  equality constraints.
There is no restoration phase: where the line search fails, the iteration limit is reached
or a NaN appears, the solve reports failure and the caller falls back to Ipopt.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..status import Status
from .band import kernel
from .ipopt import Solution

# Ipopt's defaults where the algorithm is Ipopt's (names as in its options)
BOUND_PUSH = 1e-2        # initial point at least this far inside a bound (relative)
BOUND_FRAC = 1e-2        # and at most this share of the range from a bound
TAU_MIN = 0.99           # fraction to the boundary, max(TAU_MIN, 1 − μ) ...
TAU_MAX = 0.995          # ... but no closer: gaps of slacks ~20 lose their digits below ~1e-14
KAPPA_SIGMA = 1e10       # bound multipliers kept within [μ/(κ s), κ μ/s]
KAPPA_EPS = 10.0         # barrier subproblem solved to κ_ε μ before μ decreases
KAPPA_MU, THETA_MU = 0.2, 1.5
S_MAX = 100.0            # error scaling threshold
GAMMA_THETA, GAMMA_PHI, DELTA, S_THETA, S_PHI, ETA_PHI = 1e-5, 1e-8, 1.0, 1.1, 2.3, 1e-4
ALPHA_MIN = 1e-12        # smallest step of the line search before it gives up
DELTA_W_MIN, DELTA_W_FIRST, DELTA_W_MAX = 1e-20, 1e-4, 1e40
DELTA_C = 1e-8           # dual regularisation where the matrix is singular
PIVOT_TINY = 1e-300      # an exactly zero pivot
REFINE_STEPS = 3         # iterative refinement of each Newton solve

# tolerances of each option set (Ipopt's counterparts in ipopt.OPTION_SETS)
MODES = {
    "convex": {"mehrotra": True, "tol": 1e-11, "acceptable_tol": 1e-8},
    "convex_start": {"mehrotra": True, "tol": 1e-6, "acceptable_tol": 1e-4},
    "jerk": {"mehrotra": False, "tol": 1e-10, "acceptable_tol": 1e-7, "mu_init": 1e-3},
    "jerk_fallback": {"mehrotra": False, "tol": 1e-10, "acceptable_tol": 1e-7,
                      "mu_init": 1e-1},
}
ACCEPTABLE_ITER = 15     # iterations at the acceptable level before stopping there
SCALING_GRADIENT = 100.0  # Ipopt's nlp_scaling_max_gradient
MULTIPLIER_INIT_MAX = 1e3  # least-squares equality multipliers larger than this: start at 0


class _Blocks:
    """The compiled block functions of one structure and the index maps of its copies."""

    def __init__(self, nlp, lib):
        self.nlp = nlp
        self.items = []
        for blk in nlp.blocks:
            d = blk.derivatives
            fj = lib[d["rows_jac"].name()]
            fh = lib[d["hess"].name()]
            fo = lib[d["objective_grad"].name()] if "objective_grad" in d else None
            jr, jc = (np.asarray(v, dtype=np.int64)
                      for v in d["rows_jac"].sparsity_out(1).get_triplet())
            hr, hc = (np.asarray(v, dtype=np.int64)
                      for v in d["hess"].sparsity_out(0).get_triplet())
            item = {"blk": blk, "fj": fj, "fh": fh, "fo": fo, "jr": jr, "jc": jc,
                    "hr": hr, "hc": hc, "var": blk.var.T.copy(), "row": blk.row.T.copy(),
                    "param": blk.param.T.copy()}
            # global (row, var) of every Jacobian nonzero of every copy: (n, nnz)
            item["J_row"] = blk.row[jr].T.copy()
            item["J_var"] = blk.var[jc].T.copy()
            item["H_i"] = blk.var[hr].T.copy()
            item["H_j"] = blk.var[hc].T.copy()
            if fo is not None:
                gr, _ = (np.asarray(v, dtype=np.int64)
                         for v in d["objective_grad"].sparsity_out(1).get_triplet())
                item["G_var"] = blk.var[gr].T.copy()
            self.items.append(item)


class _KKT:
    """The reduced Newton matrix of one structure with its row and bound classification:
    the order of the unknowns, its half bandwidth and the index maps of its assembly."""

    def __init__(self, blocks: _Blocks, eq: np.ndarray, ineq: np.ndarray, fixed: np.ndarray):
        nlp = blocks.nlp
        n_x, n_g = nlp.n_x, nlp.n_g
        self.eq, self.ineq, self.fixed = eq, ineq, fixed
        stage = np.asarray(nlp.stage, dtype=float)
        # the stage of an equality row: between its unknowns
        lo = np.full(n_g, np.inf)
        hi = np.full(n_g, -np.inf)
        for it in blocks.items:
            st = stage[it["J_var"]]
            np.minimum.at(lo, it["J_row"].ravel(), st.ravel())
            np.maximum.at(hi, it["J_row"].ravel(), st.ravel())
        rows_e = np.flatnonzero(eq)
        keys = np.concatenate([stage, 0.5 * (lo[rows_e] + hi[rows_e])])
        kind = np.concatenate([np.zeros(n_x), np.ones(len(rows_e))])
        order = np.lexsort((np.arange(len(keys)), kind, keys))
        pos = np.empty(len(keys), dtype=np.int64)
        pos[order] = np.arange(len(keys))
        self.n = len(keys)
        self.pos_x = pos[:n_x]
        self.pos_e = np.full(n_g, -1, dtype=np.int64)
        self.pos_e[rows_e] = pos[n_x:]
        self.n_eq = len(rows_e)
        # the pairs of every source of entries, to find the bandwidth and the flat indices
        parts = []   # (a, b, mask) per source, a/b KKT positions (n_copies, k)
        for it in blocks.items:
            parts.append(("H", it, self.pos_x[it["H_i"]], self.pos_x[it["H_j"]],
                          ~(fixed[it["H_i"]] | fixed[it["H_j"]])))
            nz = it["var"].shape[1]
            ia, ib = np.triu_indices(nz)
            it["pair_a"], it["pair_b"] = ia, ib
            va, vb = it["var"][:, ia], it["var"][:, ib]
            has_ineq = ineq[it["row"]].any()
            mask = ~(fixed[va] | fixed[vb]) & has_ineq
            parts.append(("JDJ", it, self.pos_x[va], self.pos_x[vb], mask))
            je = eq[it["J_row"]] & ~fixed[it["J_var"]]
            parts.append(("JE", it, self.pos_e[it["J_row"]], self.pos_x[it["J_var"]], je))
        m = 0
        for _, _, a, b, mask in parts:
            if mask.any():
                m = max(m, int(np.max(np.abs(a - b)[mask])))
        self.m = m
        w = m + 1
        flat, self.sources = [], []
        for name, it, a, b, mask in parts:
            hi_, lo_ = np.maximum(a, b), np.minimum(a, b)
            f = hi_ * w + (hi_ - lo_)
            flat.append(f[mask])
            self.sources.append((name, it, mask))
        free = ~fixed
        self.diag_x = self.pos_x[free] * w
        self.diag_fixed = self.pos_x[fixed] * w
        self.diag_e = self.pos_e[rows_e] * w
        self.flat = np.concatenate(flat + [self.diag_x, self.diag_fixed, self.diag_e])
        self.size = self.n * w

    def assemble(self, H, Jd, D, sigma_x, delta_w, delta_c, jac) -> np.ndarray:
        """The band matrix: H (block Hessian values), Jd (dense block Jacobians), D (block
        row weights of J_Iᵀ D J_I), sigma_x (n_x,), regularisations, jac (Jacobian values)."""
        vals = []
        for (name, it, mask), k in zip(self.sources, range(len(self.sources))):
            b = k // 3
            if name == "H":
                vals.append(H[b][mask])
            elif name == "JDJ":
                M = np.einsum("kri,kr,krj->kij", Jd[b], D[b], Jd[b])
                vals.append(M[:, it["pair_a"], it["pair_b"]][mask])
            else:
                vals.append(jac[b][mask])
        free = ~self.fixed
        vals += [sigma_x[free] + delta_w, np.ones(self.diag_fixed.size),
                 np.full(self.diag_e.size, -delta_c)]
        K = np.bincount(self.flat, weights=np.concatenate(vals), minlength=self.size)
        return K.reshape(self.n, self.m + 1)


class _Eval:
    """One solve's numbers on a structure: parameters per copy and the evaluations of the
    scaled problem d_f f, d_g g (Ipopt's gradient-based scaling: every function whose
    gradient at the start exceeds SCALING_GRADIENT is scaled down to it)."""

    def __init__(self, blocks: _Blocks, p: np.ndarray):
        self.blocks = blocks
        nlp = blocks.nlp
        self.n_x, self.n_g = nlp.n_x, nlp.n_g
        self.q = [np.ascontiguousarray(p[it["param"]]) for it in blocks.items]
        self.d_f = 1.0
        self.d_g = np.ones(self.n_g)
        self._d_blk = [np.ones(it["row"].shape) for it in blocks.items]
        self._dJ = [np.ones(it["J_row"].shape) for it in blocks.items]

    def set_scaling(self, x):
        """Scale f and every row of g from their gradients at x."""
        f, g, grad, jac, _, _ = self.all(x, np.zeros(self.n_g), hessian=False)
        gmax = float(np.max(np.abs(grad), initial=0.0))
        self.d_f = min(1.0, SCALING_GRADIENT / gmax) if gmax > 0 else 1.0
        rmax = np.zeros(self.n_g)
        for it, J in zip(self.blocks.items, jac):
            np.maximum.at(rmax, it["J_row"].ravel(), np.abs(J).ravel())
        self.d_g = np.where(rmax > SCALING_GRADIENT, SCALING_GRADIENT / np.maximum(rmax, 1e-300),
                            1.0)
        self._d_blk = [np.ascontiguousarray(self.d_g[it["row"]]) for it in self.blocks.items]
        self._dJ = [self.d_g[it["J_row"]] for it in self.blocks.items]

    def fg(self, x):
        f, g = 0.0, np.zeros(self.n_g)
        for it, q, d in zip(self.blocks.items, self.q, self._d_blk):
            z = np.ascontiguousarray(x[it["var"]])
            rows, _ = it["fj"](z, q)
            g[it["row"]] = rows * d
            if it["fo"] is not None:
                f += float(np.sum(it["fo"](z, q)[0]))
        return self.d_f * f, g

    def all(self, x, lam, hessian: bool = True):
        """f, g, ∇f, and per block: Jacobian values (n, nnz), dense Jacobian blocks
        (n, R, nz), Hessian values of the Lagrangian f + lamᵀ g (n, nnzH), all scaled."""
        f, g, grad = 0.0, np.zeros(self.n_g), np.zeros(self.n_x)
        jac, dense, hess = [], [], []
        for it, q, d, dJ in zip(self.blocks.items, self.q, self._d_blk, self._dJ):
            z = np.ascontiguousarray(x[it["var"]])
            rows, J = it["fj"](z, q)
            g[it["row"]] = rows * d
            J = J * dJ
            if it["fo"] is not None:
                fo, go = it["fo"](z, q)
                f += float(np.sum(fo))
                np.add.at(grad, it["G_var"], go * self.d_f)
            n, R = it["row"].shape
            Jd = np.zeros((n, R, it["var"].shape[1]))
            Jd[:, it["jr"], it["jc"]] = J
            jac.append(J)
            dense.append(Jd)
            if hessian:
                lam_b = np.ascontiguousarray(lam[it["row"]] * d)
                (H,) = it["fh"](z, q, lam_b, np.full(1, self.d_f))
                hess.append(H)
        return self.d_f * f, g, grad, jac, dense, hess

    def jt(self, jac, v):
        """Jᵀ v (n_x,)."""
        out = np.zeros(self.n_x)
        for it, J in zip(self.blocks.items, jac):
            out += np.bincount(it["J_var"].ravel(), weights=(J * v[it["J_row"]]).ravel(),
                               minlength=self.n_x)
        return out

    def jv(self, jac, u):
        """J u (n_g,)."""
        out = np.zeros(self.n_g)
        for it, J in zip(self.blocks.items, jac):
            out += np.bincount(it["J_row"].ravel(), weights=(J * u[it["J_var"]]).ravel(),
                               minlength=self.n_g)
        return out


@dataclass
class _Bounds:
    """Finite bounds of x (free unknowns) and of the inequality rows' slacks."""

    lx: np.ndarray
    ux: np.ndarray
    hl: np.ndarray    # x has a finite lower bound (and is not fixed)
    hu: np.ndarray
    ls: np.ndarray
    us: np.ndarray
    sl: np.ndarray    # an inequality row with a finite lower bound
    su: np.ndarray


def _fraction_to_boundary(v, dv, lo, hi, has_lo, has_hi, tau):
    """The largest α ≤ 1 with v + α dv ≥ (1 − τ)(v − lo) above lo and likewise below hi."""
    alpha = 1.0
    if has_lo.any():
        d = dv[has_lo]
        neg = d < 0
        if neg.any():
            gap = (v - lo)[has_lo][neg]
            alpha = min(alpha, float(np.min(-tau * gap / d[neg])))
    if has_hi.any():
        d = dv[has_hi]
        pos = d > 0
        if pos.any():
            gap = (hi - v)[has_hi][pos]
            alpha = min(alpha, float(np.min(tau * gap / d[pos])))
    return alpha


def _dual_fraction(z, dz, mask, tau):
    alpha = 1.0
    if mask.any():
        d = dz[mask]
        neg = d < 0
        if neg.any():
            alpha = min(alpha, float(np.min(-tau * z[mask][neg] / d[neg])))
    return alpha


class FastSolver:
    """The structure-exploiting interior-point solver (module docstring). One instance
    compiles each structure's block functions once and keeps its Newton-matrix layout."""

    name = "fast"

    def __init__(self):
        self._libs: dict = {}
        self._blocks: dict = {}
        self._kkts: dict = {}
        self.band = kernel()

    def _structure(self, nlp):
        if nlp.key not in self._blocks:
            from ..compiled import CompiledLibrary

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
              warm: Solution | None = None) -> Solution:
        t0 = time.perf_counter()
        mode = MODES[option_set]
        blocks = self._structure(nlp)
        fixed = data.lbx == data.ubx
        # rows of fixed unknowns only are constants: left out (their multipliers would be
        # undetermined)
        depends = np.zeros(nlp.n_g, dtype=bool)
        for it in blocks.items:
            np.logical_or.at(depends, it["J_row"].ravel(), ~fixed[it["J_var"]].ravel())
        eq = np.isfinite(data.lbg) & (data.lbg == data.ubg) & depends
        ineq = ~eq & (np.isfinite(data.lbg) | np.isfinite(data.ubg)) & depends
        kkt = self._kkt(blocks, eq, ineq, fixed)
        ev = _Eval(blocks, data.p)
        try:
            with np.errstate(all="ignore"):
                out = _Run(self, kkt, ev, data, mode, max_iter).run()
        except _Failure as exc:
            out = (Status.FAILED, exc.x, float("nan"), exc.iterations, str(exc), None)
        status, x, f, iters, message, lam = out
        return Solution(status=status, x=x, f=f, iterations=iters, message=message,
                        solver=self.name, lam_g=lam,
                        stats={"time": time.perf_counter() - t0, "bandwidth": kkt.m,
                               "kkt_size": kkt.n})


class _Failure(Exception):
    def __init__(self, message, x, iterations):
        super().__init__(message)
        self.x, self.iterations = x, iterations


class _Run:
    """One interior-point run (state and iteration)."""

    def __init__(self, solver, kkt, ev, data, mode, max_iter):
        self.s_, self.kkt, self.ev, self.mode, self.max_iter = solver, kkt, ev, mode, max_iter
        self.band = solver.band
        fixed = kkt.fixed
        lx, ux = data.lbx.astype(float), data.ubx.astype(float)
        self.x = self._push(np.asarray(data.x0, dtype=float).copy(), lx, ux,
                            np.isfinite(lx) & ~fixed, np.isfinite(ux) & ~fixed)
        self.x[fixed] = lx[fixed]
        ev.set_scaling(self.x)
        d = ev.d_g
        self.b = _Bounds(lx=lx, ux=ux, hl=np.isfinite(lx) & ~fixed, hu=np.isfinite(ux) & ~fixed,
                         ls=data.lbg * d, us=data.ubg * d,
                         sl=kkt.ineq & np.isfinite(data.lbg), su=kkt.ineq & np.isfinite(data.ubg))
        self.b_eq = np.where(kkt.eq, data.lbg * d, 0.0)
        self.n_c = int(self.b.hl.sum() + self.b.hu.sum() + self.b.sl.sum() + self.b.su.sum())

    @staticmethod
    def _push(v, lo, hi, has_lo, has_hi):
        """v moved inside its bounds as Ipopt's bound_push / bound_frac do."""
        both = has_lo & has_hi
        rng = np.where(both, hi - lo, np.inf)
        pl = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(lo)), BOUND_FRAC * rng)
        pu = np.minimum(BOUND_PUSH * np.maximum(1.0, np.abs(hi)), BOUND_FRAC * rng)
        v = np.where(has_lo, np.maximum(v, lo + pl), v)
        v = np.where(has_hi, np.minimum(v, hi - pu), v)
        return v

    # --- pieces of the Newton step -------------------------------------------------------

    def gaps(self, x, s):
        b = self.b
        return (np.where(b.hl, x - b.lx, 1.0), np.where(b.hu, b.ux - x, 1.0),
                np.where(b.sl, s - b.ls, 1.0), np.where(b.su, b.us - s, 1.0))

    def complementarity(self, x, s, zl, zu, vl, vu):
        gl, gu, hl_, hu_ = self.gaps(x, s)
        b = self.b
        return np.concatenate([(zl * gl)[b.hl], (zu * gu)[b.hu], (vl * hl_)[b.sl],
                               (vu * hu_)[b.su]])

    def factor(self, H, Jd, D, sig_x, delta_w, delta_c, jac):
        K = self.kkt.assemble(H, Jd, D, sig_x, delta_w, delta_c, jac)
        A = K.copy()
        status, neg = self.band.ldl(A, PIVOT_TINY)
        return K, A, status, neg

    def newton(self, K, A, rhs):
        """Solve the factored system with iterative refinement against K."""
        sol = self.band.solve(A, rhs.copy())
        for _ in range(REFINE_STEPS):
            r = rhs - self.band.matvec(K, sol)
            if not np.all(np.isfinite(r)) or np.max(np.abs(r)) <= 1e-15 * (
                    1 + np.max(np.abs(rhs))):
                break
            sol += self.band.solve(A, r)
        return sol

    def direction(self, st, fact, mu_l, mu_u, mu_vl, mu_vu):
        """The primal-dual step for the complementarity targets μ (per bound)."""
        b, kkt, ev = self.b, self.kkt, self.ev
        x, s, y = st["x"], st["s"], st["y"]
        zl, zu, vl, vu = st["zl"], st["zu"], st["vl"], st["vu"]
        gl, gu, hl_, hu_ = self.gaps(x, s)
        K, A, D, sig_s = fact["K"], fact["A"], fact["D"], fact["sig_s"]
        r_x = -(st["grad"] + st["Jty"])
        r_x = r_x + np.where(b.hl, mu_l / gl, 0.0) - np.where(b.hu, mu_u / gu, 0.0)
        r_s = np.where(kkt.ineq, y + np.where(b.sl, mu_vl / hl_, 0.0)
                       - np.where(b.su, mu_vu / hu_, 0.0), 0.0)
        r_E = np.where(kkt.eq, -(st["g"] - self.b_eq), 0.0)
        r_I = np.where(kkt.ineq, -(st["g"] - s), 0.0)
        w_I = np.where(kkt.ineq, D * (r_I + np.where(kkt.ineq, r_s / sig_s, 0.0)), 0.0)
        rhs = np.zeros(kkt.n)
        rx = r_x + ev.jt(st["jac"], w_I)
        rx[kkt.fixed] = 0.0
        rhs[kkt.pos_x] = rx
        rhs[kkt.pos_e[kkt.eq]] = r_E[kkt.eq]
        sol = self.newton(K, A, rhs)
        dx = sol[kkt.pos_x]
        dx[kkt.fixed] = 0.0
        dyE = np.zeros(ev.n_g)
        dyE[kkt.eq] = sol[kkt.pos_e[kkt.eq]]
        Jdx = ev.jv(st["jac"], dx)
        dyI = np.where(kkt.ineq, D * (Jdx - r_I - np.where(kkt.ineq, r_s / sig_s, 0.0)), 0.0)
        ds = np.where(kkt.ineq, (r_s + dyI) / sig_s, 0.0)
        dzl = np.where(b.hl, (mu_l - zl * gl - zl * dx) / gl, 0.0)
        dzu = np.where(b.hu, (mu_u - zu * gu + zu * dx) / gu, 0.0)
        dvl = np.where(b.sl, (mu_vl - vl * hl_ - vl * ds) / hl_, 0.0)
        dvu = np.where(b.su, (mu_vu - vu * hu_ + vu * ds) / hu_, 0.0)
        return {"x": dx, "s": ds, "y": dyE + dyI, "zl": dzl, "zu": dzu, "vl": dvl, "vu": dvu}

    def evaluate(self, st):
        f, g, grad, jac, Jd, H = self.ev.all(st["x"], st["y"])
        st.update(f=f, g=g, grad=grad, jac=jac, Jd=Jd, H=H,
                  Jty=self.ev.jt(jac, st["y"]))

    def errors(self, st, mu):
        """(E_μ, dual infeasibility, primal infeasibility, complementarity) as Ipopt's."""
        b, kkt = self.b, self.kkt
        free = ~kkt.fixed
        rd = (st["grad"] + st["Jty"] - st["zl"] + st["zu"])[free]
        rs = (-st["y"] - st["vl"] + st["vu"])[kkt.ineq]
        dual = max(float(np.max(np.abs(rd), initial=0.0)), float(np.max(np.abs(rs), initial=0.0)))
        prim_e = np.abs(st["g"] - self.b_eq)[kkt.eq]
        prim_i = np.abs(st["g"] - st["s"])[kkt.ineq]
        primal = max(float(np.max(prim_e, initial=0.0)), float(np.max(prim_i, initial=0.0)))
        comp = self.complementarity(st["x"], st["s"], st["zl"], st["zu"], st["vl"], st["vu"])
        compl = float(np.max(np.abs(comp - mu), initial=0.0))
        zsum = (np.sum(st["zl"]) + np.sum(st["zu"]) + np.sum(st["vl"]) + np.sum(st["vu"]))
        n_z = max(self.n_c, 1)
        s_d = max(S_MAX, (np.sum(np.abs(st["y"])) + zsum) / (len(st["y"]) + n_z)) / S_MAX
        s_c = max(S_MAX, zsum / n_z) / S_MAX
        return max(dual / s_d, primal, compl / s_c), dual, primal, compl

    def prepare(self, st, delta_w, delta_c):
        """Σ's, the J_Iᵀ D J_I weights and the factorisation at the current point."""
        b, kkt = self.b, self.kkt
        gl, gu, hl_, hu_ = self.gaps(st["x"], st["s"])
        sig_x = np.where(b.hl, st["zl"] / gl, 0.0) + np.where(b.hu, st["zu"] / gu, 0.0)
        sig_s = np.where(b.sl, st["vl"] / hl_, 0.0) + np.where(b.su, st["vu"] / hu_, 0.0)
        sig_s = np.where(kkt.ineq, sig_s + delta_w, 1.0)
        D = np.where(kkt.ineq, 1.0 / (1.0 / sig_s + delta_c), 0.0)
        Db = [np.ascontiguousarray(D[it["row"]]) for it in self.ev.blocks.items]
        K, A, status, neg = self.factor(st["H"], st["Jd"], Db, sig_x, delta_w, delta_c,
                                        st["jac"])
        return {"K": K, "A": A, "D": D, "sig_s": sig_s, "status": status, "neg": neg}

    def factor_with_inertia(self, st, state):
        """Factor with inertia correction (Ipopt §3.1): δ_w grows until the matrix has
        exactly n_eq negative pivots; δ_c where it is singular."""
        delta_c = 0.0
        fact = self.prepare(st, 0.0, delta_c)
        if fact["status"] > 0:
            delta_c = DELTA_C
            fact = self.prepare(st, 0.0, delta_c)
        if fact["status"] == 0 and fact["neg"] == self.kkt.n_eq:
            return fact
        dw = (DELTA_W_FIRST if state["dw_last"] == 0.0
              else max(DELTA_W_MIN, state["dw_last"] / 3))
        first = state["dw_last"] == 0.0
        while dw <= DELTA_W_MAX:
            fact = self.prepare(st, dw, delta_c)
            if fact["status"] > 0 and delta_c == 0.0:
                delta_c = DELTA_C
                continue
            if fact["status"] == 0 and fact["neg"] == self.kkt.n_eq:
                state["dw_last"] = dw
                return fact
            dw *= 100.0 if first else 8.0
        raise _Failure("no inertia correction gave a descent direction", st["x"],
                       state["it"])

    # --- the iteration ------------------------------------------------------------------

    def start(self):
        b, kkt, ev = self.b, self.kkt, self.ev
        _, g = ev.fg(self.x)
        s = np.where(kkt.ineq, self._push(g, b.ls, b.us, b.sl, b.su), 0.0)
        ones_x, ones_g = np.ones(ev.n_x), np.ones(ev.n_g)
        st = {"x": self.x, "s": s, "y": np.zeros(ev.n_g),
              "zl": np.where(b.hl, ones_x, 0.0), "zu": np.where(b.hu, ones_x, 0.0),
              "vl": np.where(b.sl, ones_g, 0.0), "vu": np.where(b.su, ones_g, 0.0)}
        self.evaluate(st)
        y = self.least_squares_multipliers(st)
        if y is not None and np.max(np.abs(y), initial=0.0) <= MULTIPLIER_INIT_MAX:
            st["y"] = y
            self.evaluate(st)
        return st

    def least_squares_multipliers(self, st):
        """y minimising the dual infeasibility at the start (Ipopt's constraint multiplier
        initialisation): the Newton system with W = 0, Σ = I and no constraint residuals."""
        kkt, ev = self.kkt, self.ev
        D = np.where(kkt.ineq, 1.0, 0.0)
        Db = [np.ascontiguousarray(D[it["row"]]) for it in ev.blocks.items]
        zeros = [np.zeros_like(h) for h in st["H"]]
        K = kkt.assemble(zeros, st["Jd"], Db, np.ones(ev.n_x), 0.0, 0.0, st["jac"])
        A = K.copy()
        status, neg = self.band.ldl(A, PIVOT_TINY)
        if status != 0 or neg != kkt.n_eq:
            return None
        b_x = -(st["grad"] - st["zl"] + st["zu"])
        b_s = np.where(kkt.ineq, st["vl"] - st["vu"], 0.0)
        rhs = np.zeros(kkt.n)
        rx = b_x + ev.jt(st["jac"], np.where(kkt.ineq, b_s, 0.0))
        rx[kkt.fixed] = 0.0
        rhs[kkt.pos_x] = rx
        sol = self.newton(K, A, rhs)
        w = sol[kkt.pos_x]
        w[kkt.fixed] = 0.0
        y = np.zeros(ev.n_g)
        y[kkt.eq] = sol[kkt.pos_e[kkt.eq]]
        y = np.where(kkt.ineq, ev.jv(st["jac"], w) - b_s, y)
        return y if np.all(np.isfinite(y)) else None

    def run(self):
        st = self.start()
        mode = self.mode
        tol, acc_tol = mode["tol"], mode["acceptable_tol"]
        state = {"dw_last": 0.0, "it": 0}
        mu = mode.get("mu_init", 0.1)
        acceptable = 0
        filt = []
        for it in range(self.max_iter + 1):
            state["it"] = it
            if not (np.isfinite(st["f"]) and np.all(np.isfinite(st["g"]))):
                raise _Failure("the functions returned NaN or inf", st["x"], it)
            E0 = self.errors(st, 0.0)[0]
            if E0 <= tol:
                return self._done(Status.OPTIMAL, st, it, "Solve_Succeeded")
            acceptable = acceptable + 1 if E0 <= acc_tol else 0
            if acceptable >= ACCEPTABLE_ITER:
                return self._done(Status.ACCEPTABLE, st, it, "Solved_To_Acceptable_Level")
            if it == self.max_iter:
                break
            if mode["mehrotra"]:
                step = self._mehrotra(st, state)
                alpha_p, alpha_d = step.pop("alpha_p"), step.pop("alpha_d")
            else:
                while self.errors(st, mu)[0] <= KAPPA_EPS * mu and mu > tol / 10:
                    mu = max(tol / 10, min(KAPPA_MU * mu, mu**THETA_MU))
                    filt = []
                step, alpha_p, alpha_d = self._filter_step(st, state, mu, filt)
            # the equality multipliers move with the dual step in the predictor-corrector
            # (as in LP codes; with the primal step the dual residual stalls), with the
            # primal one in the line-search mode (Ipopt's alpha_for_y = primal)
            alpha_y = alpha_d if mode["mehrotra"] else alpha_p
            self._update(st, step, alpha_p, alpha_d, alpha_y,
                         mu if not mode["mehrotra"] else None)
            self.evaluate(st)
        return self._done(Status.MAX_ITER, st, self.max_iter, "Maximum_Iterations_Exceeded")

    def _done(self, status, st, it, message):
        ev = self.ev
        return (status, st["x"].copy(), float(st["f"]) / ev.d_f, it, message,
                st["y"] * ev.d_g / ev.d_f)

    def _update(self, st, d, alpha_p, alpha_d, alpha_y, mu):
        b = self.b
        st["x"] = st["x"] + alpha_p * d["x"]
        st["s"] = st["s"] + alpha_p * d["s"]
        st["y"] = st["y"] + alpha_y * d["y"]
        for k in ("zl", "zu", "vl", "vu"):
            st[k] = st[k] + alpha_d * d[k]
        if mu is not None:  # keep the primal-dual Σ close to the primal one (Ipopt eq. 16)
            gl, gu, hl_, hu_ = self.gaps(st["x"], st["s"])
            for k, gap, mask in (("zl", gl, b.hl), ("zu", gu, b.hu), ("vl", hl_, b.sl),
                                 ("vu", hu_, b.su)):
                lo = mu / (KAPPA_SIGMA * gap)
                hi = KAPPA_SIGMA * mu / gap
                st[k] = np.where(mask, np.clip(st[k], lo, hi), 0.0)

    def _alphas(self, st, d, tau):
        b = self.b
        ap = min(_fraction_to_boundary(st["x"], d["x"], b.lx, b.ux, b.hl, b.hu, tau),
                 _fraction_to_boundary(st["s"], d["s"], b.ls, b.us, b.sl, b.su, tau))
        ad = min(_dual_fraction(st["zl"], d["zl"], b.hl, tau),
                 _dual_fraction(st["zu"], d["zu"], b.hu, tau),
                 _dual_fraction(st["vl"], d["vl"], b.sl, tau),
                 _dual_fraction(st["vu"], d["vu"], b.su, tau))
        return ap, ad

    def _mehrotra(self, st, state):
        """Predictor-corrector step (Mehrotra 1992) with one factorisation."""
        b = self.b
        comp = self.complementarity(st["x"], st["s"], st["zl"], st["zu"], st["vl"], st["vu"])
        mu = float(np.mean(comp)) if comp.size else 0.0
        fact = self.factor_with_inertia(st, state)
        zero = np.zeros(self.ev.n_x), np.zeros(self.ev.n_g)
        aff = self.direction(st, fact, zero[0], zero[0], zero[1], zero[1])
        ap, ad = self._alphas(st, aff, 1.0)
        gl, gu, hl_, hu_ = self.gaps(st["x"], st["s"])
        new = self.complementarity(st["x"] + ap * aff["x"], st["s"] + ap * aff["s"],
                                   st["zl"] + ad * aff["zl"], st["zu"] + ad * aff["zu"],
                                   st["vl"] + ad * aff["vl"], st["vu"] + ad * aff["vu"])
        mu_aff = float(np.mean(new)) if new.size else 0.0
        sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
        target = sigma * mu
        mu_l = np.where(b.hl, target - aff["x"] * aff["zl"], 0.0)
        mu_u = np.where(b.hu, target + aff["x"] * aff["zu"], 0.0)
        mu_vl = np.where(b.sl, target - aff["s"] * aff["vl"], 0.0)
        mu_vu = np.where(b.su, target + aff["s"] * aff["vu"], 0.0)
        d = self.direction(st, fact, mu_l, mu_u, mu_vl, mu_vu)
        tau = min(max(TAU_MIN, 1.0 - mu), TAU_MAX)
        ap, ad = self._alphas(st, d, tau)
        d["alpha_p"], d["alpha_d"] = ap, ad
        return d

    # --- the filter line search (non-convex problems) -------------------------------------

    def _theta_phi(self, x, s, g, f, mu):
        b, kkt = self.b, self.kkt
        theta = float(np.sum(np.abs(g - self.b_eq)[kkt.eq]) + np.sum(np.abs(g - s)[kkt.ineq]))
        gl, gu, hl_, hu_ = self.gaps(x, s)
        if (np.any(gl[b.hl] <= 0) or np.any(gu[b.hu] <= 0) or np.any(hl_[b.sl] <= 0)
                or np.any(hu_[b.su] <= 0)):
            return theta, np.inf
        phi = f - mu * (np.sum(np.log(gl[b.hl])) + np.sum(np.log(gu[b.hu]))
                        + np.sum(np.log(hl_[b.sl])) + np.sum(np.log(hu_[b.su])))
        return theta, float(phi)

    def _filter_step(self, st, state, mu, filt):
        b = self.b
        fact = self.factor_with_inertia(st, state)
        full = np.full(self.ev.n_x, mu), np.full(self.ev.n_g, mu)
        d = self.direction(st, fact, full[0], full[0], full[1], full[1])
        tau = min(max(TAU_MIN, 1.0 - mu), TAU_MAX)
        ap_max, ad = self._alphas(st, d, tau)
        theta, phi = self._theta_phi(st["x"], st["s"], st["g"], st["f"], mu)
        gl, gu, hl_, hu_ = self.gaps(st["x"], st["s"])
        dphi = (float(st["grad"] @ d["x"])
                - mu * float(np.sum((d["x"] / gl)[b.hl]) - np.sum((d["x"] / gu)[b.hu]))
                - mu * float(np.sum((d["s"] / hl_)[b.sl]) - np.sum((d["s"] / hu_)[b.su])))
        theta_max = state.setdefault("theta_max", 1e4 * max(1.0, theta))
        theta_min = state.setdefault("theta_min", 1e-4 * max(1.0, theta))
        alpha = ap_max
        while alpha >= ALPHA_MIN:
            x_t, s_t = st["x"] + alpha * d["x"], st["s"] + alpha * d["s"]
            f_t, g_t = self.ev.fg(x_t)
            th_t, ph_t = self._theta_phi(x_t, s_t, g_t, f_t, mu)
            if np.isfinite(ph_t) and np.isfinite(th_t) and th_t <= theta_max:
                switching = dphi < 0 and alpha * (-dphi) ** S_PHI > DELTA * theta**S_THETA
                if switching and theta <= theta_min:
                    if ph_t <= phi + ETA_PHI * alpha * dphi and not _dominated(filt, th_t, ph_t):
                        return d, alpha, ad
                elif ((th_t <= (1 - GAMMA_THETA) * theta or ph_t <= phi - GAMMA_PHI * theta)
                      and not _dominated(filt, th_t, ph_t)):
                    filt.append(((1 - GAMMA_THETA) * theta, phi - GAMMA_PHI * theta))
                    return d, alpha, ad
            # a step too small to matter: take it (Ipopt's tiny-step rule)
            if np.max(np.abs(alpha * d["x"]) / (1 + np.abs(st["x"]))) < 1e-14:
                return d, alpha, ad
            alpha *= 0.5
        raise _Failure("the line search found no acceptable step (a restoration phase "
                       "would be needed)", st["x"], state["it"])


def _dominated(filt, theta, phi) -> bool:
    return any(theta >= t and phi >= p for t, p in filt)
