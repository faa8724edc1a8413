"""One safe-set measure (issue 9, item 8): the volume of {h >= 0} inside the domain box, known areas."""

from __future__ import annotations

import math

import pytest
from scipy.integrate import quad

from safepi_cli.expr import parse_poly
from safepi_cli.safe_set import safe_set_measure
from safepi_cli.spec import parse_problem


def _problem(domain: list[list[float]]):
    d = {"states": ["x1", "x2"], "inputs": [], "dynamics": {"x1": "-x1", "x2": "-x2"}, "domain": domain}
    return parse_problem(d, "m", "m")  # no unsafe or initial set: the region is the domain, padded by 8 %


def test_an_ellipse_inside_the_box_is_exact() -> None:
    P = _problem([[-3, 3], [-3, 3]])
    m = safe_set_measure(parse_poly("1 - x1**2 - 4*x2**2", P.states), P)
    assert m.method == "exact" and m.value == pytest.approx(math.pi / 2, rel=1e-12)


def test_a_long_ellipse_counts_only_inside_the_box() -> None:
    """{x1^2/100 + x2^2 <= 1} in [-a, a]^2, a = 1.16: area int_{-a}^{a} 2 sqrt(1 - x1^2/100) dx1 (not the raw 10 pi)."""
    P = _problem([[-1, 1], [-1, 1]])  # measured in [-1.16, 1.16]^2
    m = safe_set_measure(parse_poly("1 - x1**2/100 - x2**2", P.states), P)
    exact = quad(lambda t: 2 * math.sqrt(1 - t * t / 100), -1.16, 1.16)[0]
    assert m.method == "qmc"
    assert abs(m.value - exact) <= max(4 * m.stderr, 1e-3 * exact)
    assert m.value < 10 * math.pi / 5


def test_a_quartic_set_by_qmc_matches_its_area() -> None:
    """{x1^4 + x2^4 <= 1}: area 4 Gamma(5/4)^2 / Gamma(3/2) = 3.7081; the standard error covers the error."""
    P = _problem([[-2, 2], [-2, 2]])
    m = safe_set_measure(parse_poly("1 - x1**4 - x2**4", P.states), P)
    exact = 4 * math.gamma(1.25) ** 2 / math.gamma(1.5)
    assert m.method == "qmc" and 0 < m.stderr < 0.01 * exact
    assert abs(m.value - exact) <= 4 * m.stderr + 1e-3


def test_the_cached_point_matrix_gives_the_same_measure() -> None:
    """The second measure of a support reuses the points' monomial matrix: same area (3.7081), same bits."""
    P = _problem([[-2, 2], [-2, 2]])
    h = parse_poly("1 - x1**4 - x2**4", P.states)
    first, again = safe_set_measure(h, P), safe_set_measure(h, P)
    other = safe_set_measure(parse_poly("1 - 0.5*x1**4 - x2**4", P.states), P)  # same support, another h
    assert first == again and other.value > first.value
    exact = 4 * math.gamma(1.25) ** 2 / math.gamma(1.5)
    assert abs(again.value - exact) <= 4 * again.stderr + 1e-3
