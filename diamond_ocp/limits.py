"""Limits as objects: each limit gives its rows in one canonical form on the path and knows
how to measure itself on a sampled trajectory. Plain numpy; knows nothing about solvers.

Every limit is a magnitude limit on m rows, each a vector of dimension d (d = 1: a scalar
row, |value| ≤ bound; d > 1: its Euclidean norm, ‖value‖ ≤ bound). A row's value is a sum of
coefficient arrays (functions of s, from the model along the path) times monomials of the
path state, and the highest time derivative of s in it is the limit's order:

    order 1 (speed level):        value = g(s) ṡ
    order 2 (acceleration level): value = a(s) s̈ + b(s) ṡ² + c(s)               (eq. 4 form)
    order 3 (jerk level):         value = α(s) s⃛ + β(s) ṡ s̈ + γ(s) ṡ³ + δ(s) ṡ

``coefficients(c)`` returns the arrays by monomial name ("sd", "sdd", "sd2", "one", "sddd",
"sd_sdd", "sd3"), each (n, m, d), from a ``coefficients.Coefficients`` of n path points.
The coefficients are linear in the fields of ``c`` (f, f_s, …, q_s, …, a2, …), so their
s-derivatives are the same formula applied to ``c.derivative()`` (what the jerk
transcription's Taylor expansion and the profile checks use).

A new limit is a subclass here with its config key in config.py; the transcriptions, the
maximum path velocity curve, the phase plane, the checks, the Result, the CLI and the plots
loop over ``active_limits(problem.limits)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import ClassVar

import numpy as np

MONOMIALS = {1: ("sd",), 2: ("sdd", "sd2", "one"), 3: ("sddd", "sd_sdd", "sd3", "sd")}


def monomial(name: str, sd, sdd, sddd):
    """The monomial ``name`` of the path state (ṡ, s̈, s⃛) (arrays broadcast)."""
    if name == "one":
        return np.ones_like(np.asarray(sd, dtype=float))
    return {"sd": lambda: sd, "sdd": lambda: sdd, "sd2": lambda: sd * sd,
            "sddd": lambda: sddd, "sd_sdd": lambda: sd * sdd,
            "sd3": lambda: sd * sd * sd}[name]()


@dataclass(frozen=True)
class Limit:
    """A limit ‖value_j‖ ≤ bound on the rows j of one kind (see the module docstring).

    bound: the configured value in ``unit``, or None for a limit that is only measured.
    """

    bound: float | None = None

    name: ClassVar[str]           # short name, used for rows and in messages
    key: ClassVar[str]            # the config key in the limits section
    unit: ClassVar[str]
    order: ClassVar[int]
    labels: ClassVar[tuple]       # one per row: the names of active_constraints (may repeat)
    dim: ClassVar[int] = 1
    summary: ClassVar[str]        # summary.json reports peak_<summary> and peak_<summary>_ratio
    quantity: ClassVar[str]       # what the value is, for the CLI and the plots
    # True where the value is constant on an interval of constant path jerk (a row per
    # interval suffices in the jerk transcription)
    piecewise_constant: ClassVar[bool] = False

    @property
    def m(self) -> int:
        return len(self.labels)

    def coefficients(self, c) -> dict[str, np.ndarray]:
        """Coefficient arrays by monomial, each (n, m, d), at the points of ``c``."""
        raise NotImplementedError

    def values(self, c, sd, sdd, sddd=None) -> np.ndarray:
        """|value| (d = 1) or ‖value‖ of every row at the points of c, (n, m), for the path
        state ṡ, s̈, s⃛ there (each (n,))."""
        sd, sdd = np.asarray(sd, float), np.asarray(sdd, float)
        sddd = np.zeros_like(sd) if sddd is None else np.asarray(sddd, float)
        coefs = self.coefficients(c)
        if self.dim == 1:
            # scalar rows on (n, m) arrays, |x| for √(x²): the general form's bits below
            # (the coefficient of "one" times 1 is itself; 0 + x is x but for the sign of
            # a zero; a sum over one element is that element; √(x²) rounds to |x| in
            # binary floating point unless x² underflows or overflows, |x| < 1.5e-154 or
            # > 1.3e154), in ~60 % of its time (the torque at the 1801 points of a back-off
            # check at N = 200)
            total = None
            for name, coef in coefs.items():
                term = coef[:, :, 0]
                if name != "one":
                    term = term * monomial(name, sd, sdd, sddd)[:, None]
                total = term if total is None else total + term
            return np.abs(total)
        total = 0.0
        for name, coef in coefs.items():
            total = total + coef * monomial(name, sd, sdd, sddd)[:, None, None]
        return np.sqrt(np.sum(np.square(total), axis=2))

    def __str__(self) -> str:
        return f"limits.{self.key}"


def _col(x):
    """(n, 2) per-joint array -> (n, 2, 1): two scalar rows."""
    return np.asarray(x)[:, :, None]


def _vec(x):
    """(n, 2) platform vector -> (n, 1, 2): one row of dimension 2."""
    return np.asarray(x)[:, None, :]


class Torque(Limit):
    """|τ_i| ≤ tau_max, τ = a2 s̈ + a1 ṡ² + a0 (paper eqs. 4–5)."""

    name, key, unit, order = "torque", "tau_max", "N m", 2
    labels = ("tau1", "tau2")
    summary, quantity = "torque", "joint torque |τ|"

    def coefficients(self, c):
        return {"sdd": _col(c.a2), "sd2": _col(c.a1), "one": _col(c.a0)}


class JointSpeed(Limit):
    """|θ̇_i| ≤ qd_max, θ̇ = q' ṡ (paper eq. 11)."""

    name, key, unit, order = "joint_speed", "qd_max", "rad/s", 1
    labels = ("qd1", "qd2")
    summary, quantity = "velocity", "joint speed |θ̇|"

    def coefficients(self, c):
        return {"sd": _col(c.q_s)}


class PlatformSpeed(Limit):
    """‖ṙ‖ ≤ speed_max, ṙ = f' ṡ: the platform's speed (Euclidean norm)."""

    name, key, unit, order, dim = "speed", "speed_max", "m/s", 1, 2
    labels = ("speed",)
    summary, quantity = "speed", "platform speed ‖v‖"

    def coefficients(self, c):
        return {"sd": _vec(c.f_s)}


class PlatformAcceleration(Limit):
    """‖r̈‖ ≤ accel_max, r̈ = f' s̈ + f'' ṡ²: the platform's acceleration (Euclidean norm,
    gravity not included), e.g. what a vacuum gripper holds a cell against."""

    name, key, unit, order, dim = "acceleration", "accel_max", "m/s²", 2, 2
    labels = ("accel",)
    summary, quantity = "acceleration", "platform acceleration ‖a‖"

    def coefficients(self, c):
        return {"sdd": _vec(c.f_s), "sd2": _vec(c.f_ss)}


class PathJerk(Limit):
    """|s⃛| ≤ jerk_max (the paper's path jerk)."""

    name, key, unit, order = "jerk", "jerk_max", "m/s³", 3
    labels = ("jerk",)
    summary, quantity = "jerk", "path jerk |s⃛|"
    piecewise_constant = True

    def coefficients(self, c):
        return {"sddd": np.ones((len(c.s), 1, 1))}


class JointJerk(Limit):
    """|θ⃛_i| ≤ joint_jerk_max, θ⃛ = q' s⃛ + 3 q'' ṡ s̈ + q''' ṡ³."""

    name, key, unit, order = "joint_jerk", "joint_jerk_max", "rad/s³", 3
    labels = ("joint_jerk", "joint_jerk")
    summary, quantity = "joint_jerk", "joint jerk |θ⃛|"

    def coefficients(self, c):
        return {"sddd": _col(c.q_s), "sd_sdd": _col(3 * c.q_ss), "sd3": _col(c.q_sss)}


class TorqueRate(Limit):
    """|τ̇_i| ≤ tau_rate_max, τ̇ = a2 s⃛ + (a2' + 2 a1) ṡ s̈ + a1' ṡ³ + a0' ṡ."""

    name, key, unit, order = "torque_rate", "tau_rate_max", "N m/s", 3
    labels = ("tau_rate", "tau_rate")
    summary, quantity = "torque_rate", "torque rate |τ̇|"

    def coefficients(self, c):
        return {"sddd": _col(c.a2), "sd_sdd": _col(c.a2_s + 2 * c.a1), "sd3": _col(c.a1_s),
                "sd": _col(c.a0_s)}


# Every kind of limit, in the order of the CLI lines and the summary.
KINDS: tuple[type[Limit], ...] = (Torque, JointSpeed, PlatformSpeed, PlatformAcceleration,
                                  PathJerk, JointJerk, TorqueRate)


def active_limits(limits) -> tuple[Limit, ...]:
    """The limits a config sets (config.Limits), as objects."""
    return tuple(kind(getattr(limits, kind.key)) for kind in KINDS
                 if getattr(limits, kind.key, None) is not None)


def every_limit(limits) -> tuple[Limit, ...]:
    """Every kind, with the configured bound or None (measured only)."""
    return tuple(kind(getattr(limits, kind.key, None)) for kind in KINDS)


def by_name(limits, name: str) -> Limit | None:
    return next((lim for lim in limits if lim.name == name), None)


def min_cols(a: np.ndarray, initial: float) -> np.ndarray:
    """np.min(a, axis=1, initial=initial) of a (n, k) array, as k − 1 elementwise minima
    (the same values: a minimum rounds nothing; numpy's reduction along a short axis costs
    ~20 µs on a (200, 2) array: the MPVC's rows, the check's rows per interval)."""
    out = np.full(a.shape[0], initial)
    for j in range(a.shape[1]):
        np.minimum(out, a[:, j], out=out)
    return out


def squared_norms(g: np.ndarray) -> np.ndarray:
    """Σ_d g² of a (n, m, d) array of row vectors, (n, m); for scalar rows (d = 1) the
    squares themselves (the same bits, without numpy's reduction over a length-1 axis)."""
    return np.square(g[:, :, 0]) if g.shape[2] == 1 else np.sum(g**2, axis=2)


def max_cols(a: np.ndarray, initial: float) -> np.ndarray:
    """np.max(a, axis=1, initial=initial), as min_cols."""
    out = np.full(a.shape[0], initial)
    for j in range(a.shape[1]):
        np.maximum(out, a[:, j], out=out)
    return out


# --- measuring a profile ---------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    """Limit values on a sampled profile.

    t, s: (n,) sample times [s] and path parameters [m]; interval: (n,) the grid interval
    of each sample (−1 where not known); values: per limit name its (n, m) magnitudes in
    the limit's unit; limits: the limits measured; state: (coefficients, ṡ, s̈, s⃛) at the
    samples, which ``extended`` measures more limits from (None where not kept).
    """

    t: np.ndarray
    s: np.ndarray
    interval: np.ndarray
    values: dict
    limits: tuple
    state: tuple | None = field(default=None, repr=False, compare=False)
    # per_interval's answers by (limit name, bound, n_intervals): the back-off and the verification
    # of the same check ask for the same maxima
    _per: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    # _by_interval given by the maker of the samples where it knows it (check_profile)
    grouping: tuple | None = field(default=None, repr=False, compare=False)

    def extended(self, limits) -> "Check":
        """This check with every limit of ``limits`` it lacks measured at the same samples
        (the coefficients' third-order fields are computed on first use), in the order of
        ``limits`` (then this check's others)."""
        missing = [lim for lim in limits if lim.name not in self.values]
        if not missing:
            return self
        if self.state is None:
            raise ValueError("this Check kept no state to measure more limits from")
        c, sd, sdd, sddd = self.state
        values = {**self.values, **{lim.name: lim.values(c, sd, sdd, sddd) for lim in missing}}
        named = {lim.name for lim in limits}
        order = (*limits, *(lim for lim in self.limits if lim.name not in named))
        return Check(t=self.t, s=self.s, interval=self.interval,
                     values={lim.name: values[lim.name] for lim in order},
                     limits=order, state=self.state, grouping=self.grouping)

    def ratio(self, limit: Limit) -> np.ndarray:
        """(n, m) value / bound (NaN without a bound)."""
        v = self.values[limit.name]
        return v / limit.bound if limit.bound else np.full(v.shape, np.nan)

    def peak(self, limit: Limit) -> float:
        v = self.values[limit.name]
        return float(np.max(v)) if v.size else 0.0

    def peak_ratio(self, limit: Limit) -> float | None:
        return self.peak(limit) / limit.bound if limit.bound else None

    def worst_ratio(self) -> float:
        """The largest value/bound over every bounded limit (0 without any)."""
        out = [float(np.max(self.ratio(lim))) for lim in self.limits if lim.bound]
        return max(out, default=0.0)

    def per_interval(self, limit: Limit, n_intervals: int) -> np.ndarray:
        """Largest value/bound per grid interval and row, (n_intervals, m); 0 where no
        sample fell into an interval. Computed once per limit and n_intervals (read-only)."""
        key = (limit.name, limit.bound, n_intervals)
        out = self._per.get(key)
        if out is None:
            out = np.zeros((n_intervals, limit.m))
            take, starts, intervals = self._by_interval
            if len(take):
                # np.take: the rows of a 2-D array ~8x faster than fancy indexing
                out[intervals] = np.maximum.reduceat(np.take(self.ratio(limit), take, axis=0),
                                                     starts, axis=0)
            out.flags.writeable = False
            self._per[key] = out
        return out

    def worst_per_interval(self, limit: Limit, n_intervals: int) -> np.ndarray:
        """The largest value/bound per grid interval over the limit's rows, (n_intervals,)
        (per_interval's rows reduced; 0 where no sample fell into an interval)."""
        per = self.per_interval(limit, n_intervals)
        return max_cols(per, -np.inf) if per.shape[1] else np.zeros(n_intervals)

    @cached_property
    def _by_interval(self):
        """The samples with a known interval grouped by it (the order within a group does
        not matter to a maximum), where each interval's run starts, and the intervals: the
        grouping of per_interval (np.maximum.at, by one sort unless given)."""
        if self.grouping is not None:
            return self.grouping
        k = np.asarray(self.interval)
        take = np.flatnonzero(k >= 0)
        take = take[np.argsort(k[take], kind="stable")]
        starts = np.flatnonzero(np.r_[True, np.diff(k[take]) != 0]) if len(take) else take
        return take, starts, k[take][starts]


def measure(limits, c, sd, sdd, sddd=None, t=None, interval=None, grouping=None) -> Check:
    """Every limit's values at the path points of c with the path state there; grouping:
    Check.grouping, where the caller knows it."""
    n = len(c.s)
    return Check(t=np.zeros(n) if t is None else np.asarray(t),
                 s=np.asarray(c.s), interval=(np.full(n, -1) if interval is None
                                              else np.asarray(interval)),
                 values={lim.name: lim.values(c, sd, sdd, sddd) for lim in limits},
                 limits=tuple(limits), state=(c, sd, sdd, sddd), grouping=grouping)


def check_profile(limits, dyn, profile, per_interval: int = 8, extra_t=()) -> Check:
    """Measure a profile at ``per_interval`` points in time inside every interval (the
    midpoints of equal parts), at every node and at the times ``extra_t`` (e.g. switching
    points): the check the back-off and the reported peaks use, independent of any export
    rate. A profile whose s⃛ is impulsive (constant s̈ per step) is measured with s⃛ = 0."""
    tn = profile.t
    dt = np.diff(tn)
    extra_t = np.asarray(extra_t, dtype=float)
    frac, k_base, grouping = _sample_layout(len(dt), per_interval)
    inner = (tn[:-1, None] + dt[:, None] * frac).ravel()
    t = np.clip(np.concatenate([inner, tn, extra_t]), 0.0, profile.duration)
    if len(extra_t):
        k_extra = np.clip(np.searchsorted(tn, extra_t, side="right") - 1, 0, len(dt) - 1)
        k = np.concatenate([k_base, k_extra])
        grouping = None
    else:
        k = k_base
    s, sd, sdd, sddd = profile.sample(t)
    c = dyn.at(s)   # third-order fields on first use (the path jerk needs none)
    return measure(limits, c, sd, sdd, sddd, t=t, interval=k, grouping=grouping)


@lru_cache(maxsize=64)
def _sample_layout(n: int, P: int):
    """check_profile's arrays that depend only on the number of intervals n and the points
    per interval P (kept per (n, P), read-only): the fractions of an interval's inner
    samples, the interval of each inner sample and node, and the grouping by interval
    without a sort (interval i holds its inner samples and node i, the last one node N as
    well: Check._by_interval's groups, in another order within each; None without
    intervals)."""
    frac = (np.arange(P) + 0.5) / P
    k = np.concatenate([np.repeat(np.arange(n), P), np.minimum(np.arange(n + 1), n - 1)])
    grouping = None
    if n:
        groups = np.empty((n, P + 1), dtype=np.int64)
        groups[:, :P] = np.arange(n * P).reshape(n, P)
        groups[:, P] = n * P + np.arange(n)
        grouping = (np.append(groups.ravel(), n * P + n), np.arange(n) * (P + 1), np.arange(n))
    for x in (frac, k, *(grouping or ())):
        x.flags.writeable = False
    return frac, k, grouping
