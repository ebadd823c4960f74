"""The five-segment path (paper Section 4; docs/reference.md, "The path")."""

import numpy as np
import pytest

from diamond_ocp.path import (
    S1_TOL,
    _arc_length,
    _unit_corner_s1,
    build_path,
    corner_polynomials,
    corner_s1,
)

from .conftest import variants


@pytest.mark.parametrize("second", [False, True])
@pytest.mark.parametrize("size", [0.005, 0.0125, 0.04])
def test_corner_boundary_conditions_eq14(second, size):
    """Value, unit tangent along the adjoining line and zero curvature at both ends."""
    x1, y1 = (size, -size) if second else (size, size)
    s1 = corner_s1(x1, y1, second)
    a, b = corner_polynomials(x1, y1, s1, second)
    P = np.polynomial.polynomial
    val = lambda c, s, k=0: P.polyval(s, P.polyder(c, k) if k else c)  # noqa: E731
    start_tangent = (0.0, 1.0) if not second else (1.0, 0.0)
    end_tangent = (1.0, 0.0) if not second else (0.0, -1.0)
    tol = 1e-12  # polynomial evaluation of O(1) quantities
    assert abs(val(a, 0)) < tol and abs(val(b, 0)) < tol
    assert abs(val(a, s1) - x1) < tol and abs(val(b, s1) - y1) < tol
    assert np.allclose([val(a, 0, 1), val(b, 0, 1)], start_tangent, atol=1e-12)
    assert np.allclose([val(a, s1, 1), val(b, s1, 1)], end_tangent, atol=1e-9)
    curv_scale = 1 / size  # second derivatives are O(1/size)
    for s in (0.0, s1):
        assert abs(val(a, s, 2)) < 1e-9 * curv_scale and abs(val(b, s, 2)) < 1e-9 * curv_scale


def test_second_corner_erratum():
    """The paper's printed c = ((x1-s1)/s1^3, +1/s1^2, 0) would give x'(s1) = 2, not 0."""
    x1 = y1 = 0.0125
    s1 = corner_s1(x1, -y1, True)
    A = np.array([[s1**2, s1, 1.0], [5 * s1**2, 4 * s1, 3.0], [10 * s1**2, 6 * s1, 3.0]])
    a5, a4, a3 = np.linalg.solve(A, [(x1 - s1) / s1**3, 1 / s1**2, 0.0])
    printed = 1 + 3 * a3 * s1**2 + 4 * a4 * s1**3 + 5 * a5 * s1**4
    assert abs(printed - 2.0) < 1e-9
    a, _ = corner_polynomials(x1, -y1, s1, True)
    ours = np.polynomial.polynomial.polyval(s1, np.polynomial.polynomial.polyder(a))
    assert abs(ours) < 1e-12


@pytest.mark.parametrize("second", [False, True])
def test_s1_is_the_arc_length_fixed_point(second):
    x1, y1 = (0.0125, -0.0125) if second else (0.0125, 0.0125)
    s1 = corner_s1(x1, y1, second)
    a, b = corner_polynomials(x1, y1, s1, second)
    assert abs(_arc_length(a, b, s1) - s1) < 2 * S1_TOL
    # independent check of the arc length: a fine trapezoid on the curve's polyline
    u = np.linspace(0, s1, 200001)
    P = np.polynomial.polynomial
    pts = np.stack([P.polyval(u, a), P.polyval(u, b)], axis=1)
    poly_length = np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    assert abs(poly_length - s1) < 1e-11  # chord error ~ L h^2 kappa^2/24 ~ 1e-14 m
    # s is not exactly arc length on the corner: |f'| deviates by ~0.1 %
    speed = np.hypot(P.polyval(u, P.polyder(a)), P.polyval(u, P.polyder(b)))
    assert 5e-4 < np.max(np.abs(speed - 1)) < 5e-3


def test_battery_path_geometry(battery):
    path = build_path(battery.path)
    assert [s.name for s in path.segments] == ["lift", "corner1", "traverse", "corner2", "drop"]
    np.testing.assert_allclose(path.eval([0.0])[0], battery.path.pick, atol=1e-15)
    np.testing.assert_allclose(path.eval([path.length])[0], battery.path.place, atol=1e-15)
    lens = [s.length for s in path.segments]
    np.testing.assert_allclose([lens[0], lens[2], lens[4]], [0.0125, 0.28, 0.0125], atol=1e-15)
    assert abs(path.length - (0.305 + 2 * lens[1])) < 1e-15
    top = path.eval(np.linspace(path.segments[2].s0, path.segments[3].s0, 7))
    np.testing.assert_allclose(top[:, 1], battery.path.y_top, atol=1e-15)


def test_c2_continuity_at_every_joint(battery):
    for problem in variants(battery).values():
        path = build_path(problem.path)
        for seg_a, seg_b in zip(path.segments[:-1], path.segments[1:]):
            for order, tol in ((0, 1e-15), (1, 1e-12), (2, 1e-9)):
                left = seg_a.eval(np.array([seg_a.length]), order)[0]
                right = seg_b.eval(np.array([0.0]), order)[0]
                np.testing.assert_allclose(left, right, atol=tol)


def test_path_derivatives_against_finite_differences(battery):
    path = build_path(battery.path)
    s = np.linspace(1e-4, path.length - 1e-4, 97)
    h = 1e-6  # central differences: error ~ h^2 f''' ~ 1e-12 * 1e5
    for order in (1, 2, 3):
        fd = (path.eval(s + h, order - 1) - path.eval(s - h, order - 1)) / (2 * h)
        exact = path.eval(s, order)
        scale = np.max(np.abs(exact)) + 1
        # keep away from the joints, where f''' jumps
        far = np.min(np.abs(s[:, None] - path.joints[None, :]), axis=1) > 2 * h
        np.testing.assert_allclose(fd[far], exact[far], atol=1e-5 * scale)


def test_casadi_path_equals_numpy_path(battery):
    path = build_path(battery.path)
    fn = path.casadi_function()
    s = np.linspace(0, path.length, 301)
    for order, out in enumerate(fn(s.reshape(1, -1))):
        np.testing.assert_allclose(np.asarray(out).T, path.eval(s, order), atol=1e-12, rtol=1e-12)


def test_right_to_left_mirrors_x(battery):
    ltr = build_path(battery.path)
    rtl = build_path(battery.replace(path={"pick": [0.1525, -0.72],
                                           "place": [-0.1525, -0.72]}).path)
    s = np.linspace(0, ltr.length, 101)
    a, b = ltr.eval(s), rtl.eval(s)
    np.testing.assert_allclose(b[:, 0], -a[:, 0], atol=1e-15)
    np.testing.assert_allclose(b[:, 1], a[:, 1], atol=1e-15)


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_c_evaluation_is_the_numpy_one_to_the_bit(battery, side):
    """path_kernel's Horner loop against Path._derivatives_numpy (the same operations in
    the same order): the same bits at random points, at the joints (either side), outside
    [0, L] and at NaN."""
    from diamond_ocp import path_kernel
    if path_kernel._function() is None:
        pytest.skip("not compiled (no C compiler, or DIAMOND_OCP_NO_COMPILE)")
    for spec in (battery.path, variants(battery)["off_centre_big_corner"].path):
        path = build_path(spec)
        rng = np.random.default_rng(1)
        s = np.concatenate([rng.uniform(-0.01, path.length + 0.01, 3000), path.joints,
                            [np.nan]])
        for orders in (1, 4, 6):
            c = path.derivatives(s, orders, side)
            n = path._derivatives_numpy(s, orders, side)
            assert np.array_equal(c, n, equal_nan=True), (orders, side)


@pytest.mark.parametrize("side", ["right", "left"])
def test_eval_is_each_segments_own_polynomial(battery, side):
    """Path.eval (Horner, in C or numpy) against each Segment's own power sums, to rounding
    (1e-14 of the largest value: a few ulp of terms of that size); zero from order 6 on (the
    segments are at most quintic); any shape of s; more than six orders refused."""
    path = build_path(variants(battery)["off_centre_big_corner"].path)
    rng = np.random.default_rng(2)
    inside = np.sort(rng.uniform(0, path.length, 500))
    k = path.segment_index(inside, side)
    for order in range(7):
        by_segment = np.array([path.segments[j].eval(np.array([x - path.segments[j].s0]),
                                                     order)[0]
                               for x, j in zip(inside, k)])
        scale = np.max(np.abs(by_segment)) + 1
        np.testing.assert_allclose(path.eval(inside, order, side), by_segment, rtol=0,
                                   atol=1e-14 * scale)
    grid = inside[:12].reshape(3, 4)
    assert path.eval(grid, 1).shape == (3, 4, 2)
    np.testing.assert_array_equal(path.eval(grid, 1)[1], path.eval(grid[1], 1))
    with pytest.raises(ValueError, match="orders = 7"):
        path.derivatives(inside, 7)


def test_without_the_library_the_path_is_evaluated_in_numpy(battery, monkeypatch):
    from diamond_ocp import path_kernel
    if path_kernel._function() is None:
        pytest.skip("not compiled: numpy against numpy")
    path = build_path(battery.replace(path={"place": [0.11, -0.72]}).path)
    s = np.linspace(0, path.length, 333)
    c = path.derivatives(s, 5)
    monkeypatch.setattr(path_kernel, "_function", lambda: None)
    assert np.array_equal(path.derivatives(s, 5), path._derivatives_numpy(s, 5, "right"))
    np.testing.assert_array_equal(path.derivatives(s, 5), c)


@pytest.mark.parametrize("second", [False, True])
@pytest.mark.parametrize("c", [0.004, 0.0125, 0.05, 0.3])
def test_the_corners_fixed_point_scales_with_the_corner(second, c):
    """corner_s1 scales the unit corner's ŝ₁ (the family is scale invariant): it agrees with
    the fixed point solved at the corner's own size (to S1_TOL of each) and keeps the
    arc-length property there."""
    y1 = -c if second else c
    s1 = corner_s1(c, y1, second)
    direct = _unit_corner_s1.__wrapped__(c, y1, second)   # the solver at this size
    assert abs(s1 - direct) <= 2 * S1_TOL * max(1.0, s1)
    a, b = corner_polynomials(c, y1, s1, second)
    assert abs(_arc_length(a, b, s1) - s1) <= 4 * S1_TOL * s1
