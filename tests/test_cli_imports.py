"""`safepi --help` must stay fast: the CLI module may not import the solver stack."""

from __future__ import annotations

import subprocess
import sys

import pytest

#: what `safepi --help` (and the help of every command) must not import: solvers, integrators, plotting, arrays
HEAVY = ("cvxpy", "casadi", "matplotlib", "clarabel", "scs", "flint", "numpy", "scipy", "dask", "distributed")


def _imported(argv: list[str] | None) -> list[str]:
    code = (
        "import sys\n"
        "from safepi_cli.cli import app\n"
        + (f"try:\n    app({argv!r})\nexcept SystemExit:\n    pass\n" if argv is not None else "")
        + f"print('MODS', *[m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("MODS")]
    assert len(line) == 1, out.stdout + out.stderr
    return line[0].split()[1:]


def test_cli_does_not_import_the_solver_stack() -> None:
    assert _imported(None) == []


@pytest.mark.parametrize("argv", [["--help"], ["solve", "--help"], ["batch", "--help"], ["verify", "--help"]])
def test_help_does_not_import_the_solver_stack(argv: list[str]) -> None:
    assert _imported(argv) == []
