"""The safe expression parser: accepted forms and rejections quoting the offending text."""

from __future__ import annotations

import pytest

from safepi_cli.errors import ParseError
from safepi_cli.expr import parse_inequality, parse_poly
from safepi_cli.poly import Poly

NAMES = ("x1", "x2", "u1")
x1, x2, u1 = (Poly.variable(NAMES, v) for v in NAMES)


def test_accepts_dynamics() -> None:
    p = parse_poly("-x1 + x2 + x1**2*x2 + 0.6*u1", NAMES)
    assert p.as_dict() == {(1, 0, 0): -1.0, (0, 1, 0): 1.0, (2, 1, 0): 1.0, (0, 0, 1): 0.6}


def test_accepts_arithmetic() -> None:
    assert parse_poly("(x1 - 2*x2)**2", NAMES) == x1**2 - 4 * x1 * x2 + 4 * x2**2
    assert parse_poly("x1/4 + +x2 - -1", NAMES) == 0.25 * x1 + x2 + 1
    assert parse_poly("x1 / (2 - 4)", NAMES) == -0.5 * x1
    assert parse_poly("x1**2.0", NAMES) == x1**2  # an integral float exponent is fine
    assert parse_poly(3, NAMES) == Poly.constant(NAMES, 3.0)
    assert parse_poly("2.5e-1", NAMES).coefficient([0, 0, 0]) == 0.25


def test_parse_inequality() -> None:
    # (x1+2)^2 <= 0.5  ->  0.5 - (x1+2)^2 = -3.5 - 4 x1 - x1^2 >= 0
    g = parse_inequality("(x1+2)**2 <= 0.5", NAMES, "box")
    assert g.as_dict() == {(0, 0, 0): -3.5, (1, 0, 0): -4.0, (2, 0, 0): -1.0}
    assert parse_inequality("x1 >= x2", NAMES, "g") == x1 - x2
    assert parse_inequality("x1 < 1", NAMES, "g") == 1 - x1


@pytest.mark.parametrize(
    ("text", "quoted", "why"),
    [
        ("x1 + y", "'y'", "unknown symbol"),
        ("sin(x1)", "'sin(x1)'", "function calls"),
        ("x1.real", "'x1.real'", "attribute"),
        ("__import__('os')", "__import__('os')", "function calls"),
        ("x1**1000", "'x1**1000'", "exceeds the limit"),
        ("x1**-1", "'x1**-1'", "negative exponents"),
        ("x1**2.5", "'x1**2.5'", "non-negative integer"),
        ("x1**x2", "'x1**x2'", "integer literals"),
        ("1e999 * x1", "'1e999'", "non-finite"),
        ("1" + "0" * 400, "1000000", "too large"),
        ("x1/x2", "'x1/x2'", "division by a non-constant"),
        ("x1/(x2 - x2)", "'x1/(x2 - x2)'", "division by zero"),
        ("lambda: x1", "'lambda: x1'", "Lambda"),
        ("[x1 for x1 in x2]", "'[x1 for x1 in x2]'", "ListComp"),
        ("x1[0]", "'x1[0]'", "Subscript"),
        ("x1 // 2", "'x1 // 2'", "FloorDiv"),
        ("1j*x1", "'1j'", "only numbers"),
        ("True + x1", "'True'", "only numbers"),
        ("'a'", "\"'a'\"", "only numbers"),
        ("x1 if x2 else u1", "'x1 if x2 else u1'", "IfExp"),
        ("(x1**30)**30", "'(x1**30)**30'", "degree too large"),
        ("(x1+x2+u1+1)**32*(x1+x2+u1+1)**32*(x1+1)**32", "**32", "too large"),
        ("x1 +", "'x1 +'", "cannot parse"),
    ],
)
def test_rejections_quote_the_text(text: str, quoted: str, why: str) -> None:
    with pytest.raises(ParseError) as err:
        parse_poly(text, NAMES, "f[0]")
    msg = str(err.value)
    assert msg.startswith("f[0]: ")
    assert quoted in msg
    assert why in msg


def test_rejects_empty_and_non_text() -> None:
    for text in ("", "   "):
        with pytest.raises(ParseError, match="empty expression"):
            parse_poly(text, NAMES)
    with pytest.raises(ParseError, match="not finite"):
        parse_poly(float("inf"), NAMES)
    with pytest.raises(ParseError, match="got bool"):
        parse_poly(True, NAMES)
    with pytest.raises(ParseError, match="got list"):
        parse_poly(["x1"], NAMES)


def test_rejects_expansion_blowup() -> None:
    # 9 variables, degree 16: C(25, 9) = 2042975 monomials would be expanded
    names = tuple(f"z{i}" for i in range(9))
    with pytest.raises(ParseError, match="expansion too large"):
        parse_poly("(" + "+".join(names) + ")**16", names)


def test_inequality_rejections() -> None:
    with pytest.raises(ParseError, match="not a single inequality"):
        parse_inequality("x1 <= x2 <= 1", NAMES, "g")
    with pytest.raises(ParseError, match="only <="):
        parse_inequality("x1 == 1", NAMES, "g")
    with pytest.raises(ParseError, match="function calls are not allowed in 'sin\\(x1\\)'"):
        parse_inequality("sin(x1) <= 1", NAMES, "g")
    with pytest.raises(ParseError, match="not a single inequality"):
        parse_inequality("x1 + 1", NAMES, "g")
    with pytest.raises(ParseError, match="expected an inequality"):
        parse_inequality(3, NAMES, "g")
