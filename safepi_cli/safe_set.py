"""The size of a safe set {h >= 0}, measured in one region (the domain box) for every degree.

Exact for an ellipsoid inside the region, else randomized quasi-Monte Carlo with its standard error; the
barrier search ranks its candidates by the same measure.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .poly import Poly, monomial_matrix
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


QMC_POINTS = 2 ** 12  # per replicate (a power of two: a balanced Sobol sequence)
QMC_REPLICATES = 8  # independent scramblings: the spread of their means is the standard error


@dataclass(frozen=True)
class SafeSetMeasure:
    """Volume of ``{h >= 0}`` inside the measuring region, and how it was obtained."""

    value: float
    stderr: float  # 0 when exact
    method: str  # "exact" | "qmc"

    @property
    def relative_stderr(self) -> float:
        return self.stderr / self.value if self.value > 0 else 0.0


_REGIONS: dict[int, tuple[Problem, np.ndarray, np.ndarray]] = {}  # per problem (one QMC search each)


def measure_region(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """The one region every safe set is measured in, whatever its degree: the box the plots show.

    The domain box (Omega), grown to hold the unsafe sets and the initial set (searched in a box five times
    the domain's size), padded by 8 % — independent of h, so candidates compare on one measure.
    """
    hit = _REGIONS.get(id(problem))
    if hit is not None and hit[0] is problem:
        return hit[1], hit[2]
    lo = np.array([a for a, _ in problem.domain], dtype=float)
    hi = np.array([b for _, b in problem.domain], dtype=float)
    span = np.maximum(hi - lo, 1e-9)
    sets = list(problem.unsafe) + ([problem.initial_set] if problem.initial_set is not None else [])
    if sets:
        from scipy.stats import qmc

        big_lo, big_hi = lo - 2 * span, hi + 2 * span
        pts = big_lo + (big_hi - big_lo) * qmc.Sobol(d=problem.n, scramble=True, seed=problem.options.seed).random(2 ** 15)
        for S in sets:
            inside = pts[S.contains(pts)]
            if inside.shape[0]:
                lo, hi = np.minimum(lo, inside.min(axis=0)), np.maximum(hi, inside.max(axis=0))
    pad = 0.08 * (hi - lo)
    if len(_REGIONS) > 32:
        _REGIONS.clear()
    _REGIONS[id(problem)] = (problem, lo - pad, hi + pad)  # holds the problem: its id is not reused meanwhile
    return lo - pad, hi + pad


def _ellipsoid(h: Poly, n: int) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(volume, centre, half-widths) of ``{h >= 0}`` for a concave quadratic h, else None."""
    H, b, c = quadratic_part(h)
    P = -H
    ev = np.linalg.eigvalsh(P)
    if ev.min() <= 0:
        return None
    xc = 0.5 * np.linalg.solve(P, b)
    r2 = c + xc @ P @ xc
    if r2 <= 0:
        return 0.0, xc, np.zeros(n)
    unit = math.pi ** (n / 2) / math.gamma(n / 2 + 1)
    return float(unit * r2 ** (n / 2) / math.sqrt(np.prod(ev))), xc, np.sqrt(r2 * np.diag(np.linalg.inv(P)))


def safe_set_measure(h: Poly, problem: Problem) -> SafeSetMeasure:
    """Volume of ``{h >= 0}`` inside :func:`measure_region`, for every degree.

    Exact for an ellipsoid that lies inside the region (a constant h >= 0, i.e. no unsafe set: infinite);
    otherwise randomized
    quasi-Monte Carlo (scrambled Sobol points, seeded) with its standard error.
    """
    n = problem.n
    lo, hi = measure_region(problem)
    vol = float(np.prod(hi - lo))
    if h.degree() <= 0:  # h = 1 (no unsafe set): every state is safe
        return SafeSetMeasure(math.inf if float(h.coefficient([0] * n)) >= 0 else 0.0, 0.0, "exact")
    if h.degree() == 2:
        ell = _ellipsoid(h, n)
        if ell is not None and (ell[0] == 0.0 or (np.all(ell[1] - ell[2] >= lo) and np.all(ell[1] + ell[2] <= hi))):
            return SafeSetMeasure(ell[0], 0.0, "exact")
    inside = _qmc_values(h, n, int(problem.options.seed), lo, hi) >= 0  # every replicate at once
    f = inside.reshape(QMC_REPLICATES, QMC_POINTS).mean(axis=1)
    return SafeSetMeasure(vol * float(f.mean()), vol * float(f.std(ddof=1)) / math.sqrt(len(f)), "qmc")


GRID_BYTES = 2 ** 27  # the monomial matrices of the QMC points kept at once (one per region and support)
_GRIDS: dict[tuple[int, int, bytes, bytes, bytes], np.ndarray] = {}


def _qmc_values(h: Poly, n: int, seed: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``h`` at the scaled Sobol points of every replicate: ``h.evaluate`` of those points, bit for bit.

    The points depend only on the region and the seed, and a loop's candidates share one support: the monomial
    matrix of the points is built once per support (bounded by :data:`GRID_BYTES`), each h is then a product.
    """
    if h.is_exact:
        return h.evaluate(lo + (hi - lo) * _sobol(n, seed).reshape(-1, n))
    key = (n, seed, lo.tobytes(), hi.tobytes(), h.exps.tobytes())
    M = _GRIDS.get(key)
    if M is None:
        M = monomial_matrix(lo + (hi - lo) * _sobol(n, seed).reshape(-1, n), h.exps)  # what h.evaluate builds
        if M.nbytes <= GRID_BYTES:
            if sum(m.nbytes for m in _GRIDS.values()) + M.nbytes > GRID_BYTES:
                _GRIDS.clear()
            _GRIDS[key] = M
    return M @ h.coefs


@functools.lru_cache(maxsize=16)
def _sobol(n: int, seed: int) -> np.ndarray:
    """The scrambled Sobol points of every replicate, shape (replicates, points, n) (read-only; seeded)."""
    from scipy.stats import qmc

    pts = np.stack([qmc.Sobol(d=n, scramble=True, seed=seed + r).random(QMC_POINTS) for r in range(QMC_REPLICATES)])
    pts.setflags(write=False)
    return pts


def safe_set_size(h: Poly, problem: Problem) -> float:
    """The value of :func:`safe_set_measure` (what iterates report as ``safe_area`` and candidates are ranked by)."""
    return safe_set_measure(h, problem).value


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



@dataclass(frozen=True)
class Growth:
    """How a new safe set compares with the previous one (sampled, for the loop's acceptance only)."""

    grew: bool  # larger by more than the tolerance, and containing the previous set at every sample
    size_prev: float
    size_new: float
    looser: float  # max over the previous set's samples of V_new - V_prev (> 0: the bound got looser there)


def growth(h_prev: Poly, h_new: Poly, V_prev: Poly, V_new: Poly, problem: Problem, rel: float = 1e-2) -> Growth:
    """Whether ``{h_new >= 0}`` contains ``{h_prev >= 0}`` and is larger by a factor ``1 + rel``.

    Containment is checked on seeded Sobol samples of :func:`measure_region` that lie in the previous set (a
    decision of the loop, not a certified claim); ``looser`` is ``max(V_new - V_prev)`` on those samples.
    """
    from scipy.stats import qmc

    a, b = safe_set_size(h_prev, problem), safe_set_size(h_new, problem)
    lo, hi = measure_region(problem)
    pts = lo + (hi - lo) * qmc.Sobol(d=problem.n, scramble=True, seed=problem.options.seed).random(QMC_POINTS)
    inside = pts[h_prev.evaluate(pts) >= 0]
    looser = float(np.max(V_new.evaluate(inside) - V_prev.evaluate(inside))) if inside.shape[0] else 0.0
    finite = math.isfinite(a) and math.isfinite(b) and a > 0
    grew = bool(finite and b > a * (1 + rel) and inside.shape[0] and np.all(h_new.evaluate(inside) >= 0))
    return Growth(grew, a, b, looser)
