"""SCS through its own Python API (``scs.SCS``) on the assembled conic data: known optima, agreement with Clarabel."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from safepi_cli.backends import _scs_rows
from safepi_cli.expr import parse_poly
from safepi_cli.sos import AffinePoly, SOSProgram

SCS_TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000}


def _lower_bound(text: str, names: tuple[str, ...], solver: str) -> tuple[float, int]:
    """max gamma s.t. p - gamma is SOS (= min p for these p); returns gamma and the Gram block size."""
    prog = SOSProgram(names)
    gamma = prog.new_scalar("gamma")
    prog.add_sos(AffinePoly.from_poly(parse_poly(text, names)) - gamma, "p")
    prog.minimize(-prog.linear(gamma, np.array([1.0])))
    res = prog.solve(solver, SCS_TIGHT if solver == "scs" else None)
    assert res.ok, (solver, res.status, res.message)
    assert res.solver == solver
    return res.scalar(gamma), res.grams["p"].size


def test_scs_row_order_is_the_lower_triangle() -> None:
    """Our PSD rows are Clarabel's upper triangle (column-major): (0,0) (0,1) (1,1) (0,2) (1,2) (2,2).

    SCS lists the lower triangle column-major: (0,0) (1,0) (2,0) (1,1) (2,1) (2,2) = our rows 0 1 3 2 4 5.
    """
    order, cone = _scs_rows([("zero", 2), ("nonneg", 1), ("psd", 3)])
    assert order.tolist() == [0, 1, 2, 3, 4, 6, 5, 7, 8]
    assert cone == {"z": 2, "l": 1, "s": [3]}


@pytest.mark.parametrize(
    ("text", "names", "minimum", "block"),
    [
        # p' = 6x^5 - 6x = 0 at x^4 = 1: min p = 1 - 3 = -2 (univariate: nonnegative = SOS); basis 1, x, x^2, x^3
        ("x**6 - 3*x**2", ("x",), -2.0, 4),
        # (x^2 + y^2)^2 - 2 (x^2 + y^2) = (r^2 - 1)^2 - 1: min -1 on the unit circle; a 6 x 6 Gram block
        ("x**4 + 2*x**2*y**2 + y**4 - 2*x**2 - 2*y**2", ("x", "y"), -1.0, 6),
    ],
)
def test_scs_direct_finds_the_known_minimum_and_agrees_with_clarabel(text: str, names: tuple[str, ...],
                                                                     minimum: float, block: int) -> None:
    g_scs, k = _lower_bound(text, names, "scs")
    g_cl, _ = _lower_bound(text, names, "clarabel")
    assert k == block  # a block of size >= 3: a wrong triangle order would change the cone
    assert g_scs == pytest.approx(minimum, abs=1e-6)
    assert g_cl == pytest.approx(minimum, abs=1e-6)
    assert g_scs == pytest.approx(g_cl, abs=1e-6)


def test_scs_direct_reports_infeasibility() -> None:
    """x^2 - 1 is negative at 0: not SOS; SCS's certificate maps to ``infeasible``."""
    prog = SOSProgram(("x",))
    prog.add_sos(parse_poly("x**2 - 1", ("x",)), "p")
    res = prog.solve("scs", SCS_TIGHT)
    assert res.status == "infeasible"
    assert not res.ok and not res.grams


def test_scs_unknown_status_is_a_numerical_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import scs

    class Odd:
        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def solve(self) -> dict:
            return {"x": np.zeros(4), "info": {"status_val": 42, "iter": 1, "setup_time": 0.0, "solve_time": 0.0}}

    monkeypatch.setattr(scs, "SCS", Odd)
    prog = SOSProgram(("x", "y"))
    prog.add_sos(parse_poly("x**2 + y**2", ("x", "y")), "p")
    assert prog.solve("scs").status == "numerical_error"


def test_scs_path_does_not_import_cvxpy() -> None:
    code = (
        "import sys\n"
        "from safepi_cli.expr import parse_poly\n"
        "from safepi_cli.sos import SOSProgram\n"
        "p = SOSProgram(('x',)); p.add_sos(parse_poly('x**2 + 1', ('x',)), 'p')\n"
        "r = p.solve('scs')\n"
        "print('RES', r.status, 'cvxpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert [ln for ln in out.stdout.splitlines() if ln.startswith("RES")] == ["RES optimal False"], out.stderr


def test_mosek_without_its_packages_is_an_input_error(tmp_path) -> None:  # noqa: ANN001
    """MOSEK goes through cvxpy, an optional dependency: without it (or mosek) the run stops at once, exit 2."""
    import importlib.util
    from pathlib import Path

    from typer.testing import CliRunner

    from safepi_cli.cli import app

    if importlib.util.find_spec("mosek") is not None and importlib.util.find_spec("cvxpy") is not None:
        pytest.skip("mosek is installed")
    yaml = Path(__file__).resolve().parents[1] / "problems" / "gadp_scalar.yaml"
    res = CliRunner().invoke(app, ["solve", str(yaml), "--solver", "mosek", "--out", str(tmp_path), "-q", "--no-plots"])
    assert res.exit_code == 2
    assert "options.solver: mosek needs" in res.output


def _builder_and_program() -> tuple[object, SOSProgram, object]:
    from pathlib import Path

    from safepi_cli.formulation import _Builder
    from safepi_cli.spec import load_problem

    B = _Builder(load_problem(Path(__file__).resolve().parents[1] / "problems" / "gadp_scalar.yaml"))
    prog = SOSProgram(("x",))
    gamma = prog.new_scalar("gamma")
    prog.add_sos(AffinePoly.from_poly(parse_poly("x**6 - 3*x**2", ("x",))) - gamma, "p")
    prog.minimize(-prog.linear(gamma, np.array([1.0])))
    return B, prog, gamma


def test_no_scs_retry_after_a_numerical_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Clarabel numerical error stands (SCS never helped there: see formulation.SCS_RETRY_AFTER)."""
    import safepi_cli.sos as sos_module

    monkeypatch.setattr(sos_module, "_clarabel_solve", lambda data, settings: ("numerical_error", None, 5, 0.0))
    B, prog, _ = _builder_and_program()
    res = B.solve(prog)
    assert res.status == "numerical_error" and res.solver == "clarabel"
    assert B.stats.get("scs_retries", 0) == 0


def test_scs_retry_after_a_crash_finds_the_minimum(monkeypatch: pytest.MonkeyPatch) -> None:
    """After a Clarabel crash SCS solves the same program: max gamma with x^6 - 3x^2 - gamma SOS is -2."""
    import safepi_cli.sos as sos_module

    def crash(data: object, settings: object) -> None:
        raise RuntimeError("panic")

    monkeypatch.setattr(sos_module, "_clarabel_solve", crash)
    B, prog, gamma = _builder_and_program()
    res = B.solve(prog)
    assert res.ok and res.solver == "scs" and "solved by scs" in res.message
    assert res.scalar(gamma) == pytest.approx(-2.0, abs=1e-5)
    assert B.stats["scs_retries"] == 1
