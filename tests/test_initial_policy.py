"""An initial policy by SOS (issue 15): `initial_policy: auto`, `mode: auto-if-needed`, and a clear failure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.errors import InputError
from safepi_cli.pipeline import solve
from safepi_cli.result import problem_to_json
from safepi_cli.spec import load_problem, parse_problem
from safepi_cli.synthesis import lqr
from safepi_cli.verify import verify_result

ROOT = Path(__file__).resolve().parents[1]

# x1' = x2, x2' = x1^3 + u: LQR of the linearization (the double integrator, Q = I, R = 1) is u = -x1 - sqrt(3) x2;
# its closed loop has the equilibria (+-1, 0) inside the initial disk of radius 3, so no set containing the disk is
# invariant and attracted to 0 under it. A cubic policy (e.g. u = -x1^3 - x1 - x2) is globally stabilizing.
CUBIC = {
    "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "x1**3 + u"},
    "cost": {"q": "x1**2 + x2**2", "R": 1},
    "unsafe": ["(x1 - 6)**2 + x2**2 <= 1"],
    "initial_set": "x1**2 + x2**2 <= 9",
    "domain": [[-3, 3], [-3, 3]], "degrees": {"value": 6, "barrier": 2, "safe_input": 3},
    "options": {"max_iterations": 2},
}


def _circle(r: float, k: int = 64) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return r * np.c_[np.cos(t), np.sin(t)]


def test_lqr_of_the_cubic_is_the_double_integrators_riccati() -> None:
    u, P = lqr(parse_problem(CUBIC, "cubic", "cubic"))
    assert np.allclose([u[0].coefficient([1, 0]), u[0].coefficient([0, 1])], [-1.0, -np.sqrt(3.0)], atol=1e-6)
    # CARE of A = [[0, 1], [0, 0]], B = [0; 1], Q = I, R = 1: P = [[sqrt(3), 1], [1, sqrt(3)]]
    assert np.allclose(P, [[np.sqrt(3.0), 1.0], [1.0, np.sqrt(3.0)]], atol=1e-5)


def test_lqr_cannot_be_certified_on_the_radius_3_disk(tmp_path: Path) -> None:
    """Given as the policy, LQR fails as before, and the message points to auto-if-needed."""
    d = json.loads(json.dumps(CUBIC))
    d["initial_policy"] = {"u": "-x1 - 1.7320508075688772*x2"}
    out = solve(parse_problem(d, "cubic_lqr", "cubic_lqr"), tmp_path)
    assert out.result.status == "failed" and not out.result.iterates
    assert "auto-if-needed" in out.result.failure.suggestion


def test_default_tries_lqr_then_synthesizes(tmp_path: Path) -> None:
    """No initial_policy: LQR first; it cannot be certified on the disk, so u0 is synthesized (iterate 0 only)."""
    d = json.loads(json.dumps(CUBIC))
    d["options"]["max_iterations"] = 0
    prob = parse_problem(d, "cubic_default", "cubic_default")
    assert prob.initial_policy_mode == "default" and "initial_policy_mode" not in problem_to_json(prob)
    res = solve(prob, tmp_path).result
    assert res.status == "certified" and res.initial_policy_source == "sos"
    notes = " ".join(res.notes)
    assert "the LQR policy of the linearization cannot be certified" in notes
    assert "replaced by an initial policy synthesized by SOS" in notes
    assert np.all(res.final.h.evaluate(_circle(3.0)) >= 0)


def test_auto_certifies_a_region_holding_the_disk_and_improves(tmp_path: Path) -> None:
    d = json.loads(json.dumps(CUBIC))
    d["initial_policy"] = "auto"
    prob = parse_problem(d, "cubic_auto", "cubic_auto")
    assert prob.initial_policy is None and prob.initial_policy_mode == "auto"
    out = solve(prob, tmp_path)
    res = out.result
    assert res.status == "certified", res.message
    assert res.initial_policy_source == "sos"
    its = res.iterates
    assert len(its) >= 2
    # u0 keeps the LQR's linear part (locally optimal) and cancels the drift's cubic term (only a cubic can)
    u0 = its[0].policy[0]
    assert np.allclose([u0.coefficient([1, 0]), u0.coefficient([0, 1])], [-1.0, -np.sqrt(3.0)], atol=1e-6)
    assert u0.coefficient([3, 0]) < -0.5
    # the certified safe sets hold the radius-3 disk (C6) and keep out of the unsafe disk's centre
    for it in its:
        assert any(c.kind == "C6" for c in it.certificates)
        assert np.all(it.h.evaluate(_circle(3.0)) >= 0) and it.h.evaluate(np.array([[6.0, 0.0]]))[0] < 0
    # the iteration improves from there
    ints = [it.int_V for it in its]
    assert all(b < a for a, b in zip(ints, ints[1:])), ints
    data = json.loads(out.path.read_text())
    assert data["settings"]["initial_policy_source"] == "sos"
    assert "V-u alternation" in data["settings"]["initial_policy"]["method"]
    assert any("initial policy synthesized by SOS" in n for n in data["notes"])
    rep = verify_result(data)
    assert rep.ok and all(c.tier == "exact" for c in rep.checks)


def test_no_policy_of_the_degree_exists_for_the_initial_set(tmp_path: Path) -> None:
    """x1' = -x1 + x1^2 is not actuated: from x1 > 1 it escapes to infinity (x1(t) = 1/(1 - (1 - 1/x0) e^t)) and
    reaches the unsafe half-plane x1 >= 3 whatever u does, and the initial disk of radius 1.5 reaches x1 > 1."""
    d = {
        "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "-x1 + x1**2", "x2": "u"},
        "cost": {"q": "x1**2 + x2**2", "R": 1}, "unsafe": ["x1 >= 3"], "initial_set": "x1**2 + x2**2 <= 2.25",
        "domain": [[-2, 2], [-2, 2]], "degrees": {"value": 4, "barrier": 2, "safe_input": 3},
    }
    p = tmp_path / "nopolicy.yaml"
    p.write_text(yaml.safe_dump(d))
    r = CliRunner().invoke(app, ["solve", str(p), "--out", str(tmp_path), "--no-plots"])
    assert r.exit_code == 1
    text = " ".join(r.output.split())
    assert "no initial policy of degree 3" in text and "the initial set inside (C6)" in text
    assert "condition C6" in text
    data = json.loads((tmp_path / "nopolicy" / "result.json").read_text())
    assert data["status"] == "failed" and data["iterates"] == []


@pytest.mark.slow
def test_printed_example1_policy_is_replaced_and_reaches_the_same_value(tmp_path: Path) -> None:
    """Example 1 as printed (input columns and policy, DESIGN.md 7): its closed loop is unstable (-3.31, +7.28);
    auto-if-needed replaces the policy. The printed input columns are the corrected ones with u1 and u2 swapped
    and R = 0.05 I is symmetric under the swap, so the optimal value is the same: the iteration ends within 1 %
    of the run from the corrected policy (problems/example1.yaml)."""
    base = yaml.safe_load((ROOT / "problems" / "example1.yaml").read_text())
    d = json.loads(json.dumps(base))
    d["name"] = "example1_printed"
    d["dynamics"] = {"x1": "x2 + 0.6*x2**2 + 0.4*u2", "x2": "-x1 + x2 + x1**2*x2 + 0.6*u1 + 0.4*u2"}
    d["initial_policy"] = {"u1": "8.316*x1 + 11.295*x2", "u2": "-8.2*x1 - 1.331*x2", "mode": "auto-if-needed"}
    p = tmp_path / "printed.yaml"
    p.write_text(yaml.safe_dump(d))
    printed = solve(load_problem(p), tmp_path / "printed")
    assert printed.result.status == "certified", printed.result.message
    assert printed.result.initial_policy_source == "sos"
    notes = " ".join(printed.result.notes)
    assert "the given initial policy cannot be certified" in notes and "does not stabilize" in notes
    assert "-3.31" in notes and "7.28" in notes
    assert "replaced by an initial policy synthesized by SOS" in notes
    data = json.loads(printed.path.read_text())
    assert data["problem"]["initial_policy_mode"] == "auto-if-needed"
    assert verify_result(data, result_path=printed.path).ok  # the problem section re-parses from printed.yaml identically
    corrected = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path / "corrected")
    assert corrected.result.status == "certified"
    a, b = printed.result.final.int_V, corrected.result.final.int_V
    assert abs(a - b) <= 0.01 * b, (a, b)


def test_initial_policy_words_and_mode_parse_and_encode(tmp_path: Path) -> None:
    d = json.loads(json.dumps(CUBIC))
    for word in ("auto", "auto-if-needed"):
        d["initial_policy"] = word
        prob = parse_problem(d, "w", "w")
        assert prob.initial_policy is None and prob.initial_policy_mode == word
        assert problem_to_json(prob)["initial_policy_mode"] == word
    d["initial_policy"] = {"u": "-x1 - x2", "mode": "auto-if-needed"}
    prob = parse_problem(d, "w", "w")
    assert prob.initial_policy_mode == "auto-if-needed" and prob.initial_policy[0].coefficient([1, 0]) == -1.0
    d["initial_policy"] = {"u": "-x1 - x2"}
    assert "initial_policy_mode" not in problem_to_json(parse_problem(d, "w", "w"))  # old results still bind
    for bad, field in (("lqr", "initial_policy"), ({"u": "-x1", "mode": "auto"}, "initial_policy.mode")):
        d["initial_policy"] = bad
        with pytest.raises(InputError, match=field):
            parse_problem(d, "w", "w")


def test_region_is_reported_in_the_problems_own_states() -> None:
    """Solved in z = x / d, the region h(z) = 1 - z1^2 is h(x) = 1 - x1^2 / d1^2 (d = (2, 1))."""
    import dataclasses

    from safepi_cli.poly import Poly
    from safepi_cli.synthesis import _in_x

    prob = dataclasses.replace(parse_problem(CUBIC, "c", "c"), state_scale=(2.0, 1.0))
    hz = Poly(("x1", "x2"), np.array([[0, 0], [2, 0], [0, 2]]), np.array([1.0, -1.0, -1.0]))
    hx = _in_x(hz, prob)
    assert hx.coefficient([2, 0]) == -0.25 and hx.coefficient([0, 2]) == -1.0 and hx.coefficient([0, 0]) == 1.0
