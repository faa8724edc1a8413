"""Degenerate SOS programs that certify (issue 9): closed-form optima built by the converse-HJB construction.

Pick V*, g, f and set q = -dV*/dx f + 1/4 |g' dV*/dx'|^2 / R, so that V* solves the HJB and u* = -1/2 R^-1 g' dV*'.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safepi_cli import formulation
from safepi_cli.pipeline import solve
from safepi_cli.result import read_result
from safepi_cli.spec import parse_problem
from safepi_cli.verify import verify_result

# f = (x2 - x1, -x1 - x1^3), g = (0, 1), R = 1, V* = x1^2 + x2^2 + x1^4/2: dV*/dx f = -2 x1^2 - 2 x1^4,
# u* = -x2, q = 2 x1^2 + 2 x1^4 + x2^2. For a linear policy u = -k1 x1 - k2 x2 the value is x'Px + c x1^4
# exactly when the coefficients match; u0 = 2 x1 - 3 x2 gives V0 = 2.5 x1^2 - x1 x2 + 1.5 x2^2 + 0.75 x1^4, and the
# policy iteration stays in that family (V1 = 1.15 x1^2 - 0.1 x1 x2 + 1.05 x2^2 + 0.525 x1^4, ...) up to V*.
CUBIC = {
    "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2 - x1", "x2": "-x1 - x1**3 + u"},
    "cost": {"q": "2*x1**2 + 2*x1**4 + x2**2", "R": 1}, "initial_policy": {"u": "2*x1 - 3*x2"},
    "degrees": {"value": 4}, "options": {"tolerance": 1e-10, "max_iterations": 15},
}
CUBIC_V = {(2, 0): 1.0, (0, 2): 1.0, (4, 0): 0.5}

# g = (0, 1 + x1^2), f = (x2 - x1, -x1), V* = x1^2 + x2^2: dV*/dx f = -2 x1^2, u* = -(1 + x1^2) x2,
# q = 2 x1^2 + (1 + x1^2)^2 x2^2. With a quadratic V = a x1^2 + b x1 x2 + c x2^2 the x1^5 x2 coefficient of C2 is
# a multiple of b and no pair of the Gram basis produces it: b = 0 is forced (and must be exactly zero).
STATE_G = {
    "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2 - x1", "x2": "-x1 + (1 + x1**2)*u"},
    "cost": {"q": "2*x1**2 + (1 + x1**2)**2*x2**2", "R": 1}, "initial_policy": {"u": "-2*(1 + x1**2)*x2"},
    "degrees": {"value": 2}, "options": {"tolerance": 1e-10, "max_iterations": 15},
}
STATE_G_V = {(2, 0): 1.0, (0, 2): 1.0}


@pytest.mark.parametrize("d, vstar, stat", [(CUBIC, CUBIC_V, "removed_forced"), (STATE_G, STATE_G_V, "forced_coefficients")],
                         ids=["cubic-drift-no-interior", "state-dependent-g-forced-zero"])
def test_converse_hjb_needs_the_reduction(d: dict, vstar: dict, stat: str, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    out = solve(parse_problem(d, "hjb", "hjb"), tmp_path / "on")
    assert out.result.status == "certified", out.result.message
    V = out.result.final.V
    for e, c in vstar.items():
        assert V.coefficient(list(e)) == pytest.approx(c, abs=1e-6)
    others = [abs(c) for e, c in V.as_dict().items() if e not in vstar]
    assert max(others, default=0.0) <= 1e-6
    assert out.result.stats[stat] > 0
    rep = verify_result(read_result(out.path))
    assert rep.ok and {c.tier for c in rep.checks} == {"exact"}
    assert out.result.final.h.degree() == 0  # a global certificate: no localizing set was needed
    # the same problem without the reduction: no global certificate, and the text says why (not "infeasible");
    # at most a value localized to a compact invariant set (item 6)
    monkeypatch.setattr(formulation, "FACIAL_REDUCTION", False)
    off = solve(parse_problem(d, "hjb", "hjb"), tmp_path / "off")
    text = off.result.message + " ".join(off.result.notes)
    assert "no interior" in text and "infeasible (" not in text
    assert off.result.status == "failed" or off.result.final.h.degree() > 0


def test_cubic_initial_value_is_the_closed_form(tmp_path: Path) -> None:
    """Iterate 0 evaluates u0 = 2 x1 - 3 x2 exactly: V0 = 2.5 x1^2 - x1 x2 + 1.5 x2^2 + 0.75 x1^4."""
    d = dict(CUBIC, options={"max_iterations": 1})
    out = solve(parse_problem(d, "hjb0", "hjb0"), tmp_path)
    V0 = out.result.iterates[0].V
    want = {(2, 0): 2.5, (1, 1): -1.0, (0, 2): 1.5, (4, 0): 0.75}
    got = {e: c for e, c in V0.as_dict().items() if abs(c) > 1e-9}
    assert set(got) == set(want)
    np.testing.assert_allclose([got[e] for e in want], list(want.values()), atol=1e-5)


def test_lq_with_a_far_obstacle_matches_the_care(tmp_path: Path) -> None:
    """Item 5: sigma_P must vanish at 0; at value degree 2 there is no room for it, so C2 is global and
    delta = 0 is reachable. The obstacle lies outside a level set of V*: the CARE's int V is the answer."""
    from scipy.linalg import solve_continuous_are

    d = {
        "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "2*x1 - x2 + u"},
        "cost": {"q": "x1**2 + x2**2", "R": 1}, "initial_policy": {"u": "-6*x1 - 3*x2"},
        "unsafe": ["(x1 - 4)**2 + (x2 - 4)**2 <= 1"], "domain": [[-1, 1], [-1, 1]],
        "degrees": {"value": 2, "barrier": 2}, "options": {"tolerance": 1e-9, "max_iterations": 10},
    }
    out = solve(parse_problem(d, "lq_far", "lq_far"), tmp_path)
    assert out.result.status == "certified", out.result.message
    fin = out.result.final
    assert fin.delta == 0.0 and all(it.delta == 0.0 for it in out.result.iterates)
    P = solve_continuous_are(np.array([[0.0, 1.0], [2.0, -1.0]]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))
    int_care = 4.0 / 3.0 * (P[0, 0] + P[1, 1])  # int over [-1, 1]^2 of x'Px
    assert fin.int_V == pytest.approx(int_care, rel=1e-6)
    rep = verify_result(read_result(out.path))
    assert rep.ok
