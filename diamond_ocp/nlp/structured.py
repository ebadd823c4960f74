"""NLPs made of repeated blocks: written once per block, assembled for Ipopt, read by the
structure-exploiting solver.

Both transcriptions have rows that each read the unknowns of one grid interval or of one
node. A ``Block`` is one small SX Function of (z, q) — z the unknowns of one copy, q its
parameters — and index arrays that place n copies in the NLP: which entries of x form z,
which entries of the parameter vector p form q, which rows of g the outputs are. From the
block's own derivatives (a small Jacobian, a small Lagrangian Hessian) the NLP's constraint
Jacobian and Hessian are N copies placed by the same index arrays; ``assemble`` gives Ipopt
an ordinary nlpsol dict plus ``jac_g`` and ``hess_lag``, equal to CasADi's derivatives of
the same NLP (tests/test_structured.py), and nlp/fast.py evaluates the same derivative
functions column-wise.

Rows and unknowns are found by name (``StructuredNLP.rows``, ``StructuredNLP.x``), never by
offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

# Block.derivatives by the block's Functions: the NLPs of every grid size share their block
# Functions (convex._blocks, jerk's are built once per limit shapes), so a new N builds no
# derivative. Each entry holds its Functions, so that their ids are never reused.
_DERIVATIVES: dict = {}
_DERIVATIVES_MAX = 256


@dataclass
class Block:
    """n copies of one row function.

    fun: SX Function (z, q) -> rows (R×1).
    var: (len(z), n) int, the position in x of z[j] of copy k.
    param: (len(q), n) int, the position in p of q[j] of copy k.
    row: (R, n) int, the position in g of row r of copy k.
    objective: optional SX Function (z, q) -> this copy's share of f.
    """

    fun: ca.Function
    var: np.ndarray
    param: np.ndarray
    row: np.ndarray
    objective: ca.Function | None = None

    @property
    def n(self) -> int:
        return self.var.shape[1]

    @cached_property
    def derivatives(self) -> dict:
        """The block's derivative Functions (z, q, …):

        rows_jac: (z, q) -> (rows, d rows/dz);
        objective_grad: (z, q) -> (objective, d objective/dz) (absent without objective);
        hess: (z, q, lam, sigma) -> d²(lamᵀ rows + sigma objective)/dz², upper triangle.

        Built once per (fun, objective) and shared by every Block of the same Functions.
        """
        key = (id(self.fun), id(self.objective))
        hit = _DERIVATIVES.get(key)
        if hit is not None and hit[0] is self.fun and hit[1] is self.objective:
            return hit[2]
        out = self._derivatives()
        if len(_DERIVATIVES) >= _DERIVATIVES_MAX:
            _DERIVATIVES.clear()
        _DERIVATIVES[key] = (self.fun, self.objective, out)
        return out

    def _derivatives(self) -> dict:
        z = ca.SX.sym("z", self.fun.sparsity_in(0))
        q = ca.SX.sym("q", self.fun.sparsity_in(1))
        rows = self.fun(z, q)
        lam = ca.SX.sym("lam", rows.shape[0])
        sigma = ca.SX.sym("sigma")
        lagrangian = ca.dot(lam, rows)
        name = self.fun.name()
        out = {"rows_jac": ca.Function(name + "_rows_jac", [z, q],
                                       [rows, ca.jacobian(rows, z)])}
        if self.objective is not None:
            obj = self.objective(z, q)
            lagrangian += sigma * obj
            out["objective_grad"] = ca.Function(name + "_objective_grad", [z, q],
                                                [obj, ca.gradient(obj, z)])
        out["hess"] = ca.Function(name + "_hess", [z, q, lam, sigma],
                                  [ca.triu(ca.hessian(lagrangian, z)[0])])
        return out


@dataclass
class StructuredNLP:
    """min f(x) s.t. lbg ≤ g(x) ≤ ubg, lbx ≤ x ≤ ubx, with f and g made of blocks.

    n_x, n_g, n_p: sizes of x, g and the parameter vector p. rows: name -> indices into g;
    x: name -> indices into x; stage: (n_x,) float, where along the grid each unknown lives
    (node k at k, an interval's unknowns between its nodes): the structure-exploiting
    solver orders by it to make the Newton matrix banded. key: identifies the structure
    (kind, N, limit shapes) for caches.
    """

    key: tuple
    n_x: int
    n_g: int
    n_p: int
    blocks: list
    rows: dict = field(default_factory=dict)
    x: dict = field(default_factory=dict)
    stage: np.ndarray | None = None
    expand: bool = True  # give Ipopt the SX form (see assemble)

    @cached_property
    def ipopt_problem(self):
        """(nlp dict, derivative options) for casadi.nlpsol (built once per structure)."""
        return assemble(self, self.expand)


def _scatter(index: np.ndarray, size: int) -> ca.DM:
    """The 0/1 matrix (size × len(index)) that puts entry i at position index[i]
    (and sums entries sharing a position)."""
    m = len(index)
    return ca.DM.triplet(index.tolist(), list(range(m)), ca.DM.ones(m), size, m)


def _sparse(values: ca.MX, rows: np.ndarray, cols: np.ndarray, shape) -> ca.MX:
    """A sparse MX matrix from a column of nonzeros at (rows, cols), duplicates summed."""
    keys = cols.astype(np.int64) * shape[0] + rows  # column-major, CasADi's nonzero order
    uniq, slot = np.unique(keys, return_inverse=True)
    sp = ca.Sparsity.triplet(shape[0], shape[1], (uniq % shape[0]).tolist(),
                             (uniq // shape[0]).tolist())
    return ca.MX(sp, ca.mtimes(_scatter(slot, len(uniq)), values))


def _triplets(block_values: ca.MX, n: int):
    """Nonzeros of a horizontal stack of n equal blocks: (values, row, column in the copy,
    copy)."""
    width = block_values.shape[1] // n
    r, c = (np.asarray(v, dtype=np.int64) for v in block_values.sparsity().get_triplet())
    return block_values.nz[:], r, c % width, c // width


def _gather(v: ca.MX, index: np.ndarray) -> ca.MX:
    """v[index] as an MX matrix of index's shape (index (a, n) of positions in v)."""
    a, n = index.shape
    picked = ca.mtimes(ca.DM.triplet(list(range(index.size)), index.ravel(order="F").tolist(),
                                     ca.DM.ones(index.size), index.size, v.shape[0]), v)
    return ca.reshape(picked, a, n)


def assemble(nlp: StructuredNLP, expand: bool = True):
    """(nlp dict, derivative options) for nlpsol: g[block.row] = block rows, f = sum of the
    blocks' objectives, and the Jacobian and upper-triangular Lagrangian Hessian from the
    blocks' own derivatives.

    expand: return SX (the MX graph inlined): for the convex NLP ~3x faster to evaluate
    than the MX graph, for the jerk NLP (larger blocks, evaluated as mapped calls) slower."""
    x = ca.MX.sym("x", nlp.n_x)
    p = ca.MX.sym("p", nlp.n_p)
    n_g = nlp.n_g
    g = ca.MX(n_g, 1)
    f = ca.MX(0)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", n_g)
    jac_parts, hess_parts = [], []
    for blk in nlp.blocks:
        R = blk.fun.size1_out(0)
        z, q = _gather(x, blk.var), _gather(p, blk.param)
        d = blk.derivatives
        rows, jac = d["rows_jac"].map(blk.n)(z, q)
        scatter = _scatter(blk.row.ravel(order="F"), n_g)   # entry r + R k to its row of g
        g = g + ca.mtimes(scatter, ca.vec(rows))
        if blk.objective is not None:
            f = f + ca.sum2(blk.objective.map(blk.n)(z, q))
        v, r, c, k = _triplets(jac, blk.n)
        jac_parts.append((v, blk.row[r, k], blk.var[c, k]))
        lam_blk = ca.reshape(ca.mtimes(scatter.T, lam_g), R, blk.n)
        v, r, c, k = _triplets(d["hess"].map(blk.n)(z, q, lam_blk, lam_f), blk.n)
        gr, gc = blk.var[r, k], blk.var[c, k]
        lo, hi = np.minimum(gr, gc), np.maximum(gr, gc)  # the global upper triangle
        hess_parts.append((v, lo, hi))

    def stack(parts, shape):
        return _sparse(ca.vertcat(*[p_[0] for p_ in parts]),
                       np.concatenate([p_[1] for p_ in parts]),
                       np.concatenate([p_[2] for p_ in parts]), shape)

    jac = stack(jac_parts, (n_g, nlp.n_x))
    hess = stack(hess_parts, (nlp.n_x, nlp.n_x))
    derivatives = {
        "jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }
    if not expand:
        return {"x": x, "p": p, "f": f, "g": g}, derivatives
    fg = ca.Function("nlp_fg", [x, p], [f, g]).expand()
    xs, ps = ca.SX.sym("x", nlp.n_x), ca.SX.sym("p", nlp.n_p)
    fs, gs = fg(xs, ps)
    return ({"x": xs, "p": ps, "f": fs, "g": gs},
            {k: fun.expand() for k, fun in derivatives.items()})
