"""`safepi solve` against known answers: Kleinman/LQR, a closed-form value function, GADP, Example 1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.pipeline import solve
from safepi_cli.spec import load_problem, parse_problem

ROOT = Path(__file__).resolve().parents[1]


def quad_matrix(V) -> np.ndarray:
    """The symmetric P of a quadratic form V = x'Px in two variables."""
    return np.array([
        [V.coefficient([2, 0]), V.coefficient([1, 1]) / 2],
        [V.coefficient([1, 1]) / 2, V.coefficient([0, 2])],
    ])


def test_linear_quadratic_is_kleinman(tmp_path: Path) -> None:
    """No unsafe sets, linear dynamics: each iterate is Kleinman's Lyapunov iterate, the last is the CARE."""
    d = {
        "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "2*x1 - x2 + u"},
        "cost": {"q": "x1**2 + x2**2", "R": 1}, "initial_policy": {"u": "-6*x1 - 3*x2"},
        "degrees": {"value": 2}, "options": {"tolerance": 1e-9, "max_iterations": 8},
    }
    out = solve(parse_problem(d, "kleinman", "kleinman"), tmp_path)
    assert out.result.status == "certified"
    A = np.array([[0.0, 1.0], [2.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    Q, R = np.eye(2), np.eye(1)
    K = np.array([[6.0, 3.0]])
    for it in out.result.iterates:
        P_i = solve_continuous_lyapunov((A - B @ K).T, -(Q + K.T @ R @ K))
        np.testing.assert_allclose(quad_matrix(it.V), P_i, rtol=1e-6, atol=1e-6 * np.abs(P_i).max())
        K = np.linalg.solve(R, B.T @ P_i)
    P_star = solve_continuous_are(A, B, Q, R)
    assert np.abs(quad_matrix(out.result.final.V) - P_star).max() <= 1e-6 * np.abs(P_star).max()
    assert len(out.result.iterates) >= 4


def test_cubic_closed_form_value(tmp_path: Path) -> None:
    """x' = -x^3 + u, q = x^2 + 4x^4 + 3x^6, R = 1: V* = x^2 + x^4/2 and u* = -(x + x^3)."""
    d = {
        "states": ["x"], "inputs": ["u"], "dynamics": {"x": "-x**3 + u"},
        "cost": {"q": "x**2 + 4*x**4 + 3*x**6", "R": 1}, "initial_policy": {"u": "-x"},
        "degrees": {"value": 4}, "options": {"tolerance": 1e-9, "max_iterations": 12},
    }
    out = solve(parse_problem(d, "cubic", "cubic"), tmp_path)
    assert out.result.status == "certified"
    V = out.result.final.V
    assert V.coefficient([2]) == pytest.approx(1.0, abs=1e-5)
    assert V.coefficient([4]) == pytest.approx(0.5, abs=1e-5)
    assert abs(V.coefficient([3])) < 1e-5
    u = out.result.final.policy[0]
    assert u.coefficient([1]) == pytest.approx(-1.0, abs=1e-5)
    assert u.coefficient([3]) == pytest.approx(-1.0, abs=1e-5)


def test_gadp_scalar_upper_bounds(tmp_path: Path) -> None:
    """Jiang & Jiang's scalar GADP example: int V_i published 0.1040, 0.0799, 0.0762; exact optimum 0.07581."""
    d = {
        "states": ["x"], "inputs": ["u"], "dynamics": {"x": "0.01*x**2 + u"},
        "cost": {"q": "0.01*x**2 + 0.01*x**4", "R": 1}, "initial_policy": {"u": "-0.05*x - 0.005*x**3"},
        "domain": [[-1, 1]], "degrees": {"value": 4}, "options": {"tolerance": 1e-6, "max_iterations": 12},
    }
    out = solve(parse_problem(d, "gadp", "gadp"), tmp_path)
    assert out.result.status == "certified"
    ints = [it.int_V for it in out.result.iterates]
    assert all(v >= 0.07581 for v in ints)  # every iterate is an upper bound of the optimum
    assert ints[-1] < 0.0765
    assert ints[0] == pytest.approx(0.1040, abs=5e-4)
    assert ints[1] == pytest.approx(0.0799, abs=5e-4)
    assert all(b <= a + 1e-9 for a, b in zip(ints, ints[1:]))


@pytest.fixture(scope="module")
def example1(tmp_path_factory: pytest.TempPathFactory):
    out_dir = tmp_path_factory.mktemp("ex1")
    res = CliRunner().invoke(app, ["solve", str(ROOT / "problems" / "example1.yaml"), "--out", str(out_dir),
                                   "--quiet", "--no-plots"])
    return res, out_dir / "example1" / "result.json"


def test_example1_certified(example1) -> None:
    from safepi_cli.verify import verify_result

    res, path = example1
    assert res.exit_code == 0, res.output
    data = json.loads(path.read_text())
    assert data["schema"] == "safepi.result/1"
    assert data["status"] == "certified"
    its = data["iterates"]
    assert len(its) >= 3
    ints = [it["objective"]["int_V"] for it in its]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(ints, ints[1:]))
    assert ints[-1] < 0.5 * ints[0]  # the iteration improves the initial policy's bound substantially
    for it in its:
        assert it["delta"] == 0.0
        kinds = {c["id"] for c in it["certificates"]}
        assert {"C1", "C2", "C4", "C5", "C6"} <= kinds
        assert all(v["tier"] == "exact" for v in it["verification"].values())
    assert data["final"]["index"] == its[-1]["index"]
    assert len(data["final"]["policy"]) == 2
    rep = verify_result(data)  # the written file, independently of what solve recorded
    assert rep.ok and all(c.tier == "exact" for c in rep.checks)


def test_example1_deterministic(example1, tmp_path: Path) -> None:
    """Same input, same numbers."""
    _, path = example1
    out = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path)
    a = json.loads(path.read_text())
    b = out.data
    assert [it["V"] for it in a["iterates"]] == [it["V"] for it in b["iterates"]]
    assert a["final"] == b["final"]


BASE = yaml.safe_load((ROOT / "problems" / "example1.yaml").read_text())


def _bad(tmp_path: Path, mutate) -> tuple[int, str]:
    d = json.loads(json.dumps(BASE))
    mutate(d)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    r = CliRunner().invoke(app, ["solve", str(p), "--out", str(tmp_path), "--quiet", "--no-plots"])
    return r.exit_code, r.output


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["dynamics"].pop("x2"), "dynamics.x2"),
        (lambda d: d["dynamics"].__setitem__("x1", "x2 + u1**2"), "dynamics.x1"),
        (lambda d: d["cost"].__setitem__("R", [[1, 0, 0], [0, 1, 0]]), "cost.R"),
        (lambda d: d.__setitem__("colour", "blue"), "colour"),
        (lambda d: d["dynamics"].__setitem__("x2", "__import__('os').system('touch HACKED')"), "not allowed"),
        (lambda d: d["options"].__setitem__("monotone", "sometimes"), "options.monotone"),
        (lambda d: d["unsafe"].append("x1 + "), "unsafe[3]"),
        (lambda d: d["degrees"].__setitem__("barrier", 3), "degrees.barrier"),  # odd: rejected, not lowered
    ],
)
def test_bad_input_exit_2(tmp_path: Path, mutate, needle: str) -> None:
    code, output = _bad(tmp_path, mutate)
    assert code == 2, output
    assert needle in output
    assert "bad.yaml" in output
    assert "Traceback" not in output
    assert not Path("HACKED").exists() and not (tmp_path / "HACKED").exists()


def test_missing_file_exit_2(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["solve", str(tmp_path / "nope.yaml"), "--quiet"])
    assert r.exit_code == 2
    assert "nope.yaml" in r.output


def test_scaled_states_give_the_same_certified_answer(tmp_path: Path) -> None:
    """An unbalanced domain is solved in z = x / d (d = [1/8, 1]) and mapped back exactly: still the CARE."""
    from safepi_cli.verify import verify_result

    d = {
        "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "2*x1 - x2 + u"},
        "cost": {"q": "x1**2 + x2**2", "R": 1}, "initial_policy": {"u": "-6*x1 - 3*x2"},
        "domain": [[-1, 1], [-8, 8]], "degrees": {"value": 2}, "options": {"tolerance": 1e-9, "max_iterations": 8},
    }
    out = solve(parse_problem(d, "scaled", "scaled"), tmp_path)
    assert out.result.status == "certified"
    assert any("d = [0.125, 1.0]" in n for n in out.result.notes)
    A = np.array([[0.0, 1.0], [2.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    P_star = solve_continuous_are(A, B, np.eye(2), np.eye(1))
    assert np.abs(quad_matrix(out.result.final.V) - P_star).max() <= 1e-6 * np.abs(P_star).max()
    rep = verify_result(json.loads(out.path.read_text()))
    assert rep.ok and all(c.tier == "exact" for c in rep.checks)


def test_paper_example_as_printed_is_not_stabilizing(tmp_path: Path) -> None:
    """DESIGN.md 7: read literally, the paper's Example 1 policy gives closed-loop eigenvalues -3.31 and +7.28."""
    d = json.loads(json.dumps(BASE))
    d["dynamics"] = {"x1": "x2 + 0.6*x2**2 + 0.4*u2", "x2": "-x1 + x2 + x1**2*x2 + 0.6*u1 + 0.4*u2"}
    d["initial_policy"] = {"u1": "8.316*x1 + 11.295*x2", "u2": "-8.2*x1 - 1.331*x2"}
    p = tmp_path / "printed.yaml"
    p.write_text(yaml.safe_dump(d))
    r = CliRunner().invoke(app, ["solve", str(p), "--out", str(tmp_path), "--quiet", "--no-plots"])
    assert r.exit_code == 1
    assert "does not stabilize" in r.output and "-3.31" in r.output and "7.28" in r.output


def test_a_late_failure_keeps_every_certified_iterate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A step that fails at iteration 2 ends the run with exit 1, and the file keeps iterates 0 and 1, verified."""
    from safepi_cli import synthesis
    from safepi_cli.errors import InfeasibleError
    from safepi_cli.verify import verify_result

    real = synthesis.Synthesis._iteration

    def failing(self, i, prev):
        if i == 2:
            raise InfeasibleError("iteration 2: forced failure", condition="C2", suggestion="raise degrees.value")
        return real(self, i, prev)

    monkeypatch.setattr(synthesis.Synthesis, "_iteration", failing)
    r = CliRunner().invoke(app, ["solve", str(ROOT / "problems" / "example1.yaml"), "--out", str(tmp_path),
                                 "--quiet", "--no-plots"])
    assert r.exit_code == 1
    assert "forced failure" in r.output and "raise degrees.value" in r.output
    data = json.loads((tmp_path / "example1" / "result.json").read_text())
    assert data["status"] == "failed"
    assert [it["index"] for it in data["iterates"]] == [0, 1]
    assert data["final"]["index"] == 1
    assert verify_result(data).ok
    assert not list((tmp_path / "example1").glob("*.tmp"))  # atomic writes leave no temporary files


def test_unquoted_off_is_accepted_for_monotone() -> None:
    """`monotone: off` without quotes is YAML 1.1's false; it means "off", not a type error."""
    d = json.loads(json.dumps(BASE))
    d["options"]["monotone"] = yaml.safe_load("off")
    assert parse_problem(d, "ex", "ex").options.monotone == "off"
