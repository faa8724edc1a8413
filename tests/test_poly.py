"""Polynomial algebra against hand-derived results."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from safepi_cli.poly import (
    Poly,
    graded_order,
    lie_derivative,
    moment_vector,
    monomial_matrix,
    monomials_of_degree,
    quadratic_form,
)

XY = ("x", "y")


def P(terms: dict[tuple[int, ...], float], names: tuple[str, ...] = XY) -> Poly:
    return Poly.from_dict(names, terms)


x = Poly.variable(XY, "x")
y = Poly.variable(XY, "y")


def test_graded_order_and_monomials() -> None:
    # degree first, then lexicographic on the exponent of x (y^2 < xy < x^2)
    assert monomials_of_degree(2, 0, 2).tolist() == [[0, 0], [0, 1], [1, 0], [0, 2], [1, 1], [2, 0]]
    # number of monomials of degree <= 4 in 3 variables is C(7, 3) = 35
    assert monomials_of_degree(3, 0, 4).shape == (35, 3)
    assert monomials_of_degree(3, 2, 2).shape == (6, 3)
    exps = np.array([[2, 0], [0, 0], [0, 1]])
    assert exps[graded_order(exps)].tolist() == [[0, 0], [0, 1], [2, 0]]


def test_construction_merges_and_drops_zeros() -> None:
    p = Poly(XY, [[1, 0], [1, 0], [0, 1], [0, 1]], [2.0, 3.0, 1.0, -1.0])
    assert p.as_dict() == {(1, 0): 5.0}
    assert (x - x).is_zero() and (x - x).degree() == -1


def test_product_and_power() -> None:
    # (x + y)(x - y) = x^2 - y^2
    assert ((x + y) * (x - y)).as_dict() == {(2, 0): 1.0, (0, 2): -1.0}
    # (x + 2y)^3 = x^3 + 6x^2y + 12xy^2 + 8y^3
    assert ((x + 2 * y) ** 3).as_dict() == {(3, 0): 1.0, (2, 1): 6.0, (1, 2): 12.0, (0, 3): 8.0}
    # (1 + x)^5: binomial coefficients 1 5 10 10 5 1
    q = (1 + x) ** 5
    assert [q.coefficient([k, 0]) for k in range(6)] == [1, 5, 10, 10, 5, 1]
    assert (x**0).as_dict() == {(0, 0): 1.0}
    with pytest.raises(ValueError):
        x ** (-1)
    with pytest.raises(ValueError):
        x + Poly.variable(("x", "z"), "z")


def test_degree_queries() -> None:
    p = P({(0, 1): 1.0, (3, 2): 2.0, (1, 4): -1.0})
    assert p.degree() == 5
    assert p.min_degree() == 1
    assert p.degree_in(0) == 3 and p.degree_in(1) == 4
    assert p.nterms == 3
    assert Poly.zero(XY).degree() == -1


def test_gradient_and_jacobian() -> None:
    # p = x^3 y + 2 x y^2 - y: dp/dx = 3x^2 y + 2y^2, dp/dy = x^3 + 4xy - 1
    p = x**3 * y + 2 * x * y**2 - y
    gx, gy = p.gradient()
    assert gx == 3 * x**2 * y + 2 * y**2
    assert gy == x**3 + 4 * x * y - 1
    assert p.diff("y") == gy
    # Jacobian of f = (x y, x^2 + y^3) is [[y, x], [2x, 3y^2]]
    f = [x * y, x**2 + y**3]
    jac = [fi.gradient() for fi in f]
    assert jac[0] == [y, x]
    assert jac[1] == [2 * x, 3 * y**2]
    # Lie derivative of V = x^2 + y^2 along (-x + y, -x - y): 2x(-x+y) + 2y(-x-y) = -2x^2 - 2y^2
    assert lie_derivative(x**2 + y**2, [-x + y, -x - y]) == -2 * x**2 - 2 * y**2
    # a derivative of a constant is zero
    assert Poly.constant(XY, 3.0).diff(0).is_zero()


def test_substitute() -> None:
    # p(x, y) = x^2 + x y; substitute x -> x + y, y -> 2: (x+y)^2 + 2(x+y)
    p = x**2 + x * y
    q = p.substitute([x + y, Poly.constant(XY, 2.0)])
    assert q.as_dict() == {(2, 0): 1.0, (1, 1): 2.0, (0, 2): 1.0, (1, 0): 2.0, (0, 1): 2.0}
    # closed loop u = -k x substituted into x' = x + u  ->  (1 - k) x
    names = ("x", "u")
    xs, us = Poly.variable(names, "x"), Poly.variable(names, "u")
    f = xs + us
    closed = f.substitute([xs, -3 * xs])
    assert closed.as_dict() == {(1, 0): -2.0}


def test_box_integral_exact() -> None:
    # integral over [0,1] x [-1,2] of x^2 y = (1/3) * ((4 - 1)/2) = 1/2
    p = (x**2 * y).exact()
    val = p.integral_box([(0, 1), (-1, 2)])
    assert isinstance(val, Fraction) and val == Fraction(1, 2)
    # integral over [-1,1]^2 of 1 + x^2 + x y^3 = 4 + 4/3 + 0 = 16/3
    q = (1 + x**2 + x * y**3).exact()
    assert q.integral_box([(-1, 1), (-1, 1)]) == Fraction(16, 3)
    # float version agrees
    assert (1 + x**2 + x * y**3).integral_box([(-1, 1), (-1, 1)]) == pytest.approx(16 / 3, rel=1e-14)
    # moment vector: integral of x^i over [0, 2] is 2^(i+1)/(i+1)
    w = moment_vector(np.array([[0], [1], [2], [3]]), [(0, 2)], exact=True)
    assert list(w) == [Fraction(2), Fraction(2), Fraction(8, 3), Fraction(4)]
    # exact bounds given as fractions: integral of y over [1/3, 1/2] = (1/4 - 1/9)/2 = 5/72
    assert y.exact().integral_box([(0, 1), (Fraction(1, 3), Fraction(1, 2))]) == Fraction(5, 72)


def test_vectorized_evaluate() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, size=(1000, 2))
    p = 3 * x**4 - 2 * x * y**3 + 0.5 * y - 7
    direct = 3 * pts[:, 0] ** 4 - 2 * pts[:, 0] * pts[:, 1] ** 3 + 0.5 * pts[:, 1] - 7
    np.testing.assert_allclose(p.evaluate(pts), direct, rtol=1e-13, atol=1e-12)
    assert p(np.array([1.0, 2.0])) == pytest.approx(3 - 16 + 1 - 7)
    M = monomial_matrix(np.array([[2.0, 3.0]]), np.array([[0, 0], [1, 2], [3, 1]]))
    assert M.tolist() == [[1.0, 18.0, 24.0]]


def test_exact_arithmetic() -> None:
    # 0.1 is not 1/10 in binary: exact() keeps the binary value
    p = Poly.constant(XY, 0.1).exact()
    assert p.coefs[0] == Fraction(0.1) and p.coefs[0] != Fraction(1, 10)
    third = Poly.constant(XY, Fraction(1, 3))
    q = (x.exact() + third) ** 2  # x^2 + 2/3 x + 1/9
    assert q.is_exact
    assert q.as_dict() == {(2, 0): Fraction(1), (1, 0): Fraction(2, 3), (0, 0): Fraction(1, 9)}
    # evaluate exactly at x = 1/2: 1/4 + 1/3 + 1/9 = 25/36
    assert q.evaluate(np.array([Fraction(1, 2), Fraction(0)], dtype=object)) == Fraction(25, 36)
    # exact cancellation: (x + 1/3)^2 - x^2 - 2/3 x - 1/9 = 0 exactly
    r = q - x.exact() ** 2 - x.exact() * Fraction(2, 3) - Fraction(1, 9)
    assert r.is_zero()
    assert (q / 3).coefficient([0, 0]) == Fraction(1, 27)
    assert q.to_float().coefficient([0, 0]) == pytest.approx(1 / 9)


def test_prune() -> None:
    p = P({(0, 0): 1.0, (1, 0): 1e-12, (0, 2): -3e-7, (2, 0): 5.0})
    assert p.prune(1e-9).as_dict() == {(0, 0): 1.0, (0, 2): -3e-7, (2, 0): 5.0}
    # relative to the largest coefficient 5: threshold 5e-7 also drops -3e-7
    assert p.prune(1e-7, relative=True).as_dict() == {(0, 0): 1.0, (2, 0): 5.0}
    assert Poly.zero(XY).prune().is_zero()


def test_quadratic_form_and_embed() -> None:
    # [x, y] [[1, 2], [2, 3]] [x, y]' = x^2 + 4xy + 3y^2
    assert quadratic_form([x, y], np.array([[1.0, 2.0], [2.0, 3.0]])) == x**2 + 4 * x * y + 3 * y**2
    e = (x * y**2).embed(("y", "z", "x"))
    assert e.as_dict() == {(2, 0, 1): 1.0}


def test_to_casadi_matches_evaluate() -> None:
    ca = pytest.importorskip("casadi")
    p = 3 * x**4 - 2 * x * y**3 + 0.5 * y - 7
    s = ca.SX.sym("s", 2)
    fn = ca.Function("p", [s], [p.to_casadi(s)])
    rng = np.random.default_rng(1)
    for pt in rng.uniform(-2, 2, size=(20, 2)):
        assert float(fn(pt)) == pytest.approx(float(p.evaluate(pt)), rel=1e-13, abs=1e-12)


def test_exact_product_in_integers_is_the_closed_form() -> None:
    """(x + 1/3)(x - 1/3) = x^2 - 1/9 and (x/2 + y/3)^2 = x^2/4 + xy/3 + y^2/9, in exact rationals."""
    a = Poly(XY, [[1, 0], [0, 0]], np.array([Fraction(1), Fraction(1, 3)], dtype=object))
    b = Poly(XY, [[1, 0], [0, 0]], np.array([Fraction(1), Fraction(-1, 3)], dtype=object))
    assert (a * b).as_dict() == {(0, 0): Fraction(-1, 9), (2, 0): Fraction(1)}
    c = Poly(XY, [[1, 0], [0, 1]], np.array([Fraction(1, 2), Fraction(1, 3)], dtype=object))
    assert (c * c).as_dict() == {(2, 0): Fraction(1, 4), (1, 1): Fraction(1, 3), (0, 2): Fraction(1, 9)}
    assert (c * (c - c)).nterms == 0 and (c * (c - c)).is_exact


def test_merged_sums_equal_the_sequential_sums_bit_for_bit() -> None:
    """lie_derivative / quadratic_form merge their terms once: the floats of adding them one by one."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = Poly(XY, rng.integers(0, 4, size=(8, 2)), rng.standard_normal(8) * 10.0 ** rng.integers(-6, 6, 8))
        F = [Poly(XY, rng.integers(0, 4, size=(6, 2)), rng.standard_normal(6)) for _ in range(2)]
        seq = Poly.zero(XY)
        for j in range(2):
            seq = seq + p.diff(j) * F[j]
        got = lie_derivative(p, F)
        assert np.array_equal(got.exps, seq.exps) and got.coefs.tobytes() == seq.coefs.tobytes()
        R = np.array([[2.0, 0.3], [0.3, 1.0]])
        seq = Poly.zero(XY)
        for a in range(2):
            for b in range(2):
                seq = seq + (F[a] * F[b]) * R[a, b]
        got = quadratic_form(F, R)
        assert np.array_equal(got.exps, seq.exps) and got.coefs.tobytes() == seq.coefs.tobytes()
