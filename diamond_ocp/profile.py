"""Time parametrisations s(t) of a solution, exact between the grid nodes.

A profile maps time to (s, ṡ, s̈, s⃛); every output is the true time derivative of the one
before it on the same trajectory, which is what makes the resampled CSV consistent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import profile_kernel

B_FLOOR = 0.0  # m^2/s^2: solver round-off below zero in b = ṡ² is clipped to this


class _Timed:
    """Node times and duration from the interval durations ``dt`` of a profile."""

    @property
    def t(self) -> np.ndarray:
        """Time at the nodes [s], (N+1,)."""
        return np.concatenate([[0.0], np.cumsum(self.dt)])

    @property
    def duration(self) -> float:
        return float(np.sum(self.dt))

    def _locate(self, t: np.ndarray):
        """Interval index k of each time t and the time into it, clipped to [0, dt_k]."""
        tn = self.t
        k = np.clip(np.searchsorted(tn, t, side="right") - 1, 0, len(self.s) - 2)
        return k, np.clip(t - tn[k], 0.0, self.dt[k])


@dataclass(frozen=True)
class ConstantAccelerationProfile(_Timed):
    """b = ṡ² piecewise linear in s, so s̈ is constant on each interval (s(t) quadratic).

    s: (N+1,) nodes [m]; b: (N+1,) ṡ² at the nodes [m²/s²]. On interval k,
    a_k = (b_{k+1} − b_k)/(2Δs_k) [m/s²] and Δt_k = 2Δs_k/(√b_k + √b_{k+1}) [s].
    s⃛ is zero inside the intervals (s̈ jumps at the nodes).
    """

    s: np.ndarray
    b: np.ndarray

    @classmethod
    def from_nodes(cls, s, b) -> "ConstantAccelerationProfile":
        b = np.maximum(np.asarray(b, dtype=float), B_FLOOR)
        return cls(s=np.asarray(s, dtype=float), b=b)

    @property
    def a(self) -> np.ndarray:
        return np.diff(self.b) / (2 * np.diff(self.s))

    @property
    def dt(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return 2 * np.diff(self.s) / (np.sqrt(self.b[:-1]) + np.sqrt(self.b[1:]))


    def sample(self, t: np.ndarray):
        """(s, ṡ, s̈, s⃛) at times t [s], each (n,)."""
        t = np.asarray(t, dtype=float)
        k, tau = self._locate(t)
        v0 = np.sqrt(self.b[k])
        a = self.a[k]
        sd = np.maximum(v0 + a * tau, 0.0)
        s = np.clip(self.s[k] + v0 * tau + 0.5 * a * tau**2, self.s[k], self.s[k + 1])
        return s, sd, a, np.zeros_like(t)


def _sinhc(z: np.ndarray) -> np.ndarray:
    """sinh(√z)/√z for z ≥ 0 and sin(√−z)/√−z for z < 0 (entire in z), stable near 0
    (its series below |z| = 1e-3, which most entries are: the series on every entry, the
    transcendental forms only on the others)."""
    z = np.asarray(z, dtype=float)
    out = 1 + z / 6 * (1 + z / 20 * (1 + z / 42))
    big = np.flatnonzero(~(np.abs(z) < 1e-3))   # NaN included
    if len(big):
        zl = z[big]
        r = np.sqrt(np.abs(zl))
        # both forms on those entries: sinh overflows and sin(inf) is NaN on the other
        # form's ones (the bisection of the interval times doubles its bracket up to there)
        with np.errstate(over="ignore", invalid="ignore"):
            out[big] = np.where(zl > 0, np.sinh(r), np.sin(r)) / r
    return out


def _cosh(z: np.ndarray) -> np.ndarray:
    """cosh(√z) for z ≥ 0 and cos(√−z) for z < 0."""
    z = np.asarray(z, dtype=float)
    r = np.sqrt(np.abs(z))
    return np.where(z >= 0, np.cosh(r), np.cos(r))


def _linear_motion(t, v0, a0, kappa):
    """Exact solution of ü = a0 + κu, u(0) = 0, u̇(0) = v0: (u, u̇, ü, u⃛) at times t.

    u = v0 t S(κt²) + ½ a0 t² S(κt²/4)², u̇ = v0 C(κt²) + a0 t S(κt²), with S = sinhc and
    C = cosh of the helpers above (the hyperbolic or trigonometric solution, whichever sign
    κ has, without the cancellation of the textbook forms as κ → 0).
    """
    z = kappa * t * t
    S = _sinhc(z)
    u = v0 * t * S + 0.5 * a0 * t * t * _sinhc(0.25 * z) ** 2
    ud = v0 * _cosh(z) + a0 * t * S
    udd = a0 + kappa * u
    return u, ud, udd, kappa * ud


@dataclass(frozen=True)
class LinearAccelerationProfile(_Timed):
    """s̈ piecewise linear and continuous in s, so b = ṡ² is piecewise quadratic (C¹).

    s, b, a: (N+1,) nodes [m], ṡ² [m²/s²], s̈ [m/s²], with b_{k+1} = b_k + Δs_k (a_k + a_{k+1})
    (exact integration of b' = 2a); dt: (N,) interval durations [s]. On interval k,
    s̈ = a_k + κ_k (s − s_k), κ_k = (a_{k+1} − a_k)/Δs_k [1/s²]: a linear ODE in time with a
    closed-form solution, so the profile is sampled exactly, and s⃛ = κ_k ṡ.

    Each interval is integrated from its end with the smaller ṡ towards the other: an end at
    rest is then an initial condition, and the far end, where the crossing time is solved
    for, moves at the larger speed, which makes that time well conditioned (at a far end at
    rest u(t) would be flat and the time only known to √ε).
    """

    s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    dt: np.ndarray

    @classmethod
    def from_nodes(cls, s, b, a) -> "LinearAccelerationProfile":
        """Build from solver values: b is clipped at 0 and a is projected (least change in
        the 2-norm) onto b_{k+1} − b_k = Δs_k (a_k + a_{k+1}), so the reconstruction passes
        exactly through every node."""
        s = np.asarray(s, dtype=float)
        b = np.maximum(np.asarray(b, dtype=float), B_FLOOR)
        a = _project_accelerations(s, b, np.asarray(a, dtype=float))
        ds = np.diff(s)
        kappa = np.diff(a) / ds
        forward = b[:-1] <= b[1:]
        v0 = np.sqrt(np.where(forward, b[:-1], b[1:]))
        a0 = np.where(forward, a[:-1], -a[1:])
        dt = _interval_time(ds, v0, a0, kappa)
        return cls(s=s, b=b, a=a, dt=dt)

    @property
    def kappa(self) -> np.ndarray:
        return np.diff(self.a) / np.diff(self.s)


    def sample(self, t: np.ndarray):
        """(s, ṡ, s̈, s⃛) at times t [s], each (n,)."""
        t = np.asarray(t, dtype=float)
        if t.ndim == 1:
            out = profile_kernel.sample(t, self.t, self.s, self.b, self.a, self.dt,
                                        self.kappa)
            if out is not None:
                return out
        return self._sample_numpy(*self._locate(t))

    def _sample_numpy(self, k, tau):
        """sample's formulas in numpy at the times tau into the intervals k (the fallback
        and the reference of profile_kernel's)."""
        kappa = self.kappa[k]
        forward = self.b[k] <= self.b[k + 1]
        ds = self.s[k + 1] - self.s[k]
        # forward: from node k; backward: w = Δs − u from node k+1 with time reversed
        tt = np.where(forward, tau, self.dt[k] - tau)
        v0 = np.sqrt(np.where(forward, self.b[k], self.b[k + 1]))
        a0 = np.where(forward, self.a[k], -self.a[k + 1])
        w, wd, _, _ = _linear_motion(tt, v0, a0, kappa)
        u = np.where(forward, w, ds - w)
        s = np.clip(self.s[k] + u, self.s[k], self.s[k + 1])
        sd = np.maximum(wd, 0.0)
        sdd = self.a[k] + kappa * (s - self.s[k])
        return s, sd, sdd, kappa * sd


NEWTON_STEPS = 8  # Newton steps of the interval time (quadratic convergence from t0)


def _interval_time(ds, v0, a0, kappa, iterations: int = 200):
    """Time for the motion ü = a0 + κu, u(0)=0, u̇(0)=v0 to reach u = ds (vectorised).

    Newton's method on u(t) = ds from t0 = 2 ds/(v0 + v1), the exact time where κ = 0,
    with v1 the exact end speed (u̇² = v0² + 2 a0 u + κ u²): u is increasing with u̇ > 0
    on the way, so the iteration converges quadratically. Where it has not converged to a
    few ulp (a start from rest with a tiny acceleration), bisection on [0, t_hi] decides.
    A start from rest needs a0 + κ·0 > 0 or, with a0 = 0, κ > 0 (b_k = 0 and b_{k+1} > 0
    imply it). The Newton steps run in C where the library is compiled (profile_kernel.py,
    each interval until it has converged), else here (until all have).
    """
    c = profile_kernel.interval_time(ds, v0, a0, kappa, NEWTON_STEPS)
    if c is None:
        return _interval_time_numpy(ds, v0, a0, kappa, iterations)
    t, bad = c
    if np.any(bad):
        t[bad] = _bisect_time(ds[bad], v0[bad], a0[bad], kappa[bad], iterations)
    return t


def _interval_time_numpy(ds, v0, a0, kappa, iterations: int = 200):
    """_interval_time in numpy (the fallback and the reference of profile_kernel's)."""
    v1 = np.sqrt(np.maximum(v0**2 + 2 * a0 * ds + kappa * ds**2, 0.0))
    t = 2 * ds / np.maximum(v0 + v1, 1e-300)
    t = np.where(np.isfinite(t) & (t > 0), t, 1.0)
    for _ in range(NEWTON_STEPS):
        u, ud, _, _ = _linear_motion(t, v0, a0, kappa)
        t_new = np.where(ud > 0, np.maximum(t - (u - ds) / np.maximum(ud, 1e-300), 0.5 * t),
                         t)
        # converged to rounding (the steps left would only move t by an ulp or two)
        done = np.all(np.abs(t_new - t) <= 4 * np.spacing(t))
        t = t_new
        if done:
            break
    u, ud, _, _ = _linear_motion(t, v0, a0, kappa)
    bad = ~(np.abs(u - ds) <= 8 * np.spacing(ds)) | ~(ud > 0)
    if np.any(bad):
        t[bad] = _bisect_time(ds[bad], v0[bad], a0[bad], kappa[bad], iterations)
    return t


def _bisect_time(ds, v0, a0, kappa, iterations):
    """_interval_time by bisection on [0, t_hi] (t_hi doubled until u(t_hi) ≥ ds).

    An interval whose motion never covers ds (nodes that are no solution: the start or the
    last iterate of a failed solve, with ṡ decaying towards 0 before the far node) has no time: its
    bracket doubles until it overflows, and its time comes out inf or NaN, quietly (its
    solve is reported as failed; the profile is never used as a trajectory)."""
    lo = np.zeros_like(ds)
    with np.errstate(over="ignore", invalid="ignore"):
        hi = 2 * ds / np.maximum(v0 + np.sqrt(np.maximum(v0**2 + 2 * a0 * ds, 0)), 1e-300)
        hi = np.where(np.isfinite(hi) & (hi > 0), hi, 1.0)
        for _ in range(200):
            u, ud, _, _ = _linear_motion(hi, v0, a0, kappa)
            short = (u < ds) & (ud > 0) & np.isfinite(hi)
            if not np.any(short):
                break
            hi = np.where(short, 2 * hi, hi)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            u, ud, _, _ = _linear_motion(mid, v0, a0, kappa)
            below = (u < ds) & (ud > 0)
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
            if np.all(hi - lo <= 4 * np.spacing(hi)):
                break
    return 0.5 * (lo + hi)


def _project_accelerations(s, b, a):
    """Least change of a (2-norm) such that Δs_k (a_k + a_{k+1}) = b_{k+1} − b_k exactly."""
    ds = np.diff(s)
    d = np.diff(b) / ds
    r = a[:-1] + a[1:] - d           # residual of M a = d, M = [1 1] bidiagonal
    # (M Mᵀ) y = r, M Mᵀ tridiagonal with 2 on the diagonal and 1 beside it
    y = _solve_121(r)
    corr = np.zeros(len(a))
    corr[:-1] += y
    corr[1:] += y
    return a - corr


def _solve_121(r: np.ndarray) -> np.ndarray:
    """y with T y = r, T = tridiag(1, 2, 1) (n × n), vectorised.

    T = L D Lᵀ has the constant factors d_i = (i+2)/(i+1) and l_i = i/(i+1), so both
    substitutions are first-order recurrences whose products telescope:
    z_i = (−1)^i/(i+1) Σ_{j≤i} (−1)^j (j+1) r_j and y_i = (−1)^i (i+1) Σ_{j≥i}
    (−1)^j z_j/(j+2), i.e. two cumulative sums instead of the Thomas recurrence step by
    step in Python (~10 times slower at n = 200). The residual ‖T y − r‖∞ is that of the
    Thomas algorithm, ~ε ‖T‖ ‖y‖ (measured for random r, n = 10 to 20 000; T's condition
    number grows as n²) — tests/test_profile.py."""
    n = len(r)
    i = np.arange(n, dtype=float)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    S = np.cumsum(sign * (i + 1) * r)                 # (−1)^j (j+1) z_j = S_j
    tail = S / ((i + 1) * (i + 2))                    # (−1)^j z_j/(j+2)
    return sign * (i + 1) * np.cumsum(tail[::-1])[::-1]


@dataclass(frozen=True)
class ConstantJerkProfile(_Timed):
    """s⃛ constant on each interval: s(t) is a cubic between the nodes (jerk transcription).

    s, v, a: (N+1,) nodes [m], ṡ [m/s], s̈ [m/s²]; h: (N,) interval durations [s]. On
    interval k, s⃛ = j_k = (a_{k+1} − a_k)/h_k and, with τ = t − t_k,
    s = s_k + v_k τ + a_k τ²/2 + j_k τ³/6. The nodes are consistent to the solver's
    tolerance (v_{k+1} = v_k + (a_k + a_{k+1}) h_k/2 and the s relation); s is clipped to
    the interval so that the sampled path never leaves it.
    """

    s: np.ndarray
    v: np.ndarray
    a: np.ndarray
    h: np.ndarray

    @classmethod
    def from_pieces(cls, s0: float, v0: float, pieces, s_end: float | None = None):
        """Integrate constant-jerk pieces [(duration [s], jerk [m/s³]), …] from
        (s0, v0, s̈ = 0); s_end, if given, replaces the last node's s (rounding)."""
        s, v, a = [s0], [v0], [0.0]
        for h, j in pieces:
            s.append(s[-1] + v[-1] * h + a[-1] * h**2 / 2 + j * h**3 / 6)
            v.append(v[-1] + a[-1] * h + j * h**2 / 2)
            a.append(a[-1] + j * h)
        s = np.array(s)
        if s_end is not None:
            s[-1] = s_end
        return cls(s=s, v=np.maximum(np.array(v), 0.0), a=np.array(a),
                   h=np.array([h for h, _ in pieces]))

    @property
    def b(self) -> np.ndarray:
        return self.v**2

    @property
    def jerk(self) -> np.ndarray:
        return np.diff(self.a) / self.h

    @property
    def dt(self) -> np.ndarray:
        return self.h


    def sample(self, t: np.ndarray):
        """(s, ṡ, s̈, s⃛) at times t [s], each (n,)."""
        t = np.asarray(t, dtype=float)
        k, tau = self._locate(t)
        j = self.jerk[k]
        v0, a0 = self.v[k], self.a[k]
        s = np.clip(self.s[k] + v0 * tau + a0 * tau**2 / 2 + j * tau**3 / 6,
                    self.s[k], self.s[k + 1])
        sd = np.maximum(v0 + a0 * tau + j * tau**2 / 2, 0.0)
        sdd = a0 + j * tau
        return s, sd, sdd, j
