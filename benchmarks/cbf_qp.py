"""CBF-QP filter: the closed form (SX, exact without input bounds) against the QP solved by Clarabel at every
evaluation of the closed loop (MX with a callback; what input bounds need), on the same unbounded problem.

    .venv/bin/python benchmarks/cbf_qp.py [--runs 8]

Prints, per law, the wall time of the runs (CVODES, tolerance 1e-10, horizon 10), the QP solves, the largest
difference of the two trajectories, and the ratio QP / closed form (measured in one run).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safepi_cli.baselines import cbf_filter  # noqa: E402
from safepi_cli.integrate import build_loop, integrate  # noqa: E402
from safepi_cli.poly import Poly  # noqa: E402


def main() -> None:
    import casadi as ca

    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    args = ap.parse_args()
    names = ("x1", "x2")
    h = Poly(names, [[0, 0], [2, 0], [1, 1], [0, 2]], [1.0, -1.0, 0.3, -2.0])
    f = [Poly(names, [[0, 1]], [1.0]), Poly(names, [[1, 0], [2, 1]], [-1.0, 0.5])]
    R = np.array([[2.0, 1.0], [1.0, 2.0]])
    K = -0.5 * np.eye(2)  # u_nom = x/2 pushes outward: the filter binds on the way
    grid = np.linspace(0.0, 10.0, 401)
    X0 = np.random.default_rng(0).uniform(-0.5, 0.5, size=(args.runs, 2))
    rows, traj = [], {}
    for label, sym, bounds in (("closed form (SX)", ca.SX, None), ("QP, Clarabel (MX)", ca.MX, np.full((2, 2), [-np.inf, np.inf]))):
        x = sym.sym("x", 2)
        fx = ca.vertcat(*[p.to_casadi(x) for p in f])
        G = sym.eye(2)
        flt = cbf_filter(x, fx, G, R, -ca.mtimes(ca.DM(K), x), h, Poly.constant(names, 0.5), 1.0, bounds)
        loop = build_loop(label[:2], x, fx + ca.mtimes(G, flt.u), [ca.sumsqr(flt.u)], grid, 1e6)
        t = time.perf_counter()
        traj[label] = [integrate(loop, x0)[0] for x0 in X0]
        solves = flt.qp[0].solves if flt.qp is not None else 0
        rows.append((label, time.perf_counter() - t, solves))
    a, b = traj.values()
    diff = max(float(np.abs(p - q).max()) for p, q in zip(a, b))
    print(f"{'law':<20} {'seconds':>8} {'QP solves':>10}")
    for label, sec, n in rows:
        print(f"{label:<20} {sec:>8.3f} {n:>10}")
    print(f"ratio QP / closed form: {rows[1][1] / rows[0][1]:.1f}; max trajectory difference {diff:.2g}")


if __name__ == "__main__":
    main()
