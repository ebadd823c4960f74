"""The limits' canonical rows as parameters and expressions of the transcriptions' blocks.

A limit enters a block through the coefficient arrays of its monomials at the block's
evaluation points (numbers, in the parameter vector) and the path state there (symbols): its
row value is Σ coefficient · monomial, written here once for both transcriptions. A scalar
row (d = 1) is the value itself, bounded by ±bound; a norm row (d > 1) is ‖value/bound‖²,
bounded by 1 (a convex quadratic for the acceleration level). The norm rows are scaled by
the bound (their coefficients are divided by it) because the square of a dimensional value
(‖a‖² ~ 400 m²/s⁴) carries rounding errors above the solvers' tolerances: unscaled, Ipopt
and the fast solver both stalled on some grids with limits.accel_max set.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..coefficients import BASE_FIELDS, THIRD_FIELDS, Coefficients
from ..limits import MONOMIALS, Limit, monomial


@dataclass(frozen=True)
class Shape:
    """What a block needs to know of a limit: its kind, order, m rows of dimension d and
    the monomials it has coefficients for."""

    name: str
    order: int
    m: int
    d: int
    monomials: tuple
    piecewise_constant: bool

    @property
    def width(self) -> int:
        """Parameters per evaluation point: m·d per monomial."""
        return self.m * self.d * len(self.monomials)


@lru_cache(maxsize=64)
def _shape_of(kind: type) -> Shape:
    zeros = np.zeros((1, 2))
    probe = Coefficients(np.zeros(1), **{k: zeros for k in BASE_FIELDS + THIRD_FIELDS})
    co = kind().coefficients(probe)
    monos = tuple(m for m in MONOMIALS[kind.order] if m in co)
    _, m, d = co[monos[0]].shape
    return Shape(kind.name, kind.order, m, d, monos, kind.piecewise_constant)


def shape(limit: Limit) -> Shape:
    return _shape_of(type(limit))


def shapes(limits) -> tuple:
    return tuple(shape(lim) for lim in limits)


def columns(limit: Limit, c: Coefficients, derivative: bool = False) -> np.ndarray:
    """The limit's coefficient parameters at the n points of c, (n, width): monomial-major,
    then row, then component (the order ``value`` reads them); derivative: their
    s-derivatives instead."""
    co = limit.coefficients(c.derivative() if derivative else c)
    sh = shape(limit)
    n = len(c.s)
    full = (n, sh.m, sh.d)
    out = np.concatenate([(x if x.shape == full else np.broadcast_to(x, full)).reshape(n, -1)
                          for x in (co[m] for m in sh.monomials)], axis=1)
    return out / limit.bound if sh.d > 1 else out


def value(sh: Shape, q, sd, sdd=0.0, sddd=0.0, slope=None, u=0.0):
    """The limit's row values (m·d entries, row-major) as SX from its parameters q (width
    entries) at the path state (ṡ, s̈, s⃛); with ``slope`` (width entries, the coefficients'
    s-derivatives) the coefficients are q + slope·u (first-order Taylor expansion). Norm
    rows come out in units of the bound (``columns``)."""
    k = sh.m * sh.d
    out = 0
    for i, name in enumerate(sh.monomials):
        coef = q[i * k: (i + 1) * k]
        if slope is not None:
            coef = coef + slope[i * k: (i + 1) * k] * u
        out = out + (coef if name == "one" else coef * monomial(name, sd, sdd, sddd))
    return out


def value_b(sh: Shape, q, b, a):
    """An acceleration-level value (m·d entries) in terms of b = ṡ² and a = s̈:
    Σ coefficient · (s̈, ṡ², 1)."""
    k = sh.m * sh.d
    out = 0
    for i, name in enumerate(sh.monomials):
        out = out + q[i * k: (i + 1) * k] * {"sdd": a, "sd2": b, "one": 1}[name]
    return out


def constraint_rows(sh: Shape, values):
    """The NLP rows of the values (m·d entries): the values (d = 1) or each row's squared
    norm (d > 1)."""
    if sh.d == 1:
        return [values[j] for j in range(sh.m)]
    return [ca.sumsqr(values[j * sh.d: (j + 1) * sh.d]) for j in range(sh.m)]


def node_factors(f_int: np.ndarray) -> np.ndarray:
    """The factors on a limit's bound at the N+1 nodes from those on its N intervals (the
    back-off): the smaller of a node's two intervals', an end node's own interval's and
    1."""
    out = np.empty(len(f_int) + 1)
    np.minimum(f_int[1:], f_int[:-1], out=out[1:-1])
    out[0], out[-1] = np.minimum(f_int[0], 1.0), np.minimum(1.0, f_int[-1])
    return out


def row_bounds(limit: Limit, factor):
    """(lower, upper) bounds of the NLP rows of a limit whose bound is multiplied by factor
    (array, broadcast; the back-off): ±bound·factor (d = 1) or (−inf, factor²) (d > 1, the
    rows are in units of the bound)."""
    factor = np.asarray(factor, dtype=float)
    if shape(limit).d == 1:
        return -limit.bound * factor, limit.bound * factor
    return np.full(factor.shape, -np.inf), factor**2


class Params:
    """The parameter vector of an NLP laid out block by block: each block's parameters are
    a (width, n) matrix stored column-major, i.e. copy by copy."""

    def __init__(self):
        self.size = 0

    def add(self, width: int, n: int) -> np.ndarray:
        """Positions (width, n) of a new block's parameters."""
        idx = self.size + np.arange(width * n).reshape(n, width).T
        self.size += width * n
        return idx
