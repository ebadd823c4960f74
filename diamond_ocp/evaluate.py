"""Column-wise evaluation of the model's CasADi functions on many path points at once.

``model_functions()`` gives the functions of model.generic_model() as callables on arrays
with one point per row: an input is (n, size) or a 1-D vector broadcast to every point, an
output (n, size). They run generated and compiled C code where a C compiler is available
(compiled.py, built once and cached on disk) and CasADi's own evaluation otherwise.
"""

from __future__ import annotations

from functools import lru_cache

from .compiled import CompiledLibrary
from .model import generic_model


class ModelFunctions:
    """path_terms(F, robot) -> [q_s, q_ss, a2, a1, a0] each (n, 2);
    path_terms_3(F, robot) -> [q_sss, a2_s, a1_s, a0_s]; path_angles(F, robot) -> q (n, 2);
    conditioning(r, robot) -> (n, 3). F: (n, 8) the path point and its first three
    s-derivatives; robot: (11,)."""

    def __init__(self):
        g = generic_model()
        lib = CompiledLibrary("diamond_model", [g.path_terms, g.path_terms_3, g.path_angles,
                                                g.conditioning])
        self.compiled = lib.compiled
        self._path_terms = lib["path_terms"]
        self._path_terms_3 = lib["path_terms_3"]
        self._path_angles = lib["path_angles"]
        self._conditioning = lib["conditioning"]

    def path_terms(self, F, robot):
        return self._path_terms(F, robot)

    def path_terms_3(self, F, robot):
        return self._path_terms_3(F, robot)

    def path_angles(self, F, robot):
        return self._path_angles(F, robot)[0]

    def conditioning(self, r, robot):
        return self._conditioning(r, robot)[0]


@lru_cache(maxsize=1)
def model_functions() -> ModelFunctions:
    """The model's functions for column-wise evaluation (built once per process)."""
    return ModelFunctions()
