"""`safepi --help` must stay fast: the CLI module may not import the solver stack."""

from __future__ import annotations

import subprocess
import sys


def test_cli_does_not_import_the_solver_stack() -> None:
    code = "import safepi_cli.cli, sys; print('cvxpy' in sys.modules, 'casadi' in sys.modules, 'matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["False", "False", "False"]


def test_help_does_not_import_the_solver_stack() -> None:
    code = (
        "import sys\n"
        "from safepi_cli.cli import app\n"
        "try:\n"
        "    app(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('MODS', 'cvxpy' in sys.modules, 'casadi' in sys.modules, 'matplotlib' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("MODS")]
    assert line == ["MODS False False False"], out.stdout + out.stderr
