"""The size of a safe set {h >= 0}: exact for an ellipsoid, else seeded Monte Carlo in a view box."""

from __future__ import annotations

import math

import numpy as np

from .poly import Poly
from .spec import Problem


def quadratic_part(h: Poly) -> tuple[np.ndarray, np.ndarray, float]:
    """``h = c + b'x + x'Hx + ...``: returns (H, b, c)."""
    n = h.nvars
    H = np.zeros((n, n))
    b = np.zeros(n)
    c = 0.0
    for e, v in zip(h.exps.tolist(), h.coefs.tolist()):
        d = sum(e)
        if d == 0:
            c = float(v)
        elif d == 1:
            b[e.index(1)] = float(v)
        elif d == 2:
            idx = [i for i, k in enumerate(e) for _ in range(k)]
            i, j = idx
            if i == j:
                H[i, i] = float(v)
            else:
                H[i, j] = H[j, i] = float(v) / 2
    return H, b, c


def safe_set_size(h: Poly, problem: Problem, samples: int = 40000) -> float | None:
    """Area/volume of ``{h >= 0}``: exact for a concave quadratic h, else seeded Monte Carlo in a view box."""
    n = problem.n
    if h.degree() <= 0:
        return math.inf if float(h.coefficient([0] * n)) >= 0 else 0.0
    if h.degree() == 2:
        H, b, c = quadratic_part(h)
        P = -H
        ev = np.linalg.eigvalsh(P)
        if ev.min() > 0:
            center_val = c + 0.25 * b @ np.linalg.solve(P, b)
            if center_val <= 0:
                return 0.0
            unit = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
            return float(unit * center_val ** (n / 2) / math.sqrt(np.prod(ev)))
        return math.inf
    lo, hi = view_box(problem, h)
    rng = np.random.default_rng(problem.options.seed)
    pts = lo + (hi - lo) * rng.random((samples, n))
    frac = float(np.mean(h.evaluate(pts) >= 0))
    return frac * float(np.prod(hi - lo))


def view_box(problem: Problem, h: Poly | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A box holding the domain, the initial set's neighbourhood and the safe set when it is an ellipsoid."""
    lo = np.array([a for a, _ in problem.domain], dtype=float)
    hi = np.array([b for _, b in problem.domain], dtype=float)
    if h is not None and h.degree() == 2:
        H, b, c = quadratic_part(h)
        P = -H
        if np.linalg.eigvalsh(P).min() > 0:
            xc = 0.5 * np.linalg.solve(P, b)
            r2 = c + xc @ P @ xc
            if r2 > 0:
                half = np.sqrt(r2 * np.diag(np.linalg.inv(P)))
                lo = np.minimum(lo, xc - 1.05 * half)
                hi = np.maximum(hi, xc + 1.05 * half)
    return lo, hi

