"""Benchmark of the SOS layer: formulation, cvxpy compile and Clarabel solve times.

Run with ``make bench`` (or ``python benchmarks/sos_layer.py [--timeout S]``).  Two programs
for n = 2..6 variables and degree 4 and 6:

``lyapunov``
    find ``V`` of degree ``d`` (monomials of degree 2..d) with ``V - eps|x|^2`` SOS and
    ``-dV/dx f - eps|x|^2`` SOS for the stable field
    ``f_i = -x_i + c x_i (x_{i+1}^2 - x_{i-1}^2)`` (cyclic indices; the cubic coupling is
    energy preserving, ``x . g(x) = 0``, so ``V = |x|^2`` is one solution).
``sos_check``
    is a random (seeded) strictly SOS polynomial ``m' (G G'/k + I) m`` of degree ``d`` SOS?

Each case runs in a subprocess with a timeout; a case over the timeout is skipped (and the
larger ``n`` for the same program and degree too).  The ratio is total time (formulation +
compile + solve) over Clarabel's own solve time, all measured in the same run (after a
warm-up solve of the n = 2 case in the same process, as in a synthesis loop).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EPS = 1e-3
COUPLING = 0.3
#: Drake's Gram sizes for the degree-4 Lyapunov search at n = 6 (unpruned -> pruned), from the issue.
DRAKE_N6_D4 = {"unpruned": (28, 84), "pruned": (27, 55)}


def field(n: int) -> list:
    """``f_i = -x_i + c x_i (x_{i+1}^2 - x_{i-1}^2)`` (for n = 2 the coupling cancels to -x)."""
    from safepi_cli.poly import Poly

    names = tuple(f"x{i + 1}" for i in range(n))
    xs = [Poly.variable(names, v) for v in names]
    return [-xs[i] + COUPLING * xs[i] * (xs[(i + 1) % n] ** 2 - xs[(i - 1) % n] ** 2) for i in range(n)]


def lyapunov(n: int, d: int) -> dict:
    """The Lyapunov search; returns timings and Gram sizes."""
    from safepi_cli.poly import Poly, monomials_of_degree
    from safepi_cli.sos import SOSProgram

    t0 = time.perf_counter()
    names = tuple(f"x{i + 1}" for i in range(n))
    f = field(n)
    norm2 = sum((Poly.variable(names, v) ** 2 for v in names), Poly.zero(names))
    prog = SOSProgram(names)
    V = prog.new_poly(monomials_of_degree(n, 2, d), name="V")
    prog.add_sos(V - EPS * norm2, "V_pos")
    prog.add_sos(-V.lie(f) - EPS * norm2, "V_dec")
    res = prog.solve()
    wall = time.perf_counter() - t0
    row = _row(prog, res, wall)
    if d == 4:  # the anchors' comparison (degree 6 on the full basis runs for minutes at n >= 5)
        row["raw"], row["raw_grams"] = raw_full_basis(n, d)
    return row


def raw_full_basis(n: int, d: int) -> tuple[float, list[int]]:
    """Raw Clarabel on the full basis: the same search with Gram blocks on every monomial of degree <= half
    the degree (no Newton pruning, no reduction), the conic data handed to Clarabel; returns Clarabel's own
    time (its setup plus its solve, not the assembly) and the block sizes (Drake's unpruned 28 + 84 at n = 6)."""
    import clarabel
    import scipy.sparse as sp

    from safepi_cli.poly import Poly, monomials_of_degree
    from safepi_cli.sos import SOSProgram

    names = tuple(f"x{i + 1}" for i in range(n))
    f = field(n)
    norm2 = sum((Poly.variable(names, v) ** 2 for v in names), Poly.zero(names))
    prog = SOSProgram(names, reduce=False)
    V = prog.new_poly(monomials_of_degree(n, 2, d), name="V")
    b1, b2 = monomials_of_degree(n, 0, d // 2), monomials_of_degree(n, 0, (d + 2) // 2)
    prog.add_equality(V - EPS * norm2 - prog.new_sos(b1, "S1"))
    prog.add_equality(-V.lie(f) - EPS * norm2 - prog.new_sos(b2, "S2"))
    data = prog._conic()
    cones = [{"zero": clarabel.ZeroConeT, "psd": clarabel.PSDTriangleConeT}[k](m) for k, m in data["cones"]]
    st = clarabel.DefaultSettings()
    st.verbose = False
    t = time.perf_counter()
    solver = clarabel.DefaultSolver(sp.triu(data["P"]).tocsc(), data["q"], data["A"], data["b"], cones, st)
    sol = solver.solve()
    raw = time.perf_counter() - t
    if str(sol.status) != "Solved":
        raise RuntimeError(f"raw full-basis program: {sol.status}")
    return raw, [b1.shape[0], b2.shape[0]]


def sos_check(n: int, d: int, seed: int = 0) -> dict:
    """Is a random SOS polynomial ``m' (G G'/k + I) m`` on all monomials of degree <= d/2 SOS?"""
    from safepi_cli.poly import monomials_of_degree
    from safepi_cli.sos import SOSProgram, gram_poly

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    names = tuple(f"x{i + 1}" for i in range(n))
    mons = monomials_of_degree(n, 0, d // 2)
    k = mons.shape[0]
    G = rng.standard_normal((k, k))
    p = gram_poly(mons, G @ G.T / k + np.eye(k), names)  # a positive definite Gram matrix: strictly SOS
    prog = SOSProgram(names)
    prog.add_sos(p, "p")
    res = prog.solve()
    wall = time.perf_counter() - t0
    return _row(prog, res, wall)


def _row(prog, res, wall: float) -> dict:
    total = res.formulate_time + res.compile_time + res.solve_time
    return {
        "status": res.status,
        "grams": prog.gram_sizes(),
        "formulate": res.formulate_time,
        "compile": res.compile_time,
        "solve": res.solve_time,
        "ratio": total / res.solve_time if res.solve_time > 0 else float("nan"),
        "iters": res.iterations,
        "wall": wall,
        "resid": max((g.residual for g in res.grams.values()), default=float("nan")),
    }


PROGRAMS = {"lyapunov": lyapunov, "sos_check": sos_check}


def _raw(r: dict) -> str:
    if "raw" not in r:
        return f"{'':>14} {'':>8}"
    total = r["formulate"] + r["compile"] + r["solve"]
    blocks = "+".join(map(str, r["raw_grams"]))
    return f"{r['raw']:>7.3f} [{blocks}]".rjust(14) + f" {total / r['raw']:>8.2f}"


def run_case(program: str, n: int, d: int, timeout: float) -> dict | None:
    """Run one case in a fresh interpreter (so imports and caches do not leak between cases)."""
    cmd = [sys.executable, __file__, "--case", program, str(n), str(d)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True)
    except subprocess.TimeoutExpired:
        return None
    except subprocess.CalledProcessError as exc:
        return {"status": "error: " + exc.stderr.strip().splitlines()[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case (default 60)")
    ap.add_argument("--nmax", type=int, default=6)
    ap.add_argument("--case", nargs=3, metavar=("PROGRAM", "N", "DEG"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        prog, n, d = args.case[0], int(args.case[1]), int(args.case[2])
        PROGRAMS[prog](2, d)  # warm-up: lazy imports and first-call costs are not part of the measurement
        print(json.dumps(PROGRAMS[prog](n, d)))
        return

    head = f"{'n':>2} {'deg':>3} {'program':<10} {'gram blocks':<12} {'formulate':>9} {'compile':>8} {'clarabel':>8} {'ratio':>6} {'iters':>5}  {'raw full':>14} {'ours/raw':>8}  status"
    print(head)
    print("-" * len(head))
    skipped: list[str] = []
    results: dict[tuple[str, int, int], dict] = {}
    for d in (4, 6):
        for program in PROGRAMS:
            dead = False
            for n in range(2, args.nmax + 1):
                if dead:
                    skipped.append(f"{program} n={n} d={d} (a smaller n already exceeded {args.timeout:.0f} s)")
                    continue
                r = run_case(program, n, d, args.timeout)
                if r is None:
                    dead = True
                    skipped.append(f"{program} n={n} d={d} (over {args.timeout:.0f} s)")
                    print(f"{n:>2} {d:>3} {program:<10} skipped: over {args.timeout:.0f} s", flush=True)
                    continue
                results[(program, n, d)] = r
                if "grams" not in r:
                    print(f"{n:>2} {d:>3} {program:<10} {r['status']}", flush=True)
                    continue
                grams = "+".join(str(g) for g in r["grams"])
                print(
                    f"{n:>2} {d:>3} {program:<10} {grams:<12} {r['formulate']:>9.3f} {r['compile']:>8.3f} "
                    f"{r['solve']:>8.3f} {r['ratio']:>6.2f} {r['iters']!s:>5}  {_raw(r)}  {r['status']}",
                    flush=True,
                )
    print()
    print("times in seconds; ratio = (formulate + compile + clarabel) / clarabel, target <= 1.15 from n = 4 up")
    print("raw full = Clarabel's setup + solve on the unpruned full-basis program (its block sizes in brackets); "
          "ours/raw = our whole time (formulate + compile + clarabel) over it, target <= 0.3 (Lyapunov, n = 4..6, d = 4)")
    if skipped:
        print("skipped:", "; ".join(skipped))
    ours = results.get(("lyapunov", 6, 4))
    if ours and "grams" in ours:
        du, dp = DRAKE_N6_D4["unpruned"], DRAKE_N6_D4["pruned"]
        print(
            f"degree-4 Lyapunov search, n = 6: ours {'+'.join(map(str, ours['grams']))}; "
            f"Drake {du[0]}+{du[1]} unpruned, {dp[0]}+{dp[1]} pruned"
        )


if __name__ == "__main__":
    main()
