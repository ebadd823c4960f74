"""The status of a solve, shared by the solvers and the Result."""

from __future__ import annotations

import enum


class Status(str, enum.Enum):
    OPTIMAL = "optimal"              # solver converged to its tolerance
    ACCEPTABLE = "acceptable"        # converged to the solver's looser "acceptable" level
    INFEASIBLE = "infeasible"        # no trajectory keeps the limits
    MAX_ITER = "max_iter"            # iteration limit reached
    FAILED = "failed"                # any other solver failure
    LIMITS_EXCEEDED = "limits_exceeded"  # solved, but the verified peaks break a limit

    @property
    def ok(self) -> bool:
        return self in (Status.OPTIMAL, Status.ACCEPTABLE)
