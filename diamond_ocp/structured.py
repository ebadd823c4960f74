"""NLPs assembled from repeated blocks, with their derivatives assembled the same way.

Both transcriptions have rows that each read the unknowns of one grid interval or of one
node. Written once per block as a small SX Function and mapped over the grid, the NLP's
constraint Jacobian and Lagrangian Hessian are N copies of one small Jacobian and one small
Hessian, placed by index arrays; CasADi derives 5×5 blocks instead of differentiating the
whole NLP symbolically (which took 0.33 s of a 0.8 s cold jerk solve at N = 200; this takes
0.01 s). The result is an ordinary nlpsol dict plus the options ``jac_g`` and
``hess_lag``, equal to CasADi's own derivatives of the same NLP (tests/test_jerk.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass
class Block:
    """n copies of one row function.

    fun: SX Function (z, *params) -> rows (R×1); z holds the copy's unknowns.
    z: (len(z), n) MX, column k the unknowns of copy k (slices of x).
    params: the other arguments, (len, n) or one column broadcast to every copy.
    var: (len(z), n) int, the position in x of z[j] of copy k.
    row: (R, n) int, the position in g of row r of copy k.
    objective: optional SX Function of the same arguments -> this copy's share of f.
    """

    fun: ca.Function
    z: ca.MX
    params: list
    var: np.ndarray
    row: np.ndarray
    objective: ca.Function | None = None

    @property
    def n(self) -> int:
        return self.var.shape[1]


def parameters(sizes: list[int]) -> tuple[ca.MX, list[ca.MX]]:
    """An MX parameter vector of the given block sizes, and its blocks in order."""
    p = ca.MX.sym("p", int(sum(sizes)))
    bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    return p, [p[lo: hi] for lo, hi in zip(bounds[:-1], bounds[1:])]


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


def assemble(x: ca.MX, p: ca.MX, blocks: list[Block], n_g: int, expand: bool = False):
    """(nlp dict, derivative options) for nlpsol: g[block.row] = block rows, f = sum of the
    blocks' objectives, and the Jacobian and upper-triangular Lagrangian Hessian.

    expand: return SX (the MX graph inlined): faster to evaluate (the convex NLP's
    functions take 4 instead of 12 ms per solve at N = 200), slower to build (0.01 s for
    the convex NLP, 0.12 s for the jerk NLP, against ~1 ms)."""
    n_x = x.shape[0]
    g = ca.MX(n_g, 1)
    f = ca.MX(0)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", n_g)
    jac_parts, hess_parts = [], []
    for blk in blocks:
        R = blk.fun.size1_out(0)
        rows = blk.fun.map(blk.n)(blk.z, *blk.params)               # (R, n)
        scatter = _scatter(blk.row.ravel(order="F"), n_g)   # entry r + R k to its row of g
        g = g + ca.mtimes(scatter, ca.vec(rows))
        z = ca.SX.sym("z", blk.fun.sparsity_in(0))
        args = [z] + [ca.SX.sym(f"q{i}", blk.fun.sparsity_in(i + 1))
                      for i in range(len(blk.params))]
        lam = ca.SX.sym("lam", R)
        sigma = ca.SX.sym("sigma")
        block_rows = blk.fun(*args)
        lagrangian = ca.dot(lam, block_rows)
        if blk.objective is not None:
            f = f + ca.sum2(blk.objective.map(blk.n)(blk.z, *blk.params))
            lagrangian += sigma * blk.objective(*args)
        d_jac = ca.Function(blk.fun.name() + "_jac", args, [ca.jacobian(block_rows, z)])
        d_hess = ca.Function(blk.fun.name() + "_hess", args + [lam, sigma],
                             [ca.hessian(lagrangian, z)[0]])
        v, r, c, k = _triplets(d_jac.map(blk.n)(blk.z, *blk.params), blk.n)
        jac_parts.append((v, blk.row[r, k], blk.var[c, k]))
        lam_blk = ca.reshape(ca.mtimes(scatter.T, lam_g), R, blk.n)
        v, r, c, k = _triplets(d_hess.map(blk.n)(blk.z, *blk.params, lam_blk, lam_f),
                               blk.n)
        gr, gc = blk.var[r, k], blk.var[c, k]
        upper = np.flatnonzero(gr <= gc)
        hess_parts.append((v[upper.tolist()], gr[upper], gc[upper]))

    def stack(parts, shape):
        return _sparse(ca.vertcat(*[p[0] for p in parts]),
                       np.concatenate([p[1] for p in parts]),
                       np.concatenate([p[2] for p in parts]), shape)

    jac = stack(jac_parts, (n_g, n_x))
    hess = stack(hess_parts, (n_x, n_x))
    derivatives = {
        "jac_g": ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }
    if not expand:
        return {"x": x, "p": p, "f": f, "g": g}, derivatives
    fg = ca.Function("nlp_fg", [x, p], [f, g]).expand()
    xs, ps = ca.SX.sym("x", x.shape[0]), ca.SX.sym("p", p.shape[0])
    fs, gs = fg(xs, ps)
    return ({"x": xs, "p": ps, "f": fs, "g": gs},
            {k: fun.expand() for k, fun in derivatives.items()})
