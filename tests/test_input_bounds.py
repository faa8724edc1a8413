"""Actuator limits (issue 12): ``input_bounds``, certificate C7 and the simulations that use it."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.result import final_of, poly_from_json, read_result
from safepi_cli.spec import load_problem
from safepi_cli.verify import verify_result

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()

SCALAR = {
    "name": "scalar_bounded",
    "states": ["x"],
    "inputs": ["u"],
    "dynamics": {"x": "x + u"},
    "cost": {"q": "x**2", "R": 1},
    "initial_policy": {"u": "-2*x"},
    "input_bounds": {"u": [-1, 1]},
    "domain": [[-1, 1]],
}


def _solve(tmp: Path, problem: dict | Path) -> tuple[Path, dict]:
    from safepi_cli.pipeline import solve

    if isinstance(problem, dict):
        path = tmp / f"{problem['name']}.yaml"
        path.write_text(yaml.safe_dump(problem, sort_keys=False))
    else:
        path = problem
    outcome = solve(load_problem(path), tmp / "out")
    return outcome.path, read_result(outcome.path)


def _interval(h: dict) -> tuple[float, float]:
    """{h >= 0} of a concave quadratic h(x) of one variable, as [a, b]."""
    p = poly_from_json(h, ("x",), "h")
    c = {int(e[0]): float(v) for e, v in zip(p.exps, p.coefs)}
    a2, a1, a0 = c.get(2, 0.0), c.get(1, 0.0), c.get(0, 0.0)
    assert a2 < 0
    r = np.sort(np.roots([a2, a1, a0]).real)
    return float(r[0]), float(r[1])


@pytest.fixture(scope="module")
def scalar(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    return _solve(tmp_path_factory.mktemp("scalar"), SCALAR)


def test_scalar_safe_set_respects_the_bound(scalar: tuple[Path, dict]) -> None:
    """x' = x + u, |u| <= 1, u0 = -2x: the largest invariant set where |u0| <= 1 is [-0.5, 0.5] (|2x| <= 1), and
    every controlled invariant set lies in (-1, 1) (at x = 1, x' = 1 + u >= 0 for every admissible u)."""
    path, data = scalar
    assert data["status"] == "certified"
    a0, b0 = _interval(data["iterates"][0]["h"])
    assert -0.5 - 1e-9 <= a0 and b0 <= 0.5 + 1e-9  # S(u0) inside [-0.5, 0.5] ...
    assert a0 <= -0.49 and b0 >= 0.49  # ... and (near) the largest such set (measured 0.4996)
    a, b = _interval(data["iterates"][-1]["h"])
    assert -1 < a <= -0.7 and 0.7 <= b < 1  # after the iteration: [-0.7, 0.7] inside S inside (-1, 1)
    rep = verify_result(data, result_path=path)
    assert rep.ok
    c7 = [c for c in rep.checks if c.id == "C7"]
    assert {c.name for c in c7 if c.iterate == 0} == {"C7_0_lo", "C7_0_hi"}
    assert all(c.tier == "exact" for c in c7)
    assert {c.iterate for c in c7} == {it["index"] for it in data["iterates"]}  # C7 on every iterate, the final too
    assert any("-1 <= u(x) <= 1 for every x in the safe set" in s and "no saturation" in s for s in rep.statements)
    # by sampling: |u(x)| <= 1 on S, for every iterate
    for it in data["iterates"]:
        lo, hi = _interval(it["h"])
        xs = np.linspace(lo, hi, 2001)[:, None]
        u = poly_from_json(it["policy"][0], ("x",), "u").evaluate(xs)
        assert np.abs(u).max() <= 1 + 1e-9


def test_scalar_c7_closed_form(scalar: tuple[Path, dict]) -> None:
    """C7's upper side for h = 1 + b x - c x^2, u = -2x and a constant s: ``1 + 2x - s h`` is a quadratic,
    SOS iff ``1 - s >= 0`` and its discriminant ``(2 - s b)^2 - 4 (1 - s) s c <= 0``: check the stored s."""
    _, data = scalar
    it = data["iterates"][0]
    cert = next(c for c in it["certificates"] if c["name"] == "C7_0_hi")
    g = cert["multipliers"]["s"]
    assert g["basis"] == [[0]]  # degree 0: top degree 2 = deg h
    s = float(g["gram"][0][0])
    p = poly_from_json(it["h"], ("x",), "h")
    co = {int(e[0]): float(v) for e, v in zip(p.exps, p.coefs)}
    b, c = co.get(1, 0.0), -co[2]
    assert 0 < s < 1 and (2 - s * b) ** 2 - 4 * (1 - s) * s * c <= 1e-9
    assert c >= 4 - 1e-6  # s (1 - s) <= 1/4: c >= 4 is the exact limit, the set [-0.5, 0.5]


def optimal_cost(x: np.ndarray) -> np.ndarray:
    """The optimal cost of x' = x + u, |u| <= 1, q = x^2, R = 1 (closed form, |x| < 1).

    HJB: u = sat(-V'/2).  LQR (p = 1 + sqrt 2, V = p x^2) holds while |p x| <= 1, i.e. |x| <= x1 = sqrt 2 - 1;
    beyond, u = -sign(x) and V' (|x| - 1) + x^2 + 1 = 0, so V' = (x^2 + 1) / (1 - |x|) = 2 + ... >= 2 (saturation
    is optimal) and V = x1 + [-y^2/2 - y - 2 ln(1 - y)] from x1 to |x| (V is C^1 at x1: the verification theorem).
    """
    p, x1 = 1 + np.sqrt(2), np.sqrt(2) - 1
    y = np.abs(x)
    prim = lambda t: -t * t / 2 - t - 2 * np.log(1 - t)  # noqa: E731
    return np.where(y <= x1, p * y * y, x1 + prim(np.minimum(y, 0.999999)) - prim(x1))


def test_scalar_bound_is_above_the_optimal_cost_and_why_it_loosens(scalar: tuple[Path, dict]) -> None:
    """Every certified V bounds the cost of its policy, so V >= J* (the closed-form optimal cost) on its S.

    And the acceptance rule (docs/iteration.md): a degree-4 V with V <= V0 = 5/2 x^2 on [-1/2, 1/2] has quadratic
    coefficient a >= p = 1 + sqrt 2 (J* = p x^2 near 0) and V(0.7) + V(-0.7) <= 2 (2.401 - 0.4704 p) = 2.5306 <
    2 J*(0.7) = 2.615: no such V bounds the cost on [-0.7, 0.7].  Reaching the issue's set at degree 4 needs a bound
    looser than V0 somewhere on S0, which is what the final iterate shows.
    """
    _, data = scalar
    assert optimal_cost(np.array([0.7]))[0] == pytest.approx(1.3075, abs=1e-4)
    assert 2 * (2.401 - 0.4704 * (1 + np.sqrt(2))) < 2 * optimal_cost(np.array([0.7]))[0]
    for it in data["iterates"]:
        lo, hi = _interval(it["h"])
        xs = np.linspace(lo, hi, 2001)
        V = poly_from_json(it["V"], ("x",), "V").evaluate(xs[:, None])
        assert np.all(V >= optimal_cost(xs) - 1e-9)
    V0 = poly_from_json(data["iterates"][0]["V"], ("x",), "V")
    Vf = poly_from_json(data["iterates"][-1]["V"], ("x",), "V")
    xs = np.linspace(-0.49, 0.49, 99)[:, None]
    assert np.max(Vf.evaluate(xs) - V0.evaluate(xs)) > 0
    assert any("grew from" in n for it in data["iterates"] for n in it.get("notes", []))


def _verify_json(tmp: Path, data: dict) -> dict:
    if "final" in data:
        data = dict(data, final=final_of(data["iterates"]))
    p = tmp / "tampered.json"
    p.write_text(json.dumps(data))
    res = runner.invoke(app, ["verify", str(p), "--json"])
    rep = json.loads(res.output)
    assert res.exit_code == (0 if rep["ok"] else 1)
    return rep


def _failed(rep: dict) -> set[str]:
    return {c["name"] for c in rep["checks"] if not c["ok"]}


def test_tampering_with_a_bound_is_caught(scalar: tuple[Path, dict], tmp_path: Path) -> None:
    path, data = scalar
    d = copy.deepcopy(data)
    d["problem"]["input_bounds"]["u"] = [-2.0, 2.0]
    rep = _verify_json(path.parent, d)
    assert not rep["ok"] and any("input_bounds" in c["detail"] for c in rep["checks"] if not c["ok"])
    d = copy.deepcopy(data)
    del d["problem"]["input_bounds"]  # the bounds removed: the section no longer is what the YAML parses into
    rep = _verify_json(path.parent, d)
    assert not rep["ok"] and any("input_bounds" in c["detail"] for c in rep["checks"] if not c["ok"])
    # a certificate dropped, or moved to the other side, or a policy the bound does not hold for
    d = copy.deepcopy(data)
    d["iterates"][0]["certificates"] = [c for c in d["iterates"][0]["certificates"] if c["name"] != "C7_0_hi"]
    assert "C7_0_hi" in _failed(_verify_json(path.parent, d))
    d = copy.deepcopy(data)
    c = next(c for c in d["iterates"][0]["certificates"] if c["name"] == "C7_0_hi")
    c["data"]["side"] = "lo"
    assert "C7_0_hi" in _failed(_verify_json(path.parent, d))
    d = copy.deepcopy(data)
    d["iterates"][0]["policy"][0]["coefficients"] = [-2.5]
    assert {"C7_0_lo", "C7_0_hi"} <= _failed(_verify_json(path.parent, d))


@pytest.mark.parametrize(
    ("bounds", "needle"),
    [
        ({"u": [0, 1]}, "input_bounds.u.lo"),
        ({"u": [-1, 0]}, "input_bounds.u.hi"),
        ({"u": [0.5, 1]}, "input_bounds.u.lo"),
        ({"v": [-1, 1]}, "input_bounds.v"),
        ({"u": ["a", 1]}, "input_bounds.u.lo"),
        ({"u": [-1, ".inf"]}, "input_bounds.u.hi"),
        ({"u": [-1]}, "input_bounds.u"),
        ([-1, 1], "input_bounds"),
    ],
)
def test_bad_bounds_exit_2(tmp_path: Path, bounds, needle: str) -> None:
    d = dict(SCALAR, input_bounds=bounds)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d).replace("'.inf'", ".inf"))
    r = runner.invoke(app, ["solve", str(p), "--out", str(tmp_path), "--quiet", "--no-plots"])
    assert r.exit_code == 2, r.output
    assert needle in r.output and "Traceback" not in r.output


def test_bounds_round_trip_through_the_result(scalar: tuple[Path, dict]) -> None:
    """The result stores {input: [lo, hi]}; one decoder (ProblemData) serves the verifier, baselines and exporters."""
    from safepi_cli.export import load_controller
    from safepi_cli.result import problem_data
    from safepi_cli.simmodel import model_from_result

    path, data = scalar
    assert data["problem"]["input_bounds"] == {"u": [-1.0, 1.0]}
    np.testing.assert_array_equal(problem_data(data["problem"]).bounds_array(), [[-1.0, 1.0]])
    np.testing.assert_array_equal(model_from_result(data).bounds, [[-1.0, 1.0]])
    assert load_controller(path, verify=False).input_bounds == [(-1.0, 1.0)]


@pytest.mark.slow
def test_double_integrator_braking_distance(tmp_path: Path) -> None:
    """x1' = x2, x2' = u, |u| <= 1, unsafe x1 >= 2: the largest controlled invariant set is
    {x1 + max(x2, 0)^2 / 2 <= 2} (braking distance).  The certified S lies inside it and inside |u0| <= 1; the safe
    policy never exceeds the bound from S; from (0.5, 1.6) (braking needs 1.28 <= 1.5) the CBF-QP filter with the
    bounds reports an infeasible QP at t = 0 (it brakes fully, saturated) and does not enter the unsafe set; from
    (1.5, 1.2), beyond the curve (1.5 + 0.72 > 2), every admissible input enters it, the filter too."""
    from safepi_cli.simulate import simulate_result

    path, data = _solve(tmp_path, ROOT / "problems" / "double_integrator_bounded.yaml")
    assert data["status"] == "certified" and verify_result(data, result_path=path).ok
    names = ("x1", "x2")
    h = poly_from_json(data["final"]["barrier"], names, "h")
    g = np.linspace(-3, 3, 241)
    X = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    S = X[h.evaluate(X) >= 0]
    assert S.shape[0] > 100
    assert np.all(S[:, 0] + np.maximum(S[:, 1], 0) ** 2 / 2 <= 2)
    for it in data["iterates"]:
        hi = poly_from_json(it["h"], names, "h")
        Si = X[hi.evaluate(X) >= 0]
        u = poly_from_json(it["policy"][0], names, "u").evaluate(Si)
        assert np.abs(u).max() <= 1 + 1e-9
    sim = simulate_result(data, optimum=False, unconstrained=False)
    safe = [r for r in sim["runs"] if r["controller"] == "safe" and h.evaluate(np.array(r["x0"])) >= 0]
    assert safe and all(r["input_ratio"][0] <= 1 + 1e-6 and not r["entered_unsafe"] for r in safe)
    d = copy.deepcopy(data)
    d["problem"]["simulate"] = {"horizon": 10, "initial_states": [[0.5, 1.6], [1.5, 1.2]]}
    sim = simulate_result(d, optimum=False, unconstrained=False)
    by = {(r["controller"], r["x0_index"]): r for r in sim["runs"]}
    near, beyond = by[("lqr_cbf", 0)], by[("lqr_cbf", 1)]
    assert near["qp_infeasible_steps"] > 0 and "filter infeasible at t = 0" in near["message"]
    assert not near["entered_unsafe"]
    assert beyond["entered_unsafe"]


@pytest.mark.slow
def test_example1_with_bounds(tmp_path: Path) -> None:
    """Example 1 with |u1| <= 10, |u2| <= 6: u0 exceeds them on part of its unconstrained safe set; with the
    bounds it still certifies, on a set where the bounds hold, and the safe policy respects them in every run."""
    from safepi_cli.barrier_step import BarrierStep
    from safepi_cli.simulate import simulate_result

    raw = yaml.safe_load((ROOT / "problems" / "example1.yaml").read_text())
    P0 = load_problem(ROOT / "problems" / "example1.yaml")
    cands, _ = BarrierStep(P0).barrier(P0.closed_loop(P0.initial_policy), "u0", u=P0.initial_policy)
    g = np.linspace(-3, 3, 301)
    X = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    S0 = X[cands[-1][0].evaluate(X) >= 0]
    U0 = np.stack([u.evaluate(S0) for u in P0.initial_policy], axis=1)
    assert np.any(np.abs(U0[:, 0]) > 10) or np.any(np.abs(U0[:, 1]) > 6)  # u0 violates the bounds there
    raw.update(name="example1_bounded", input_bounds={"u1": [-10, 10], "u2": [-6, 6]},
               options={**raw["options"], "max_iterations": 3})
    path, data = _solve(tmp_path, raw)
    assert data["status"] == "certified" and verify_result(data, result_path=path).ok
    from safepi_cli.safe_set import safe_set_size

    assert data["iterates"][0]["objective"]["safe_area"] < safe_set_size(cands[-1][0], P0)  # a smaller S(u0)
    names = ("x1", "x2")
    for it in data["iterates"]:
        S = X[poly_from_json(it["h"], names, "h").evaluate(X) >= 0]
        U = np.stack([poly_from_json(u, names, "u").evaluate(S) for u in it["policy"]], axis=1)
        assert np.abs(U[:, 0]).max() <= 10 + 1e-9 and np.abs(U[:, 1]).max() <= 6 + 1e-9
    h = poly_from_json(data["final"]["barrier"], names, "h")
    sim = simulate_result(data, optimum=False, unconstrained=False)
    safe = [r for r in sim["runs"] if r["controller"] == "safe" and h.evaluate(np.array(r["x0"])) >= 0]
    assert safe and all(max(r["input_ratio"]) <= 1 + 1e-6 for r in safe)


def test_falsifier_samples_the_bounds(scalar: tuple[Path, dict]) -> None:
    """Sampling agrees with C7 on the certified result, and finds the violation of u = -3x on [-1, 1] (|u| = 3)."""
    from safepi_cli.falsify import check_bounds, subject_from_parts
    from safepi_cli.poly import Poly

    path, data = scalar
    rep = verify_result(data, result_path=path, falsify=200, final_only=True)
    assert rep.ok and not rep.counterexamples
    line = next(s for s in rep.falsification if "max u/bound" in s)
    assert 0.9 <= float(line.rsplit("= ", 1)[1]) <= 1.0  # |u| reaches (nearly) 1 on the boundary of S
    names = ("x",)
    u = Poly(names, [[1]], [-3.0])
    h = Poly(names, [[0], [2]], [1.0, -1.0])
    s = subject_from_parts(names, [Poly(names, [[1]], [1.0])], [[Poly.constant(names, 1.0)]], None, np.eye(1), [u], h,
                           None, 0.0, [], [], [(-1.0, 1.0)], 1.0, "claim", bounds={0: (-1.0, 1.0)})
    ce, _ = check_bounds(s, np.linspace(-1, 1, 41)[:, None])
    assert len(ce) == 1 and ce[0].cert == "C7" and abs(ce[0].value) == pytest.approx(3.0)


def test_step_2_1_on_an_enlarged_set_reaches_past_0_7(tmp_path: Path) -> None:
    """The improvement step of x' = x + u, |u| <= 1 from (V0 = 2.5 x^2, S0 = [-0.5, 0.5]): with the set scaled
    before step 2.1 it certifies candidates (C4, C7) whose safe set contains [-0.7, 0.7] and lies in (-1, 1), with
    |u| <= 1 there.  (Every such candidate's certified int V exceeds int V0 = 5/3: the loop keeps it as progress of
    the set, docs/iteration.md.)"""
    from safepi_cli.synthesis import Synthesis

    path = tmp_path / "scalar.yaml"
    path.write_text(yaml.safe_dump(SCALAR))
    syn = Synthesis(load_problem(path))
    V0 = poly_from_json({"monomials": [[2]], "coefficients": [2.5]}, ("x",), "V")
    h0 = poly_from_json({"monomials": [[0], [2]], "coefficients": [1.0, -4.0]}, ("x",), "h")
    cands = syn.improve(V0, h0)
    widest = max(cands, key=lambda c: _interval({"monomials": c[2].exps.tolist(), "coefficients": c[2].coefs.tolist()})[1])
    u, h, recs = widest[0][0], widest[2], widest[4]
    a, b = _interval({"monomials": h.exps.tolist(), "coefficients": h.coefs.tolist()})
    assert -1 < a <= -0.7 and 0.7 <= b < 1
    assert {r.name for r in recs} >= {"C4", "C7_0_lo", "C7_0_hi"}
    xs = np.linspace(a, b, 2001)[:, None]
    assert np.abs(u.evaluate(xs)).max() <= 1 + 1e-7


@pytest.mark.parametrize(("c", "holds"), [(5.0, True), (2.0, False)])
def test_claim_checks_the_input_bounds(tmp_path: Path, c: float, holds: bool) -> None:
    """A claimed u = -2x with barrier h = 1 - c x^2 and |u| <= 1: on S = [-1/sqrt(c), 1/sqrt(c)], max |u| =
    2 / sqrt(c): 0.894 <= 1 for c = 5 (C7 proven exactly, both sides), 1.414 > 1 for c = 2 (C7 not proven, and
    the falsifier finds |u| = 1.414 on S)."""
    from safepi_cli.claim import check_claim

    d = dict(SCALAR, name="scalar_claim", claim={"policy": {"u": "-2*x"}, "barrier": f"1 - {c}*x**2"})
    del d["initial_policy"]
    p = tmp_path / "claim.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    out = check_claim(load_problem(p), falsify_n=200)
    c7 = {ch.name: ch for ch in out.report.checks if ch.id == "C7"}
    assert set(c7) == {"C7_0_lo", "C7_0_hi"}
    assert out.report.ok is holds and all(ch.ok is holds for ch in c7.values())
    if holds:
        assert all(ch.tier == "exact" for ch in c7.values())
        assert any("-1 <= u(x) <= 1 for every x in the safe set" in s for s in out.report.statements)
    else:
        ce = [x for x in out.counterexamples if x.cert == "C7"]
        assert ce and max(abs(x.value) for x in ce) == pytest.approx(2 / np.sqrt(2), rel=1e-2)
        assert any("NOT proven: the input bound" in s for s in out.report.statements)


def test_auto_initial_policy_respects_the_bounds(tmp_path: Path) -> None:
    """initial_policy: auto on x' = x + u, |u| <= 1: the V-u alternation imposes C7 in its u step (and, with the
    multipliers fixed, in its W step), so the synthesized u0 respects |u| <= 1 on its region.  Iterate 0 proves
    it exactly (C7, both sides), the set lies in (-1, 1) (no controlled invariant set reaches 1), and sampling
    agrees.  The alternation starts from LQR, u = -(1 + sqrt 2) x, kept as u0's linear part."""
    d = dict(SCALAR, name="scalar_auto", initial_policy="auto")
    path, data = _solve(tmp_path, d)
    assert data["status"] == "certified" and verify_result(data, result_path=path).ok
    it0 = data["iterates"][0]
    u0 = poly_from_json(it0["policy"][0], ("x",), "u")
    assert u0.coefficient([1]) == pytest.approx(-(1 + np.sqrt(2)), abs=1e-6)
    rep = verify_result(data, result_path=path)
    c7 = {c.name: c for c in rep.checks if c.id == "C7" and c.iterate == 0}
    assert set(c7) == {"C7_0_lo", "C7_0_hi"} and all(c.tier == "exact" for c in c7.values())
    lo, hi = _interval(it0["h"])
    assert -1 < lo < 0 < hi < 1
    xs = np.linspace(lo, hi, 4001)[:, None]
    assert np.abs(u0.evaluate(xs)).max() <= 1 + 1e-9
    assert any("synthesized by SOS" in n and "C1-C7" in n for n in data["notes"] + it0.get("notes", []))


def test_c3_on_both_safe_sets_is_rebuilt_from_the_previous_iterate(scalar: tuple[Path, dict], tmp_path: Path) -> None:
    """C3 = V_prev - V - sigma_M h - sigma_N h_prev: proven exactly, claimed where both safe sets overlap; the verifier takes
    h_prev from the iterate before (100 h_prev has the same set but another polynomial: with the stored sigma_N
    = 1.18 x^2 the x^2 coefficient of C3 turns negative, so C3 fails); the claim printed follows the multipliers
    the file carries (without sigma_N: on {h >= 0}, here also provable), never the file's text."""
    from safepi_cli.result import problem_data
    from safepi_cli.verify import verify_iterate

    path, data = scalar
    its = data["iterates"]
    k = next(i for i, it in enumerate(its) if any(c["id"] == "C3" and "sigma_N" in c["multipliers"]
                                                  for c in it["certificates"]))
    rep = verify_result(data, result_path=path)
    c3 = next(c for c in rep.checks if c.id == "C3" and c.iterate == its[k]["index"])
    assert c3.ok and c3.tier == "exact" and "h_prev >= 0" in c3.claim
    assert any("V <= V_prev on {h >= 0, h_prev >= 0}" in s for s in rep.statements)
    pd = problem_data(data["problem"])
    prev = copy.deepcopy(its[k - 1])
    prev["h"]["coefficients"] = [100 * c for c in prev["h"]["coefficients"]]
    bad = {c.name: c.ok for c in verify_iterate(pd, its[k], prev)}
    assert bad["C3"] is False and bad["C2"] is True
    d = copy.deepcopy(data)
    c = next(c for c in d["iterates"][k]["certificates"] if c["id"] == "C3")
    del c["multipliers"]["sigma_N"]
    c["claim"] = "V <= V_prev on {h >= 0, h_prev >= 0} (the new and the previous safe set)"
    rep = _verify_json(path.parent, d)
    c3 = next(c for c in rep["checks"] if c["id"] == "C3")
    assert c3["claim"] == "V <= V_prev on {h >= 0}"


def test_set_progress_note_states_only_what_was_sampled(tmp_path: Path) -> None:
    """Acceptance rule 2 on x' = x + u, |u| <= 1 from S0 = {1 - 4x^2 >= 0} = [-1/2, 1/2], V0 = 5/2 x^2 (int 5/3):

    - S = {1 - x^2/0.49 >= 0} = [-0.7, 0.7] contains S0 and is 1.4 times as long; V = V0 + 3 x^4 rises (int V =
      5/3 + 6/5) and exceeds V0 by 3 x^4 <= 3/16 = 0.1875 on S0 (the maximum, at the ends).  The note says so
      whether or not the candidate carries C3 (the exact verifier may still drop C3: a note must not claim it);
    - V = V0 - x^2/2 is below V0 everywhere: the note says V <= V_prev at every sample;
    - S = [-0.4, 1.0] (centre 0.3, radius 0.7) does not contain [-0.5, -0.4]: no set progress."""
    from safepi_cli.formulation import _Step
    from safepi_cli.synthesis import Iterate, Synthesis

    path = tmp_path / "scalar.yaml"
    path.write_text(yaml.safe_dump(SCALAR))
    syn = Synthesis(load_problem(path))

    def P(coefs: dict[int, float]) -> object:
        return poly_from_json({"monomials": [[k] for k in coefs], "coefficients": list(coefs.values())}, ("x",), "p")

    V0, h0 = P({2: 2.5}), P({0: 1.0, 2: -4.0})
    prev = Iterate(0, [P({1: -2.0})], h0, None, V0, 0.0, 5 / 3, None, 1.0)
    wide = P({0: 1.0, 2: -1 / 0.49})
    c3 = type("C3Record", (), {"kind": "C3"})()  # only its kind is read
    notes = [syn._set_progress(prev, wide, P({2: 2.5, 4: 3.0}), _Step(True, "ok", recs, {"delta": 0.0}))
             for recs in ([c3], [])]
    assert notes[0] is not None and notes[0] == notes[1] and "C3" not in notes[0]
    assert "grew from 1 to 1.4" in notes[0] and "rose from 1.66667 to 2.86667" in notes[0]
    assert "V exceeds V_prev by up to 0.18" in notes[0]  # 3 x^4 at the largest sample |x| < 1/2
    lower = syn._set_progress(prev, wide, P({2: 2.0}), _Step(True, "ok", [], {"delta": 0.0}))
    assert lower is not None and lower.endswith("V <= V_prev at every sample of the previous set")
    shifted = P({0: 1.0 - 0.09 / 0.49, 1: 0.6 / 0.49, 2: -1 / 0.49})
    assert syn._set_progress(prev, shifted, P({2: 2.5, 4: 3.0}), _Step(True, "ok", [], {"delta": 0.0})) is None


def test_statements_say_where_c3_holds_and_when_the_bound_may_be_looser(scalar: tuple[Path, dict]) -> None:
    """The scalar run keeps iterate 1 by set progress with V above V0 on S0 (no C3: the closed-form argument of
    docs/iteration.md says no degree-4 V can stay below V0 there), and iterate 2 with C3 on both sets: the
    verifier says, for iterate 1, that no improvement is proven and V may exceed V_prev on the previous set, and
    for iterate 2 that V <= V_prev where the two sets overlap (their intersection, not their union)."""
    path, data = scalar
    rep = verify_result(data, result_path=path)
    assert rep.ok
    looser = [s for s in rep.statements if "no improvement over the previous iterate is proven" in s]
    c3 = [s for s in rep.statements if "V <= V_prev" in s]
    with_c3 = {it["index"] for it in data["iterates"] if any(c["id"] == "C3" for c in it["certificates"])}
    assert {int(s.split()[1].rstrip(":")) for s in looser} == set(range(1, len(data["iterates"]))) - with_c3
    assert 1 not in with_c3 and any("grew from" in n for n in data["iterates"][1]["notes"])
    assert all("V may exceed V_prev, also on the previous safe set" in s for s in looser)
    assert c3 and all("(where the new and the previous safe set overlap)" in s for s in c3)
    assert not any(s.startswith("iterate 0:") and ("V_prev" in s) for s in rep.statements)


def test_c3_tampering_red_team(scalar: tuple[Path, dict]) -> None:
    """Edits of C3 an attacker would try on the scalar run (iterate 2 carries C3 with sigma_M and sigma_N):

    - C3 copied onto iterate 0 (no previous iterate): fails, "needs a previous iterate's V";
    - sigma_N with a previous iterate that has no h: fails (h_prev is never read from C3 itself);
    - iterates 1 and 2 swapped (renumbered): C3 is rebuilt from iterate 0, is not PSD, and nothing about
      V_prev is stated;
    - sigma_M removed, sigma_N kept: still proven, and claimed on {h_prev >= 0} only (what that identity proves)."""
    from safepi_cli.result import problem_data
    from safepi_cli.verify import verify_iterate

    path, data = scalar
    its = data["iterates"]
    k = next(i for i, it in enumerate(its) if any(c["id"] == "C3" for c in it["certificates"]))
    c3 = next(c for c in its[k]["certificates"] if c["id"] == "C3")
    assert set(c3["multipliers"]) == {"sigma_M", "sigma_N"}
    pd = problem_data(data["problem"])

    def c3_check(it: dict, prev: dict | None) -> tuple[bool, str]:
        c = next(c for c in verify_iterate(pd, it, prev) if c.id == "C3")
        return c.ok, c.detail

    it0 = copy.deepcopy(its[0])
    it0["certificates"].append(copy.deepcopy(c3))
    assert c3_check(it0, None) == (False, "C3 needs a previous iterate's V")
    no_h = {key: v for key, v in its[k - 1].items() if key != "h"}
    ok, why = c3_check(its[k], no_h)
    assert not ok and "needs the previous iterate's h" in why
    d = copy.deepcopy(data)
    d["iterates"][1], d["iterates"][2] = d["iterates"][2], d["iterates"][1]
    d["iterates"][1]["index"], d["iterates"][2]["index"] = 1, 2
    rep = verify_result(dict(d, final=final_of(d["iterates"])), result_path=path)
    assert not rep.ok and any(c.id == "C3" and c.iterate == 1 and not c.ok for c in rep.checks)
    assert not any("V <= V_prev" in s for s in rep.statements)
    d = copy.deepcopy(data)
    del next(c for c in d["iterates"][k]["certificates"] if c["id"] == "C3")["multipliers"]["sigma_M"]
    rep = verify_result(d, result_path=path)
    assert rep.ok
    assert any(s.startswith(f"iterate {its[k]['index']}: V <= V_prev on {{h_prev >= 0}} (the previous safe set)")
               for s in rep.statements)
