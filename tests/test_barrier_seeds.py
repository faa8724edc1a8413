"""Barrier seeds with a constant Z (issue 9, item 4): certificates where no Lyapunov sublevel set exists."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safepi_cli.pipeline import solve
from safepi_cli.result import read_result
from safepi_cli.spec import load_problem, parse_problem
from safepi_cli.verify import verify_result

ROOT = Path(__file__).resolve().parents[1]


def _certify(d: dict, name: str, tmp_path: Path):
    out = solve(parse_problem(d, name, name), tmp_path)
    assert out.result.status == "certified", out.result.message
    rep = verify_result(read_result(out.path))
    assert rep.ok and {c.tier for c in rep.checks} == {"exact"}
    return out


def test_unstable_origin_inside_a_stable_limit_cycle(tmp_path: Path) -> None:
    """x' = x (1 - |x|^2) + rotation: unstable origin, limit cycle |x| = 1; the disk |x|^2 <= r^2 is invariant
    for every r >= 1 (d|x|^2/dt = 2|x|^2 (1 - |x|^2) <= 0 outside the cycle), and with Z = 1, C4 reads
    (2 s^2 - 3 s) / r^2 + 1 >= 0 in s = |x|^2, which holds for r^2 >= 9/8."""
    d = {
        "states": ["x1", "x2"], "inputs": [],
        "dynamics": {"x1": "x1 - x2 - x1*(x1**2 + x2**2)", "x2": "x1 + x2 - x2*(x1**2 + x2**2)"},
        "unsafe": ["(x1 - 3)**2 + x2**2 <= 0.25"], "initial_set": "(x1 - 1)**2 + x2**2 <= 0.01",
        "domain": [[-3, 3], [-3, 3]], "degrees": {"value": 2, "barrier": 2},
    }
    out = _certify(d, "limit_cycle", tmp_path)
    it = out.result.final
    assert any("constant-Z seed" in n for n in it.notes)
    h = it.h
    # the limit cycle lies in {h >= 0} and the unsafe disk's centre outside it
    t = np.linspace(0, 2 * np.pi, 64)
    assert np.all(h.evaluate(np.c_[np.cos(t), np.sin(t)]) >= 0)
    assert h.evaluate(np.array([[3.0, 0.0]]))[0] < 0


def test_saddle_at_the_origin(tmp_path: Path) -> None:
    """x1' = x1, x2' = -x2: every invariant set containing the origin is unbounded; h = 1 - x2^2 with Z = 1 gives
    C4 = 2 x2^2 + 1 - x2^2 = 1 + x2^2 (SOS). The slab must avoid the unsafe disk around (0, 3)."""
    d = {
        "states": ["x1", "x2"], "inputs": [], "dynamics": {"x1": "x1", "x2": "-x2"},
        "unsafe": ["x1**2 + (x2 - 3)**2 <= 0.25"], "domain": [[-3, 3], [-3, 3]],
        "degrees": {"value": 2, "barrier": 2},
    }
    out = _certify(d, "saddle", tmp_path)
    it = out.result.final
    assert any("constant-Z seed" in n for n in it.notes)
    h = it.h
    assert h.evaluate(np.array([[0.0, 3.0]]))[0] < 0
    # the origin and the unstable manifold (x2 = 0) lie in the set: no bounded set could hold them
    assert np.all(h.evaluate(np.array([[0.0, 0.0], [2.5, 0.0], [-2.5, 0.0]])) >= 0)


def test_prajna2d_certifies_at_degree_4(tmp_path: Path) -> None:
    """Prajna & Jadbabaie's example: a degree-4 barrier exists (published); safepi finds one that verifies."""
    out = solve(load_problem(ROOT / "problems" / "prajna2d.yaml"), tmp_path)
    assert out.result.status == "certified", out.result.message
    assert out.result.final.h.degree() == 4
    rep = verify_result(read_result(out.path))
    assert rep.ok and {c.tier for c in rep.checks} == {"exact"}
    h = out.result.final.h
    # X0's centre inside, Xu's centre outside
    assert h.evaluate(np.array([[1.5, 0.0]]))[0] > 0 and h.evaluate(np.array([[-1.0, -1.0]]))[0] < 0
