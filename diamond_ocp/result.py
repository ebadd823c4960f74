"""The one result object of a solve, resampled on demand (SPEC §7–8)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

ACTIVE_TOL = 5e-3  # a limit counts as active where it is used to within 0.5 %

COLUMNS = ("t", "s", "sd", "sdd", "sddd", "x", "y", "vx", "vy", "ax", "ay",
           "q1", "q2", "qd1", "qd2", "qdd1", "qdd2", "tau1", "tau2")


class Status(str, enum.Enum):
    OPTIMAL = "optimal"              # solver converged to its tolerance
    ACCEPTABLE = "acceptable"        # converged to Ipopt's looser "acceptable" level
    INFEASIBLE = "infeasible"        # no trajectory keeps the limits
    MAX_ITER = "max_iter"            # iteration limit reached
    FAILED = "failed"                # any other solver failure

    @property
    def ok(self) -> bool:
        return self in (Status.OPTIMAL, Status.ACCEPTABLE)


@dataclass(frozen=True, eq=False)
class Result:
    """A planned trajectory (or a failed attempt, with ``status`` saying why).

    traversal_time [s], solve_time [s] (wall time of the solve, construction included),
    profile: the time parametrisation s(t) (see profile.py), dynamics: the model along the
    path, used to resample every column of SPEC §7.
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

    @property
    def problem(self):
        return self.dynamics.problem

    @property
    def impulsive_jerk(self) -> bool:
        """True where s̈ jumps between steps (the phase-plane profile without jerk limit)."""
        from .profile import ConstantAccelerationProfile

        return isinstance(self.profile, ConstantAccelerationProfile)

    @property
    def enforces_jerk(self) -> bool:
        """Whether the method kept the path-jerk (and optional rate) limits."""
        return self.method == "jerk" or bool(self.info.get("jerk_limited"))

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
    def _columns(self) -> dict[str, np.ndarray]:
        """The default-rate resampling the summary figures are computed on (once)."""
        return self.sample()

    @cached_property
    def _peaks(self) -> dict[str, float | None]:
        d = self._columns
        lim = self.problem.limits
        tau = max(np.max(np.abs(d["tau1"])), np.max(np.abs(d["tau2"])))
        qd = max(np.max(np.abs(d["qd1"])), np.max(np.abs(d["qd2"])))
        jerk = np.max(np.abs(d["sddd"]))
        qddd, tau_rate = self.rates(d)
        peak_qddd = float(np.max(np.abs(qddd)))
        peak_tau_rate = float(np.max(np.abs(tau_rate)))
        return {
            "peak_torque": float(tau),
            "peak_velocity": float(qd),
            "peak_jerk": float(jerk),
            "peak_joint_jerk": peak_qddd,
            "peak_torque_rate": peak_tau_rate,
            "peak_torque_ratio": float(tau / lim.tau_max),
            "peak_velocity_ratio": float(qd / lim.qd_max) if lim.qd_max else None,
            # the phase-plane profile has s'' constant per step, jumping between steps: its
            # jerk is impulsive, not the 0 of its sddd column, so no finite peak is reported
            "peak_jerk_ratio": (float(jerk / lim.jerk_max)
                                if lim.jerk_max and not self.impulsive_jerk else None),
            "peak_joint_jerk_ratio": peak_qddd / lim.joint_jerk_max if lim.joint_jerk_max else None,
            "peak_torque_rate_ratio": (peak_tau_rate / lim.tau_rate_max
                                       if lim.tau_rate_max else None),
        }

    def rates(self, columns: dict[str, np.ndarray]):
        """Joint jerk q⃛ [rad/s³] and torque rate τ̇ [N m/s], each (n, 2), at the samples:

        q⃛ = q_s s⃛ + 3 q_ss ṡ s̈ + q_sss ṡ³,  τ̇ = a2_s ṡ s̈ + a2 s⃛ + a1_s ṡ³ + 2 a1 ṡ s̈ + a0_s ṡ.
        """
        s, sd, sdd, sddd = (columns[k][:, None] for k in ("s", "sd", "sdd", "sddd"))
        c = self.dynamics.at(columns["s"])
        q_sss = self.dynamics.q_sss(columns["s"])
        a2_s, a1_s, a0_s = self.dynamics.torque_terms_s(columns["s"])
        qddd = c.q_s * sddd + 3 * c.q_ss * sd * sdd + q_sss * sd**3
        tau_rate = (a2_s * sd * sdd + c.a2 * sddd + a1_s * sd**3 + 2 * c.a1 * sd * sdd
                    + a0_s * sd)
        return qddd, tau_rate

    @property
    def peak_torque_ratio(self) -> float:
        """max |τ_i| / tau_max on the resampled trajectory."""
        return self._peaks["peak_torque_ratio"]

    @property
    def peak_velocity_ratio(self) -> float | None:
        """max |θ̇_i| / qd_max on the resampled trajectory (None without qd_max)."""
        return self._peaks["peak_velocity_ratio"]

    @property
    def peak_jerk_ratio(self) -> float | None:
        """max |s⃛| / jerk_max on the resampled trajectory (None without jerk_max)."""
        return self._peaks["peak_jerk_ratio"]

    def active_flags(self, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Per sample, which of the limits the method enforces are active (within
        ACTIVE_TOL of their value)."""
        lim = self.problem.limits
        d = columns
        edge = 1 - ACTIVE_TOL
        flags = {f"tau{i}": np.abs(d[f"tau{i}"]) >= edge * lim.tau_max for i in (1, 2)}
        if lim.qd_max is not None:
            flags.update({f"qd{i}": np.abs(d[f"qd{i}"]) >= edge * lim.qd_max for i in (1, 2)})
        if not self.enforces_jerk:  # convex and phase_plane without jerk do not
            return flags
        if lim.jerk_max is not None:
            flags["jerk"] = np.abs(d["sddd"]) >= edge * lim.jerk_max
        if lim.joint_jerk_max is not None or lim.tau_rate_max is not None:
            qddd, tau_rate = self.rates(d)
            if lim.joint_jerk_max is not None:
                flags["joint_jerk"] = np.max(np.abs(qddd), axis=1) >= edge * lim.joint_jerk_max
            if lim.tau_rate_max is not None:
                flags["tau_rate"] = np.max(np.abs(tau_rate), axis=1) >= edge * lim.tau_rate_max
        return flags

    def active_constraints(self, columns: dict[str, np.ndarray] | None = None) -> dict:
        """Which limit is active where: the fraction of the samples at which each limit is
        active, and the runs of consecutive samples as intervals in t [s] and s [m]."""
        d = columns or self._columns
        flags = self.active_flags(d)
        runs = []
        for name, f in flags.items():
            edges = np.flatnonzero(np.diff(np.concatenate([[0], f.astype(int), [0]])))
            for k0, k1 in zip(edges[::2], edges[1::2]):
                runs.append({"constraint": name, "t_start": float(d["t"][k0]),
                             "t_end": float(d["t"][k1 - 1]), "s_start": float(d["s"][k0]),
                             "s_end": float(d["s"][k1 - 1])})
        runs.sort(key=lambda r: r["t_start"])
        return {"fraction_of_samples": {k: float(np.mean(f)) for k, f in flags.items()},
                "intervals": runs}

    @cached_property
    def _active(self) -> dict:
        return self.active_constraints()

    def summary(self) -> dict[str, Any]:
        """The content of summary.json (SPEC §7)."""
        out = {
            "method": self.method,
            "N": self.N,
            "traversal_time": self.traversal_time,
            "solve_time": self.solve_time,
            "status": self.status.value,
            "message": self.message,
            "iterations": self.iterations,
        }
        if self.status.ok:
            out.update(self._peaks)
            out["active_constraints"] = self._active
        else:
            out.update(peak_torque_ratio=None, peak_velocity_ratio=None, peak_jerk_ratio=None)
        out["path_length"] = self.dynamics.length
        out["config"] = self.problem.to_dict()
        return out
