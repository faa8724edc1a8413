"""Exact PSD proofs: FLINT's characteristic polynomial against the pure-Python rational LDL' (one run, ratios).

Matrices are Gram-like: ``B B' / k + 1e-3 I`` with float entries, i.e. binary rationals of full precision, the
worst case for exact arithmetic. Prints, per block size k, both times and their ratio (LDL' up to k = 80).
"""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np

from safepi_cli.verify import charpoly_psd, ldl_min_pivot


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"{'k':>4} {'flint [s]':>10} {'LDL [s]':>10} {'LDL / flint':>12}")
    for k in (20, 40, 60, 80, 120, 200, 300):
        B = rng.standard_normal((k, k))
        A = [[Fraction(float(v)) for v in row] for row in B @ B.T / k + 1e-3 * np.eye(k)]
        t = time.perf_counter()
        ok = charpoly_psd(A)
        tf = time.perf_counter() - t
        tl = float("nan")
        if k <= 80:
            t = time.perf_counter()
            ok2, _ = ldl_min_pivot(A)
            tl = time.perf_counter() - t
            assert ok2 == ok
        print(f"{k:>4} {tf:>10.3f} {tl:>10.3f} {tl / tf:>12.1f}")


if __name__ == "__main__":
    main()
