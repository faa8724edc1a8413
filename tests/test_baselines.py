"""Nominal controllers behind the CBF-QP filter (issue 16): LQR, the filter with the final (h, Z), the ratio."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console
from test_simulate import const, make_result, quad

from safepi_cli.baselines import lqr_nominal
from safepi_cli.errors import InputError
from safepi_cli.poly import Poly
from safepi_cli.result import poly_from_json, poly_to_json
from safepi_cli.simulate import format_baselines, format_table, simulate_result

ROOT = Path(__file__).resolve().parents[1]


def test_lqr_of_the_linearization_matches_the_scalar_riccati_solution() -> None:
    """x' = a x + x^3 + b u, q = x^2 + x^4, R = r: P = r (a + sqrt(a^2 + b^2 / r)) / b^2, K = b P / r."""
    names = ("x",)
    a, b, r = 1.0, 2.0, 0.5
    f = [Poly(names, [[1], [3]], [a, 1.0])]
    g = [[Poly.constant(names, b)]]
    q = Poly(names, [[2], [4]], [1.0, 1.0])
    nom, why = lqr_nominal(f, g, q, np.array([[r]]))
    assert nom is not None, why
    P = r * (a + math.sqrt(a * a + b * b / r)) / b**2
    assert P == pytest.approx(0.5)
    assert float(nom.policy[0].coefficient((1,))) == pytest.approx(-b * P / r)  # u = -2 x
    # no LQR without a positive definite quadratic part of q
    none, why = lqr_nominal(f, g, Poly(names, [[4]], [1.0]), np.array([[r]]))
    assert none is None and "positive definite" in why


def filter_case(c: float = 0.5, x0: float = 2.0, T: float = 4.0) -> dict[str, Any]:
    """x' = u, q = x^2, R = 1 (LQR u = -x), barrier h = x - c with Z = 1 stored as C4's multiplier."""
    names, inputs = ("x",), ("u",)
    h = Poly(names, [[0], [1]], [-c, 1.0])
    data = make_result(names, inputs, [Poly.zero(names)], [[const(names, 1.0)]], quad(names, np.eye(1)), np.eye(1),
                       [Poly(names, [[1]], [-1.0])], h, quad(names, np.eye(1)), domain=[[-3.0, 3.0]],
                       simulate={"horizon": T, "steps": 200, "initial_states": [[x0]], "nominal": {"u": "-x"}})
    data["iterates"][0]["Z"] = poly_to_json(Poly.constant(names, 1.0))
    return data


def test_filter_with_z_has_the_closed_form_intervention_and_cost() -> None:
    """The constraint u + (x - c) >= 0 always binds for u_nom = -x: u = -(x - c), x = c + (x0 - c) e^-t.

    Intervention int (u - u_nom)^2 = c^2 T; J = c^2 T + 2 c d (1 - e^-T) + d^2 (1 - e^-2T), d = x0 - c.
    """
    c, x0, T = 0.5, 2.0, 4.0
    sim = simulate_result(filter_case(c, x0, T), optimum=False)
    by = {r["controller"]: r for r in sim["runs"]}
    d = x0 - c
    J = c * c * T + 2 * c * d * (1 - math.exp(-T)) + d * d * (1 - math.exp(-2 * T))
    for name in ("lqr_cbf", "lqr_cbf0", "nominal_cbf"):  # the final and iterate-0 barrier are the same here
        r = by[name]
        assert r["outcome"] == "ok" and r["qp_infeasible_steps"] == 0
        assert r["intervention"] == pytest.approx(c * c * T, rel=1e-7)
        assert r["J"] == pytest.approx(J, rel=1e-7)
        assert r["filter_min_residual"] == pytest.approx(0.0, abs=1e-9)  # active all along
        X = np.array(r["x"])[:, 0]
        np.testing.assert_allclose(X, c + d * np.exp(-np.array(sim["t"])), atol=1e-7)
    # the user's nominal -x is the LQR law: the same closed loop, raw and filtered
    np.testing.assert_allclose(np.array(by["nominal"]["x"]), np.array(by["lqr"]["x"]), atol=1e-12)
    assert by["lqr"]["J"] == pytest.approx(x0 * x0 * (1 - math.exp(-2 * T)), rel=1e-7)  # (x^2 + u^2) = 2 x0^2 e^-2t
    assert sim["J_safe_over_J_filtered_LQR"] == pytest.approx(by["safe"]["J"] / by["lqr_cbf"]["J"], rel=1e-12)


def test_simulate_nominal_is_validated_with_a_clear_message(tmp_path: Path) -> None:
    from safepi_cli.spec import load_problem

    text = (ROOT / "problems" / "obstacle_on_path.yaml").read_text()
    good = tmp_path / "good.yaml"
    good.write_text(text.replace("simulate: {horizon: 30,", "simulate: {nominal: {u: -x1 - 2*x2}, horizon: 30,"))
    assert load_problem(good).simulate["nominal"] == {"u": "-x1 - 2*x2"}
    for bad, what in (("{v: x1}", "must map each input"), ("{u: x1 + y}", "y")):
        p = tmp_path / "bad.yaml"
        p.write_text(text.replace("simulate: {horizon: 30,", f"simulate: {{nominal: {bad}, horizon: 30,"))
        with pytest.raises(InputError) as exc:
            load_problem(p)
        assert "simulate.nominal" in str(exc.value) and what in str(exc.value)


# --------------------------------------------------------------------------- obstacle_on_path
@pytest.fixture(scope="module")
def obstacle(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, Any]]:
    from safepi_cli.pipeline import solve
    from safepi_cli.spec import load_problem

    out = solve(load_problem(ROOT / "problems" / "obstacle_on_path.yaml"), tmp_path_factory.mktemp("obst"))
    assert out.result.status == "certified"
    return out.data, simulate_result(out.data)


def _h_and_policy(data: dict[str, Any]) -> tuple[Poly, Poly, list[Poly]]:
    names = tuple(data["problem"]["states"])
    fin = data["final"]
    it = next(i for i in data["iterates"] if i["index"] == fin["index"])
    h = poly_from_json(fin["barrier"], names, "h")
    Z = poly_from_json(it["Z"], names, "Z")
    pol = [poly_from_json(p, names, "u") for p in fin["policy"]]
    return h, Z, pol


def test_filtered_lqr_avoids_the_obstacle_that_lqr_crosses(obstacle: tuple[dict[str, Any], dict[str, Any]]) -> None:
    data, sim = obstacle
    h, _, _ = _h_and_policy(data)
    by = {(r["controller"], r["x0_index"]): r for r in sim["runs"]}
    for i in range(len(sim["initial_states"])):
        raw, flt = by[("lqr", i)], by[("lqr_cbf", i)]
        assert raw["entered_unsafe"] and raw["entered_sets"] == [0]  # LQR goes through the disk
        assert flt["outcome"] == "ok" and flt["J"] is not None and math.isfinite(flt["J"])
        assert not flt["entered_unsafe"] and flt["qp_infeasible_steps"] == 0
        assert h.evaluate(np.array(flt["x"])).min() >= -1e-7  # the exact final barrier along the stored path
    # the same on a 10x finer output grid (no dip below 0 between the stored points)
    fine = copy.deepcopy(data)
    fine["problem"]["simulate"]["steps"] = 4000
    sim2 = simulate_result(fine, optimum=False, unconstrained=False)
    for r in sim2["runs"]:
        if r["controller"] == "lqr_cbf":
            assert h.evaluate(np.array(r["x"])).min() >= -1e-7 and not r["entered_unsafe"]


def test_printed_ratio_is_the_ratio_of_the_stored_costs(obstacle: tuple[dict[str, Any], dict[str, Any]]) -> None:
    data, sim = obstacle
    safe = {r["x0_index"]: r["J"] for r in sim["runs"] if r["controller"] == "safe"}
    flqr = {r["x0_index"]: r["J"] for r in sim["runs"] if r["controller"] == "lqr_cbf"}
    ratios = [safe[i] / flqr[i] for i in sorted(safe)]
    con = Console(record=True, width=250)
    con.print(format_table(sim))
    text = con.export_text()
    header = next(ln for ln in text.splitlines() if "J/fLQR" in ln).split()
    assert header[:6] == ["x0", "ctrl", "outcome", "J", "J/J*", "J/fLQR"]
    rows = [ln.split() for ln in text.splitlines() if len(ln.split()) > 6 and ln.split()[1] == "safe"]
    assert [row[5] for row in rows] == [f"{v:.4g}" for v in ratios]
    assert f"J_filtered_LQR = {float(np.median(ratios)):.4g} (median)" in " ".join(text.split())
    assert sim["J_safe_over_J_filtered_LQR"] == pytest.approx(float(np.median(ratios)), rel=1e-12)
    # the batch summary picks up the same number, as the column "J_safe / J_filtered_LQR"
    from safepi_cli.batch import COLUMNS, _cells, _sim_summary

    row = {"problem": "p", **_sim_summary(sim, data)}
    assert row["J_safe_over_J_filtered_LQR"] == sim["J_safe_over_J_filtered_LQR"]
    assert _cells(row)[COLUMNS.index("J_safe / J_filtered_LQR")] == f"{sim['J_safe_over_J_filtered_LQR']:.4g}"
    assert sim["baselines"]["lqr_cbf"]["J_safe_over_J_median"] == pytest.approx(float(np.median(ratios)))
    bt = format_baselines(sim)
    assert bt.row_count == len(sim["baselines"]) and "lqr_cbf0" in sim["baselines"]


def test_filter_with_final_barrier_is_feasible_from_sampled_safe_states(
        obstacle: tuple[dict[str, Any], dict[str, Any]]) -> None:
    """From sampled states of S (half on its boundary): by C4 the certified policy is a feasible point of the
    QP at every step (checked independently with polynomial arithmetic), and the filter never fails."""
    data, _ = obstacle
    h, Z, pol = _h_and_policy(data)
    sampled = copy.deepcopy(data)
    sampled["problem"]["simulate"] = {"horizon": 15, "steps": 600, "samples": 6}
    sim = simulate_result(sampled, optimum=False)
    X0 = np.array(sim["initial_states"])
    assert X0.shape[0] == 6 and h.evaluate(X0).min() >= 0
    names = h.names
    f = [poly_from_json(p, names, "f") for p in data["problem"]["f"]]
    g = [[poly_from_json(p, names, "g") for p in row] for row in data["problem"]["g"]]
    closed = [f[i] + sum((g[i][j] * pol[j] for j in range(len(pol))), Poly.zero(names)) for i in range(len(f))]
    c4 = sum((h.diff(i) * closed[i] for i in range(len(f))), Poly.zero(names)) + Z * h  # SOS by C4
    filtered = [r for r in sim["runs"] if r["controller"].endswith("_cbf")]
    assert {r["controller"] for r in filtered} >= {"lqr_cbf"}
    for r in filtered:
        X = np.array(r["x"])
        assert r["outcome"] == "ok" and X.shape[0] == 601
        assert c4.evaluate(X).min() >= -1e-9  # a feasible point of the QP at every step
        assert r["qp_infeasible_steps"] == 0 and r["filter_min_residual"] >= -1e-7
        assert h.evaluate(X).min() >= -1e-7 and not r["entered_unsafe"]


def test_unconstrained_policy_iteration_nominal(obstacle: tuple[dict[str, Any], dict[str, Any]]) -> None:
    _, sim = obstacle
    notes = " ".join(sim["notes"])
    assert "PI nominal: policy iteration" in notes, notes
    by = {(r["controller"], r["x0_index"]): r for r in sim["runs"]}
    for i in range(len(sim["initial_states"])):
        assert by[("pi", i)]["entered_unsafe"]  # unconstrained, it also crosses the disk
        assert not by[("pi_cbf", i)]["entered_unsafe"] and by[("pi_cbf", i)]["qp_infeasible_steps"] == 0
    # the optimum is a lower bound of every run that stays safe
    opt = {r["x0_index"]: r["J"] for r in sim["runs"] if r["controller"] == "optimal"}
    for r in sim["runs"]:
        if r["controller"] != "optimal" and r["J"] is not None and not r["entered_unsafe"]:
            assert opt[r["x0_index"]] <= r["J"] * (1 + 1e-3), r["controller"]


