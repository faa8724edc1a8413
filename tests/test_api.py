"""The Python API, notebook style: a problem from a dict, solve, verify, simulate, callables, figures into Axes.

Known numbers: for linear dynamics without unsafe sets the certified iteration is Kleinman's, so the final V is
x'Px with P the CARE solution, the policy is -R^-1 B'P x, and the closed-loop cost from x0 is about x0'P x0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

A = np.array([[0.0, 1.0], [2.0, -1.0]])
B = np.array([[0.0], [1.0]])
PROBLEM = {
    "name": "api_lqr", "states": ["x1", "x2"], "inputs": ["u"], "dynamics": {"x1": "x2", "x2": "2*x1 - x2 + u"},
    "cost": {"q": "x1**2 + x2**2", "R": 1}, "initial_policy": {"u": "-6*x1 - 3*x2"},
    "degrees": {"value": 2}, "options": {"tolerance": 1e-10, "max_iterations": 10},
    "simulate": {"horizon": 25, "initial_states": [[0.5, -0.5], [-0.8, 0.3]]},
}


@pytest.fixture(scope="module")
def solved(tmp_path_factory: pytest.TempPathFactory):
    from safepi_cli import load_problem, solve

    prob = load_problem(PROBLEM)
    rows: list[dict] = []
    res = solve(prob, tmp_path_factory.mktemp("api"), progress=rows.append)
    return res, rows


def test_notebook_workflow(solved, tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from safepi_cli import Result, load_result, simulate, verify

    res, rows = solved
    assert isinstance(res, Result) and res.certified and res.path.is_file()
    assert [r["iteration"] for r in rows] == res.iterates
    P = solve_continuous_are(A, B, np.eye(2), np.eye(1))
    X = np.random.default_rng(0).uniform(-1, 1, size=(500, 2))
    l1 = np.abs(X).sum(axis=1)  # |P - P*| <= 1e-6 max|P*| entrywise (as in test_solve's Kleinman test)
    assert np.all(np.abs(res.value(X) - np.einsum("ki,ij,kj->k", X, P, X)) <= 1e-6 * np.abs(P).max() * l1**2)
    U = res.policy(X)
    assert U.shape == (500, 1)
    assert np.all(np.abs(U[:, 0] + (X @ P @ B)[:, 0]) <= 4e-6 * np.abs(P).max() * l1)
    assert res.value(X[0]).shape == () and res.policy(X[0]).shape == (1,)
    assert res.value(X.reshape(5, 100, 2)).shape == (5, 100)
    assert np.all(res.barrier(X) == 1.0) and np.all(res.safe(X))  # no unsafe set: S is the whole space

    rep = verify(res)
    assert rep.ok and any("J(x0) <= V(x0)" in s for s in rep.statements)
    assert verify(res.path, final_only=True).ok and load_result(res.path).value(X[:3]).shape == (3,)

    sim = simulate(res, optimum=False)
    assert res.data["simulation"] is sim
    for r in (r for r in sim["runs"] if r["controller"] == "safe"):
        x0 = np.array(r["x0"])
        assert r["J"] == pytest.approx(x0 @ P @ x0, rel=1e-4)  # the LQR cost over a long horizon
        assert r["J"] <= r["V_x0"] * (1 + 1e-6)  # the certified bound

    fig = plt.figure(figsize=(16, 8))
    axs = fig.subplots(2, 4)
    assert res.plot("safe_set", ax=axs[0, 0]) is axs[0, 0]
    res.plot("cost", ax=axs[0, 1])
    res.plot("states", ax=axs[0, 2:4])
    res.plot("convergence", ax=axs[1, :])
    for ax in axs.ravel():
        assert (ax.get_title() or ax.get_ylabel()) and (ax.lines or ax.collections or ax.patches or ax.texts), ax
    assert plt.fignum_exists(fig.number)  # drawing into the caller's Axes does not close its figure
    out = tmp_path / "composed.png"
    fig.savefig(out)
    plt.close(fig)
    assert out.stat().st_size > 10_000
    assert res.plot("convergence", path=tmp_path / "c.png") == tmp_path / "c.png"


def test_export_from_the_api(solved, tmp_path: Path) -> None:
    import importlib.util

    res, _ = solved
    out = res.export("python", tmp_path)
    spec = importlib.util.spec_from_file_location("api_lqr_exported", out.files[0])
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    X = np.random.default_rng(1).uniform(-1, 1, size=(100, 2))
    np.testing.assert_allclose(mod.policy(X), res.policy(X), rtol=1e-12, atol=1e-15)


def test_api_names_and_errors() -> None:
    import safepi_cli.verify  # noqa: F401 - the submodule is loaded and bound on the package
    from safepi_cli import FIGURES, InputError, load_problem, simulate, verify  # noqa: F401
    from safepi_cli.errors import InputError as IE

    assert callable(verify) and verify.__module__ == "safepi_cli.api"
    assert simulate.__module__ == "safepi_cli.api"
    with pytest.raises(IE, match="dynamics.x2: missing"):
        load_problem({**PROBLEM, "dynamics": {"x1": "x2"}})
    with pytest.raises(IE, match="options.tolerance: must be positive"):
        load_problem({**PROBLEM, "options": {"tolerance": -1}})
