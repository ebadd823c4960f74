"""The evaluation of path.Path (piecewise polynomials and their s-derivatives) in C, one
point at a time.

path.py keeps the same Horner scheme in numpy, segment by segment: it is the fallback where
no C compiler works and the reference of the tests (tests/test_path.py holds the two to the
same bits: the same operations in the same order, no contraction). numpy's loop costs ~2
array operations per degree and segment plus the masks, ~0.1–0.25 ms per call at the few
hundred to two thousand points a new task evaluates the path at; here ~15–50 µs.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from .compiled import CompiledLibrary, address

_C = r"""
/* out[i, :cols] = (u^j)_j @ M_seg[:, :cols] by Horner in u = s[i] − s0[seg] for the segment
   of s[i]: the last start <= s[i] (left: < s[i]), clipped to 0 … nseg − 1, NaN to the last
   (numpy.searchsorted's order). M_seg is the (deg1[seg], width) table at M + off[seg]. */
void ppoly_eval(long long n, const double* s, long long nseg, const double* s0,
                const long long* deg1, const long long* off, const double* M,
                long long width, long long cols, int left, double* out)
{
    long long i, j, c, g = 0;
    for (i = 0; i < n; ++i) {
        double x = s[i], u;
        const double* Mg;
        double* o = out + i * cols;
        long long cnt = 0;
        if (x != x) cnt = nseg;
        else if (left) { while (cnt < nseg && s0[cnt] < x) ++cnt; }
        else { while (cnt < nseg && s0[cnt] <= x) ++cnt; }
        g = cnt - 1;
        if (g < 0) g = 0;
        if (g > nseg - 1) g = nseg - 1;
        u = x - s0[g];
        Mg = M + off[g];
        for (c = 0; c < cols; ++c) o[c] = Mg[(deg1[g] - 1) * width + c];
        for (j = deg1[g] - 2; j >= 0; --j)
            for (c = 0; c < cols; ++c) o[c] = o[c] * u + Mg[j * width + c];
    }
}
"""

OPT_FLAGS = ["-O2", "-fno-math-errno"]   # the same bits at every level (no contraction)
_P = ctypes.c_void_p
_L = ctypes.c_longlong


@lru_cache(maxsize=1)
def _function():
    lib = CompiledLibrary("diamond_path", [], extra_c=_C, opt_flags=OPT_FLAGS, warn=False)
    fns = lib.c_functions((("ppoly_eval", [_L, _P, _L, _P, _P, _P, _P, _L, _L, ctypes.c_int, _P],
                            None),))
    return None if fns is None else fns["ppoly_eval"]


class Tables:
    """One path's segment starts and derivative matrices packed for ppoly_eval."""

    def __init__(self, starts, matrices):
        self.s0 = np.ascontiguousarray(starts, dtype=float)
        self.deg1 = np.array([len(m) for m in matrices], dtype=np.int64)
        self.width = matrices[0].shape[1]
        # (np.r_ costs ~20 µs of a new path's ~0.25 ms set-up)
        self.off = np.concatenate([[0], np.cumsum(self.deg1[:-1]) * self.width]).astype(np.int64)
        self.M = np.ascontiguousarray(np.concatenate(matrices), dtype=float)

    def evaluate(self, s: np.ndarray, cols: int, left: bool) -> np.ndarray | None:
        """(len(s), cols): the first cols columns of every point's row, or None without
        the library."""
        f = _function()
        if f is None or cols > self.width:
            return None
        s = np.ascontiguousarray(s, dtype=float)
        out = np.empty((len(s), cols))
        f(len(s), address(s), len(self.s0), address(self.s0), address(self.deg1),
          address(self.off), address(self.M), self.width, cols, int(left), address(out))
        return out
