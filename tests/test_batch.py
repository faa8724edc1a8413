"""`safepi batch`: a tiny corpus (GADP scalar system, solved in about a second) in a temporary directory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from safepi_cli.batch import check_row, discover, expectations, profile_overrides, run_batch
from safepi_cli.cli import app
from safepi_cli.errors import InputError
from safepi_cli.executor import Tick

SCALAR = """
name: {name}
states: [x]
inputs: [u]
dynamics: {{x: 0.01*x**2 + u}}
cost: {{q: 0.01*x**2 + 0.01*x**4, R: 1}}
initial_policy: {{u: -0.05*x - 0.005*x**3}}
domain: [[-1, 1]]
degrees: {{value: 4}}
options: {{max_iterations: 6, tolerance: 1.0e-4}}
expect:
{expect}
"""

MET = "  status: certified\n  delta: 0\n  tier: exact\n  int_V_published: [0.103971, 0.0798941, 0.0761889]\n" \
      "  int_V_max: 0.0761889\n  int_V_min: 0.0758099\n"
MISSED = "  status: certified\n  int_V_max: 0.07\n"  # below the exact optimum 0.0758099: cannot be met
CLAIM = "name: claimfile\nstates: [x]\ndynamics: {x: -x}\nclaim: {barrier: 1 - x**2}\n"


def _write(d: Path, name: str, expect: str) -> None:
    (d / f"{name}.yaml").write_text(SCALAR.format(name=name, expect=expect), encoding="utf-8")


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    met = tmp_path_factory.mktemp("met")
    _write(met, "scalar_met", MET)
    (met / "claim.yaml").write_text(CLAIM, encoding="utf-8")
    missed = tmp_path_factory.mktemp("missed")
    _write(missed, "scalar_missed", MISSED)
    return {"met": met, "missed": missed}


def test_discover_skips_claim_files(corpus: dict[str, Path]) -> None:
    assert [p.name for p in discover(corpus["met"])] == ["scalar_met.yaml"]
    with pytest.raises(InputError):
        discover(corpus["met"] / "nope")


def test_profile_overrides_only_cap() -> None:
    assert profile_overrides({"max_iterations": 10}, "full") == {}
    q = profile_overrides({"max_iterations": 10, "alternation_rounds": 1}, "quick")
    assert q["max_iterations"] == 3 and "alternation_rounds" not in q
    with pytest.raises(InputError):
        profile_overrides({}, "slow")
    assert expectations({"int_V_max": 1, "quick": {"int_V_max": 2}}, "quick")["int_V_max"] == 2
    assert expectations({"int_V_max": 1, "quick": {"int_V_max": 2}}, "full")["int_V_max"] == 1


def test_batch_summary_fields(corpus: dict[str, Path], tmp_path: Path) -> None:
    lines: list[Tick] = []
    res = run_batch(corpus["met"], tmp_path / "out", jobs=1, profile="full", progress=lines.append)
    assert res.ok, res.failed_checks
    assert len(lines) == 1 and "scalar_met" in lines[0].line and (lines[0].done, lines[0].total) == (1, 1)
    data = json.loads((tmp_path / "out" / "summary.json").read_text())
    (row,) = data["problems"]
    for key in ("problem", "n", "m", "status", "iterations", "int_V", "int_V_published", "delta", "safe_volume",
                "tier", "J_ratio_median", "times", "check", "missed"):
        assert key in row, key
    assert (row["problem"], row["n"], row["m"], row["status"], row["tier"]) == ("scalar_met", 1, 1, "certified", "exact")
    assert row["iterations"] >= 2 and row["delta"] == 0
    assert 0.0758099 <= row["int_V"] <= 0.0761889 and row["int_V_published"] == 0.0761889
    assert row["safe_volume"] == "inf"  # no unsafe set: h = 1
    for k in ("formulate", "solve", "verify", "simulate", "wall"):
        assert row["times"][k] >= 0
    assert any("reached" in s for s in row["remarks"])
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| scalar_met | 1 | 1 | certified |" in md and "published int V" in md


def test_check_exit_codes(corpus: dict[str, Path], tmp_path: Path) -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["batch", str(corpus["met"]), "--out", str(tmp_path / "a"), "--check", "--jobs", "1",
                             "--profile", "quick"])
    assert ok.exit_code == 0, ok.output
    bad = runner.invoke(app, ["batch", str(corpus["missed"]), "--out", str(tmp_path / "b"), "--check", "--jobs", "1"])
    assert bad.exit_code == 1, bad.output
    row = json.loads((tmp_path / "b" / "summary.json").read_text())["problems"][0]
    assert row["check"] == "MISSED" and any("int_V: expected <= 0.07" in m for m in row["missed"])
    assert "MISSED int_V" in (tmp_path / "b" / "summary.md").read_text()
    # without --check a missed expectation is reported, not an error
    soft = runner.invoke(app, ["batch", str(corpus["missed"]), "--out", str(tmp_path / "c"), "--jobs", "1"])
    assert soft.exit_code == 0
    # bad input: exit code 2
    assert runner.invoke(app, ["batch", str(tmp_path / "none"), "--out", str(tmp_path / "d")]).exit_code == 2


def test_check_row_reasons() -> None:
    row = {"status": "failed", "message": "no barrier certificate for u0", "delta": None, "tier": None,
           "int_V": None, "expect": {"status": "failed", "reason": "no barrier", "bogus": 1}}
    miss, _ = check_row(row, "full")
    assert miss == [next(m for m in miss if m.startswith("expect.bogus"))]
    row["expect"] = {"status": "certified", "safe_volume_min": 2.0, "tier": "exact"}
    miss, _ = check_row(row, "full")
    assert any(m.startswith("status: expected certified") for m in miss)
    assert any(m.startswith("safe set") for m in miss) and any(m.startswith("tier") for m in miss)
