"""The SOS layer on problems with known answers."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

import safepi_cli.sos as sos_module
from safepi_cli.expr import parse_poly
from safepi_cli.poly import moment_vector
from safepi_cli.sos import AffinePoly, SOSProgram, gram_map, gram_poly, newton_basis

XY = ("x", "y")
MOTZKIN = "x**4*y**2 + x**2*y**4 - 3*x**2*y**2 + 1"


def _basis(text: str, names: tuple[str, ...]) -> list[list[int]]:
    p = parse_poly(text, names)
    return newton_basis(p.exps, len(names)).tolist()


def test_sostools_demo1_is_sos() -> None:
    names = ("x1", "x2")
    p = parse_poly("2*x1**4 + 2*x1**3*x2 - x1**2*x2**2 + 5*x2**4", names)
    prog = SOSProgram(names)
    basis = prog.add_sos(p, "p")
    # a quartic form: Newton polytope = segment hull of (4,0),(3,1),(2,2),(0,4) -> all degree-2 monomials
    assert basis.tolist() == [[0, 2], [1, 1], [2, 0]]  # x2^2, x1 x2, x1^2
    res = prog.solve()
    assert res.status == "optimal"
    rec = res.grams["p"]
    assert rec.size == 3
    assert rec.residual < 1e-7
    assert rec.min_eig > -1e-8
    # m' Q m reproduces p coefficient by coefficient
    back = gram_poly(rec.basis, rec.gram, names)
    assert np.max(np.abs((back - p).coefs)) < 1e-7
    assert res.formulate_time >= 0 and res.compile_time >= 0 and res.solve_time > 0


def test_motzkin_is_not_sos_but_its_multiple_is() -> None:
    m = parse_poly(MOTZKIN, XY)
    prog = SOSProgram(XY)
    basis = prog.add_sos(m, "m")
    # half the Newton polytope (triangle (0,0),(2,1),(1,2)) holds 1, xy, xy^2, x^2y
    assert basis.tolist() == [[0, 0], [1, 1], [1, 2], [2, 1]]
    assert prog.solve().status == "infeasible"

    q = parse_poly("x**2 + y**2 + 1", XY) * m
    prog = SOSProgram(XY)
    basis = prog.add_sos(q, "q")
    # half of N(q) = conv{(0,0),(1,0),(0,1),(3,1),(2,2),(1,3)}: its 9 lattice points
    assert basis.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1], [1, 2], [2, 1], [1, 3], [2, 2], [3, 1]]
    res = prog.solve()
    assert res.ok
    assert res.grams["q"].residual < 1e-6


@pytest.mark.parametrize(
    ("text", "names", "expected"),
    [
        # quartic form: only degree-2 monomials (no 1, x, y)
        ("x**4 + y**4", XY, [[0, 2], [1, 1], [2, 0]]),
        # p(0) = 0: the degree range starts at 1, no constant
        ("x**2 + x**4", ("x",), [[1], [2]]),
        # segment from (2,0) to (0,4): only x and y^2 have their double on it
        ("x**2 + y**4", XY, [[1, 0], [0, 2]]),
        # xy survives the polytope test but its diagonal is forced to 0 (2xy = x^2y^2 is
        # neither in the support nor a product of two other basis monomials): dropped
        ("1 + x**4*y**2 + x**2*y**4", XY, [[0, 0], [1, 2], [2, 1]]),
        # x^4 + 1: x stays since 1 * x^2 produces x^2
        ("x**4 + 1", ("x",), [[0], [1], [2]]),
        # dense quartic in 2 variables: all 6 monomials of degree <= 2
        ("(1 + x + y)**4", XY, [[0, 0], [0, 1], [1, 0], [0, 2], [1, 1], [2, 0]]),
    ],
)
def test_newton_basis(text: str, names: tuple[str, ...], expected: list[list[int]]) -> None:
    assert _basis(text, names) == expected


def test_gram_map_column_major() -> None:
    basis = np.array([[0], [1]])  # 1, x
    mons, A = gram_map(basis)
    assert mons.tolist() == [[0], [1], [2]]
    # vec(Q) column-major = [Q00, Q10, Q01, Q11]; coef of x = Q10 + Q01
    assert A.toarray().tolist() == [[1, 0, 0, 0], [0, 1, 1, 0], [0, 0, 0, 1]]


def test_max_gamma_univariate() -> None:
    # min of x^4 - 2x^2 is -1 (at x = +-1); the decision polynomial is the constant gamma
    names = ("x",)
    p = parse_poly("x**4 - 2*x**2", names)
    prog = SOSProgram(names)
    gamma = prog.new_poly(np.array([[0]]), name="gamma")
    prog.add_sos(p - gamma, "s")
    prog.minimize(-prog.linear(gamma, np.array([1.0])))
    res = prog.solve()
    assert res.status == "optimal"
    assert res.scalar(gamma) == pytest.approx(-1.0, abs=1e-6)
    assert res.objective == pytest.approx(1.0, abs=1e-6)


def test_max_gamma_bivariate_quartic() -> None:
    # x^4 + y^4 - 4xy + 1 has global minimum -1 at x = y = 1; bivariate quartics >= 0 are SOS
    prog = SOSProgram(XY)
    gamma = prog.new_scalar("gamma")
    prog.add_sos(parse_poly("x**4 + y**4 - 4*x*y + 1", XY) - gamma, "s")
    prog.minimize(-prog.linear(gamma, np.array([1.0])))
    res = prog.solve()
    assert res.ok
    assert res.scalar(gamma) == pytest.approx(-1.0, abs=1e-6)


def test_s_procedure_multiplier() -> None:
    # min of x on {1 - x^2 >= 0} is -1: x + 1 = (x + 1)^2 / 2 + (1 - x^2) / 2
    names = ("x",)
    xs = parse_poly("x", names)
    prog = SOSProgram(names)
    gamma = prog.new_scalar("gamma")
    sigma = prog.new_sos(np.array([[0]]), "sigma")
    prog.add_sos(xs - gamma - sigma * parse_poly("1 - x**2", names), "s0")
    prog.minimize(-prog.linear(gamma, np.array([1.0])))
    res = prog.solve()
    assert res.ok
    assert res.scalar(gamma) == pytest.approx(-1.0, abs=1e-6)
    assert res.grams["sigma"].gram[0, 0] == pytest.approx(0.5, abs=1e-5)
    assert res.grams["s0"].gram == pytest.approx(np.full((2, 2), 0.5), abs=1e-5)


def test_decision_polynomial_with_integral_objective() -> None:
    # min integral over [-1,1]^2 of V = a x^2 + b xy + c y^2 s.t. V - (x^2 + y^2) SOS:
    # V = x^2 + y^2, integral = 2 * (2/3) * 2 = 8/3
    prog = SOSProgram(XY)
    V = prog.new_poly(np.array([[2, 0], [1, 1], [0, 2]]), name="V")
    basis = prog.add_sos(V - parse_poly("x**2 + y**2", XY), "pos", margin=0.0)
    assert basis.tolist() == [[0, 1], [1, 0]]
    box = [(-1, 1), (-1, 1)]
    prog.minimize(prog.linear(V, moment_vector(V.exps, box)))
    res = prog.solve()
    assert res.ok
    assert res.objective == pytest.approx(8 / 3, abs=1e-6)
    v = res.value(V)
    assert v.coefficient([2, 0]) == pytest.approx(1.0, abs=1e-6)
    assert v.coefficient([1, 1]) == pytest.approx(0.0, abs=1e-6)


def test_margin_shifts_the_gram_matrix() -> None:
    # x^2 + y^2 = m' I m: feasible with margin 1 (Q - I = 0), infeasible with margin 1.01
    p = parse_poly("x**2 + y**2", XY)
    for margin, status in ((1.0, "optimal"), (1.01, "infeasible")):
        prog = SOSProgram(XY)
        prog.add_sos(p, "p", margin=margin)
        res = prog.solve()
        assert res.status == status
        if res.ok:
            assert res.grams["p"].gram == pytest.approx(np.eye(2), abs=1e-6)


def test_infeasible_statuses() -> None:
    for text in ("x**2 - 1", "x**3 + x**4", "x"):
        prog = SOSProgram(("x",))
        prog.add_sos(parse_poly(text, ("x",)), "p")
        res = prog.solve()
        assert res.status == "infeasible", text
        assert not res.ok and not res.grams


class PanicException(BaseException):
    """Stands in for pyo3's PanicException (a BaseException, not an Exception)."""


@pytest.mark.parametrize(
    ("solver", "exc", "status"),
    [
        ("mosek", cp.error.SolverError("Solver 'MOSEK' failed. Try another solver"), "numerical_error"),
        ("scs", RuntimeError("boom"), "solver_crash"),
        ("clarabel", PanicException("called `Option::unwrap()` on a `None` value"), "solver_crash"),
        ("clarabel", RuntimeError("boom"), "solver_crash"),
    ],
)
def test_solver_failures_become_statuses(monkeypatch: pytest.MonkeyPatch, solver: str, exc: BaseException,
                                         status: str) -> None:
    def boom(*args: object, **kwargs: object) -> None:
        raise exc

    monkeypatch.setattr(cp.Problem, "solve", boom)  # the cvxpy path (MOSEK)
    monkeypatch.setattr(sos_module, "_clarabel_solve", boom)  # the direct Clarabel path
    monkeypatch.setattr(sos_module, "_scs_solve", boom)  # the direct SCS path
    prog = SOSProgram(XY)
    prog.add_sos(parse_poly("x**2 + y**2", XY), "p")
    res = prog.solve(solver)  # must not raise
    assert res.status == status
    assert not res.ok and res.objective is None and not res.grams
    assert str(exc) in res.message


def test_keyboard_interrupt_propagates(monkeypatch: pytest.MonkeyPatch) -> None:
    def interrupt(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(sos_module, "_clarabel_solve", interrupt)
    prog = SOSProgram(XY)
    prog.add_sos(parse_poly("x**2", XY), "p")
    with pytest.raises(KeyboardInterrupt):
        prog.solve()


def test_clarabel_numerical_error_status(monkeypatch: pytest.MonkeyPatch) -> None:
    """Clarabel reports NumericalError as a status (not an exception): it maps to numerical_error."""
    import clarabel

    real = clarabel.DefaultSolver

    class Failing:
        def __init__(self, *args: object) -> None:
            self.inner = real(*args)

        def solve(self) -> object:
            sol = self.inner.solve()

            class Sol:
                status, x, iterations, solve_time = "NumericalError", sol.x, sol.iterations, sol.solve_time

            return Sol()

    monkeypatch.setattr(clarabel, "DefaultSolver", Failing)
    prog = SOSProgram(XY)
    prog.add_sos(parse_poly("x**2 + y**2", XY), "p")
    assert prog.solve().status == "numerical_error"


def test_scs_solver_and_unknown_status(monkeypatch: pytest.MonkeyPatch) -> None:
    prog = SOSProgram(XY)
    prog.add_sos(parse_poly("x**2 + y**2", XY), "p")
    res = prog.solve("scs", {"eps_abs": 1e-8, "eps_rel": 1e-8})
    assert res.ok and res.solver == "scs"
    assert res.grams["p"].residual < 1e-5

    def odd(self: cp.Problem, *args: object, **kwargs: object) -> None:
        self._status = "something new"

    monkeypatch.setattr(cp.Problem, "solve", odd)  # the cvxpy path (MOSEK) with a status cvxpy does not list
    prog = SOSProgram(XY)
    prog.add_sos(parse_poly("x**2", XY), "p")
    assert sos_module._cvxpy_solve(prog._conic(), "mosek", {})[0] == "numerical_error"


def test_clarabel_and_scs_agree_on_an_optimum() -> None:
    """The direct Clarabel and SCS paths solve the same conic data: max gamma for x^4 - 2x^2 is -1."""
    for solver in ("clarabel", "scs"):
        prog = SOSProgram(("x",))
        gamma = prog.new_scalar("gamma")
        prog.add_sos(AffinePoly.from_poly(parse_poly("x**4 - 2*x**2", ("x",))) - gamma, "p")
        prog.minimize(-prog.linear(gamma, np.array([1.0])))
        res = prog.solve(solver, {"eps_abs": 1e-9, "eps_rel": 1e-9} if solver == "scs" else None)
        assert res.ok, solver
        assert res.scalar(gamma) == pytest.approx(-1.0, abs=1e-5), solver


def test_newton_basis_matches_lp_reference() -> None:
    # the vectorized shortcuts (midpoint and separating-direction tests) agree with one LP per candidate
    from safepi_cli.poly import monomials_of_degree
    from safepi_cli.sos import _in_hull

    rng = np.random.default_rng(3)
    for n in (2, 3, 4):
        allm = monomials_of_degree(n, 1, 6)
        for _ in range(4):
            supp = allm[rng.choice(allm.shape[0], size=8, replace=False)]
            degs = supp.sum(axis=1)
            cand = monomials_of_degree(n, -(-int(degs.min()) // 2), int(degs.max()) // 2)
            ref = [bool(_in_hull(supp, 2 * c)) for c in cand]
            got = {tuple(r) for r in newton_basis(supp, n).tolist()}
            # every kept monomial passes the LP (the diagonal rule may drop more)
            assert all(ref[i] for i, c in enumerate(cand.tolist()) if tuple(c) in got)
            # and every LP-accepted monomial whose double is in the support is kept
            sset = {tuple(r) for r in supp.tolist()}
            for i, c in enumerate(cand.tolist()):
                if ref[i] and tuple(2 * v for v in c) in sset:
                    assert tuple(c) in got


def test_affine_psd_matrix_and_bounds() -> None:
    """max t s.t. [[1, t], [t, 2]] PSD and t <= 5: t = sqrt(2); the same with t <= 1 gives the bound."""
    for cap, expected in ((5.0, np.sqrt(2.0)), (1.0, 1.0)):
        prog = SOSProgram(("x",))
        t = prog.new_scalar("t")
        tv = prog.coef(t)
        one = tv * 0.0 + 1.0
        prog.add_psd([[one, tv], [tv, one * 2.0]])
        prog.add_le(tv - cap)
        prog.minimize(-tv)
        res = prog.solve()
        assert res.ok
        assert res.scalar(t) == pytest.approx(expected, abs=1e-7)
        assert res.objective == pytest.approx(-expected, abs=1e-7)


def test_quadratic_objective_value() -> None:
    """min (c - 3)^2 + c with c free: c = 2.5, objective 2.75 (the reported value includes constants)."""
    prog = SOSProgram(("x",))
    c = prog.new_scalar("c")
    cv = prog.coef(c)
    prog.minimize(cv, [cv - 3.0])
    res = prog.solve()
    assert res.ok
    assert res.scalar(c) == pytest.approx(2.5, abs=1e-7)
    assert res.objective == pytest.approx(2.75, abs=1e-7)
