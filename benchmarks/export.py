"""Exported controllers: export time per target, and evaluation speed of the exported code against the
library's own evaluation (Poly.evaluate), measured in one run.

    .venv/bin/python benchmarks/export.py [RESULT.json] [--points N]

Without RESULT.json, problems/example1.yaml is solved first (into a temporary directory). "eval" is the time
for V, h and u at N points; "ratio" is Poly.evaluate's time over the target's (higher is faster).
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from safepi_cli.api import load_result  # noqa: E402
from safepi_cli.export import TARGETS, export  # noqa: E402

C_TIMER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "NAME.h"
int main(int argc, char **argv) {
    int N = atoi(argv[1]);
    double *X = malloc(sizeof(double) * N * UNAME_NX), u[UNAME_NU + 1], acc = 0.0;
    for (int k = 0; k < N * UNAME_NX; k++) X[k] = 2.0 * rand() / RAND_MAX - 1.0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (int k = 0; k < N; k++) {
        acc += NAME_value(X + k * UNAME_NX) + NAME_barrier(X + k * UNAME_NX);
        NAME_policy(X + k * UNAME_NX, u);
        acc += u[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.9f %g\n", (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec), acc);
    return 0;
}
"""


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("result", nargs="?")
    ap.add_argument("--points", type=int, default=100_000)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="safepi-bench-export-"))
    try:
        if args.result:
            path = Path(args.result)
        else:
            from safepi_cli.api import solve

            path = solve(ROOT / "problems" / "example1.yaml", tmp).path
        res = load_result(path)
        name = export(path, "json", tmp / "probe").controller.name
        print(f"export of {path} (iterate {res.final_index}), verification included")
        print(f"{'target':<8} {'export [s]':>10}")
        for to in TARGETS:
            t = time.perf_counter()
            export(path, to, tmp / to, with_filter=True)
            print(f"{to:<8} {time.perf_counter() - t:>10.3f}")
        n = len(res.states)
        X = np.random.default_rng(0).uniform(-1, 1, size=(args.points, n))
        rows = []
        ref = best_of(lambda: (res.value(X), res.barrier(X), res.policy(X)))
        rows.append(("Poly.evaluate", ref))
        spec = importlib.util.spec_from_file_location("bench_exported", tmp / "python" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        rows.append(("python", best_of(lambda: (mod.value(X), mod.barrier(X), mod.policy(X)))))
        import casadi as ca

        F = ca.Function.load(str(tmp / "casadi" / f"{name}.casadi")).map(args.points)
        rows.append(("casadi", best_of(lambda: F(X.T))))
        cc = shutil.which("cc") or shutil.which("gcc")
        if cc:
            (tmp / "c" / "timer.c").write_text(C_TIMER.replace("UNAME", name.upper()).replace("NAME", name))
            exe = tmp / "c" / "timer"
            subprocess.run([cc, "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L", f"-I{tmp / 'c'}",
                            str(tmp / "c" / "timer.c"), str(tmp / "c" / f"{name}.c"), "-o", str(exe)], check=True)
            sec = min(float(subprocess.run([str(exe), str(args.points)], capture_output=True, text=True,
                                           check=True).stdout.split()[0]) for _ in range(3))
            rows.append(("c -O2", sec))
        print(f"\nV, h and u at {args.points} points (best of 3)")
        print(f"{'evaluator':<14} {'eval [s]':>10} {'per point [ns]':>15} {'ratio':>8}")
        for label, sec in rows:
            print(f"{label:<14} {sec:>10.4f} {1e9 * sec / args.points:>15.1f} {ref / sec:>8.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
