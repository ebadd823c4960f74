"""The five-segment pick-and-place path of paper Section 4 (docs/reference.md, "Path").

Every segment is a polynomial in its own parameter u ∈ [0, length]:
r(u) = Σ_j c_j u^j with c_j ∈ R² (degree 1 for the straight lines, 5 for the corners).
The path parameter s ∈ [0, L] concatenates the segment parameters; on the straight lines it
is arc length, on the corners it is the paper's ŝ, which is close to but not exactly arc
length (|f'| deviates from 1 by about 0.1 %), so |f'| ≠ 1 is kept in every formula.

Corners (paper eq. 13–14): in a local frame at the corner's start, x̂ along the direction of
travel and ŷ up,

    first corner  (up → across):  x̂ = a₃ŝ³ + a₄ŝ⁴ + a₅ŝ⁵,     ŷ = ŝ + b₃ŝ³ + b₄ŝ⁴ + b₅ŝ⁵
    second corner (across → down): x̂ = ŝ + a₃ŝ³ + a₄ŝ⁴ + a₅ŝ⁵, ŷ = b₃ŝ³ + b₄ŝ⁴ + b₅ŝ⁵

with A·(a₅, a₄, a₃) = c and A·(b₅, b₄, b₃) = d, A = [[ŝ₁², ŝ₁, 1], [5ŝ₁², 4ŝ₁, 3],
[10ŝ₁², 6ŝ₁, 3]]. The right-hand sides follow from the boundary conditions (value, unit
tangent, zero curvature at both ends):

    first corner:  c = (x̂₁/ŝ₁³, 1/ŝ₁², 0),         d = ((ŷ₁ − ŝ₁)/ŝ₁³, −1/ŝ₁², 0)
    second corner: c = ((x̂₁ − ŝ₁)/ŝ₁³, −1/ŝ₁², 0),  d = (ŷ₁/ŝ₁³, −1/ŝ₁², 0)

Erratum: the paper prints +1/ŝ₁² as the second entry of c for the second corner; with it
x̂'(ŝ₁) = 2 instead of 0 (the curve would not end vertically). −1/ŝ₁² is what x̂'(ŝ₁) = 0
requires. ŝ₁ is the arc length of the very curve whose coefficients depend on ŝ₁; the fixed
point ŝ₁ = ∫₀^ŝ₁ |f'(ŝ; ŝ₁)| dŝ is solved to 1e-12 relative (once per corner shape).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import casadi as ca
import numpy as np

from . import path_kernel
from .config import PathSpec

MAX_ORDERS = 6  # f and its first five s-derivatives: Segment.derivative_matrix's columns
S1_TOL = 1e-12  # tolerance of the arc-length fixed point of the unit corner (relative ŝ₁)
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(64)  # exact for |f'| to ~1e-16


@dataclass(frozen=True)
class Segment:
    """One polynomial segment: r(u) = Σ_j coeffs[j] u^j, u ∈ [0, length], s = s0 + u."""

    name: str
    s0: float          # m, path parameter at the segment start
    length: float      # m, parameter length
    coeffs: np.ndarray  # (deg+1, 2), m^(1-j)

    @cached_property
    def derivative_matrix(self) -> np.ndarray:
        """M (deg+1, 12) with (u^j)_j @ M = r and its first five u-derivatives
        (_derivative_matrix)."""
        return _derivative_matrix(self.coeffs, MAX_ORDERS)

    def eval(self, u: np.ndarray, order: int = 0) -> np.ndarray:
        """d^order r / du^order at u, shape (len(u), 2), by power sums: not on the planning
        path (Path.eval and derivatives take derivative_matrix's Horner scheme); kept as
        the independent reference the tests hold Path.eval to."""
        u = np.asarray(u, dtype=float)
        out = np.zeros(u.shape + (2,))
        for j in range(order, len(self.coeffs)):
            fac = 1.0
            for k in range(order):
                fac *= j - k
            out += fac * np.multiply.outer(u ** (j - order), self.coeffs[j])
        return out


# The system of eq. 14 for (a5, a4, a3) is [[s1², s1, 1], [5 s1², 4 s1, 3], [10 s1², 6 s1, 3]]
# times them: M (a5 s1², a4 s1, a3) with the constant M below (determinant −1), so its
# inverse (integer) solves it for every s1.
_M_INV = np.linalg.inv(np.array([[1.0, 1.0, 1.0], [5.0, 4.0, 3.0], [10.0, 6.0, 3.0]])).round()


def corner_polynomials(x1: float, y1: float, s1: float, second: bool):
    """Coefficients (a_0..a_5), (b_0..b_5) of the corner in its local frame (eq. 13–14)."""
    if not second:
        c = np.array([x1 / s1**3, 1 / s1**2, 0.0])
        d = np.array([(y1 - s1) / s1**3, -1 / s1**2, 0.0])
        a = np.zeros(6)
        b = np.zeros(6)
        b[1] = 1.0
    else:  # erratum: -1/ŝ₁² (not +1/ŝ₁²) makes x̂'(ŝ₁) = 0
        c = np.array([(x1 - s1) / s1**3, -1 / s1**2, 0.0])
        d = np.array([y1 / s1**3, -1 / s1**2, 0.0])
        a = np.zeros(6)
        b = np.zeros(6)
        a[1] = 1.0
    y = _M_INV @ np.stack([c, d], axis=1)   # (a5 s1², a4 s1, a3) and the same of b
    a[5], a[4], a[3] = y[0, 0] / s1**2, y[1, 0] / s1, y[2, 0]
    b[5], b[4], b[3] = y[0, 1] / s1**2, y[1, 1] / s1, y[2, 1]
    return a, b


_DERIVATIVE = np.arange(1.0, 6.0)   # d/du of a quintic: coefficient k + 1 times (k + 1)


def _arc_length(a: np.ndarray, b: np.ndarray, s1: float) -> float:
    """The length of the corner curve (a, b quintics in u) over [0, s1], Gauss–Legendre.
    (Horner on the nodes by hand: this runs ~10 times per corner of every new path, and
    numpy.polynomial's calls cost ~10x the arithmetic.)"""
    u = 0.5 * s1 * (_GL_NODES + 1.0)
    ca, cb = a[1:] * _DERIVATIVE, b[1:] * _DERIVATIVE
    da = np.full_like(u, ca[4])
    db = np.full_like(u, cb[4])
    for k in (3, 2, 1, 0):
        da = da * u + ca[k]
        db = db * u + cb[k]
    return 0.5 * s1 * float(np.dot(_GL_WEIGHTS, np.hypot(da, db)))


@lru_cache(maxsize=64)
def corner_s1(x1: float, y1: float, second: bool) -> float:
    """Solve the fixed point ŝ₁ = arc length of the corner curve built with ŝ₁ (to 1e-12
    relative).

    The corners are one shape at any size: with (x̂₁, ŷ₁) scaled by λ, the curve of eq. 13–14
    built with λŝ₁ is the curve built with ŝ₁ scaled by λ (a_j, b_j scale as λ^(1−j)), and
    its length scales by λ. So ŝ₁ is solved once for the end point scaled to
    max(|x̂₁|, |ŷ₁|) = 1 (_unit_corner_s1, kept for the process: the path's corners of
    ±(c, c) are (1, ±1) at every size c) and scaled back.
    """
    r = max(abs(x1), abs(y1))
    if r == 0.0:
        raise ValueError("a corner needs an end point other than its start")
    return r * _unit_corner_s1(x1 / r, y1 / r, second)


@lru_cache(maxsize=64)
def _unit_corner_s1(x1: float, y1: float, second: bool) -> float:
    """corner_s1 for an end point with max(|x̂₁|, |ŷ₁|) = 1, to S1_TOL.

    h(ŝ₁) = length(ŝ₁) − ŝ₁ is found by bracketing from the chord (where h ≥ 0, as any curve
    is at least as long as its chord) and then bisection/secant steps.
    """

    def h(s1):
        return _arc_length(*corner_polynomials(x1, y1, s1, second), s1) - s1

    lo = float(np.hypot(x1, y1))
    hi = lo
    while h(hi) > 0:
        hi *= 1.5
        if hi > 100 * lo:
            raise RuntimeError("no arc-length fixed point for the corner")
    h_lo, h_hi = h(lo), h(hi)
    for _ in range(200):
        mid = hi - h_hi * (hi - lo) / (h_hi - h_lo) if h_hi != h_lo else 0.5 * (lo + hi)
        if not lo < mid < hi:
            mid = 0.5 * (lo + hi)
        h_mid = h(mid)
        if h_mid > 0:
            lo, h_lo = mid, h_mid
        else:
            hi, h_hi = mid, h_mid
        if hi - lo < S1_TOL or abs(h_mid) < 0.1 * S1_TOL:
            return mid
        # keep the bracket shrinking even if secant steps stall at one end
        if (hi - lo) > 0.5 * S1_TOL and _ % 3 == 2:
            m = 0.5 * (lo + hi)
            hm = h(m)
            if hm > 0:
                lo, h_lo = m, hm
            else:
                hi, h_hi = m, hm
    return 0.5 * (lo + hi)


@lru_cache(maxsize=16)
def _falling_factorials(deg1: int, orders: int):
    """The entries of _derivative_matrix: for each (j, k) with k ≤ j < deg1, k < orders,
    the row j − k, the column k, the coefficient j and j (j − 1) … (j − k + 1) (exact)."""
    rows, cols, src, fac = [], [], [], []
    for k in range(orders):
        for j in range(k, deg1):
            f = 1.0
            for i in range(k):
                f *= j - i
            rows.append(j - k), cols.append(k), src.append(j), fac.append(f)
    return np.array(rows), np.array(cols), np.array(src), np.array(fac)[:, None]


def _derivative_matrix(coeffs: np.ndarray, orders: int) -> np.ndarray:
    """M with (u^j)_j @ M = (d^k r/du^k)_k, k < orders, for r(u) = Σ_j coeffs[j] u^j.
    (One scatter of the falling factorials times the coefficients: a new path builds five
    of these, ~20 µs each entry by entry.)"""
    deg1 = len(coeffs)
    rows, cols, src, fac = _falling_factorials(deg1, orders)
    M = np.zeros((deg1, orders, 2))
    M[rows, cols] = fac * np.asarray(coeffs, dtype=float)[src]
    return M.reshape(deg1, orders * 2)


@dataclass(frozen=True)
class Path:
    """The concatenated path r = f(s), s ∈ [0, length]."""

    segments: tuple[Segment, ...]
    direction: float  # +1 moving left to right, -1 right to left

    @property
    def length(self) -> float:
        last = self.segments[-1]
        return last.s0 + last.length

    @property
    def joints(self) -> np.ndarray:
        """s at the segment boundaries, including 0 and L (m)."""
        return np.array([seg.s0 for seg in self.segments] + [self.length])

    def segment_index(self, s: np.ndarray, side: str = "right") -> np.ndarray:
        """Index of the segment of each s; at a segment joint the one after it
        (side "right") or before it (side "left", the limit from the left)."""
        starts = np.array([seg.s0 for seg in self.segments])
        return np.clip(np.searchsorted(starts, s, side=side) - 1, 0, len(self.segments) - 1)

    def eval(self, s, order: int = 0, side: str = "right") -> np.ndarray:
        """d^order f / ds^order at s (array, m), shape s.shape + (2,); at a segment joint the
        derivative of the segment after it, or before it with side="left" (derivatives'
        Horner scheme; Segment.eval sums the powers instead). Zero from order 6 on (the
        segments are at most quintic)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if order >= MAX_ORDERS:
            return np.zeros(s.shape + (2,))
        return self.derivatives(s.ravel(), order + 1, side)[:, order].reshape(s.shape + (2,))

    @cached_property
    def _tables(self) -> path_kernel.Tables:
        return path_kernel.Tables([seg.s0 for seg in self.segments],
                                  [seg.derivative_matrix for seg in self.segments])

    def derivatives(self, s, orders: int = 4, side: str = "right") -> np.ndarray:
        """f and its first orders − 1 s-derivatives at s (1-D): (len(s), orders, 2),
        orders ≤ MAX_ORDERS; in C where it is compiled (path_kernel.py, the same bits), else
        here."""
        if not 1 <= orders <= MAX_ORDERS:
            raise ValueError(f"orders = {orders}: 1 … {MAX_ORDERS} (f and its derivatives up "
                             f"to the fifth; eval gives 0 beyond)")
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if s.ndim == 1:
            out = self._tables.evaluate(s, orders * 2, side == "left")
            if out is not None:
                return out.reshape(len(s), orders, 2)
        return self._derivatives_numpy(s, orders, side)

    def _derivatives_numpy(self, s, orders: int, side: str) -> np.ndarray:
        """derivatives in numpy, segment by segment (the fallback and the reference)."""
        idx = self.segment_index(s, side)
        out = np.empty((len(s), orders, 2))
        for i, seg in enumerate(self.segments):
            m = np.flatnonzero(idx == i)
            if len(m) == 0:
                continue
            u = s[m] - seg.s0
            M = seg.derivative_matrix[:, : orders * 2]       # (deg+1, orders*2)
            # Horner's scheme in u (no BLAS call: its threads would spin for small sizes)
            acc = np.broadcast_to(M[-1], (len(m), M.shape[1])).copy()
            for row in M[-2::-1]:
                acc *= u[:, None]
                acc += row
            out[m] = acc.reshape(len(m), orders, 2)
        return out

    def casadi_function(self):
        """CasADi Function s -> (f, f_s, f_ss, f_sss), piecewise over the segments."""
        s = ca.SX.sym("s")
        outs = []
        for order in range(4):
            expr = None
            for seg in reversed(self.segments):
                u = s - seg.s0
                e = ca.SX.zeros(2, 1)
                for j in range(order, len(seg.coeffs)):
                    fac = float(np.prod([j - k for k in range(order)])) if order else 1.0
                    e += fac * u ** (j - order) * ca.DM(seg.coeffs[j])
                expr = e if expr is None else ca.if_else(s < seg.s0 + seg.length, e, expr)
            outs.append(expr)
        return ca.Function("path", [s], outs, ["s"], ["f", "f_s", "f_ss", "f_sss"])


@lru_cache(maxsize=256)
def build_path(spec: PathSpec) -> Path:
    """The five segments of the path; zero-length straight segments are left out."""
    (xp, yp), (xq, yq) = spec.pick, spec.place
    c = spec.corner
    sign = 1.0 if xq > xp else -1.0
    y_top = spec.y_top

    def line(name, start, direction, length):
        return name, length, np.array([start, direction], dtype=float)

    def corner(name, start, second):
        x1, y1 = (c, -c) if second else (c, c)
        s1 = corner_s1(x1, y1, second)
        a, b = corner_polynomials(x1, y1, s1, second)
        coeffs = np.stack([sign * a, b], axis=1)
        coeffs[0] += start
        return name, s1, coeffs

    l1 = spec.lift - c
    l3 = abs(xq - xp) - 2 * c
    l5 = (y_top - c) - yq
    pieces = [
        line("lift", (xp, yp), (0.0, 1.0), l1),
        corner("corner1", (xp, yp + l1), second=False),
        line("traverse", (xp + sign * c, y_top), (sign, 0.0), l3),
        corner("corner2", (xp + sign * (c + l3), y_top), second=True),
        line("drop", (xq, y_top - c), (0.0, -1.0), l5),
    ]
    segments = []
    s0 = 0.0
    for name, length, coeffs in pieces:
        if length <= 0.0:
            continue
        segments.append(Segment(name=name, s0=s0, length=float(length), coeffs=coeffs))
        s0 += length
    return Path(segments=tuple(segments), direction=sign)
