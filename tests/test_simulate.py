"""Closed-loop simulation: exact linear answers, the CBF-QP filter, blow-up, and Example 1's certified bound."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from safepi_cli.poly import Poly
from safepi_cli.result import SCHEMA, poly_to_json
from safepi_cli.simreport import format_table
from safepi_cli.simulate import simulate_result

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- synthetic results
def linear(names: tuple[str, ...], coefs: list[float]) -> Poly:
    n = len(names)
    return Poly(names, np.eye(n, dtype=np.int64), np.array(coefs, dtype=float))


def const(names: tuple[str, ...], c: float) -> Poly:
    return Poly.constant(names, c) if c else Poly.zero(names)


def quad(names: tuple[str, ...], M: np.ndarray, c0: float = 0.0) -> Poly:
    """``c0 + x' M x``."""
    n = len(names)
    terms: dict[tuple[int, ...], float] = {}
    if c0:
        terms[(0,) * n] = c0
    for a in range(n):
        for b in range(n):
            e = [0] * n
            e[a] += 1
            e[b] += 1
            terms[tuple(e)] = terms.get(tuple(e), 0.0) + float(M[a, b])
    return Poly.from_dict(names, terms)


def make_result(names: tuple[str, ...], inputs: tuple[str, ...], f: list[Poly], g: list[list[Poly]], q: Poly,
                R: np.ndarray, policy: list[Poly] | None, h: Poly | None, V: Poly | None,
                unsafe: list[list[Poly]] | None = None, simulate: dict[str, Any] | None = None,
                domain: list[list[float]] | None = None, plot: dict[str, Any] | None = None) -> dict[str, Any]:
    """A minimal result file with one iterate (its policy is both u^0 and the final policy)."""
    unsafe = unsafe or []
    pol = None if policy is None else [poly_to_json(p) for p in policy]
    it = {"index": 0, "V": poly_to_json(V), "policy": pol, "h": poly_to_json(h), "delta": 0.0,
          "objective": {"int_V": 1.0, "intervention": None, "safe_area": 1.0}}
    return {
        "schema": SCHEMA,
        "problem": {
            "name": "synthetic", "states": list(names), "inputs": list(inputs),
            "f": [poly_to_json(p) for p in f], "g": [[poly_to_json(p) for p in row] for row in g],
            "q": poly_to_json(q), "R": np.asarray(R).tolist(),
            "unsafe": [{"text": ["set"], "polys": [poly_to_json(p) for p in S]} for S in unsafe],
            "domain": domain or [[-1.0, 1.0]] * len(names), "simulate": simulate or {}, "plot": plot or {},
        },
        "settings": {"seed": 0},
        "iterates": [it],
        "final": {"index": 0, "V": poly_to_json(V), "policy": pol, "barrier": poly_to_json(h), "delta": 0.0},
    }


def linear_case() -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray]:
    names, inputs = ("x1", "x2"), ("u",)
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    B = np.array([[0.0], [1.0]])
    K = np.array([[1.0, 0.5]])
    Q, R = np.diag([1.0, 2.0]), np.array([[0.5]])
    Acl = A - B @ K
    P = scipy.linalg.solve_continuous_lyapunov(Acl.T, -(Q + K.T @ R @ K))
    f = [linear(names, list(A[i])) for i in range(2)]
    g = [[const(names, B[i, 0])] for i in range(2)]
    policy = [linear(names, list(-K[0]))]
    h = quad(names, -np.eye(2) / 100, 1.0)
    X0 = np.array([[1.0, -0.5], [-0.8, 0.9]])
    data = make_result(names, inputs, f, g, quad(names, Q), R, policy, h, quad(names, P),
                       simulate={"horizon": 10, "steps": 100, "initial_states": X0.tolist()})
    return data, Acl, P, X0


# --------------------------------------------------------------------------- tests
def test_linear_closed_loop_matches_expm_and_lyapunov_cost() -> None:
    data, Acl, P, X0 = linear_case()
    sim = simulate_result(data, optimum=False)
    t = np.array(sim["t"])
    assert t[0] == 0 and t[-1] == pytest.approx(10.0) and len(t) == 101
    runs = [r for r in sim["runs"] if r["controller"] == "safe"]
    assert len(runs) == 2
    for r in runs:
        x0 = X0[r["x0_index"]]
        X = np.array(r["x"])
        expected = np.stack([scipy.linalg.expm(Acl * tk) @ x0 for tk in t])
        assert r["outcome"] == "ok"
        np.testing.assert_allclose(X, expected, atol=1e-8)
        xT = expected[-1]
        J_exact = x0 @ P @ x0 - xT @ P @ xT  # cost over [0, T]
        assert r["J"] == pytest.approx(J_exact, rel=1e-7)
        assert r["V_x0"] == pytest.approx(x0 @ P @ x0)
        assert r["bound_applies"] and r["bound_holds"]
    # the CBF filter with a barrier that is never active changes nothing
    cbf = {r["x0_index"]: r for r in sim["runs"] if r["controller"] == "cbf_qp"}
    for r in runs:
        np.testing.assert_allclose(np.array(cbf[r["x0_index"]]["x"]), np.array(r["x"]), atol=1e-9)
    assert sim["ok"] and not sim["bound_violations"]
    json.dumps(sim, allow_nan=False)


def obstacle_case() -> dict[str, Any]:
    """A single integrator x' = u driven straight at the origin through an unsafe disk around (1, 0)."""
    names, inputs = ("x1", "x2"), ("u1", "u2")
    f = [Poly.zero(names), Poly.zero(names)]
    g = [[const(names, 1.0), Poly.zero(names)], [Poly.zero(names), const(names, 1.0)]]
    policy = [linear(names, [-1.0, 0.0]), linear(names, [0.0, -1.0])]
    # unsafe: 0.09 - (x1 - 1)^2 - x2^2 >= 0; barrier h = (x1 - 1)^2 + x2^2 - 0.25 (the disk of radius 0.5 excluded)
    disk = quad(names, -np.eye(2), 0.09 - 1.0) + linear(names, [2.0, 0.0])
    h = quad(names, np.eye(2), 1.0 - 0.25) + linear(names, [-2.0, 0.0])
    return make_result(names, inputs, f, g, quad(names, np.eye(2)), np.eye(2), policy, h,
                       quad(names, 2 * np.eye(2)), unsafe=[[disk]], domain=[[-2.5, 2.5], [-2.5, 2.5]],
                       simulate={"horizon": 8, "steps": 160, "initial_states": [[2.0, 0.05], [2.0, -0.1]],
                                 "alpha": 2.0})


def test_cbf_qp_filter_keeps_the_barrier_where_the_policy_enters_the_unsafe_set() -> None:
    sim = simulate_result(obstacle_case())
    by = {(r["controller"], r["x0_index"]): r for r in sim["runs"]}
    for i in range(2):
        raw, cbf, opt = by[("initial", i)], by[("cbf_qp", i)], by[("optimal", i)]
        assert raw["entered_unsafe"] and raw["entered_sets"] == [0]
        assert raw["h0_min"] < -0.2
        assert cbf["outcome"] == "ok"
        assert cbf["h0_min"] >= -1e-6
        assert not cbf["entered_unsafe"]
        assert cbf["final_distance"] < 0.05  # it goes around the disk and still reaches the origin
        # the optimum respects the unsafe set at the nodes and beats the filter
        assert opt["outcome"] == "ok" and not opt["entered_unsafe"]
        assert opt["J"] <= cbf["J"] * (1 + 1e-3)
    table = format_table(sim)
    assert table.row_count == len(sim["runs"])


def test_finite_time_blow_up_is_an_outcome_not_a_crash() -> None:
    names = ("x",)
    f = [Poly(names, [[2]], [1.0])]  # x' = x^2 blows up at t = 1 from x = 1
    h = quad(names, np.array([[-1.0]]), 4.0)
    data = make_result(names, (), f, [[]], quad(names, np.eye(1)), np.zeros((0, 0)), None, h,
                       quad(names, np.eye(1)), simulate={"horizon": 3, "steps": 60, "initial_states": [[1.0], [-0.5]]})
    sim = simulate_result(data)
    assert [c["id"] for c in sim["controllers"]] == ["autonomous"]
    by = {r["x0_index"]: r for r in sim["runs"]}
    assert by[0]["outcome"] == "diverged" and by[0]["J"] is None
    assert "blow-up" in by[0]["message"]
    assert by[0]["bound_applies"] and by[0]["bound_holds"] is False  # a certified claim with no finite cost
    assert by[1]["outcome"] == "ok" and by[1]["J"] is not None
    assert not sim["ok"]
    json.dumps(sim, allow_nan=False)


def test_default_initial_states_lie_in_the_safe_set_and_domain() -> None:
    data = obstacle_case()
    data["problem"]["simulate"] = {"horizon": 2, "steps": 20, "samples": 6}
    sim = simulate_result(data, optimum=False)
    X0 = np.array(sim["initial_states"])
    assert X0.shape == (6, 2)
    assert np.all(np.abs(X0) <= 2.5)
    h = (X0[:, 0] - 1) ** 2 + X0[:, 1] ** 2 - 0.25
    assert np.all(h >= 0)
    assert np.sum(h < 1e-4) + np.sum(np.isclose(np.abs(X0), 2.5, atol=1e-4).any(axis=1)) >= 3  # on the boundary
    again = simulate_result(data, optimum=False)
    np.testing.assert_array_equal(np.array(again["initial_states"]), X0)  # seeded


# --------------------------------------------------------------------------- Example 1
@pytest.fixture(scope="module")
def example1_sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from safepi_cli.pipeline import solve
    from safepi_cli.spec import load_problem

    out = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path_factory.mktemp("ex1"))
    assert out.result.iterates
    return simulate_result(out.data)


def test_example1_optimum_beats_every_feedback_and_safe_policy_meets_its_bound(example1_sim: dict[str, Any]) -> None:
    sim = example1_sim
    assert len(sim["initial_states"]) == 4
    opt = {r["x0_index"]: r for r in sim["runs"] if r["controller"] == "optimal"}
    assert len(opt) == 4 and all(r["outcome"] == "ok" for r in opt.values())
    for r in sim["runs"]:
        if r["controller"] == "optimal":
            continue
        assert r["outcome"] == "ok", r
        assert opt[r["x0_index"]]["J"] <= r["J"] * (1 + 1e-3), (r["controller"], r["x0"])
        assert not r["entered_unsafe"]
    for r in sim["runs"]:
        if r["controller"] == "safe":
            assert r["bound_applies"], r["x0"]
            assert r["J"] <= r["V_x0"], (r["x0"], r["J"], r["V_x0"])
    assert sim["ok"] and sim["bound_violations"] == []
