"""The NLP machinery a planner keeps: the built transcriptions per structure and the NLP
solvers, with the fast solver as the default and Ipopt as its fallback."""

from __future__ import annotations

from ..status import Status
from .convex import ConvexNLP
from .fast import FastSolver
from .ipopt import IpoptSolver, Solution
from .jerk import JerkNLP

NLP_SOLVERS = ("fast", "ipopt")
UNAVAILABLE = ("unavailable: its C kernel was not compiled (no C compiler found, or "
               "DIAMOND_OCP_NO_COMPILE set); Ipopt solved instead")


class Solvers:
    """Transcriptions built once per (N, limit shapes) and the solvers that run them.

    nlp_solver: "fast" (the structure-exploiting solver, falling back to Ipopt wherever it
    does not converge) or "ipopt". observer: None, or a callable told of every solve and of
    the fast solver's iterations, observer(solver, option_set, n_intervals, iteration,
    objective) (iteration -1 and objective None at the start of a solve). Where it also has
    a method watch(solver, option_set, n_intervals, reader), the fast solver's iterations
    stay in its C loop, and watch is given reader() -> (iteration, objective) of the loop
    under way instead, to read from another thread (the command line's progress line:
    with a call per iteration the iterations run in Python, 5-15 % slower)."""

    def __init__(self, nlp_solver: str = "fast", ipopt: IpoptSolver | None = None,
                 fast=None):
        self.nlp_solver = nlp_solver
        self.observer = None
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
              warm=None, fallback: bool = True) -> tuple[Solution, list]:
        """Solve with the configured solver; returns the solution and the attempts made
        [(solver, status message, iterations)]. The fast solver's failures fall back to
        Ipopt with the same option set, unless fallback is False (a solve that only
        refines a result already found); without its C kernel Ipopt solves every NLP.
        warm: None, or the solution data.x0 comes from (a Solution, a warm.WarmPoint)."""
        return self.solve_in_turn(nlp, data, [(option_set, max_iter, max_iter, warm)],
                                  fallback)

    def solve_in_turn(self, nlp, data, tries: list, fallback: bool = True
                      ) -> tuple[Solution, list]:
        """solve with the option sets ``tries`` [(option_set, fast_max_iter,
        ipopt_max_iter, warm)] in turn: the fast solver on each until one converges, then
        Ipopt on each (Ipopt alone with nlp_solver "ipopt"). A fast attempt that ran out of
        iterations goes to Ipopt at once: it was creeping, and so was the next option set
        where measured (the jerk NLP at N = 12000: 400 iterations each, ~2 minutes lost).
        With fallback False only the first option set, on the configured solver. Returns
        the last attempt's solution and every attempt."""
        attempts: list = []
        n = len(data.grid) - 1
        watch = self.observer
        tries = tries if fallback else tries[:1]
        if self.nlp_solver == "fast" and not self.fast.available:
            attempts.append(("fast", UNAVAILABLE, 0))   # Ipopt is then the only solver
        elif self.nlp_solver == "fast":
            for option_set, max_iter, _, warm in tries:
                if watch is not None:
                    watch("fast", option_set, n, -1, None)
                sol = self.fast.solve(nlp, data, option_set, max_iter, warm,
                                      observer=None if watch is None else
                                      _FastObserver(watch, option_set, n))
                attempts.append((sol.solver, sol.message, sol.iterations))
                if sol.status.ok:
                    return sol, attempts
                if sol.status is Status.MAX_ITER:
                    break
            if not fallback:
                return sol, attempts
        for option_set, _, max_iter, warm in tries:
            if watch is not None:
                watch("ipopt", option_set, n, -1, None)
            sol = self.ipopt.solve(nlp, data, option_set, max_iter, warm)
            attempts.append((sol.solver, sol.message, sol.iterations))
            if sol.status.ok:
                break
        return sol, attempts


class _FastObserver:
    """The Solvers' observer as one fast solve's: called with (iteration, objective) where
    the iterations run in Python; with a watch(reader) method (FastSolver.solve: the
    iterations then stay in C) where the Solvers' observer has one."""

    def __init__(self, observer, option_set: str, n: int):
        self.observer, self.option_set, self.n = observer, option_set, n
        if hasattr(observer, "watch"):
            self.watch = self._watch

    def __call__(self, iteration, objective) -> None:
        self.observer("fast", self.option_set, self.n, iteration, objective)

    def _watch(self, reader) -> None:
        self.observer.watch("fast", self.option_set, self.n, reader)
