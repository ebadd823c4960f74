"""The MPVC of scalar rows and the forward-backward start in C (diamond_ocp/mpvc_kernel.py)
against mpvc.py's numpy formulas, their reference: the same values on the test task kinds
and on random rows with zero-inertia points, NaN and inf."""

import numpy as np
import pytest

from diamond_ocp import mpvc as mp
from diamond_ocp import mpvc_kernel
from diamond_ocp.coefficients import PathDynamics, make_grid
from diamond_ocp.planners.convex import convex_limits

from .conftest import kinds

compiled = pytest.mark.skipif(mpvc_kernel.functions() is None,
                              reason="mpvc_kernel is not compiled (no C compiler)")


def _both(monkeypatch, f):
    """f() with the C functions, then with numpy's (the library hidden)."""
    fast = f()
    with monkeypatch.context() as m:
        m.setattr(mpvc_kernel, "functions", lambda: None)
        ref = f()
    return fast, ref


def _equal(x, y):
    # the same values, NaN where numpy has NaN (a zero's sign is not compared: no later
    # operation reads it)
    return np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)


@compiled
@pytest.mark.parametrize("N", [50, 200])
def test_the_c_mpvc_and_start_are_numpys_on_the_task_kinds(battery, monkeypatch, N):
    """b_max, static_ok (b_max's second answer, and AccelerationRows.static_ok) and
    reachable_b at the nodes and midpoints of every test task kind (scalar rows only:
    torque; the joint speed is a cap on b)."""
    for name, q in kinds(battery).items():
        dyn = PathDynamics(q)
        limits = convex_limits(q)
        grid = make_grid(dyn.path, N)
        c = dyn.at(np.sort(np.concatenate([grid, grid[:-1] + 0.5 * np.diff(grid)])))
        rows = mp.AccelerationRows.of(c, limits)
        assert not rows.u.shape[1]
        (b, ok), (b_ref, ok_ref) = _both(monkeypatch, rows.b_max)
        assert _equal(b, b_ref) and _equal(ok, ok_ref), name
        static, static_ref = _both(monkeypatch, rows.static_ok)   # a warm solve's check
        assert _equal(static, static_ref) and _equal(static, ok_ref), name
        cap = np.minimum(mp.mpvc(c, limits, rows).sd_max[0::2] ** 2, 1e6)
        cap[[0, -1]] = 0.0
        fast, ref = _both(monkeypatch, lambda: mp.reachable_b(rows.every_other(0), grid, cap))
        assert _equal(fast, ref), name
        # under the curve but for the rounding of (cap − up) + up, and at rest at the ends
        assert np.all(fast <= cap + 1e-12 * np.max(cap)) and fast[0] == fast[-1] == 0.0


@compiled
def test_the_c_mpvc_and_start_are_numpys_on_random_rows(monkeypatch):
    """Random rows: a fifth of the s̈ coefficients 0 (zero-inertia points, eq. 7), some
    NaN and inf, zero to four rows, one to three passes."""
    rng = np.random.default_rng(3)
    for trial in range(200):
        n, R = int(rng.integers(2, 40)), int(rng.integers(0, 5))
        al = np.abs(rng.normal(size=(n, R)))
        al[rng.random((n, R)) < 0.2] = 0.0
        be, ga = rng.normal(size=(n, R)), 0.5 * rng.normal(size=(n, R))
        B = rng.random(R) + 0.2
        if R and trial % 7 == 0:
            al[rng.integers(n), 0] = np.nan
        if R and trial % 11 == 0:
            ga[rng.integers(n), -1] = np.inf
        z = np.zeros((n, 0, 1))
        grid, cap = np.cumsum(rng.random(n)), 3 * rng.random(n)
        cap[[0, -1]] = 0.0
        passes = 1 + trial % 3

        def rows():
            return mp.AccelerationRows(al, be, ga, B, z, z, z, np.zeros(0))

        with np.errstate(all="ignore"):
            (b, ok), (b_ref, ok_ref) = _both(monkeypatch, lambda: rows().b_max())
            fast, ref = _both(monkeypatch, lambda: mp.reachable_b(rows(), grid, cap, passes))
        assert _equal(b, b_ref) and _equal(ok, ok_ref), trial
        assert _equal(fast, ref), trial
