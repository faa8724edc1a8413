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
from safepi_cli.errors import InputError, SafepiError
from safepi_cli.poly import Poly
from safepi_cli.result import poly_from_json, poly_to_json
from safepi_cli.simreport import format_baselines, format_table
from safepi_cli.simulate import simulate_result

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
        # u0 behind its own (h0, Z0) is exactly C4 of iterate 0: the filter never acts
        assert by[("cbf_qp", i)]["intervention"] == pytest.approx(0.0, abs=1e-12)
        assert by[("cbf_qp", i)]["J"] == pytest.approx(by[("initial", i)]["J"], rel=1e-9)
    # the same on a 10x finer output grid (no dip below 0 between the stored points)
    fine = copy.deepcopy(data)
    fine["problem"]["simulate"]["steps"] = 4000
    sim2 = simulate_result(fine, optimum=False, unconstrained=False)
    fine_runs = [r for r in sim2["runs"] if r["controller"] == "lqr_cbf"]
    assert len(fine_runs) == len(sim2["initial_states"])
    for r in fine_runs:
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
    from safepi_cli.batch import COLUMNS, _cells
    from safepi_cli.task import sim_summary

    row = {"problem": "p", **sim_summary(sim, data)}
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
        assert r["filter_deficit"] <= 1e-12  # nowhere along the run (rounding only), at any internal CVODES step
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




# --------------------------------------------------------------------------- input bounds
def bounded_case(x0: float, A: float, bounds: list[float], c: float, unsafe: list[list[Poly]] | None = None,
                 T: float = 4.0, sign: float = 1.0) -> dict[str, Any]:
    """x' = A x + u, q = x^2, R = 1, barrier h = sign (x - c) with Z = 1, ``input_bounds: {u: bounds}``."""
    names, inputs = ("x",), ("u",)
    h = Poly(names, [[0], [1]], [-sign * c, sign])
    f = [Poly(names, [[1]], [A])] if A else [Poly.zero(names)]
    data = make_result(names, inputs, f, [[const(names, 1.0)]], quad(names, np.eye(1)), np.eye(1),
                       [Poly(names, [[1]], [-1.0])], h, quad(names, np.eye(1)), unsafe=unsafe, domain=[[-3.0, 3.0]],
                       simulate={"horizon": T, "steps": 400, "initial_states": [[x0]]})
    data["iterates"][0]["Z"] = poly_to_json(Poly.constant(names, 1.0))
    data["problem"]["input_bounds"] = {"u": bounds}
    return data


def test_bounded_filter_follows_the_closed_form_kkt_path() -> None:
    """x' = u, u in [-0.8, 1], u_nom = -x, constraint u >= -(x - c): the QP's answer is max(-x, -(x - c), -0.8).

    From x0 = 2, c = 0.5: u = -0.8 until x = 1.3 (t1 = 0.875), then u = -(x - c), x = c + 0.8 e^-(t - t1).
    The intervention against the saturated nominal clip(-x) is 0, then (0.8 (1 - e^-s))^2 until x = 0.8
    (s1 = ln(8/3)), then c^2.
    """
    c, T = 0.5, 4.0
    sim = simulate_result(bounded_case(2.0, 0.0, [-0.8, 1.0], c, T=T), optimum=False, unconstrained=False)
    r = next(r for r in sim["runs"] if r["controller"] == "lqr_cbf")
    t = np.array(sim["t"])
    t1 = 0.7 / 0.8
    x_exact = np.where(t <= t1, 2.0 - 0.8 * t, c + 0.8 * np.exp(-(t - t1)))
    np.testing.assert_allclose(np.array(r["x"])[:, 0], x_exact, atol=1e-7)
    s1, s2 = math.log(8 / 3), T - t1
    prim = lambda s: s + 2 * math.exp(-s) - math.exp(-2 * s) / 2  # noqa: E731 - int (1 - e^-s)^2
    interv = 0.64 * (prim(s1) - prim(0.0)) + c * c * (s2 - s1)
    assert r["intervention"] == pytest.approx(interv, rel=1e-6)
    d = 0.8
    J1 = (2.0**3 - 1.3**3) / (3 * 0.8) + 0.64 * t1  # int x^2 + u^2 on the saturated arc
    J2 = c * c * s2 + 2 * c * d * (1 - math.exp(-s2)) + d * d * (1 - math.exp(-2 * s2))
    assert r["J"] == pytest.approx(J1 + J2, rel=1e-6)
    assert r["qp_infeasible_steps"] == 0 and "input bounds u in [-0.8, 1]" in " ".join(sim["notes"])


def test_bounded_filter_reports_infeasibility_outside_the_controlled_invariant_set() -> None:
    """x' = x + u, |u| <= 1, barrier h = 2 - x, Z = 1: the QP needs u <= 2 - 2x, infeasible for x > 1.5.

    Every x > 1 escapes under |u| <= 1 (x' >= x - 1 > 0), so from x0 = 1.2 the filtered LQR reaches x = 1.5,
    the QP becomes infeasible and the run enters the unsafe set x >= 2.1; from x0 = 0.9 it stays feasible.
    """
    names = ("x",)
    unsafe = [[Poly(names, [[0], [1]], [-2.1, 1.0])]]
    by = {}
    for x0 in (0.9, 1.2):
        sim = simulate_result(bounded_case(x0, 1.0, [-1.0, 1.0], 2.0, unsafe=unsafe, sign=-1.0), optimum=False,
                              unconstrained=False)
        by[x0] = next(r for r in sim["runs"] if r["controller"] == "lqr_cbf")
        X = np.array(by[x0]["x"])[:, 0]
        if x0 == 1.2:
            con = Console(record=True, width=250)
            con.print(format_table(sim))
            assert "QP infeasible" in con.export_text()
    assert by[0.9]["qp_infeasible_steps"] == 0 and not by[0.9]["entered_unsafe"]
    assert by[1.2]["qp_infeasible_steps"] > 0 and by[1.2]["entered_unsafe"] and by[1.2]["filter_deficit"] > 0
    assert by[0.9]["filter_deficit"] <= 1e-12
    X = np.array(by[1.2]["x"])[:, 0]
    t = np.linspace(0, 4.0, 401)[: X.size]
    k = int(np.argmax(X > 1.5))  # x' = x - 1 under full braking until the filter gives up: x = 1 + 0.2 e^t
    np.testing.assert_allclose(X[:k], 1 + 0.2 * np.exp(t[:k]), atol=1e-6)


def test_optimum_respects_input_bounds() -> None:
    """x' = u, |u| <= 0.2 from x0 = 1: no path descends faster than 0.2, the bound is active, and the cost
    exceeds the unbounded optimum x0^2 tanh(T)."""
    from safepi_cli.optimum import build_optimal, solve_optimal

    names = ("x",)
    N, T = 60, 3.0
    op = build_optimal([Poly.zero(names)], [[Poly.constant(names, 1.0)]], Poly(names, [[2]], [1.0]), np.eye(1), [],
                       T, N, np.array([[-0.2, 0.2]]))
    rec = solve_optimal(op, np.array([1.0]), [(np.ones((N + 1, 1)), np.zeros((N + 1, 1)))])
    t = np.linspace(0, T, N + 1)
    assert np.all(rec.X[:, 0] >= 1.0 - 0.2 * t - 1e-6)
    assert np.abs(rec.U).max() <= 0.2 + 1e-8 and rec.U.min() == pytest.approx(-0.2, abs=1e-8)  # active
    assert rec.J > np.tanh(T) + 0.1  # the unbounded optimum x0^2 tanh(T) is out of reach


# --------------------------------------------------------------------------- the CBF-QP as a QP (Clarabel)
R_COUPLED = np.array([[2.0, 1.0], [1.0, 2.0]])


def test_bounded_qp_with_coupled_R_matches_the_kkt_solution() -> None:
    """min u'Ru, R = [[2, 1], [1, 2]], s.t. u1 + u2 >= 3 (a = -3, b = (1, 1)), u1 <= 1, by hand (KKT):

    without bounds u = 4.5 R^-1 b' = (1.5, 1.5); with u1 <= 1, u1 = 1 and min 2 + 2 u2 + 2 u2^2 s.t. u2 >= 2 gives
    u = (1, 2), multipliers lam = 10 (2 R u = (8, 10) = lam b' - mu e1), mu = 2 >= 0.  Clipping the unbounded
    solution would give (1, 1.5), which misses the constraint.  With u2 <= 1.5 too, max b u = 2.5 < 3: infeasible,
    and the input closest to the constraint is the corner (1, 1.5); with b = (1, 0), u1 = 1 and u2 = argmin
    2 + 2 u2 + 2 u2^2 = -1/2.
    """
    from safepi_cli.baselines import BoundedQP

    inf = np.inf
    qp = BoundedQP(R_COUPLED, np.array([[-inf, inf], [-inf, inf]]))
    u, ok = qp.solve(-3.0, np.array([1.0, 1.0]), np.zeros(2))
    assert ok and np.allclose(u, [1.5, 1.5], atol=1e-8)
    qp = BoundedQP(R_COUPLED, np.array([[-5.0, 1.0], [-5.0, 5.0]]))
    u, ok = qp.solve(-3.0, np.array([1.0, 1.0]), np.zeros(2))
    assert ok and np.allclose(u, [1.0, 2.0], atol=1e-8)
    u, ok = BoundedQP(R_COUPLED, np.array([[-5.0, 1.0], [-5.0, 1.5]])).solve(-3.0, np.array([1.0, 1.0]), np.zeros(2))
    assert not ok and np.allclose(u, [1.0, 1.5], atol=1e-8)
    u, ok = BoundedQP(R_COUPLED, np.array([[-5.0, 1.0], [-5.0, 5.0]])).solve(-3.0, np.array([1.0, 0.0]), np.zeros(2))
    assert not ok and np.allclose(u, [1.0, -0.5], atol=1e-8)


def test_bounded_filter_expression_calls_the_qp() -> None:
    """The filter as a CasADi expression of the state (MX, the QP inside): x' = u, h = x1 + x2 - 3 + ..., Z = 1.

    At x = 0: a = Z h = -3, b = grad h = (1, 1), u_nom = 0, so the KKT answer above, (1, 2), with u1 <= 1."""
    import casadi as ca

    from safepi_cli.baselines import cbf_filter

    names = ("x1", "x2")
    h = Poly(names, [[0, 0], [1, 0], [0, 1], [2, 0]], [-3.0, 1.0, 1.0, 0.5])
    x = ca.MX.sym("x", 2)
    flt = cbf_filter(x, ca.MX.zeros(2, 1), ca.MX.eye(2), R_COUPLED, ca.MX.zeros(2, 1), h, Poly.constant(names, 1.0),
                     1.0, np.array([[-5.0, 1.0], [-5.0, 5.0]]))
    fn = ca.Function("flt", [x], [flt.u, flt.residual, flt.feasible])
    u, res, feas = (np.array(v).reshape(-1) for v in fn([0.0, 0.0]))
    assert np.allclose(u, [1.0, 2.0], atol=1e-8) and abs(res[0]) < 1e-8 and feas[0] == 1.0
    with pytest.raises(SafepiError, match="MX"):
        cbf_filter(ca.SX.sym("x", 2), ca.SX.zeros(2, 1), ca.SX.eye(2), R_COUPLED, ca.SX.zeros(2, 1), h, None, 1.0,
                   np.array([[-5.0, 1.0], [-5.0, 5.0]]))


def test_qp_and_closed_form_agree_without_bounds() -> None:
    """Without bounds the closed form is exact for any SPD R: the QP (infinite bounds) gives the same input."""
    import casadi as ca

    from safepi_cli.baselines import cbf_filter

    names = ("x1", "x2")
    h = Poly(names, [[0, 0], [2, 0], [1, 1], [0, 2]], [1.0, -1.0, 0.3, -2.0])
    f = [Poly(names, [[0, 1]], [1.0]), Poly(names, [[1, 0], [2, 1]], [-1.0, 0.5])]
    G = [[Poly.constant(names, 1.0), Poly(names, [[1, 0]], [0.4])], [Poly(names, [[0, 1]], [1.0]),
                                                                    Poly.constant(names, 2.0)]]
    K = np.array([[3.0, -1.0], [0.5, 2.0]])
    out = {}
    for sym, bounds in ((ca.SX, None), (ca.MX, np.full((2, 2), [-np.inf, np.inf]))):
        x = sym.sym("x", 2)
        fx = ca.vertcat(*[p.to_casadi(x) for p in f])
        Gx = ca.vertcat(*[ca.horzcat(*[g.to_casadi(x) for g in row]) for row in G])
        un = -ca.mtimes(ca.DM(K), x)
        flt = cbf_filter(x, fx, Gx, R_COUPLED, un, h, Poly.constant(names, 0.5), 1.0, bounds)
        out[sym.__name__] = ca.Function("u", [x], [flt.u])
    pts = np.random.default_rng(3).uniform(-1.5, 1.5, size=(40, 2))
    Us = np.array([np.array(out["SX"](p)).reshape(-1) for p in pts])
    Uq = np.array([np.array(out["MX"](p)).reshape(-1) for p in pts])
    un = -pts @ K.T
    assert np.any(np.abs(Us - un).max(axis=1) > 1e-3)  # the constraint binds at some of the points
    np.testing.assert_allclose(Uq, Us, atol=1e-7)


def _coupled_two_input_sim(horizon: float, steps: int, initial_states: list[list[float]]) -> dict:
    """x' = x + u (G = I), R = R_COUPLED, |u_j| <= 1, h = 1 - |x|^2, Z = 1, policy -x, nominal x / 2: simulated."""
    names, inputs = ("x1", "x2"), ("u1", "u2")
    one, zero = const(names, 1.0), Poly.zero(names)
    f = [Poly(names, [[1, 0]], [1.0]), Poly(names, [[0, 1]], [1.0])]
    h = Poly(names, [[0, 0], [2, 0], [0, 2]], [1.0, -1.0, -1.0])
    data = make_result(names, inputs, f, [[one, zero], [zero, one]], quad(names, np.eye(2)), R_COUPLED,
                       [Poly(names, [[1, 0]], [-1.0]), Poly(names, [[0, 1]], [-1.0])], h, quad(names, np.eye(2)),
                       domain=[[-1.0, 1.0], [-1.0, 1.0]],
                       simulate={"horizon": horizon, "steps": steps, "initial_states": initial_states,
                                 "nominal": {"u1": "0.5*x1", "u2": "0.5*x2"}})
    data["iterates"][0]["Z"] = poly_to_json(Poly.constant(names, 1.0))
    data["problem"]["input_bounds"] = {"u1": [-1.0, 1.0], "u2": [-1.0, 1.0]}
    return simulate_result(data, optimum=False, unconstrained=False)


def test_bounded_filter_with_coupled_R_runs_and_keeps_the_set() -> None:
    """x' = x + u (2 inputs, G = I), R = [[2, 1], [1, 2]], |u_j| <= 1, h = 1 - |x|^2, Z = 1: the filter's
    constraint -2 x'(x + u) + h >= 0 holds at u = -x, which is admissible on S (|x_j| <= 1), so the QP is feasible
    on S.  The nominal u = x / 2 leaves S (x' = 1.5 x); behind the filter it keeps h >= 0 and |u_j| <= 1, with the
    QP binding on the way (a coupled R raised an error before the QP)."""
    sim = _coupled_two_input_sim(3.0, 150, [[0.5, 0.2], [-0.3, 0.6]])
    runs = [r for r in sim["runs"] if r["controller"] == "nominal_cbf"]
    raw = [r for r in sim["runs"] if r["controller"] == "nominal"]
    assert len(runs) == len(raw) == 2 and all(r["h_min"] < -0.5 for r in raw)
    for r in runs:
        assert r["outcome"] == "ok" and r["qp_infeasible_steps"] == 0 and r["h_min"] >= -1e-7
        assert max(r["input_ratio"]) <= 1 + 1e-7 and r["filter_min_residual"] >= -1e-7
        assert r["intervention"] > 1e-3  # the QP bound the input


def test_clarabel_failure_inside_the_closed_loop_is_recorded_not_raised(monkeypatch: pytest.MonkeyPatch,
                                                                         capfd: pytest.CaptureFixture) -> None:
    """When Clarabel fails (here: every solve returns MaxIterations) the QP, called by CVODES through a CasADi
    callback, must not raise (CasADi would print the Python traceback and abort the run, and the evaluation of
    the law on the grid would raise): the closed loop applies the nominal input clipped to the bounds, and the
    run is reported as solver_failed with no cost.  At a = -3, b = (1, 1), u_nom = (3, -7), bounds [-5, 1] x
    [-5, 5]: clip gives (1, -5), and the QP is feasible (max b u = 1 + 5 >= 3)."""
    import clarabel

    from safepi_cli.baselines import BoundedQP

    class _Stalled:
        def __init__(self, *args: object) -> None:
            pass

        def solve(self) -> object:
            return type("Sol", (), {"status": "MaxIterations", "x": [0.0, 0.0]})()

    monkeypatch.setattr(clarabel, "DefaultSolver", _Stalled)
    qp = BoundedQP(R_COUPLED, np.array([[-5.0, 1.0], [-5.0, 5.0]]))
    with pytest.raises(SafepiError, match="MaxIterations"):
        qp.solve(-3.0, np.array([1.0, 1.0]), np.array([3.0, -7.0]))
    u, ok = qp.applied(-3.0, np.array([1.0, 1.0]), np.array([3.0, -7.0]))
    assert ok and np.array_equal(u, [1.0, -5.0]) and qp.failed == 1 and "MaxIterations" in qp.last_failure
    u, ok = qp.applied(-7.0, np.array([1.0, 1.0]), np.array([3.0, -7.0]))
    assert not ok and qp.failed == 2  # max b u = 6 < 7: infeasible, decided without the solver
    sim = _coupled_two_input_sim(1.0, 50, [[0.5, 0.2]])
    runs = [r for r in sim["runs"] if r["controller"] == "nominal_cbf"]
    assert len(runs) == 1 and runs[0]["outcome"] == "solver_failed" and runs[0]["J"] is None
    assert "QP solver failed" in runs[0]["message"] and "MaxIterations" in runs[0]["message"]
    assert [r["outcome"] for r in sim["runs"] if r["controller"] == "safe"] == ["ok"]  # no QP in the safe law
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Error in Function" not in err
