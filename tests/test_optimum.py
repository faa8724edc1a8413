"""The constrained optimum against a closed-form constrained optimum, with its path checked on a fine grid.

Scalar integrator ``x' = u``, cost ``int_0^T x^2 + u^2 dt``, state bound ``x >= c`` (the unsafe set
``{c - x >= 0}`` minus its boundary), from ``x0 > c``.  Unconstrained, the path would decay towards 0 and
cross c.  Constrained (first-order state constraint, tangential entry): an Euler-Lagrange arc ``x'' = x``
that reaches c with zero velocity, ``x(t) = c cosh(tau - t)`` with ``c cosh(tau) = x0``, then the boundary
arc ``x = c, u = 0``.  Its cost is ``c^2 (int_0^tau cosh^2 + sinh^2) + c^2 (T - tau)
= c^2 (sinh(2 tau) / 2 + T - tau)``.  (Any admissible path has ``x >= c``: on the boundary arc nothing
cheaper than ``c^2`` per unit time exists, and on [0, tau] the arc is the unique stationary path of a
strictly convex functional with both ends fixed.)
"""

from __future__ import annotations

import numpy as np
import pytest
from test_simulate import make_result, obstacle_case

from safepi_cli.optimum import build_optimal, lagrange_matrix, path_margin, solve_optimal
from safepi_cli.poly import Poly
from safepi_cli.simulate import simulate_result

C, X0, T = 0.5, 1.0, 3.0


def closed_form(c: float, x0: float, T: float) -> tuple[float, float]:
    tau = float(np.arccosh(x0 / c))
    return c * c * (np.sinh(2 * tau) / 2 + T - tau), tau


def scalar_problem() -> tuple[list[Poly], list[list[Poly]], Poly, np.ndarray, list[list[Poly]]]:
    names = ("x",)
    f = [Poly.zero(names)]
    g = [[Poly.constant(names, 1.0)]]
    q = Poly(names, [[2]], [1.0])
    unsafe = [[Poly(names, [[0], [1]], [C, -1.0])]]  # c - x >= 0: x <= c is unsafe
    return f, g, q, np.eye(1), unsafe


def test_closed_form_constrained_optimum_of_the_scalar_integrator() -> None:
    f, g, q, R, unsafe = scalar_problem()
    J_exact, tau = closed_form(C, X0, T)
    assert J_exact == pytest.approx(0.25 * (2 * np.sqrt(3) + 3 - np.arccosh(2)))  # 1.28679
    N = 60
    op = build_optimal(f, g, q, R, unsafe, T, N)
    assert op.convex  # linear dynamics, convex q, half-line complement: the KKT point is the optimum
    rec = solve_optimal(op, np.array([X0]), [(np.full((N + 1, 1), X0), np.zeros((N + 1, 1)))])
    assert rec.status == "ok" and rec.optimality == "global" and "globally optimal" in rec.message
    assert rec.J == pytest.approx(J_exact, abs=1e-3)
    # the path: on the arc c cosh(tau - t), then on the bound; never below it on a fine grid
    t = np.linspace(0, T, N + 1)
    x_exact = np.where(t < tau, C * np.cosh(np.clip(tau - t, 0, None)), C)
    np.testing.assert_allclose(rec.X[:, 0], x_exact, atol=2e-3)
    assert rec.path_feasible and rec.path_min_margin >= 0
    # the replay (each interval integrated by CVODES under its input polynomial) is a true trajectory
    assert rec.defect < 1e-7 and rec.J_replay == pytest.approx(J_exact, abs=1e-3)


def test_unconstrained_path_would_cross_the_bound() -> None:
    """Without the bound the optimum goes below c (so the constraint above is active, not decorative)."""
    f, g, q, R, _ = scalar_problem()
    N = 60
    op = build_optimal(f, g, q, R, [], T, N)
    rec = solve_optimal(op, np.array([X0]), [(np.full((N + 1, 1), X0), np.zeros((N + 1, 1)))])
    # x' = -tanh(T - t)-type feedback: J = x0^2 tanh(T) exactly (finite-horizon Riccati, free end)
    assert rec.J == pytest.approx(X0**2 * np.tanh(T), abs=1e-4)
    assert rec.X[:, 0].min() < C - 0.3


def test_fine_grid_interpolates_the_collocation_polynomials() -> None:
    tau = np.array([0.0, 0.2, 0.6, 1.0])
    L = lagrange_matrix(tau, np.array([0.0, 0.2, 0.45, 1.0]))
    np.testing.assert_allclose(L.sum(axis=1), 1.0)  # partition of unity
    np.testing.assert_allclose(L[[0, 1, 3]], np.eye(4)[[0, 1, 3]], atol=1e-12)
    # a cubic is reproduced exactly
    cub = lambda s: 1 - 2 * s + 3 * s**3  # noqa: E731
    assert L[2] @ cub(tau) == pytest.approx(cub(0.45))


def test_optimum_through_simulate_is_path_checked_and_says_local() -> None:
    """The disk obstacle (nonconvex): feasible on the fine grid, labelled locally optimal."""
    sim = simulate_result(obstacle_case())
    for r in (r for r in sim["runs"] if r["controller"] == "optimal"):
        assert r["outcome"] == "ok" and r["optimality"] == "local"
        assert "locally optimal" in r["message"]
        assert r["path_min_margin"] >= 0 and not r["entered_unsafe"]


def test_scalar_optimum_through_simulate_result() -> None:
    """The same closed form through a result file: J* of the 'optimal' run, and J / J* of the feedbacks."""
    names, inputs = ("x",), ("u",)
    f, g, q, R, unsafe = scalar_problem()
    pol = [Poly(names, [[1]], [-1.0])]
    h = Poly(names, [[0], [1]], [-0.6, 1.0])  # x >= 0.6: safe set of the feedback u = -x is not invariant; fine
    V = Poly(names, [[2]], [1.0])
    data = make_result(names, inputs, f, g, q, R, pol, h, V, unsafe=unsafe, domain=[[-2.0, 2.0]],
                       simulate={"horizon": T, "steps": 60, "initial_states": [[X0]]})
    sim = simulate_result(data, unconstrained=False)
    opt = next(r for r in sim["runs"] if r["controller"] == "optimal")
    assert opt["J"] == pytest.approx(closed_form(C, X0, T)[0], abs=1e-3)
    assert opt["optimality"] == "global" and opt["path_min_margin"] >= 0
    X = np.array(opt["x"])
    assert X[:, 0].min() >= C - 1e-9
    assert path_margin(unsafe, X) >= 0
