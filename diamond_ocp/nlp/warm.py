"""A solution of a StructuredNLP moved onto another grid: the warm start of a solve on a
refined (or coarsened) grid from a solution of the same task on another one.

Every unknown of a StructuredNLP lives at a place along the grid (a node, or an interval's
middle: ``StructuredNLP.stage``); each family of unknowns (by name, ``StructuredNLP.x``) is
interpolated linearly in the path parameter s from the old grid to the new one, and held
at its end values beyond the old family's first and last place.

Only the unknowns move, not the multipliers: the fast solver starts a warm solve close to
the complementarity it ends at (fast.WARM_MU) with its multipliers from there, and on the
test tasks moving the multipliers as well (as densities along the grid) saved no
iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .structured import StructuredNLP


@dataclass(frozen=True)
class WarmPoint:
    """The unknowns x of a solution of ``nlp`` on ``grid`` [m] (the NLP's own units)."""

    nlp: StructuredNLP
    grid: np.ndarray
    x: np.ndarray

    def onto(self, nlp: StructuredNLP, grid: np.ndarray) -> np.ndarray | None:
        """The unknowns for ``nlp`` on ``grid`` (same path), or None where the two NLPs do
        not have the same families of unknowns or the grids not the same length."""
        old = self.nlp
        if set(old.x) != set(nlp.x):
            return None
        if abs(grid[-1] - self.grid[-1]) > 1e-12 * abs(self.grid[-1]) or grid[0] != self.grid[0]:
            return None     # another path
        s_old, s_new = _places(old.stage, self.grid), _places(nlp.stage, grid)
        x = np.zeros(nlp.n_x)
        for name, new in nlp.x.items():
            io = np.asarray(old.x[name]).ravel()
            new = np.asarray(new).ravel()
            x[new] = np.interp(s_new[new], s_old[io], self.x[io])  # stages increase
        return x


def _places(stage: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The path parameter of each stage (node k at grid[k], k + ½ halfway to grid[k+1])."""
    return np.interp(np.asarray(stage, dtype=float), np.arange(len(grid)), grid)
