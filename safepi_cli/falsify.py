"""Falsification of certified (or claimed) safety and cost statements by sampling, without a solver.

An exact certificate cannot be wrong, so on a result that verifies this module should find nothing;
its purpose is to catch what the exact checks cannot see (a claim taken from the literature, a
certificate rebuilt from the wrong data) and to turn a refutation into a concrete, checkable point.

Checks (seeded, ``n`` samples each):

* **unsafe sets** — points of each unsafe set ``X_u^j = {p_jk >= 0}`` must have ``h < 0``; the worst
  samples are refined by SLSQP (maximize h subject to ``p_jk >= 0``) from many starts;
* **boundary** — points of ``{h = 0}`` (bisection along rays from an interior point) must have
  ``dh/dt = dh/dx (f + g u) >= 0`` (with C4, ``dh/dt >= -Z h = 0`` there); refined by SLSQP
  (minimize dh/dt subject to ``h = 0``);
* **value** — ``V(x) >= 0`` on samples of the box and of the safe set (C1);
* **decrease** — ``dV/dt <= -q - u'Ru + delta`` on samples of the safe set (C2), refined by SLSQP;
* **simulation** — CVODES (adaptive BDF, :mod:`safepi_cli.integrate`) from sampled safe-set points:
  ``h(x(t)) >= 0``, no unsafe set entered, and (when delta = 0) the realized cost ``J_T(x0) <= V(x0)``; a
  violation is confirmed by re-integrating with tighter tolerances on a finer grid, and the reached state is
  checked in exact arithmetic, before it is reported.

Pointwise counterexamples are confirmed in exact rational arithmetic at the (binary rational) point.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from .poly import Poly, lie_derivative, monomial_matrix, quadratic_form

ESCAPE = 1e3  # trajectories are frozen beyond ESCAPE times the size of the box: they have escaped
MAX_PER_KIND = 3  # simulation counterexamples shown per violated inequality


@dataclass
class Counterexample:
    """A point (or a trajectory start) at which a claimed inequality fails."""

    where: str  # e.g. "iterate 7" or "claim"
    cert: str  # C1 | C2 | C4 | C5 | simulation
    inequality: str
    point: list[float]
    value: float
    detail: str = ""
    set_index: int | None = None

    def describe(self, names: Sequence[str]) -> str:
        coords = ", ".join(f"{s} = {v:.9g}" for s, v in zip(names, self.point, strict=False))
        text = f"{self.where}: {self.cert}: at ({coords}): {self.inequality} fails: {self.detail or self.value}"
        return text


@dataclass
class Subject:
    """What is claimed: closed loop, barrier, value, cost and sets (float polynomials)."""

    names: tuple[str, ...]
    F: list[Poly] | None
    h: Poly | None
    V: Poly | None
    cost: Poly | None  # q + u'Ru
    delta: float
    unsafe: list[list[Poly]]
    unsafe_text: list[str]
    box: list[tuple[float, float]]
    horizon: float = 20.0
    where: str = "claim"
    Z: Poly | None = None
    policy: list[Poly] | None = None
    bounds: dict[int, tuple[float, float]] = field(default_factory=dict)  # input index -> (lo, hi), C7


@dataclass
class FalsifyReport:
    """Counterexamples and the closest calls of every check."""

    counterexamples: list[Counterexample] = field(default_factory=list)
    summary: list[str] = field(default_factory=list)
    seconds: float = 0.0


# ---------------------------------------------------------------- evaluation helpers


class _Eval:
    """Fast float evaluation of a polynomial and its gradient at many points."""

    def __init__(self, p: Poly) -> None:
        self.p = p.to_float() if p.is_exact else p
        self.grad = [g for g in self.p.gradient()]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        if self.p.nterms == 0:
            return np.zeros(X.shape[0])
        return monomial_matrix(X, self.p.exps) @ self.p.coefs.astype(float)

    def jac(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        out = np.zeros(X.shape)
        for j, g in enumerate(self.grad):
            if g.nterms:
                out[:, j] = monomial_matrix(X, g.exps) @ g.coefs.astype(float)
        return out


def _exact_value(p: Poly, x: np.ndarray) -> Fraction:
    pt = np.empty(len(x), dtype=object)
    pt[:] = [Fraction(float(v)) for v in x]
    return Fraction(p.exact().evaluate(pt))


def _field_eval(F: list[Poly]) -> Any:
    evs = [_Eval(p) for p in F]

    def f(X: np.ndarray) -> np.ndarray:
        return np.column_stack([e(X) for e in evs])

    return f


def _feasible(polys: list[_Eval], X: np.ndarray) -> np.ndarray:
    ok = np.ones(X.shape[0], dtype=bool)
    for p in polys:
        ok &= p(X) >= 0
    return ok


# ---------------------------------------------------------------- the checks


def _search_box(s: Subject) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([a for a, _ in s.box], dtype=float)
    hi = np.array([b for _, b in s.box], dtype=float)
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return c - 6 * r - 1, c + 6 * r + 1


def _points_in_set(polys: list[_Eval], n: int, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Up to ``n`` points of ``{p_k >= 0}``: uniform rejection in a wide box, then around what was found."""
    from scipy.optimize import minimize

    dim = lo.size
    X = lo + (hi - lo) * rng.random((max(20 * n, 2000), dim))
    inside = X[_feasible(polys, X)]
    if inside.shape[0] < 5:
        # minimize the total violation from random starts to find the set at all
        def viol(x: np.ndarray) -> float:
            return float(sum(min(0.0, float(p(x)[0])) ** 2 for p in polys))

        found = []
        for x0 in lo + (hi - lo) * rng.random((30, dim)):
            r = minimize(viol, x0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-16, "maxiter": 2000})
            if _feasible(polys, r.x[None, :])[0]:
                found.append(r.x)
        if not found:
            return np.zeros((0, dim))
        inside = np.vstack([inside, np.array(found)]) if inside.size else np.array(found)
    # sample a box around the points found (the set's extent), keep those inside
    a, b = inside.min(axis=0), inside.max(axis=0)
    pad = 0.25 * (b - a) + 1e-3 * (1 + np.abs(a) + np.abs(b))
    Y = (a - pad) + (b - a + 2 * pad) * rng.random((max(20 * n, 2000), dim))
    Y = Y[_feasible(polys, Y)]
    pts = np.vstack([inside, Y])
    if pts.shape[0] > n:
        pts = pts[rng.choice(pts.shape[0], n, replace=False)]
    return pts


def _pull_feasible(x: np.ndarray, x0: np.ndarray, ok: Any) -> np.ndarray:
    """Bisect on the segment from the feasible ``x0`` to ``x`` for the last point where ``ok`` holds."""
    if ok(x):
        return x
    a, b = 0.0, 1.0
    for _ in range(60):
        m = 0.5 * (a + b)
        if ok(x0 + m * (x - x0)):
            a = m
        else:
            b = m
    return x0 + a * (x - x0)


def check_unsafe(s: Subject, n: int, rng: np.random.Generator, starts: int = 24) -> tuple[list[Counterexample], list[str]]:
    """Maximize h over every unsafe set; a point with ``h >= 0`` (exactly) is a counterexample."""
    from scipy.optimize import minimize

    out: list[Counterexample] = []
    summ: list[str] = []
    if s.h is None:
        return out, summ
    H = _Eval(s.h)
    lo, hi = _search_box(s)
    for j, S in enumerate(s.unsafe):
        polys = [_Eval(p) for p in S]
        pts = _points_in_set(polys, n, rng, lo, hi)
        if pts.shape[0] == 0:
            summ.append(f"unsafe set {j + 1}: no point found in the search box (nothing to falsify)")
            continue
        vals = H(pts)
        order = np.argsort(-vals)
        best_x, best_v = pts[order[0]], float(vals[order[0]])
        cons = [{"type": "ineq", "fun": (lambda x, p=p: p(x)[0]), "jac": (lambda x, p=p: p.jac(x)[0])} for p in polys]

        def inside(x: np.ndarray, polys: list[_Eval] = polys) -> bool:
            return bool(_feasible(polys, x[None, :])[0])

        for i in order[:starts]:
            x0 = pts[i]
            r = minimize(lambda x: -H(x)[0], x0, jac=lambda x: -H.jac(x)[0], constraints=cons, method="SLSQP",
                         options={"ftol": 1e-14, "maxiter": 300})
            x = _pull_feasible(np.asarray(r.x, dtype=float), x0, inside)
            v = float(H(x)[0])
            if v > best_v:
                best_x, best_v = x, v
        summ.append(f"unsafe set {j + 1}: max h over {pts.shape[0]} samples + local search = {best_v:.6g} "
                    f"at ({', '.join(f'{c:.6g}' for c in best_x)})")
        # confirm exactly: every p_jk(x) >= 0 and h(x) >= 0 at the rational point (step towards the
        # sample the search started from when rounding put the point just outside the set)
        anchor = pts[order[0]]
        for k in range(60):
            if all(_exact_value(p, best_x) >= 0 for p in S):
                break
            best_x = best_x + (anchor - best_x) * 2.0 ** (k - 52)
        best_v = float(H(best_x)[0])
        if all(_exact_value(p, best_x) >= 0 for p in S) and _exact_value(s.h, best_x) >= 0:
            out.append(Counterexample(s.where, "C5", f"h < 0 on unsafe set {j + 1} ({s.unsafe_text[j]})",
                                      best_x.tolist(), best_v, f"the point is in unsafe set {j + 1} and h = {best_v:.6g} >= 0",
                                      j))
    return out, summ


def _interior_point(s: Subject, rng: np.random.Generator) -> np.ndarray | None:
    H = _Eval(s.h)
    z = np.zeros(len(s.names))
    if H(z)[0] > 0:
        return z
    lo, hi = _search_box(s)
    X = lo + (hi - lo) * rng.random((20000, len(s.names)))
    v = H(X)
    return X[int(np.argmax(v))] if v.max() > 0 else None


def _ray_exits(H: _Eval, c: np.ndarray, D: np.ndarray, rmax: float) -> np.ndarray:
    """For each direction, the distance at which h first becomes negative (inf when it does not, up to rmax)."""
    ts = np.geomspace(1e-4, rmax, 400)
    k, n = D.shape
    P = c[None, None, :] + ts[None, :, None] * D[:, None, :]
    vals = H(P.reshape(-1, n)).reshape(k, len(ts))
    neg = vals < 0
    has = neg.any(axis=1)
    first = np.argmax(neg, axis=1)
    a = np.where(first > 0, ts[np.maximum(first - 1, 0)], 0.0)
    b = ts[first]
    for _ in range(80):  # vectorized bisection: a stays inside (h >= 0), b outside
        m = 0.5 * (a + b)
        inside = H(c[None, :] + m[:, None] * D) >= 0
        a = np.where(inside, m, a)
        b = np.where(inside, b, m)
    return np.where(has, a, np.inf)


def _directions(rng: np.random.Generator, k: int, n: int) -> np.ndarray:
    D = rng.normal(size=(k, n))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def check_boundary(s: Subject, n: int, rng: np.random.Generator, starts: int = 16) -> tuple[list[Counterexample], list[str], np.ndarray]:
    """dh/dt >= 0 on ``{h = 0}``; returns counterexamples, a summary and sampled safe-set points."""
    from scipy.optimize import minimize

    dim = len(s.names)
    if s.h is None or s.F is None:
        return [], [], np.zeros((0, dim))
    H = _Eval(s.h)
    c = _interior_point(s, rng)
    if c is None:
        return [], ["safe set: no point with h > 0 found: the safe set is empty or tiny"], np.zeros((0, dim))
    lo, hi = _search_box(s)
    rmax = 50.0 * float(np.linalg.norm(hi - lo))
    D = _directions(rng, n, dim)
    T = _ray_exits(H, c, D, rmax)
    # safe-set samples: along the rays, uniformly in the star-shaped region (rays that never exit: the box)
    cap = 0.5 * float(np.linalg.norm(hi - lo))
    U = rng.random(n) ** (1.0 / dim)
    safe = c[None, :] + (U * np.minimum(T, cap))[:, None] * D
    safe = safe[H(safe) >= 0]
    fin = np.isfinite(T)
    if not fin.any():
        return [], ["safe set: unbounded in every sampled direction (no boundary point found)"], safe
    B = c[None, :] + T[fin, None] * D[fin]
    lie = lie_derivative(s.h.to_float() if s.h.is_exact else s.h, s.F)
    L = _Eval(lie)
    vals = L(B)
    order = np.argsort(vals)
    best_x, best_v = B[order[0]], float(vals[order[0]])
    cons = [{"type": "eq", "fun": lambda x: H(x)[0], "jac": lambda x: H.jac(x)[0]}]
    for i in order[:starts]:
        r = minimize(lambda x: L(x)[0], B[i], jac=lambda x: L.jac(x)[0], constraints=cons, method="SLSQP",
                     options={"ftol": 1e-14, "maxiter": 300})
        x = np.asarray(r.x, dtype=float)
        d = x - c
        nd = float(np.linalg.norm(d))
        if nd == 0 or not np.all(np.isfinite(x)):
            continue
        t = _ray_exits(H, c, (d / nd)[None, :], max(2 * nd, 1e-3))[0]
        if not np.isfinite(t):
            continue
        x = c + t * d / nd  # back onto the boundary, on its inner side (h >= 0)
        v = float(L(x)[0])
        if v < best_v:
            best_x, best_v = x, v
    hx = _exact_value(s.h, best_x)
    for k in range(60):  # the float boundary point may be just outside: step inward until h >= 0 exactly
        if hx >= 0:
            break
        best_x = c + (best_x - c) * (1 - 2.0 ** (k - 52))
        hx = _exact_value(s.h, best_x)
    best_v = float(L(best_x)[0])
    hval = float(hx)
    summ = [f"boundary of the safe set: min dh/dt over {int(fin.sum())} points + local search = {best_v:.6g} "
            f"at ({', '.join(f'{v:.6g}' for v in best_x)}), h = {hval:.2g}"]
    scale = float(np.linalg.norm(H.jac(best_x)[0])) * float(np.linalg.norm(_field_eval(s.F)(best_x[None, :])[0])) + 1.0
    out = []
    if best_v < -1e-9 * scale and hx >= 0 and float(hx) <= 1e-12 * (1 + float(np.max(np.abs(s.h.to_float().coefs)))):
        out.append(Counterexample(s.where, "C4", "dh/dt = dh/dx (f + g u) >= 0 on the boundary {h = 0}",
                                  best_x.tolist(), best_v,
                                  f"dh/dt = {best_v:.6g} < 0 where h = {float(hx):.2g}: the trajectory leaves {{h >= 0}}"))
    return out, summ, safe


def check_value(s: Subject, safe: np.ndarray, n: int, rng: np.random.Generator, starts: int = 16) -> tuple[list[Counterexample], list[str]]:
    """V >= 0 (box and safe set) and dV/dt <= -r + delta on the safe set, refined by local search."""
    from scipy.optimize import minimize

    out: list[Counterexample] = []
    summ: list[str] = []
    if s.V is None:
        return out, summ
    dim = len(s.names)
    Vf = s.V.to_float() if s.V.is_exact else s.V
    Ve = _Eval(Vf)
    lo = np.array([a for a, _ in s.box])
    hi = np.array([b for _, b in s.box])
    X = np.vstack([lo + (hi - lo) * rng.random((n, dim)), safe])
    X = X[np.linalg.norm(X, axis=1) > 1e-6]
    if X.shape[0]:
        v = Ve(X)
        i = int(np.argmin(v))
        summ.append(f"value: min V over {X.shape[0]} samples = {v[i]:.6g}")
        if v[i] < 0 and _exact_value(s.V, X[i]) < 0:
            out.append(Counterexample(s.where, "C1", "V(x) > 0 for x != 0", X[i].tolist(), float(v[i]),
                                      f"V = {v[i]:.6g} < 0"))
    if s.F is None or s.cost is None or safe.shape[0] == 0 or s.h is None:
        return out, summ
    # p = dV/dt + q + u'Ru - delta must be <= 0 on {h >= 0}
    p = lie_derivative(Vf, s.F) + s.cost - float(s.delta)
    P = _Eval(p)
    H = _Eval(s.h)
    vals = P(safe)
    order = np.argsort(-vals)
    best_x, best_v = safe[order[0]], float(vals[order[0]])
    cons = [{"type": "ineq", "fun": lambda x: H(x)[0], "jac": lambda x: H.jac(x)[0]}]
    for i in order[:starts]:
        x0 = safe[i]
        r = minimize(lambda x: -P(x)[0], x0, jac=lambda x: -P.jac(x)[0], constraints=cons, method="SLSQP",
                     options={"ftol": 1e-14, "maxiter": 300})
        x = _pull_feasible(np.asarray(r.x, dtype=float), x0, lambda y: bool(H(y)[0] >= 0))
        v = float(P(x)[0])
        if v > best_v:
            best_x, best_v = x, v
    summ.append(f"decrease: max of dV/dt + q + u'Ru - delta on the safe set = {best_v:.6g} "
                f"at ({', '.join(f'{c:.6g}' for c in best_x)})")
    if best_v > 0:
        pe = lie_derivative(s.V.exact(), [f.exact() for f in s.F]) + s.cost.exact() - Fraction(float(s.delta))
        if _exact_value(pe, best_x) > 0 and _exact_value(s.h, best_x) >= 0:
            out.append(Counterexample(s.where, "C2", "dV/dt <= -q - u'Ru + delta on {h >= 0}", best_x.tolist(), best_v,
                                      f"dV/dt + q + u'Ru - delta = {best_v:.6g} > 0 inside the safe set"))
    return out, summ


def _trajectory_stats(loop: Any, X0: np.ndarray, hooks: list[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
    """Integrate from every x0: final cost J, escaped flags, per-hook minima over the grid and where they occur."""
    from .integrate import integrate

    N = X0.shape[0]
    J, escaped = np.zeros(N), np.zeros(N, dtype=bool)
    mins = np.full((len(hooks), N), np.inf)
    argmin = [np.zeros((N, X0.shape[1])) for _ in hooks]
    for i, x0 in enumerate(X0):
        X, acc, outcome, _ = integrate(loop, x0)
        J[i], escaped[i] = acc[-1, 0], outcome != "ok"
        for k, h in enumerate(hooks):
            vals = h(X)
            t = int(np.argmin(vals))
            mins[k, i], argmin[k][i] = vals[t], X[t]
    return J, escaped, mins, argmin


def check_simulation(s: Subject, safe: np.ndarray, k: int, rng: np.random.Generator,
                     points: int = 400) -> tuple[list[Counterexample], list[str]]:
    """CVODES (BDF) from sampled safe-set points: stay in {h >= 0}, never enter an unsafe set, J_T(x0) <= V(x0).

    A suspected violation is re-integrated with tighter tolerances on a four times finer grid, and a state
    outside the safe set (or inside an unsafe set) is confirmed in exact rational arithmetic at the reached
    point; only confirmed violations are counterexamples.
    """
    from .integrate import DEFAULT_TOL, poly_loop

    out: list[Counterexample] = []
    summ: list[str] = []
    if s.F is None or s.h is None or safe.shape[0] == 0:
        return out, summ
    X0 = safe[rng.choice(safe.shape[0], min(k, safe.shape[0]), replace=False)]
    H = _Eval(s.h)
    unsafe_depth = []
    for S in s.unsafe:
        ev = [_Eval(p) for p in S]
        unsafe_depth.append(lambda X, ev=ev: -np.min(np.column_stack([e(X) for e in ev]), axis=1))  # < 0 inside
    hooks = [H] + unsafe_depth
    grid = np.linspace(0.0, s.horizon, points + 1)
    # far outside everything the claims refer to: a trajectory there has escaped (frozen, not integrated on)
    bound = ESCAPE * max(1.0, float(np.max(np.abs(np.array(s.box, dtype=float)))))
    loop = poly_loop("falsify", s.F, s.cost, grid, bound)
    J, blown, mins, _ = _trajectory_stats(loop, X0, hooks)
    hscale = 1e-7 * (1 + float(np.max(np.abs(H.p.coefs))))
    suspects = set(np.nonzero(mins[0] < -hscale)[0].tolist())
    for j in range(len(s.unsafe)):
        suspects |= set(np.nonzero(mins[1 + j] < 0)[0].tolist())
    Vv = _Eval(s.V)(X0) if s.V is not None else None
    cost_ok = s.V is not None and s.cost is not None and s.delta == 0
    if cost_ok:
        excess = J - Vv
        suspects |= set(np.nonzero((excess > 1e-6 * (1 + np.abs(Vv))) & ~blown)[0].tolist())
    found: list[Counterexample] = []
    if suspects:
        idx = np.array(sorted(suspects))
        tight = poly_loop("falsify_tight", s.F, s.cost, np.linspace(0.0, s.horizon, 4 * points + 1), bound,
                          tol=DEFAULT_TOL * 1e-3)
        J2, blown2, mins2, at2 = _trajectory_stats(tight, X0[idx], hooks)
        for t, i in enumerate(idx):
            x0 = X0[i].tolist()
            hit = [j for j in range(len(s.unsafe)) if mins2[1 + j, t] < 0
                   and all(_exact_value(p, at2[1 + j][t]) >= 0 for p in s.unsafe[j])]
            if hit:
                j = hit[0]
                found.append(Counterexample(s.where, "simulation", f"the trajectory from x0 avoids unsafe set {j + 1}",
                                            x0, float(mins2[1 + j, t]),
                                            f"it enters unsafe set {j + 1} ({s.unsafe_text[j]})", j))
                continue
            if mins2[0, t] < -hscale and _exact_value(s.h, at2[0][t]) < 0:
                found.append(Counterexample(s.where, "simulation", "h(x(t)) >= 0 along the trajectory from x0 (invariance)",
                                            x0, float(mins2[0, t]), f"min over t of h(x(t)) = {mins2[0, t]:.6g} < 0"))
                continue
            if cost_ok and not blown2[t]:
                ex = float(J2[t] - Vv[i])
                if ex > 1e-6 * (1 + abs(float(Vv[i]))):
                    found.append(Counterexample(s.where, "simulation", "J(x0) <= V(x0) (cost bound)", x0, ex,
                                                f"realized cost J_T = {J2[t]:.8g} > V(x0) = {Vv[i]:.8g}"))
    line = (f"simulation: {X0.shape[0]} CVODES (BDF, tolerance {DEFAULT_TOL:g}) trajectories over T = {s.horizon:g}: "
            f"min h(x(t)) = {float(np.min(mins[0])):.3g}")
    if cost_ok and (~blown).any():
        line += f", max J_T - V(x0) = {float(np.max(excess[~blown])):.3g}"
    if blown.any():
        line += f"; {int(blown.sum())} left |x| <= {bound:g} or failed to integrate"
    if suspects:
        line += f"; {len(suspects)} suspected violation(s), {len(found)} confirmed at tighter tolerance"
    summ.append(line)
    if not cost_ok and s.V is not None and s.delta > 0:
        summ.append(f"simulation: delta = {s.delta:.3g} > 0: no cost bound to compare with")
    kinds: dict[str, list[Counterexample]] = {}
    for c in found:
        kinds.setdefault(c.inequality, []).append(c)
    for ineq, cs in kinds.items():
        cs.sort(key=lambda c: c.value if "cost" not in ineq else -c.value)
        out += cs[:MAX_PER_KIND]
        if len(cs) > MAX_PER_KIND:
            summ.append(f"simulation: {len(cs)} of {X0.shape[0]} trajectories violate: {ineq} ({MAX_PER_KIND} shown)")
    return out, summ


def falsify(s: Subject, n: int, seed: int = 0, trajectories: int = 64) -> FalsifyReport:
    """Run every check on one subject with ``n`` samples per check (seeded)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    rep = FalsifyReport()
    with np.errstate(over="ignore", invalid="ignore"):
        _run_checks(s, n, rng, rep, trajectories)
    rep.seconds = time.perf_counter() - t0
    return rep


def _run_checks(s: Subject, n: int, rng: np.random.Generator, rep: FalsifyReport, trajectories: int) -> None:
    ce, sm = check_unsafe(s, n, rng)
    rep.counterexamples += ce
    rep.summary += sm
    ce, sm, safe = check_boundary(s, n, rng)
    rep.counterexamples += ce
    rep.summary += sm
    ce, sm = check_value(s, safe, n, rng)
    rep.counterexamples += ce
    rep.summary += sm
    ce, sm = check_bounds(s, safe)
    rep.counterexamples += ce
    rep.summary += sm
    ce, sm = check_simulation(s, safe, min(trajectories, n), rng)
    rep.counterexamples += ce
    rep.summary += sm


def check_bounds(s: Subject, safe: np.ndarray) -> tuple[list[Counterexample], list[str]]:
    """C7 by sampling: ``lo_j <= u_j(x) <= hi_j`` at the sampled points of the safe set (h >= 0 exactly)."""
    if not s.bounds or not s.policy or s.h is None or safe.shape[0] == 0:
        return [], []
    out: list[Counterexample] = []
    summ: list[str] = []
    for j, (lo, hi) in sorted(s.bounds.items()):
        u = _Eval(s.policy[j])(safe)
        ratio = np.maximum(u / hi, u / lo)
        k = int(np.argmax(ratio))
        summ.append(f"input {j + 1}: max u/bound over {safe.shape[0]} safe-set samples = {float(ratio[k]):.6g}")
        x = safe[k]
        if ratio[k] > 1 + 1e-9 and _exact_value(s.h, x) >= 0:
            val = _exact_value(s.policy[j], x)
            if val > Fraction(hi) or val < Fraction(lo):
                out.append(Counterexample(s.where, "C7", f"{lo:g} <= u_{j + 1}(x) <= {hi:g} on {{h >= 0}}",
                                          x.tolist(), float(val), f"u_{j + 1} = {float(val):.6g} in the safe set"))
    return out, summ


def subject_from_parts(names: tuple[str, ...], f: list[Poly], g: list[list[Poly]], q: Poly | None, R: np.ndarray,
                       policy: list[Poly] | None, h: Poly | None, V: Poly | None, delta: float,
                       unsafe: list[list[Poly]], unsafe_text: list[str], box: list[tuple[float, float]],
                       horizon: float, where: str, bounds: dict[int, tuple[float, float]] | None = None) -> Subject:
    """Assemble a :class:`Subject` (float polynomials) from problem data and a policy."""

    def fl(p: Poly) -> Poly:
        return p.to_float() if p.is_exact else p

    F = [fl(p) for p in f]
    cost = fl(q) if q is not None else None
    if policy:
        u = [fl(p) for p in policy]
        for i in range(len(F)):
            for j in range(len(u)):
                if g[i][j].nterms and u[j].nterms:
                    F[i] = F[i] + fl(g[i][j]) * u[j]
        uRu = quadratic_form(u, np.asarray(R, dtype=float))
        cost = uRu if cost is None else cost + uRu
    return Subject(names, F, None if h is None else fl(h), None if V is None else fl(V), cost, float(delta),
                   [[fl(p) for p in S] for S in unsafe], unsafe_text, box, horizon, where,
                   policy=[fl(p) for p in policy] if policy else None, bounds=dict(bounds or {}))
