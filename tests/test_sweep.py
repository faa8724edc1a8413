"""`safepi sweep`: variants from --set/--grid, the same numbers as separate solves, resume, input errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from safepi_cli.cli import app
from safepi_cli.errors import InputError
from safepi_cli.executor import ExecutorSettings, Tick
from safepi_cli.sweep import grid, load_grid, make_variants, parse_set, parse_value, run_sweep, split_values

SCALAR = """name: scalar
states: [x]
inputs: [u]
dynamics: {x: 0.01*x**2 + u}
cost: {q: 0.01*x**2 + 0.01*x**4, R: 1}
initial_policy: {u: -0.05*x - 0.005*x**3}
domain: [[-1, 1]]
degrees: {value: 4}
options: {max_iterations: 6, tolerance: 1.0e-4}
"""
INT_V_OPT, INT_V_PUB = 0.0758099, 0.0761889  # R = 1: exact optimum and published final int V (GADP paper)
AXES = ["cost.R=0.5,1", "degrees.value=4,6"]
KEYS = ["R=0.5_value=4", "R=0.5_value=6", "R=1_value=4", "R=1_value=6"]


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, object]:
    d = tmp_path_factory.mktemp("sweep")
    base = d / "scalar.yaml"
    base.write_text(SCALAR, encoding="utf-8")
    res = run_sweep(base, [parse_set(a) for a in AXES], d / "out", settings=ExecutorSettings(workers=2))
    return base, d / "out", res


def test_values_and_grids(tmp_path: Path) -> None:
    assert split_values("[1, 2],[3, 4], 'a,b'") == ["[1, 2]", "[3, 4]", "'a,b'"]
    assert parse_value("1e-3", "") == 0.001 and parse_value("[[1, 0], [0, 2]]", "") == [[1, 0], [0, 2]]
    assert parse_value("x1**2 + x2**2 <= 0.5", "") == "x1**2 + x2**2 <= 0.5"
    axes = [parse_set("cost.R=1,2,3"), parse_set("degrees.value=2,4")]
    assert len(grid(axes, "product")) == 6
    with pytest.raises(InputError, match="same number of values"):
        grid(axes, "zip")
    g = tmp_path / "g.yaml"
    g.write_text("mode: zip\naxes: {cost.R: [1, 2], degrees.value: [4, 6]}\n", encoding="utf-8")
    zaxes, mode = load_grid(g)
    assert mode == "zip" and grid(zaxes, mode) == [{"cost.R": 1, "degrees.value": 4}, {"cost.R": 2, "degrees.value": 6}]
    with pytest.raises(InputError, match="twice"):
        parse_set("cost.R=1,1")


def test_sweep_equals_separate_solves(swept: tuple[Path, Path, object], tmp_path: Path) -> None:
    _base, out, res = swept
    assert [r["variant"] for r in res.rows] == KEYS and not res.failed
    runner = CliRunner()
    for r in res.rows:
        d = out / r["variant"]
        data = json.loads((d / "result.json").read_text())
        assert data["sweep"]["parameters"] == r["parameters"]
        assert data["problem"]["file"] == str(d / "problem.yaml")
        solo = runner.invoke(app, ["solve", str(d / "problem.yaml"), "--out", str(tmp_path / r["variant"]),
                                   "--no-plots", "-q"])
        assert solo.exit_code == 0, solo.output
        ref = json.loads((tmp_path / r["variant"] / "scalar" / "result.json").read_text())
        assert ref["problem"]["sha256"] == data["problem"]["sha256"]
        assert ref["final"] == data["final"]  # the same certificate, coefficient for coefficient
        assert [it["objective"] for it in ref["iterates"]] == [it["objective"] for it in data["iterates"]]
        assert runner.invoke(app, ["verify", str(d / "result.json")]).exit_code == 0
    by = {r["variant"]: r for r in res.rows}
    for k in ("R=1_value=4", "R=1_value=6"):
        assert INT_V_OPT <= by[k]["int_V"] <= INT_V_PUB  # the base problem: between optimum and published
    assert by["R=0.5_value=4"]["int_V"] < by["R=1_value=4"]["int_V"]  # a cheaper input cannot cost more
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == "safepi.sweep/1" and len(summary["variants"]) == 4
    assert (out / "sweep.png").stat().st_size > 10_000
    assert "| R=1_value=4 | 1 | 4 | certified |" in (out / "summary.md").read_text()


def test_resume_skips_what_is_up_to_date(swept: tuple[Path, Path, object]) -> None:
    base, out, _res = swept
    mtimes = {k: (out / k / "result.json").stat().st_mtime_ns for k in KEYS}
    ticks: list[Tick] = []
    again = run_sweep(base, [parse_set(a) for a in AXES], out, settings=ExecutorSettings(workers=1),
                      progress=ticks.append)
    assert again.skipped == 4 and all(t.total == 0 for t in ticks)
    assert {k: (out / k / "result.json").stat().st_mtime_ns for k in KEYS} == mtimes
    assert [r["int_V"] for r in again.rows] == [r["int_V"] for r in _res.rows]
    ticks.clear()
    changed = run_sweep(base, [parse_set("cost.R=0.5,2"), parse_set("degrees.value=4,6")], out,
                        settings=ExecutorSettings(workers=1), progress=ticks.append)
    assert changed.skipped == 2 and ticks[-1].total == 2  # only the two R = 2 variants ran
    assert sorted(r["variant"] for r in changed.rows if not r.get("skipped")) == ["R=2_value=4", "R=2_value=6"]
    assert (out / "R=0.5_value=4" / "result.json").stat().st_mtime_ns == mtimes["R=0.5_value=4"]


@pytest.mark.parametrize(("sets", "words"), [
    (["cost.R=1,-1"], ["sweep variant R=-1", "cost.R: must be positive definite"]),
    (["options.bogus=1,2"], ["sweep variant bogus=1", "options.bogus: unknown option"]),
    (["unsafe.0=x**2 <= 0.1"], ["--set unsafe.0: unknown path: unsafe"]),
    (["cost.q.x=1"], ["--set cost.q.x: unknown path: cost.q is a value"]),
    (["degrees.value=[4"], ["--set degrees.value: value '[4' is not valid YAML"]),
    (["domain.0=[1, -1]"], ["sweep variant domain.0=h", "domain: each row needs finite lo < hi"]),
])
def test_set_errors_exit_2(tmp_path: Path, sets: list[str], words: list[str]) -> None:
    base = tmp_path / "scalar.yaml"
    base.write_text(SCALAR, encoding="utf-8")
    args = ["sweep", str(base), "--out", str(tmp_path / "o"), "--workers", "1", "-q"]
    for s in sets:
        args += ["--set", s]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    for w in words:
        assert w in r.output, r.output
    assert not (tmp_path / "o").exists()  # nothing runs before every variant is valid


def test_variant_text_round_trips(tmp_path: Path) -> None:
    base = tmp_path / "scalar.yaml"
    base.write_text(SCALAR, encoding="utf-8")
    (v,) = make_variants(base, [parse_set("simulate.initial_states=[[0.5], [-0.5]]")], out=tmp_path / "o")
    assert v.key.startswith("initial_states=h")  # a list value: a short hash in the directory name
    data = yaml.safe_load(v.text)
    assert data["simulate"]["initial_states"] == [[0.5], [-0.5]] and data["cost"] == {"q": "0.01*x**2 + 0.01*x**4", "R": 1}
