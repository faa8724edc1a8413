"""Start-up costs, measured in one run: CLI import and --help, the solve stack's imports, Clarabel's first solve,
and a batch task forked with and without the solver stack preloaded.

    .venv/bin/python benchmarks/startup.py [--repeat 3]

Rows (medians over ``--repeat`` fresh processes):

- ``import safepi_cli.cli`` and ``safepi --help``: what every command pays before it runs;
- ``solve-stack imports``: the modules a solve imports lazily (scipy.stats's Sobol sampler, scipy.optimize,
  scipy.linalg, clarabel, scs, casadi, flint, yaml);
- ``import cvxpy``: what the SCS fallback (through cvxpy before issue 11) added to a process;
- ``first Clarabel solve, cold`` / ``after warm_lapack()``: Clarabel takes BLAS/LAPACK from SciPy and imports
  ``scipy.linalg`` inside its first PSD solve; :func:`safepi_cli.backends.warm_lapack` imports it before;
- ``batch task, no preload`` / ``preloaded``: one isolated task (imports + a tiny SOS solve) forked from the
  forkserver without / with :mod:`safepi_cli.preload`, measured inside the child.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STACK = ("from scipy.stats import qmc; import scipy.optimize, scipy.linalg.cython_lapack, clarabel, scs, casadi, "
         "flint, yaml")

TINY = """
import time, numpy as np, scipy.sparse as sp
t = time.perf_counter()
import clarabel
{warm}
P = sp.csc_matrix((1, 1)); q = np.array([1.0]); A = sp.csc_matrix(np.array([[-1.0], [0.0], [0.0]]))
b = np.array([0.0, 2 ** 0.5, 1.0]); s = clarabel.DefaultSettings(); s.verbose = False
t1 = time.perf_counter()
sol = clarabel.DefaultSolver(P, q, A, b, [clarabel.PSDTriangleConeT(2)], s).solve()
print("T", time.perf_counter() - t1, t1 - t)
"""

TASK = """
import time, sys
sys.path.insert(0, {root!r})
import safepi_cli.isolate as iso
if {bare}:
    iso.PRELOAD = ["safepi_cli.task"]
from benchmarks.startup import task_body
out = []
for _ in range({n}):
    o = iso.run_isolated(task_body, None)
    out.append(o.value)
print("T", *out)
"""


def task_body(_arg: object) -> float:
    """What a task does first: the solve stack's imports and one small SOS program (its time, in the child)."""
    t = time.perf_counter()
    exec(STACK)  # noqa: S102 - a fixed string: the imports a task needs
    from safepi_cli.expr import parse_poly
    from safepi_cli.sos import SOSProgram

    prog = SOSProgram(("x", "y"))
    prog.add_sos(parse_poly("x**4 + y**4 + x**2 + y**2", ("x", "y")), "p")
    prog.solve()
    return time.perf_counter() - t


def wall(code: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(code, check=True, capture_output=True)
    return time.perf_counter() - t


def reported(code: str) -> list[float]:
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return [float(v) for v in next(ln for ln in out.splitlines() if ln.startswith("T")).split()[1:]]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    r = a.repeat
    py = sys.executable
    safepi = str(Path(py).with_name("safepi"))
    rows: list[tuple[str, float]] = []
    med = statistics.median
    rows.append(("python -c pass", med(wall([py, "-c", "pass"]) for _ in range(r))))
    rows.append(("import safepi_cli.cli", med(wall([py, "-c", "import safepi_cli.cli"]) for _ in range(r))))
    rows.append(("safepi --help", med(wall([safepi, "--help"]) for _ in range(r))))
    rows.append(("solve-stack imports", med(wall([py, "-c", "import numpy, scipy.sparse; " + STACK]) for _ in range(r))
                 - med(wall([py, "-c", "import numpy, scipy.sparse"]) for _ in range(r))))
    rows.append(("import cvxpy (paid by every process with an SCS fallback before issue 11)",
                 med(wall([py, "-c", "import numpy, scipy.sparse, cvxpy"]) for _ in range(r))
                 - med(wall([py, "-c", "import numpy, scipy.sparse"]) for _ in range(r))))
    cold = med(reported(TINY.format(warm=""))[0] for _ in range(r))
    warm = [reported(TINY.format(warm="from safepi_cli.backends import warm_lapack; warm_lapack()")) for _ in range(r)]
    rows.append(("first Clarabel solve, cold", cold))
    rows.append(("first Clarabel solve, after warm_lapack()", med(w[0] for w in warm)))
    rows.append(("  (warm_lapack() itself: the scipy.linalg import)", med(w[1] for w in warm)))
    bare = reported(TASK.format(root=str(ROOT), bare=True, n=r))
    pre = reported(TASK.format(root=str(ROOT), bare=False, n=r))
    rows.append(("batch task (imports + tiny SOS), no preload", med(bare)))
    rows.append(("batch task (imports + tiny SOS), preloaded", med(pre)))
    width = max(len(k) for k, _ in rows)
    print(f"{'what':<{width}} {'seconds':>9}")
    for k, v in rows:
        print(f"{k:<{width}} {v:9.4f}")
    d = dict(rows)
    print()
    print(f"Clarabel first solve cold / warmed: {cold / max(d['first Clarabel solve, after warm_lapack()'], 1e-9):.0f}x")
    print(f"batch task no preload / preloaded: {med(bare) / max(med(pre), 1e-9):.1f}x")
    print(f"safepi --help / python -c pass: {d['safepi --help'] / d['python -c pass']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
