"""Maximum path velocity curve, paper Section 3 (eqs. 5–12), for any set of limits.

Acceleration-level limits (order 2) bound s̈ at a given b = ṡ² to an interval (eq. 6–7); a
path acceleration exists iff the intervals of all rows overlap. For two scalar rows j, k,
each sign-normalised so that its s̈ coefficient α ≥ 0 (a row |α a + β b + γ| ≤ B with α < 0
is multiplied by −1), "the lower end of k lies below the upper end of j" reads, multiplied
by α_j α_k ≥ 0 so that no division is needed:

    (α_k β_j − α_j β_k) b ≤ α_k B_j + α_j B_k + α_j γ_k − α_k γ_j             (K_jk b ≤ E_jk)

For the paper's pair of torque rows this is its eqs. (8–9) times |a2_1 a2_2| (which also
covers a2_i = 0, eq. 7: a joint that s̈ cannot influence bounds b by itself). Every pair
(j, k) gives a half-line in b; their intersection is the admissible set of b, an interval,
and its upper end is b_max (eq. 10). Rows of dimension d > 1 (a Euclidean norm, e.g. the
platform acceleration ‖f' s̈ + f'' ṡ²‖ ≤ A) give an interval of s̈ by the roots of a
quadratic; with them b_max is found by bisection (the admissible set of (s̈, b) is convex,
so the admissible b form an interval). Speed-level limits (order 1) bound b directly:
b ≤ B_j²/‖g_j‖² (eq. 11–12). The MPVC is the minimum of all (eq. 12).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import mpvc_kernel
from .coefficients import Coefficients
from .errors import InfeasibleError
from .limits import max_cols, min_cols, squared_norms

A2_ZERO = 1e-12  # |α| below this (in the row's units) counts as a zero-inertia point (eq. 7)
BISECTION_STEPS = 60  # halvings of b's bracket where norm rows need bisection (2^-60 relative)



@dataclass(frozen=True)
class MPVC:
    """Largest admissible ṡ [m/s] at the path parameters s [m], all (n,).

    sd_accel: from the acceleration-level limits together (the paper's torque part);
    sd_speed: per speed-level limit name its curve; sd_max their minimum. ``static_ok`` is
    False where no s̈ keeps the acceleration-level limits even at ṡ = 0 (the motors
    cannot carry the robot against gravity there).
    """

    s: np.ndarray
    sd_accel: np.ndarray
    sd_speed: dict = field(default_factory=dict)
    static_ok: np.ndarray | None = None

    @property
    def sd_max(self) -> np.ndarray:
        out = self.sd_accel
        for v in self.sd_speed.values():
            out = np.minimum(out, v)
        return out


@dataclass(frozen=True)
class AccelerationRows:
    """The acceleration-level rows of some limits at n points, sign-normalised.

    Scalar rows: |alpha a + beta b + gamma| ≤ bound, arrays (n, R), alpha ≥ 0, bound (R,).
    Norm rows: ‖u a + w b + v‖ ≤ norm_bound, u, w, v (n, Q, d), norm_bound (Q,).
    """

    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    bound: np.ndarray
    u: np.ndarray
    w: np.ndarray
    v: np.ndarray
    norm_bound: np.ndarray

    @classmethod
    def of(cls, c: Coefficients, limits) -> "AccelerationRows":
        """Rows of the order-2 limits at the points of c."""
        n = len(c.s)
        scalar, norm = [], []
        for lim in limits:
            if lim.order != 2:
                continue
            co = lim.coefficients(c)
            zero = np.zeros((n, lim.m, lim.dim))
            a, b, g = (co.get(k, zero) for k in ("sdd", "sd2", "one"))
            B = np.full(lim.m, float(lim.bound))
            (scalar if lim.dim == 1 else norm).append((a, b, g, B))
        if scalar:
            al, be, ga = (np.concatenate([x[i][:, :, 0] for x in scalar], axis=1)
                          for i in range(3))
            B = np.concatenate([x[3] for x in scalar])
            sign = np.where(al < 0, -1.0, 1.0)
            al, be, ga = al * sign, be * sign, ga * sign
        else:
            al = be = ga = np.zeros((n, 0))
            B = np.zeros(0)
        if norm:  # (rows of different dimensions would need padding: none so far)
            u, w, v = (np.concatenate([x[i] for x in norm], axis=1) for i in range(3))
            QB = np.concatenate([x[3] for x in norm])
        else:
            u = w = v = np.zeros((n, 0, 1))
            QB = np.zeros(0)
        return cls(al, be, ga, B, u, w, v, QB)

    def every_other(self, start: int) -> AccelerationRows:
        """The rows at every other point, from ``start`` (the nodes of rows taken at the
        nodes and midpoints of a grid, start 0)."""
        return AccelerationRows(self.alpha[start::2], self.beta[start::2],
                                self.gamma[start::2], self.bound, self.u[start::2],
                                self.w[start::2], self.v[start::2], self.norm_bound)

    @cached_property
    def _inertia(self):
        """Which scalar rows s̈ enters (α > A2_ZERO), and α with 1 in the others (so that
        interval divides by no zero: their quotients are masked anyway)."""
        pos = self.alpha > A2_ZERO
        return pos, np.where(pos, self.alpha, 1.0)

    def interval(self, b: np.ndarray):
        """The admissible s̈ at b = ṡ² (n,): (lo, hi), each (n,); lo > hi where none."""
        b = np.asarray(b, dtype=float)
        n = len(b)
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        pos, alpha = self._inertia
        with np.errstate(divide="ignore", invalid="ignore"):
            r = self.beta * b[:, None] + self.gamma
            up = np.where(pos, (self.bound - r) / alpha, np.inf)
            dn = np.where(pos, (-self.bound - r) / alpha, -np.inf)
            # a zero-inertia row bounds b alone: no s̈ if it is broken
            broken = ~pos & (np.abs(r) > self.bound)
            hi = np.minimum(hi, min_cols(up, np.inf))
            lo = np.maximum(lo, max_cols(dn, -np.inf))
            hi = np.where(max_cols(broken, False) > 0, -np.inf, hi)
            if self.u.shape[1]:
                rr = self.w * b[:, None, None] + self.v        # (n, Q, d)
                uu = np.sum(self.u**2, axis=2)
                ur = np.sum(self.u * rr, axis=2)
                disc = ur**2 - uu * (np.sum(rr**2, axis=2) - self.norm_bound**2)
                free = uu <= A2_ZERO**2
                root = np.sqrt(np.maximum(disc, 0.0))
                q_hi = np.where(free, np.inf, (-ur + root) / uu)
                q_lo = np.where(free, -np.inf, (-ur - root) / uu)
                bad = (disc < 0) | (free & (np.sum(rr**2, axis=2) > self.norm_bound**2))
                hi = np.minimum(hi, np.min(np.where(bad, -np.inf, q_hi), axis=1))
                lo = np.maximum(lo, np.max(np.where(bad, np.inf, q_lo), axis=1))
        return lo, hi

    def _half_lines(self, slopes: bool = True):
        """The scalar rows' bounds on b, K b ≤ E per point (n, P): the pairwise half-lines
        (j the upper and k the lower end) and the zero-inertia rows' own; K None without
        slopes (only E, for static_ok)."""
        al, be, ga, B = self.alpha, self.beta, self.gamma, self.bound
        n = al.shape[0]
        E = (al[:, None, :] * B[None, :, None] + al[:, :, None] * B[None, None, :]
             + al[:, :, None] * ga[:, None, :] - al[:, None, :] * ga[:, :, None])
        # zero-inertia rows bound b by themselves (their pairs with each other vanish)
        zero = al <= A2_ZERO
        E = np.concatenate([E.reshape(n, -1), np.where(zero, B - ga, 0.0),
                            np.where(zero, B + ga, 0.0)], axis=1)
        if not slopes:
            return None, E
        K = al[:, None, :] * be[:, :, None] - al[:, :, None] * be[:, None, :]
        K = np.concatenate([K.reshape(n, -1), np.where(zero, be, 0.0),
                            np.where(zero, -be, 0.0)], axis=1)
        return K, E

    def _static(self, E) -> np.ndarray:
        n = self.alpha.shape[0]
        ok = np.all(E >= 0, axis=1) if E.shape[1] else np.ones(n, bool)
        if self.u.shape[1]:
            lo, hi = self.interval(np.zeros(n))
            ok &= lo <= hi
        return ok

    def static_ok(self) -> np.ndarray:
        """Whether b = 0 is admissible at each point (n,): b_max's second answer without
        the curve (a solve that needs no starting guess from it; with scalar rows alone
        b_max's own, in C: both at once cost less there than this in numpy)."""
        fast = self._b_max_c()
        if fast is not None:
            return fast[1]
        return self._static(self._half_lines(slopes=False)[1])

    def _b_max_c(self):
        """b_max's (b_max, static_ok) from the C kernel where every row is scalar (the same
        values as the numpy code: mpvc_kernel.py), else None."""
        if self.u.shape[1]:
            return None
        return mpvc_kernel.b_max(self.alpha, self.beta, self.gamma, self.bound, A2_ZERO)

    def b_max(self):
        """Largest admissible b [m²/s²] (n,) and whether b = 0 is admissible (n,)."""
        fast = self._b_max_c()
        if fast is not None:
            return fast
        K, E = self._half_lines()
        with np.errstate(divide="ignore", invalid="ignore"):
            ub = np.where(K > 0, E / K, np.inf)
        b_max = min_cols(ub, np.inf)
        static_ok = self._static(E)
        b_max = np.maximum(b_max, 0.0)
        if self.u.shape[1]:
            b_max = self._bisect(b_max, static_ok)
        return b_max, static_ok

    def _bisect(self, b_hi, ok):
        """The largest admissible b below b_hi where norm rows are present (convex set)."""
        finite = np.isfinite(b_hi)
        top = np.where(finite, b_hi, 1.0)
        lo_b = np.zeros_like(top)
        # grow an unbounded bracket until it is inadmissible
        for _ in range(200):
            l_, h_ = self.interval(top)
            grow = ~finite & (l_ <= h_)
            if not np.any(grow):
                break
            top = np.where(grow, 4 * top, top)
        l_, h_ = self.interval(top)
        good = l_ <= h_
        hi_b = top.copy()
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo_b + hi_b)
            l_, h_ = self.interval(mid)
            adm = l_ <= h_
            lo_b = np.where(adm, mid, lo_b)
            hi_b = np.where(adm, hi_b, mid)
        return np.where(good, top, np.where(ok, lo_b, 0.0))


def reachable_b(rows: AccelerationRows, grid: np.ndarray, b_cap: np.ndarray,
                passes: int = 2) -> np.ndarray:
    """An approximation of the fastest rest-to-rest b = ṡ² at the grid nodes (n,) under the
    curve b_cap (the MPVC in b, 0 at both ends): the phase plane's forward integration with
    the largest s̈ and backward with the smallest, discretised (b_{k+1} = b_k + 2 Δs_k s̈_k,
    s̈ held on each interval), each pass in closed form: with the s̈ bounds taken at the last
    pass's b (0 in the first), b_k = min_{j≤k}(cap_j − S_j) + S_k for the running sum S of
    the increments (forward; backward alike). ``rows`` at the grid nodes. Not an optimum (the
    s̈ bounds lag a pass), but a start near it: what the convex planner starts from."""
    if not rows.u.shape[1]:
        fast = mpvc_kernel.reachable(rows.alpha, rows.beta, rows.gamma, rows.bound, A2_ZERO,
                                     grid, b_cap, passes)
        if fast is not None:   # in C: the same values (mpvc_kernel.py)
            return fast
    ds2 = 2 * np.diff(grid)
    b = np.zeros(len(grid))
    for _ in range(passes):
        lo, hi = rows.interval(b)
        up = np.concatenate([[0.0], np.cumsum(ds2 * np.maximum(hi[:-1], 0.0))])
        forward = np.minimum.accumulate(b_cap - up) + up
        down = np.concatenate([[0.0], np.cumsum((ds2 * -np.minimum(lo[1:], 0.0))[::-1])])[::-1]
        b = np.maximum(np.minimum.accumulate((forward - down)[::-1])[::-1] + down, 0.0)
    return b


def speed_b_max(c: Coefficients, limit, scale=1.0) -> np.ndarray:
    """Largest b admissible for one speed-level limit ‖g_j‖ ṡ ≤ B (eq. 11), [m²/s²], (n,)."""
    g = limit.coefficients(c)["sd"]                    # (n, m, d)
    g2 = max_cols(squared_norms(g), -np.inf)
    B = limit.bound * np.asarray(scale, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(g2 > 0, B**2 / g2, np.inf)


def b_cap(c: Coefficients, limits) -> np.ndarray:
    """The MPVC in b = ṡ² from every speed-level limit alone (n,), inf without any."""
    out = np.full(len(c.s), np.inf)
    for lim in limits:
        if lim.order == 1:
            out = np.minimum(out, speed_b_max(c, lim))
    return out


def mpvc(c: Coefficients, limits, rows: AccelerationRows | None = None) -> MPVC:
    """The maximum path velocity curve of ``limits`` at the points of c; rows: their
    AccelerationRows.of(c, limits), where already built."""
    rows = AccelerationRows.of(c, limits) if rows is None else rows
    b_acc, ok = rows.b_max()
    speed = {lim.name: np.sqrt(speed_b_max(c, lim)) for lim in limits if lim.order == 1}
    return MPVC(s=c.s, sd_accel=np.sqrt(b_acc), sd_speed=speed, static_ok=ok)


def check_static(dyn, limits, c: Coefficients | None = None,
                 static_ok: np.ndarray | None = None) -> None:
    """Raise InfeasibleError where the motors cannot hold the robot at rest on the path:
    at the points of c (default the dense workspace-check grid); static_ok: MPVC.static_ok
    at those points, when already computed."""
    c = dyn.fine if c is None else c
    ok = AccelerationRows.of(c, limits).b_max()[1] if static_ok is None else static_ok
    if not np.all(ok):
        k = int(np.argmin(ok))
        lim = next((x for x in limits if x.name == "torque"), None)
        need = (f" (gravity alone needs {np.max(np.abs(c.a0[k])):.3g} N m)"
                if lim is not None else "")
        which = ", ".join(str(x) for x in limits if x.order == 2)
        bound = f" = {lim.bound:g} N m" if lim is not None else ""
        raise InfeasibleError(
            f"{'limits.tau_max' if lim is not None else which}{bound} cannot hold the robot "
            f"at s = {c.s[k]:.4f} m, r = ({c.f[k, 0]:.4f}, {c.f[k, 1]:.4f}) m: no path "
            f"acceleration keeps {which} there{need}", s=float(c.s[k]))
