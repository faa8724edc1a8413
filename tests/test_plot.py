"""Figures: `safepi plot` on a stored result writes every PNG, each non-blank; 1-D and sliced 3-D results."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_simulate import const, linear, make_result, obstacle_case, quad
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.errors import InputError
from safepi_cli.plot import FIGURES, plot_safe_set, write_plots
from safepi_cli.poly import Poly
from safepi_cli.simulate import simulate_result

ROOT = Path(__file__).resolve().parents[1]


def assert_nonblank(path: Path) -> None:
    import matplotlib.image as mpimg

    assert path.is_file() and path.stat().st_size > 1000, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert float(np.var(img[..., :3])) > 0, f"{path} is blank"


@pytest.fixture(scope="module")
def example1_result(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from safepi_cli.pipeline import solve
    from safepi_cli.spec import load_problem

    out = solve(load_problem(ROOT / "problems" / "example1.yaml"), tmp_path_factory.mktemp("ex1"))
    assert out.result.iterates
    return out.path


def test_safepi_plot_writes_every_png(example1_result: Path, tmp_path: Path) -> None:
    res = tmp_path / "result.json"
    shutil.copy(example1_result, res)
    assert "simulation" not in json.loads(res.read_text())
    out = tmp_path / "figs"
    r = CliRunner().invoke(app, ["plot", str(res), "--out", str(out)])
    assert r.exit_code == 0, r.output
    for name in FIGURES:
        assert_nonblank(out / name)
    stored = json.loads(res.read_text())
    ids = [c["id"] for c in stored["simulation"]["controllers"]]
    assert {"initial", "cbf_qp", "lqr", "lqr_cbf", "lqr_cbf0", "safe", "optimal"} <= set(ids)
    assert stored["simulation"]["ok"] and len(stored["simulation"]["runs"]) == 4 * len(ids)  # stored back
    # a second run reuses the stored simulation; the default directory is the result's
    r = CliRunner().invoke(app, ["plot", str(res), "-q"])
    assert r.exit_code == 0, r.output
    for name in FIGURES:
        assert_nonblank(tmp_path / name)


def test_safepi_plot_bad_input(tmp_path: Path) -> None:
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    r = CliRunner().invoke(app, ["plot", str(bad)])
    assert r.exit_code == 2
    assert "schema" in r.output


def test_plots_of_a_binding_obstacle(tmp_path: Path) -> None:
    data = obstacle_case()
    data["simulation"] = simulate_result(data)
    paths = write_plots(data, tmp_path)
    assert [p.name for p in paths] == list(FIGURES)
    for p in paths:
        assert_nonblank(p)


def test_one_dimensional_interval_diagram(tmp_path: Path) -> None:
    names = ("x",)
    f = [Poly(names, [[1], [3]], [-1.0, -1.0])]
    g = [[const(names, 1.0)]]
    disk = quad(names, np.array([[-1.0]]), -3.0) + linear(names, [4.0])  # 1 <= x <= 3 unsafe
    h = quad(names, np.array([[-1.0]]), 0.5)
    data = make_result(names, ("u",), f, g, quad(names, np.eye(1)), np.eye(1), [linear(names, [-1.0])], h,
                       quad(names, np.eye(1)), unsafe=[[disk]], domain=[[-1.0, 1.0]],
                       simulate={"horizon": 5, "steps": 50, "initial_states": [[0.5], [-0.6]]})
    data["simulation"] = simulate_result(data)
    for p in write_plots(data, tmp_path):
        assert_nonblank(p)


def three_state_result(plot: dict[str, Any]) -> dict[str, Any]:
    names = ("a", "b", "c")
    f = [linear(names, [-1.0, 1.0, 0.0]), linear(names, [0.0, -1.0, 0.0]), linear(names, [0.0, 0.0, -2.0])]
    zero = Poly.zero(names)
    g = [[const(names, 1.0)], [zero], [zero]]
    ball = quad(names, -np.eye(3), 0.25 - 4.0) + linear(names, [4.0, 0.0, 0.0])  # |x - (2,0,0)| <= 0.5
    h = quad(names, -np.eye(3) / 2, 1.0)
    return make_result(names, ("u",), f, g, quad(names, np.eye(3)), np.eye(1), [linear(names, [-1.0, 0.0, 0.0])],
                       h, quad(names, np.eye(3)), unsafe=[[ball]], plot=plot,
                       simulate={"horizon": 4, "steps": 40, "initial_states": [[0.5, 0.5, 0.5]]})


def test_three_states_slice(tmp_path: Path) -> None:
    data = three_state_result({"axes": ["a", "c"], "fix": {"b": 0.1}})
    data["simulation"] = simulate_result(data, optimum=False)
    for p in write_plots(data, tmp_path):
        assert_nonblank(p)
    with pytest.raises(InputError):
        plot_safe_set(three_state_result({"axes": ["a", "zz"]}), tmp_path / "bad.png")
