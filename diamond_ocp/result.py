"""The one result object of a solve, resampled on demand (docs/reference.md, "Output files").

Its peaks and active limits come from a verification of the continuous trajectory that does
not depend on any export rate: every limit measured at VERIFY_SAMPLES points in time inside
every interval, at every node and at the switching points (limits.check_profile).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .errors import InfeasibleError, SolverError
from .limits import active_limits, check_profile, every_limit
from .profile import ConstantAccelerationProfile
from .status import Status

ACTIVE_TOL = 5e-3    # a limit counts as active where it is used to within 0.5 %
LIMIT_TOL = 5e-3     # verified peaks above a limit by more than this are never "optimal"
VERIFY_SAMPLES = 8   # points per interval of the verification (and of the convex back-off)
VERIFY_POINTS = 4000  # fewer per interval where a profile has more than this many intervals

COLUMNS = ("t", "s", "sd", "sdd", "sddd", "x", "y", "vx", "vy", "ax", "ay",
           "q1", "q2", "qd1", "qd2", "qdd1", "qdd2", "tau1", "tau2")

__all__ = ["COLUMNS", "Result", "Status"]


@dataclass(frozen=True, eq=False)
class Result:
    """A planned trajectory (or a failed attempt, with ``status`` saying why).

    traversal_time [s], solve_time [s] (wall time of the solve, construction included),
    profile: the time parametrisation s(t) (see profile.py), dynamics: the model along the
    path, used to resample every column of trajectory.csv. enforced: the names of the
    limits the method kept (the others are only measured); nlp_solver: the NLP solver that
    produced it ("fast", "ipopt"; "" for the phase plane and the peers).
    """

    method: str
    N: int
    status: Status
    traversal_time: float
    solve_time: float
    profile: Any
    dynamics: Any
    message: str = ""
    iterations: int = 0
    info: dict = field(default_factory=dict)
    enforced: tuple = ()
    nlp_solver: str = ""
    warnings: tuple = ()
    _checked: Any = field(default=None, repr=False)  # (profile, Check) the planner measured
    _nlp_profile: Any = field(default=None, repr=False)  # before the back-off (nlp_profile)

    @property
    def problem(self):
        return self.dynamics.problem

    @property
    def limits(self):
        """The limits the problem sets (limits.Limit objects)."""
        return active_limits(self.problem.limits)

    @property
    def nlp_profile(self):
        """The profile of the NLP's own optimum on this grid, before the convex back-off
        moved bounds in (the profile itself where none did): the error estimate of the
        refinement compares these, and counts the back-off's cost apart (refine.py)."""
        return self.profile if self._nlp_profile is None else self._nlp_profile

    @property
    def impulsive_jerk(self) -> bool:
        """True where s̈ jumps between steps (the phase-plane profile without jerk limit)."""
        return isinstance(self.profile, ConstantAccelerationProfile)

    @property
    def enforces_jerk(self) -> bool:
        """Whether the method kept the path-jerk limit."""
        return "jerk" in self.enforced

    def sample(self, rate: float | None = None) -> dict[str, np.ndarray]:
        """The columns of trajectory.csv at ``rate`` Hz (default output.sample_rate).

        Rows at t = k/rate for k/rate < T, then a last row at t = T exactly.
        """
        rate = float(rate or self.problem.output.sample_rate)
        if not rate > 0:
            raise ValueError(f"rate = {rate!r}: must be positive")
        T = self.traversal_time
        t = np.arange(int(np.ceil(T * rate)) + 1) / rate
        t = np.concatenate([t[t < T], [T]])
        return self.sample_at(t)

    def sample_at(self, t: np.ndarray) -> dict[str, np.ndarray]:
        s, sd, sdd, sddd = self.profile.sample(t)
        c = self.dynamics.at(s)
        v = c.f_s * sd[:, None]
        a = c.f_s * sdd[:, None] + c.f_ss * (sd**2)[:, None]
        qd = c.q_s * sd[:, None]
        qdd = c.q_s * sdd[:, None] + c.q_ss * (sd**2)[:, None]
        tau = c.torque(sdd, sd**2)
        cols = {"t": t, "s": s, "sd": sd, "sdd": sdd, "sddd": sddd,
                "x": c.f[:, 0], "y": c.f[:, 1], "vx": v[:, 0], "vy": v[:, 1],
                "ax": a[:, 0], "ay": a[:, 1], "q1": c.q[:, 0], "q2": c.q[:, 1],
                "qd1": qd[:, 0], "qd2": qd[:, 1], "qdd1": qdd[:, 0], "qdd2": qdd[:, 1],
                "tau1": tau[:, 0], "tau2": tau[:, 1]}
        return {k: cols[k] for k in COLUMNS}

    @cached_property
    def verification(self):
        """Every kind of limit measured on the continuous trajectory (limits.Check), at
        VERIFY_SAMPLES points per interval (fewer where there are more than VERIFY_POINTS
        intervals), the nodes and the switching points."""
        own = self.__dict__.get("enforced_check") or self._own_check()
        if own is not None and own.state is not None:
            # the same samples: the limits the enforced check lacks measured there
            return own.extended(every_limit(self.problem.limits))
        extra = self.info.get("switch_times", ())
        return check_profile(every_limit(self.problem.limits), self.dynamics, self.profile,
                             verify_density(len(self.profile.dt)), extra)

    @cached_property
    def enforced_check(self):
        """The enforced limits measured as the verification measures them (limits.Check,
        the same points): the planner's own check of this profile where it has one (the
        convex back-off's), the verification where it was measured, else a check of the
        enforced limits alone (the third-order terms that only unenforced limits need are
        left to the verification)."""
        own = self._own_check()
        if own is not None and set(self.enforced) <= {lim.name for lim in own.limits}:
            return own
        if "verification" in self.__dict__:
            return self.verification
        limits = [lim for lim in every_limit(self.problem.limits) if lim.name in self.enforced]
        return check_profile(limits, self.dynamics, self.profile,
                             verify_density(len(self.profile.dt)),
                             self.info.get("switch_times", ()))

    def _own_check(self):
        if self._checked is not None and self._checked[0] is self.profile:
            return self._checked[1]
        return None

    def dense(self) -> dict[str, np.ndarray]:
        """The columns at the verification's times (sorted): what the plots draw (computed
        once; the arrays are shared, not to be modified)."""
        return self._dense

    @cached_property
    def _dense(self) -> dict[str, np.ndarray]:
        return self.sample_at(np.unique(self.verification.t))

    @cached_property
    def _peaks(self) -> dict[str, float | None]:
        chk = self.verification
        out = {}
        for lim in chk.limits:
            impulsive = lim.order == 3 and self.impulsive_jerk
            peak = None if impulsive else chk.peak(lim)
            out[f"peak_{lim.summary}"] = peak
            out[f"peak_{lim.summary}_ratio"] = (
                None if peak is None or not lim.bound else peak / lim.bound)
        return out

    @property
    def peak_torque_ratio(self) -> float:
        """max |τ_i| / tau_max on the verified trajectory."""
        return self._ratio_of("torque")

    @property
    def peak_velocity_ratio(self) -> float | None:
        """max |θ̇_i| / qd_max on the verified trajectory (None without qd_max)."""
        return self._ratio_of("joint_speed")

    @property
    def peak_jerk_ratio(self) -> float | None:
        """max |s⃛| / jerk_max on the verified trajectory (None without jerk_max)."""
        return self._ratio_of("jerk")

    def peak_ratio(self, limit) -> float | None:
        """The verified peak of ``limit`` over its bound (None without a bound): from the
        enforced check where the limit is enforced and the verification of every kind was
        not needed yet, else from the verification."""
        if not limit.bound:
            return None
        chk = self.enforced_check if "verification" not in self.__dict__ else None
        if chk is None or limit.name not in chk.values:
            return self._peaks[f"peak_{limit.summary}_ratio"]
        if limit.order == 3 and self.impulsive_jerk:
            return None
        return chk.peak(limit) / limit.bound

    def _ratio_of(self, name: str) -> float | None:
        return self.peak_ratio(next(k for k in every_limit(self.problem.limits)
                                    if k.name == name))

    def worst_excess(self) -> float:
        """The largest relative excess over the limits the method enforces (0 if none), on
        the verified trajectory (enforced_check)."""
        chk = self.enforced_check
        out = [0.0]
        for lim in chk.limits:
            if lim.name in self.enforced and lim.bound and not (
                    lim.order == 3 and self.impulsive_jerk):
                out.append(chk.peak(lim) / lim.bound - 1.0)
        return max(out)

    def active_constraints(self) -> dict:
        """Which enforced limit is active when: the share of the time each is within
        ACTIVE_TOL of its value, and the runs as intervals in t [s] and s [m]."""
        chk = self.verification
        order = np.argsort(chk.t, kind="stable")
        t, s = chk.t[order], chk.s[order]
        # time weight of each sample: half the gaps to its neighbours
        w = np.diff(np.concatenate([[t[0]], 0.5 * (t[1:] + t[:-1]), [t[-1]]]))
        total = max(t[-1] - t[0], 1e-300)
        frac, runs = {}, []
        for lim in self.limits:
            if lim.name not in self.enforced:
                continue
            ratio = chk.ratio(lim)[order]
            labels = dict.fromkeys(lim.labels)
            for label in labels:
                cols = [j for j, x in enumerate(lim.labels) if x == label]
                f = np.max(ratio[:, cols], axis=1) >= 1 - ACTIVE_TOL
                frac[label] = float(np.sum(w[f]) / total)
                edges = np.flatnonzero(np.diff(np.concatenate([[0], f.astype(int), [0]])))
                for k0, k1 in zip(edges[::2], edges[1::2]):
                    runs.append({"constraint": label, "t_start": float(t[k0]),
                                 "t_end": float(t[k1 - 1]), "s_start": float(s[k0]),
                                 "s_end": float(s[k1 - 1])})
        runs.sort(key=lambda r: r["t_start"])
        return {"fraction_of_time": frac, "intervals": runs}

    def summary(self) -> dict[str, Any]:
        """The content of summary.json."""
        out = {
            "method": self.method,
            "N": self.N,
            "traversal_time": self.traversal_time,
            "solve_time": self.solve_time,
            "status": self.status.value,
            "message": self.message,
            "iterations": self.iterations,
            "nlp_solver": self.nlp_solver or None,
            "enforced_limits": [str(lim) for lim in self.limits if lim.name in self.enforced],
            "warnings": list(self.warnings),
        }
        if np.isfinite(self.traversal_time):
            out.update(self._peaks)
            out["active_constraints"] = self.active_constraints()
        else:
            out.update({f"peak_{lim.summary}_ratio": None
                        for lim in every_limit(self.problem.limits)})
        for key in ("error_estimate", "refinement_rounds", "initial_N", "final_N",
                    "backoff_rounds"):
            if key in self.info:
                out[key] = self.info[key]
        out["path_length"] = self.dynamics.length
        out["config"] = self.problem.to_dict()
        return out


def not_enforced_warnings(problem, method: str, enforced) -> tuple:
    """One warning per configured limit the method does not enforce."""
    return tuple(f"{lim} = {lim.bound:g} {lim.unit} is not enforced by method '{method}'"
                 for lim in active_limits(problem.limits) if lim.name not in enforced)


def verify_density(n_intervals: int) -> int:
    """Points per interval of the verification of a profile of n_intervals intervals."""
    return max(1, min(VERIFY_SAMPLES, int(np.ceil(VERIFY_POINTS / max(n_intervals, 1)))))


def finish(method: str, N: int, status: Status, profile, dyn, t0: float, *, message: str,
           iterations: int, enforced, nlp_solver: str = "", checked=None, nlp_profile=None,
           **info) -> Result:
    """The Result of a solve started at perf_counter() t0; raises InfeasibleError or
    SolverError (with the Result attached) unless the status is ok. checked: the planner's
    own verification-grade Check of this profile (every limit at verify_density, no extra
    points), which Result.verification then reuses; nlp_profile: the NLP's optimum before
    a back-off changed it (Result.nlp_profile)."""
    T = profile.duration if status.ok else float("nan")
    if status.ok and not np.isfinite(T):  # e.g. a node at rest inside a too coarse grid
        status, T = Status.FAILED, float("nan")
        message += ", but the trajectory stops inside the path (grid too coarse: raise solver.N)"
    warn = not_enforced_warnings(dyn.problem, method, enforced)
    result = Result(method=method, N=N, status=status, traversal_time=T,
                    solve_time=time.perf_counter() - t0, profile=profile, dynamics=dyn,
                    message=message, iterations=iterations, info=info,
                    enforced=tuple(enforced), nlp_solver=nlp_solver, warnings=warn,
                    _checked=None if checked is None else (profile, checked),
                    _nlp_profile=nlp_profile)
    raise_on_failure(result)
    return result


def raise_on_broken_limits(result: Result, where: str, advice: str) -> None:
    """SolverError (status limits_exceeded, the failed Result attached) where a verified
    peak (Result.enforced_check) breaks an enforced limit by more than LIMIT_TOL; where:
    where the excess comes from ("between the grid nodes"), advice: what to change."""
    chk = result.enforced_check
    excess = {str(lim): float(np.max(chk.ratio(lim))) - 1 for lim in result.limits
              if lim.name in result.enforced and lim.bound and chk.values[lim.name].size}
    if not excess:
        return
    name, value = max(excess.items(), key=lambda kv: kv[1])
    if value <= LIMIT_TOL:
        return
    failed = dataclasses.replace(result, status=Status.LIMITS_EXCEEDED)
    raise SolverError(f"{result.method}: the trajectory breaks {name} by {100 * value:.2f} % "
                      f"{where} (more than {100 * LIMIT_TOL:g} %): {advice}", result=failed)


def raise_on_failure(result: Result) -> None:
    if result.status.ok:
        return
    solver = result.nlp_solver or "solver"
    if result.status is Status.INFEASIBLE:
        raise InfeasibleError(
            f"{result.method}: the solver found no trajectory within the limits "
            f"({solver}: {result.message})", result=result)
    raise SolverError(
        f"{result.method}: the solver failed after {result.iterations} iterations "
        f"(status {result.status.value}, {solver}: {result.message})", result=result)
