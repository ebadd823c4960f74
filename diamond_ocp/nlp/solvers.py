"""The NLP machinery a planner keeps: the built transcriptions per structure and the NLP
solvers, with the fast solver as the default and Ipopt as its fallback."""

from __future__ import annotations

from .convex import ConvexNLP
from .fast import FastSolver
from .ipopt import IpoptSolver, Solution
from .jerk import JerkNLP

NLP_SOLVERS = ("fast", "ipopt")


class Solvers:
    """Transcriptions built once per (N, limit shapes) and the solvers that run them.

    nlp_solver: "fast" (the structure-exploiting solver, falling back to Ipopt wherever it
    does not converge) or "ipopt"."""

    def __init__(self, nlp_solver: str = "fast", ipopt: IpoptSolver | None = None,
                 fast=None):
        self.nlp_solver = nlp_solver
        self.ipopt = ipopt or IpoptSolver()
        self._fast = fast
        self._nlps: dict = {}

    @property
    def fast(self):
        if self._fast is None:
            self._fast = FastSolver()
        return self._fast

    def convex_nlp(self, N: int, shapes: tuple) -> ConvexNLP:
        key = ("convex", N, shapes)
        if key not in self._nlps:
            self._nlps[key] = ConvexNLP(N, shapes)
        return self._nlps[key]

    def jerk_nlp(self, N: int, shapes: tuple) -> JerkNLP:
        key = ("jerk", N, shapes)
        if key not in self._nlps:
            self._nlps[key] = JerkNLP(N, shapes)
        return self._nlps[key]

    def solve(self, nlp, data, option_set: str, max_iter: int,
              warm: Solution | None = None, fallback: bool = True) -> tuple[Solution, list]:
        """Solve with the configured solver; returns the solution and the attempts made
        [(solver, status message, iterations)]. The fast solver's failures fall back to
        Ipopt with the same option set, unless fallback is False (a solve that only
        refines a result already found)."""
        attempts = []
        if self.nlp_solver == "fast":
            sol = self.fast.solve(nlp, data, option_set, max_iter, warm)
            attempts.append((sol.solver, sol.message, sol.iterations))
            if sol.status.ok or not fallback:
                return sol, attempts
        sol = self.ipopt.solve(nlp, data, option_set, max_iter, warm)
        attempts.append((sol.solver, sol.message, sol.iterations))
        return sol, attempts
