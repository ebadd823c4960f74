"""Ipopt over a StructuredNLP: the reference solver and the fallback of the fast one.

One ``IpoptSolver`` builds an nlpsol per (structure, option set, iteration limit) once and
reuses it; it maps Ipopt's return status and keeps nothing in module globals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..status import Status

# Ipopt's tol is its scaled NLP error; the objective is the traversal time in seconds
# (~0.1–1 s). The convex NLP needs 1e-14 to reach its optimum to ~1e-10 in T (at 1e-12
# Ipopt stops ~5e-9 short); the jerk NLP needs 1e-11 for ~5e-10 (5e-8 at 1e-10). The bounds
# are not relaxed (Ipopt's default relaxes them by 1e-8 relative, which moves T by ~1e-8):
# Ipopt and the fast solver solve the same problem.
BASE = {"tol": 1e-12, "acceptable_tol": 1e-9, "mu_strategy": "adaptive", "print_level": 0,
        "sb": "yes", "bound_relax_factor": 0.0}
OPTION_SETS = {
    # convex: Mehrotra's predictor-corrector (a convex problem)
    "convex": {"mehrotra_algorithm": "yes", "tol": 1e-14, "acceptable_tol": 1e-10},
    # the convex solve that only starts the jerk solve: moved by the jerk NLP afterwards
    "convex_start": {"mehrotra_algorithm": "yes", "tol": 1e-6, "acceptable_tol": 1e-4},
    # jerk: monotone barrier from a small initial value, from a start inside the limits
    "jerk": {"tol": 1e-11, "mu_strategy": "monotone", "mu_init": 1e-3},
    "jerk_fallback": {"tol": 1e-11, "mu_strategy": "adaptive"},
}
_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
}


@dataclass
class Solution:
    """What an NLP solver returned: status, x, objective f, iterations, the solver's own
    message, which solver produced it, and the multipliers (for warm starts)."""

    status: Status
    x: np.ndarray
    f: float
    iterations: int
    message: str
    solver: str
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    stats: dict = field(default_factory=dict)


class IpoptSolver:
    """Ipopt with CasADi; ``timing_file``: write Ipopt's timing statistics of each solve
    there (the benchmark's profile)."""

    name = "ipopt"

    def __init__(self, timing_file: str | None = None):
        self.timing_file = timing_file
        self._built: dict = {}

    def options(self, option_set: str, max_iter: int) -> dict:
        opts = {"ipopt." + k: v for k, v in {**BASE, **OPTION_SETS[option_set]}.items()}
        opts["ipopt.max_iter"] = int(max_iter)
        opts["print_time"] = False
        if self.timing_file:
            opts.update({"ipopt.output_file": str(self.timing_file),
                         "ipopt.file_print_level": 3,
                         "ipopt.print_timing_statistics": "yes"})
        return opts

    def build(self, nlp, option_set: str, max_iter: int):
        """The nlpsol for a structure (built on first use, then reused)."""
        key = (nlp.key, option_set, int(max_iter))
        if key not in self._built:
            problem, derivatives = nlp.ipopt_problem
            opts = self.options(option_set, max_iter)
            opts.update(derivatives)
            self._built[key] = ca.nlpsol(option_set, "ipopt", problem, opts)
        return self._built[key]

    def solve(self, nlp, data, option_set: str = "convex", max_iter: int = 3000,
              warm=None) -> Solution:
        """Solve from data.x0; warm: None, or the solution data.x0 comes from (its
        multipliers, where it is a Solution that has them, are passed on)."""
        solver = self.build(nlp, option_set, max_iter)
        args = dict(x0=data.x0, p=data.p, lbx=data.lbx, ubx=data.ubx, lbg=data.lbg,
                    ubg=data.ubg)
        lam_g, lam_x = getattr(warm, "lam_g", None), getattr(warm, "lam_x", None)
        if lam_g is not None and lam_x is not None:
            args.update(lam_g0=lam_g, lam_x0=lam_x)
        sol = solver(**args)
        stats = solver.stats()
        return Solution(status=_STATUS.get(stats["return_status"], Status.FAILED),
                        x=np.asarray(sol["x"]).ravel(), f=float(sol["f"]),
                        iterations=int(stats["iter_count"]), message=stats["return_status"],
                        solver=self.name, lam_g=np.asarray(sol["lam_g"]).ravel(),
                        lam_x=np.asarray(sol["lam_x"]).ravel(), stats=stats)
