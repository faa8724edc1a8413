"""Safety-certified policy iteration (the paper's Algorithm 1, made precise in DESIGN.md section 3).

0. certify the initial policy: barrier B(u0) -> h0, evaluation E(u0, h0) -> V0;
1. improvement: u^p = -1/2 R^-1 (dV/dx g)', u = u^p + u_safe, alternating
   2.1 (fix h: min int ||u_safe||_R^2 s.t. C4) and 2.2 (fix u_safe, Z: enlarge {h >= 0} s.t. C4, C5, C6);
2. evaluation E(u, h): min int_Omega V (+ K_delta delta^2) s.t. C1, C2, C3 — delta = 0 first;
3. stop when int_Omega V changes by less than the tolerance (relative).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .certificate import CertRecord, generators
from .errors import InfeasibleError
from .poly import Poly, lie_derivative, linear_part, moment_vector, monomials_of_degree, quadratic_form
from .sos import AffinePoly, LinForm, SOSProgram, SOSResult
from .spec import Problem

Progress = Callable[[dict[str, Any]], None]
Accept = Callable[["Iterate"], bool]


@dataclass
class Iterate:
    """One fully certified iterate: policy, barrier, value and their certificates."""

    index: int
    policy: list[Poly] | None
    h: Poly
    Z: Poly | None
    V: Poly | None
    delta: float
    int_V: float | None
    intervention: float | None
    safe_area: float | None
    certificates: list[CertRecord] = field(default_factory=list)
    u_safe: list[Poly] | None = None
    notes: list[str] = field(default_factory=list)
    times: dict[str, float] = field(default_factory=dict)


@dataclass
class SynthesisResult:
    """All certified iterates and how the run ended."""

    iterates: list[Iterate]
    status: str  # certified | no_cost_bound | failed
    message: str
    notes: list[str] = field(default_factory=list)
    initial_policy_source: str = "given"
    failure: InfeasibleError | None = None
    stats: dict[str, float] = field(default_factory=dict)  # all SOS programs: count and seconds

    @property
    def final(self) -> Iterate | None:
        return self.iterates[-1] if self.iterates else None


@dataclass
class _Step:
    """A solved sub-problem: its records, values and timing."""

    ok: bool
    status: str
    records: list[CertRecord] = field(default_factory=list)
    values: dict[str, Any] = field(default_factory=dict)
    result: SOSResult | None = None


# ---------------------------------------------------------------- helpers


def _mons(n: int, lo: int, hi: int) -> np.ndarray:
    return monomials_of_degree(n, lo, hi)


def _sq_norm(names: tuple[str, ...], weights: tuple[float, ...] | None = None) -> Poly:
    """``sum_i w_i x_i^2`` (w = 1 by default)."""
    exps = 2 * np.eye(len(names), dtype=np.int64)
    return Poly(names, exps, np.ones(len(names)) if weights is None else np.array(weights, dtype=float))


def _even_floor(d: int) -> int:
    return max(0, 2 * (d // 2))


def _half_basis(n: int, deg: int, vanish: bool = False) -> np.ndarray:
    """Gram basis for an SOS multiplier of (even) degree ``deg`` (without the constant when it must vanish at 0)."""
    return _mons(n, 1 if vanish and deg >= 2 else 0, deg // 2)


def _clean(p: Poly, tol: float = 1e-12) -> Poly:
    """Drop coefficients that are float noise relative to the largest one."""
    return p.prune(tol, relative=True)


def _solver_info(res: SOSResult) -> dict[str, Any]:
    return {
        "name": res.solver,
        "status": res.status,
        "iterations": res.iterations,
        "formulate_time": round(res.formulate_time, 6),
        "compile_time": round(res.compile_time, 6),
        "solve_time": round(res.solve_time, 6),
    }


def _scale(p: AffinePoly) -> float:
    c = np.abs(p.const)
    return float(c.max()) if c.size and c.max() > 0 else 1.0


class _Builder:
    """Formulates the SOS programs of one problem (shared settings and degrees)."""

    def __init__(self, problem: Problem) -> None:
        self.P = problem
        self.o = problem.options
        self.names = problem.states
        self.n = problem.n
        self.mult_deg = problem.degrees.multiplier
        self.settings = _solver_settings(self.o.solver)
        self.margin_scale = 1.0
        self.stats: dict[str, float] = {"programs": 0, "formulate": 0.0, "compile": 0.0, "solve": 0.0}

    # ------------------------------------------------------------ pieces
    def program(self) -> SOSProgram:
        """A new SOS program; margins are measured in the problem's original coordinates."""
        return SOSProgram(self.names, margin_metric=self.P.state_scale)

    def margin(self, p: AffinePoly, floor: float = 1.0) -> float:
        """Strictness of a Gram block, relative to the fixed part of its polynomial (at least ``floor``)."""
        return self.margin_scale * self.o.gram_margin * max(_scale(p), floor)

    def mdeg(self, rest_degree: int, h_degree: int) -> int:
        d = _even_floor(rest_degree - h_degree)
        return min(d, self.mult_deg) if self.mult_deg is not None else d

    def solve(self, prog: SOSProgram) -> SOSResult:
        """Solve with the chosen solver; after a numerical failure retry once with SCS.

        Every program's times are added to ``stats`` (kept or not), for honest benchmarks.
        """
        res = self._timed(prog.solve(self.o.solver, self.settings))
        if res.status in ("numerical_error", "solver_crash") and self.o.solver != "scs":
            # never accept a result the verifier rejects: that is checked by the caller
            res2 = self._timed(prog.solve("scs", _solver_settings("scs") | {"max_iters": 20000}), resolve=True)
            if res2.ok:
                res2.message = f"{self.o.solver}: {res.status}; solved by scs"
                return res2
        return res

    def _timed(self, res: SOSResult, resolve: bool = False) -> SOSResult:
        st = self.stats
        st["programs"] += 0 if resolve else 1
        st["formulate"] += 0.0 if resolve else res.formulate_time
        st["compile"] += res.compile_time
        st["solve"] += res.solve_time
        return res

    def record(self, kind: str, name: str, claim: str, res: SOSResult, key: str, mults: dict[str, str],
               data: dict[str, Any]) -> CertRecord:
        d = {"names": list(self.names), **data}
        return CertRecord(kind, name, claim, res.grams[key], {k: res.grams[v] for k, v in mults.items()}, d,
                          _solver_info(res))

    def sos_mult(self, prog: SOSProgram, deg: int, name: str, vanish: bool = False) -> AffinePoly:
        """An SOS multiplier; ``vanish``: it multiplies h in a condition that is zero at the origin."""
        return prog.new_sos(_half_basis(self.n, deg, vanish), name, margin=self.margin_scale * self.o.gram_margin)

    def closed_loop(self, u: list[Poly] | None) -> list[Poly]:
        return self.P.closed_loop(u) if u else list(self.P.f)

    def uRu(self, u: list[Poly]) -> Poly:
        return quadratic_form(u, self.P.R)

    # ------------------------------------------------------------ barrier pieces
    def c4_expr(self, h: Poly | AffinePoly, F: list[Poly], Z: Poly | AffinePoly) -> AffinePoly:
        if isinstance(h, AffinePoly):
            return h.lie(F) + h * Z
        return AffinePoly.from_poly(lie_derivative(h, F)) + Z * h

    def z_degree(self, h_deg: int, F: list[Poly]) -> int:
        """Degree of Z in C4: ``Z h`` reaches the degree of ``dh/dx F``, and C4 has even degree."""
        fdeg = max((p.degree() for p in F), default=1)
        d = max(0, fdeg - 1)
        return d + 1 if (d + h_deg) % 2 else d

    def s_procedure(self, prog: SOSProgram, expr: AffinePoly, polys: tuple[Poly, ...], h_deg: int,
                    prefix: str) -> tuple[AffinePoly, dict[str, str]]:
        """``expr - sum_k s_k g_k`` over the set's generators (products only up to the degree of h)."""
        top = max([h_deg] + [p.degree() for p in polys])
        mults: dict[str, str] = {}
        for k, gk in enumerate(generators(polys)):
            if gk.degree() > top:
                continue
            name = f"{prefix}_s{k}"
            sk = self.sos_mult(prog, self.mdeg(top, gk.degree()), name)
            expr = expr - sk * gk
            mults[f"s{k}"] = name
        return expr, mults

    def avoidance(self, prog: SOSProgram, h: AffinePoly | Poly, h_deg: int) -> list[tuple[str, dict[str, str], int]]:
        """Add C5 for every unsafe set; returns (constraint name, multiplier names, set index)."""
        out = []
        for j, S in enumerate(self.P.unsafe):
            cname = f"C5_{j}"
            expr, mults = self.s_procedure(prog, -(_lift(h)) - self.o.eps_h, S.polys, h_deg, cname)
            prog.add_sos(expr, cname, self.margin(expr))
            out.append((cname, mults, j))
        return out

    def containment(self, prog: SOSProgram, h: AffinePoly | Poly, h_deg: int) -> tuple[str, dict[str, str]] | None:
        """Add C6 for the initial set (if any)."""
        S = self.P.initial_set
        if S is None:
            return None
        expr, mults = self.s_procedure(prog, _lift(h), S.polys, h_deg, "C6")
        prog.add_sos(expr, "C6", self.margin(expr))
        return "C6", mults

    def barrier_records(self, res: SOSResult, c5: list, c6: Any, Z: Poly, u_desc: str) -> list[CertRecord]:
        recs = []
        for cname, mults, j in c5:
            recs.append(self.record("C5", cname, f"h <= -eps_h = -{self.o.eps_h:g} on unsafe set {j}", res, cname, mults,
                                    {"set": j, "eps_h": self.o.eps_h}))
        if c6 is not None:
            cname, mults = c6
            recs.append(self.record("C6", cname, "the initial set lies in {h >= 0}", res, cname, mults, {}))
        return recs


def _lift(p: Poly | AffinePoly) -> AffinePoly:
    return p if isinstance(p, AffinePoly) else AffinePoly.from_poly(p)


def _solver_settings(solver: str) -> dict[str, Any]:
    if solver == "clarabel":
        return {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9, "max_iter": 300}
    if solver == "scs":
        return {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000}
    return {}


# ---------------------------------------------------------------- the steps

MARGIN_SCALES = (1.0, 30.0, 900.0)
H_COEF_BOUND = 1e3  # |coefficients| of a barrier of degree > 2 (scaled states, h(0) = 1)


def _sound(res: SOSResult, strict: bool = True, every_block: bool = False) -> bool:
    """Float proxy of exact verifiability: each strict Gram block keeps its margin after projection.

    ``strict=False`` only asks that the projected block is positive definite; ``every_block`` applies
    that to blocks solved without a margin too (a margin-free solve has nothing to keep).
    """
    for g in res.grams.values():
        # C3 (margin 0 by design) may be dropped later by the pipeline: it never makes a step unsound
        if g.size == 0 or (g.margin <= 0 and (not every_block or g.name == "C3")):
            continue
        if g.projected_min_eig <= (0.25 * g.margin if strict else 0.0):
            return False
    return True


def robust(step: Callable[..., _Step]) -> Callable[..., _Step]:
    """Re-solve a step with larger Gram margins when its solution would not survive exact verification.

    A solution that stays unverifiable (a Gram block indefinite beyond what projection can repair) is
    reported as a failed step ("unverifiable"), so the algorithm falls back instead of writing it.
    """

    def attempt(self: Synthesis, scale: float, args: Any, kwargs: Any) -> _Step:
        self.B.margin_scale = scale
        try:
            return step(self, *args, **kwargs)
        finally:
            self.B.margin_scale = 1.0

    @functools.wraps(step)
    def wrapper(self: Synthesis, *args: Any, **kwargs: Any) -> _Step:
        first: _Step | None = None
        for scale in MARGIN_SCALES:
            st = attempt(self, scale, args, kwargs)
            if not st.ok and first is None and scale == MARGIN_SCALES[0] and st.status != "infeasible":
                # strict margins can leave no interior (a Gram that must be singular): try without
                # them, and keep that only if every block is positive definite after projection
                st = attempt(self, 0.0, args, kwargs)
                if st.ok and st.result is not None and not _sound(st.result, strict=False, every_block=True):
                    return _Step(False, "unverifiable", result=st.result)
                return st
            if st.ok and (st.result is None or _sound(st.result)):
                return st
            if not st.ok and first is None:
                return st
            if not st.ok:
                break
            first = first or st
        if first.result is not None and not _sound(first.result, strict=False):
            return _Step(False, "unverifiable", result=first.result)
        return first

    return wrapper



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


class Synthesis:
    """Runs Algorithm 1 for one problem; each method is one step of the paper."""

    def __init__(self, problem: Problem, progress: Progress | None = None) -> None:
        self.P = problem
        self.B = _Builder(problem)
        self.o = problem.options
        self.deg = problem.degrees
        self.names = problem.states
        self.n = problem.n
        self.progress = progress or (lambda _row: None)
        self.trivial = not problem.unsafe
        self.moments_cache: dict[bytes, np.ndarray] = {}

    # ------------------------------------------------------------ utilities
    def moments(self, exps: np.ndarray) -> np.ndarray:
        key = exps.tobytes() + bytes(str(exps.shape), "ascii")
        if key not in self.moments_cache:
            self.moments_cache[key] = moment_vector(exps, self.P.domain)
        return self.moments_cache[key]

    def int_box(self, p: Poly) -> float:
        return float(self.moments(p.exps) @ p.coefs) if p.nterms else 0.0

    def trivial_h(self) -> Poly:
        return Poly.constant(self.names, 1.0)

    # ------------------------------------------------------------ barrier: Z step (fix h)
    @robust
    def z_step(self, h: Poly, F: list[Poly], g_free: bool = False, up: list[Poly] | None = None) -> _Step:
        """Fix h; find Z (and, for improvement step 2.1, u_safe minimizing int ||u_safe||_R^2) s.t. C4."""
        P, B = self.P, self.B
        prog = self.B.program()
        zdeg = B.z_degree(h.degree(), F if not g_free else self._F_with_safe_degree(F))
        Z = prog.new_poly(_mons(self.n, 0, zdeg), "Z")
        expr = B.c4_expr(h, F, Z)
        us_aff: list[AffinePoly] = []
        if g_free:
            grad = h.gradient()
            for j in range(P.m):
                us = prog.new_poly(_mons(self.n, 1, self.deg.safe_input), f"u_safe_{j}")
                us_aff.append(us)
                lg = Poly.zero(self.names)
                for i in range(self.n):
                    if P.g[i][j].nterms and grad[i].nterms:
                        lg = lg + grad[i] * P.g[i][j]
                if lg.nterms:
                    expr = expr + us * lg
            # objective: int_Omega u_safe' R u_safe = c' (R kron M) c with moment matrix M
            mons = us_aff[0].exps if us_aff else np.zeros((0, self.n), dtype=np.int64)
            M = self.moments((mons[:, None, :] + mons[None, :, :]).reshape(-1, self.n)).reshape(len(mons), len(mons))
            W = np.kron(P.R, M)
            W = 0.5 * (W + W.T)
            L = np.linalg.cholesky(W + 1e-14 * np.trace(W) * np.eye(W.shape[0]))
            prog.minimize(squares=[L.T @ LinForm.stack([prog.coef(u) for u in us_aff])])
        prog.add_sos(expr, "C4", B.margin(expr))
        res = B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        Zp = _clean(res.value(Z))
        values: dict[str, Any] = {"Z": Zp}
        if g_free:
            values["u_safe"] = [_clean(res.value(u)) for u in us_aff]
            values["intervention"] = float(res.objective or 0.0)
        return _Step(True, res.status, values=values, result=res)

    def _F_with_safe_degree(self, F: list[Poly]) -> list[Poly]:
        # the degree of g u_safe enters the Z degree
        gdeg = max((self.P.g[i][j].degree() for i in range(self.n) for j in range(self.P.m)), default=0)
        d = max(max(p.degree() for p in F), gdeg + self.deg.safe_input)
        return [Poly(self.names, np.array([[d] + [0] * (self.n - 1)]), np.ones(1))]

    # ------------------------------------------------------------ barrier: h step (fix Z, u)
    @robust
    def h_step(self, F: list[Poly], Z: Poly, h_prev: Poly | None, u_desc: str, contain: bool = True) -> _Step:
        """Fix u and Z; find h with h(0) = 1 enlarging {h >= 0} subject to C4, C5 (and C6 when ``contain``)."""
        B = self.B
        dh = self.deg.barrier
        prog = self.B.program()
        h = prog.new_poly(_mons(self.n, 0, dh), "h")
        hv = prog.coef(h)
        prog.add_eq(hv[0] - 1.0)  # h(0) = 1; graded order: the constant monomial comes first
        expr = B.c4_expr(h, F, Z)
        prog.add_sos(expr, "C4", B.margin(expr))
        c5 = B.avoidance(prog, h, dh)
        c6 = B.containment(prog, h, dh) if contain else None
        if dh == 2:
            # majorize-minimize log det of P = -Hess/2: minimize tr(P_prev^{-1} P) with P >= small I
            idx = {tuple(e): k for k, e in enumerate(h.exps.tolist())}
            Pm = []
            for i in range(self.n):
                row = []
                for j in range(self.n):
                    e = [0] * self.n
                    e[i] += 1
                    e[j] += 1
                    k = idx[tuple(e)]
                    row.append(-hv[k] if i == j else -0.5 * hv[k])
                Pm.append(row)
            if h_prev is not None and h_prev.degree() == 2:
                H0, _, _ = quadratic_part(h_prev)
                P0 = -H0
                if np.linalg.eigvalsh(P0).min() <= 1e-9:
                    P0 = np.eye(self.n)
            else:
                P0 = np.eye(self.n)
            W = np.linalg.inv(P0)
            W = 0.5 * (W + W.T)
            floor = 1e-6 * float(np.trace(P0)) / self.n
            prog.add_psd([[Pm[i][j] - (floor if i == j else 0.0) for j in range(self.n)] for i in range(self.n)])
            prog.minimize(sum((Pm[i][j] * W[j, i] for i in range(self.n) for j in range(self.n)), Pm[0][0] * 0.0))
        else:
            # maximize the mean of h over the domain, with the coefficients bounded (h(0) = 1 fixes
            # the scale): without a bound the optimum runs off to infinity and the solve degrades
            w = self.moments(h.exps)
            prog.add_le(hv - H_COEF_BOUND)
            prog.add_le(-hv - H_COEF_BOUND)
            prog.minimize(-(w @ hv) / float(np.prod([b - a for a, b in self.P.domain])))
        res = B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        hp = _clean(res.value(h))
        recs = [B.record("C4", "C4", f"{{h >= 0}} is forward invariant under {u_desc}", res, "C4", {}, {"Z": Z})]
        recs += B.barrier_records(res, c5, c6, Z, u_desc)
        return _Step(True, res.status, recs, {"h": hp}, res)

    def c4_record(self, step: _Step, u_desc: str) -> CertRecord:
        return self.B.record("C4", "C4", f"{{h >= 0}} is forward invariant under {u_desc}", step.result, "C4", {},
                             {"Z": step.values["Z"]})

    @robust
    def fixed_barrier_records(self, h: Poly) -> _Step:
        """C5/C6 for a fixed h (used when the last accepted pair came from a Z step)."""
        prog = self.B.program()
        c5 = self.B.avoidance(prog, h, h.degree())
        c6 = self.B.containment(prog, h, h.degree())
        if not c5 and c6 is None:
            return _Step(True, "optimal")
        res = self.B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        return _Step(True, res.status, self.B.barrier_records(res, c5, c6, Poly.zero(self.names), ""), result=res)

    # ------------------------------------------------------------ initial barrier
    def initial_barrier_guess(self, F: list[Poly]) -> list[Poly]:
        """Candidate h0: sublevel sets of the linearization's Lyapunov function that avoid the unsafe sets."""
        A = linear_part(F)
        from scipy.linalg import solve_continuous_lyapunov

        cands: list[Poly] = []
        if np.linalg.eigvals(A).real.max() >= 0:
            return cands
        Pl = solve_continuous_lyapunov(A.T, -np.eye(self.n))
        Pl = 0.5 * (Pl + Pl.T)
        W = Poly.zero(self.names)
        for i in range(self.n):
            for j in range(self.n):
                e = [0] * self.n
                e[i] += 1
                e[j] += 1
                W = W + Poly(self.names, np.array([e]), np.array([Pl[i, j]]))
        # largest level c with W >= c on every unsafe set (one SOS program)
        prog = self.B.program()
        c = prog.new_scalar("c", nonneg=True)
        for jset, S in enumerate(self.P.unsafe):
            expr = AffinePoly.from_poly(W) - c
            for k, pk in enumerate(S.polys):
                sk = self.B.sos_mult(prog, _even_floor(2 - pk.degree()), f"s{jset}_{k}")
                expr = expr - sk * pk
            prog.add_sos(expr, f"lvl{jset}")
        cv = prog.coef(c)
        prog.add_le(cv - 1e6)
        prog.minimize(-cv)
        res = self.B.solve(prog)
        if not res.ok:
            return cands
        cmax = res.scalar(c)
        if cmax <= 0:
            return cands
        level = 0.9 * cmax
        for _ in range(self.o.barrier_rounds + 2):
            cands.append(Poly.constant(self.names, 1.0) - W / level)
            level *= 0.35
        return cands

    def barrier(self, F: list[Poly], u_desc: str) -> tuple[list[tuple[Poly, Poly, list[CertRecord]]], list[str]]:
        """Barrier search B(u) for a fixed policy.

        Starts from a sublevel set of the linearization's Lyapunov function (Z from a Z step), or,
        when none is certified, from Prajna's convex form (Z = 0: dh/dt >= 0 everywhere), then
        enlarges the set by alternating h steps and Z steps.  Returns the certified
        ``(h, Z, certificates)`` of every round, smallest set first, and notes: the caller takes the
        largest set on which the evaluation holds with delta = 0.
        """
        notes: list[str] = []
        out: list[tuple[Poly, Poly, list[CertRecord]]] = []
        h: Poly | None = None
        Z: Poly | None = None
        z_start: _Step | None = None
        for cand in self.initial_barrier_guess(F):
            z_start = self.z_step(cand, F)
            if z_start.ok:
                h, Z = cand, z_start.values["Z"]
                break
        if h is not None and z_start is not None:
            fb = self.fixed_barrier_records(h)
            if fb.ok:
                out.append((h, Z, [self.c4_record(z_start, u_desc)] + fb.records))
            elif self.P.initial_set is not None:
                h, Z = self.grow_to_contain(F, h, Z, u_desc)
            hs = self.h_step(F, Z, h, u_desc)
            if hs.ok:
                h = hs.values["h"]
                out.append((h, Z, hs.records))
        if not out:
            Z = Poly.zero(self.names)
            hs = self.h_step(F, Z, None, u_desc)
            if not hs.ok:
                raise InfeasibleError(
                    f"no barrier certificate for {u_desc} at degree {self.deg.barrier}: neither a Lyapunov sublevel "
                    f"set nor the global form (Z = 0) satisfies C4/C5/C6 ({hs.status})",
                    condition="C4/C5/C6", suggestion="raise degrees.barrier, or start from a more conservative policy",
                )
            notes.append("initial barrier from the global form (Z = 0: dh/dt >= 0 everywhere)")
            h = hs.values["h"]
            out.append((h, Z, hs.records))
        # enlarge: alternate Z step (fix h) and h step (fix Z)
        area = safe_set_size(h, self.P) or 0.0
        for _ in range(self.o.barrier_rounds):
            zs = self.z_step(h, F)
            if not zs.ok:
                break
            hs = self.h_step(F, zs.values["Z"], h, u_desc)
            if not hs.ok:
                break
            area_new = safe_set_size(hs.values["h"], self.P) or 0.0
            if area_new <= area * (1 + 1e-2):
                break
            h, Z, area = hs.values["h"], zs.values["Z"], area_new
            out.append((h, Z, hs.records))
        return out, notes

    def grow_to_contain(self, F: list[Poly], h: Poly, Z: Poly, u_desc: str) -> tuple[Poly, Poly]:
        """Enlarge an invariant set that avoids the unsafe sets (C4, C5 only) until it can hold X0."""
        for _ in range(self.o.barrier_rounds):
            hs = self.h_step(F, Z, h, u_desc, contain=False)
            if not hs.ok:
                break
            h = hs.values["h"]
            if self.fixed_barrier_records(h).ok:
                break
            zs = self.z_step(h, F)
            if not zs.ok:
                break
            Z = zs.values["Z"]
        return h, Z

    # ------------------------------------------------------------ evaluation
    def value_degree(self, F: list[Poly], u: list[Poly]) -> int:
        """Degree of V: the requested one, lowered by one when that makes C2's degree odd.

        An odd top degree of C2 must cancel exactly, which a floating-point solution cannot do.
        """
        d = self.deg.value

        def c2_degree(dv: int) -> int:
            return max(dv - 1 + max(p.degree() for p in F), 2 * max((p.degree() for p in u), default=0),
                       self.P.q.degree())

        if c2_degree(d) % 2 and d > 2 and c2_degree(d - 1) % 2 == 0:
            return d - 1
        return d

    @robust
    def evaluate(self, u: list[Poly], h: Poly, V_prev: Poly | None, allow_delta: bool, use_c3: bool = True) -> _Step:
        """E(u, h): min int_Omega V (+ K_delta delta^2) s.t. C1, C2 (on {h >= 0}), C3."""
        P, B, o = self.P, self.B, self.o
        F = B.closed_loop(u)
        prog = self.B.program()
        V = prog.new_poly(_mons(self.n, 2, self.value_degree(F, u)), "V")
        e1 = V - _sq_norm(self.names, P.c1_weights()) * o.eps_V
        rest = AffinePoly.from_poly(-P.q - B.uRu(u))
        prog.add_sos(e1, "C1", B.margin(rest, floor=0.0))
        e2 = -V.lie(F) + rest
        delta = None
        if allow_delta:
            delta = prog.new_scalar("delta", nonneg=True)
            e2 = e2 + delta
        mults2: dict[str, str] = {}
        localized = o.localize and not self.trivial
        if localized:
            d2 = max(e2.degree(), 0)
            sP = B.sos_mult(prog, B.mdeg(d2, h.degree()), "C2_sigma_P", vanish=True)
            e2 = e2 - sP * h
            mults2["sigma_P"] = "C2_sigma_P"
        prog.add_sos(e2, "C2", B.margin(rest, floor=0.0))
        mults3: dict[str, str] = {}
        use_c3 = use_c3 and V_prev is not None and o.monotone != "off"
        if use_c3:
            e3 = AffinePoly.from_poly(V_prev) - V
            if o.monotone == "local" and not self.trivial:
                sM = B.sos_mult(prog, B.mdeg(self.deg.value, h.degree()), "C3_sigma_M", vanish=True)
                e3 = e3 - sM * h
                mults3["sigma_M"] = "C3_sigma_M"
            prog.add_sos(e3, "C3", 0.0)
        w = self.moments(V.exps)
        scale = abs(self.int_box(V_prev)) if V_prev is not None else float(w @ np.ones(len(w)))
        scale = scale if scale > 0 else 1.0
        squares = [prog.coef(delta) * math.sqrt(o.K_delta / scale)] if delta is not None else []
        prog.minimize(prog.linear(V, w) / scale, squares)
        res = B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        Vp = _clean(res.value(V))
        dval = max(res.scalar(delta), 0.0) if delta is not None else 0.0
        region = "on {h >= 0}" if localized else "everywhere"
        recs = [
            B.record("C1", "C1", "V is positive definite: V >= eps_V |x|^2", res, "C1", {}, {"eps_V": o.eps_V}),
            B.record("C2", "C2", f"dV/dt <= -q - u'Ru + delta {region} (delta = {dval:.3g})", res, "C2", mults2,
                     {"delta": dval}),
        ]
        if use_c3:
            where = "on {h >= 0}" if mults3 else "everywhere"
            recs.append(B.record("C3", "C3", f"V <= V_prev {where}", res, "C3", mults3, {}))
        return _Step(True, res.status, recs, {"V": Vp, "delta": dval}, res)

    def evaluate_monotone(self, u: list[Poly], h: Poly, V_prev: Poly | None, allow_delta: bool) -> _Step:
        """E(u, h) with C3; when C3 makes it infeasible, without C3 (and say so)."""
        st = self.evaluate(u, h, V_prev, allow_delta)
        if st.ok or V_prev is None or self.o.monotone == "off":
            return st
        st2 = self.evaluate(u, h, V_prev, allow_delta, use_c3=False)
        if st2.ok:
            st2.values.setdefault("notes", []).append(
                f"C3 (V <= V_prev) infeasible ({st.status}): evaluated without the monotonicity constraint")
        return st2

    # ------------------------------------------------------------ improvement
    def performance_policy(self, V: Poly) -> list[Poly]:
        """u^p = -1/2 R^-1 (dV/dx g)'."""
        P = self.P
        grad = V.gradient()
        LgV = []
        for j in range(P.m):
            acc = Poly.zero(self.names)
            for i in range(self.n):
                if P.g[i][j].nterms and grad[i].nterms:
                    acc = acc + grad[i] * P.g[i][j]
            LgV.append(acc)
        Rinv = np.linalg.inv(P.R)
        up = []
        for a in range(P.m):
            acc = Poly.zero(self.names)
            for b in range(P.m):
                if Rinv[a, b] != 0 and LgV[b].nterms:
                    acc = acc + LgV[b] * (-0.5 * Rinv[a, b])
            up.append(_clean(acc))
        return up

    def improve(self, V: Poly, h: Poly) -> list[tuple[list[Poly], list[Poly], Poly, Poly, list[CertRecord], float]]:
        """Step 2: alternate 2.1 (u_safe, Z | h) and 2.2 (h | u_safe, Z).

        Returns the certified (policy, u_safe, h, Z, barrier certificates, intervention) pairs, the latest last.
        """
        up = self.performance_policy(V)
        if self.trivial:
            zero = [Poly.zero(self.names) for _ in up]
            return [(up, zero, h, Poly.zero(self.names), [], 0.0)]
        Fp = self.P.closed_loop(up)
        out = []
        prev_int = None
        for _ in range(max(1, self.o.alternation_rounds)):
            st = self.z_step(h, Fp, g_free=True)
            if not st.ok:
                break
            us, Z, inter = st.values["u_safe"], st.values["Z"], st.values["intervention"]
            u = [_clean(a + b) for a, b in zip(up, us)]
            F = self.P.closed_loop(u)
            c4 = self.c4_record(st, "u")
            fixed = self.fixed_barrier_records(h)
            if fixed.ok:
                out.append((u, us, h, Z, [c4] + fixed.records, inter))
            hs = self.h_step(F, Z, h, "u")
            if not hs.ok:
                break
            h = hs.values["h"]
            out.append((u, us, h, Z, hs.records, inter))
            if prev_int is not None and abs(prev_int - inter) <= self.o.tolerance * max(abs(prev_int), 1e-12):
                break
            prev_int = inter
        return out

    # ------------------------------------------------------------ Algorithm 1
    def run(self, accept: Accept | None = None) -> SynthesisResult:
        """Algorithm 1: certify u0 (step 0), then improve and evaluate until int V stops improving.

        ``accept(it)`` is asked about every iterate before it is kept (the pipeline verifies it
        exactly); a rejected candidate counts as a failed step, and the algorithm falls back.
        """
        self._accept = accept or (lambda _it: True)
        self._iterates: list[Iterate] = []
        self._notes: list[str] = []
        self._stop_reason = ""
        if self.P.m == 0:
            return self._autonomous()
        u0, source = self.P.initial_policy, "given"
        if u0 is None:
            u0, source = lqr_policy(self.P), "lqr"
            self._notes.append("no initial_policy given: started from the LQR policy of the linearization")
        eig = np.linalg.eigvals(linear_part(self.P.closed_loop(u0)))
        if eig.real.max() >= 0:
            exc = InfeasibleError(
                "the initial policy does not stabilize the linearization at the origin (closed-loop eigenvalues "
                + ", ".join(f"{complex(e).real:.3g}{complex(e).imag:+.3g}j" if abs(e.imag) > 1e-12 else f"{e.real:.3g}"
                            for e in eig) + "): C2 cannot hold near the origin with delta = 0; safepi needs a "
                "stabilizing initial policy",
                condition="C2", suggestion="give a stabilizing initial_policy, or omit it to start from LQR")
            return self._result("failed", str(exc), source, exc)
        failure = self._certify_initial(u0)
        if failure is not None:
            return self._result("failed", str(failure), source, failure)
        message = f"stopped at max_iterations = {self.o.max_iterations}"
        for i in range(1, self.o.max_iterations + 1):
            prev = self._iterates[-1]
            try:
                it = self._iteration(i, prev)
            except InfeasibleError as exc:
                return self._result("failed", str(exc), source, exc)
            if it is None:
                message = f"converged after {i - 1} iterations ({self._stop_reason})"
                break
            if abs(prev.int_V - it.int_V) <= self.o.tolerance * abs(prev.int_V):
                message = f"converged after {i} iterations (relative change of int V below {self.o.tolerance:g})"
                break
        if self._iterates[-1].delta > 0:
            return self._result("no_cost_bound", message + f"; final delta = {self._iterates[-1].delta:.3g} > 0: "
                                "no cost bound", source)
        return self._result("certified", message, source)

    def _result(self, status: str, message: str, source: str, failure: InfeasibleError | None = None) -> SynthesisResult:
        return SynthesisResult(self._iterates, status, message, self._notes, source, failure)

    def _emit(self, it: Iterate) -> bool:
        """Keep an iterate if ``accept`` does (it is then reported as progress)."""
        if not self._accept(it):
            return False
        self._iterates.append(it)
        self.progress({
            "iteration": it.index, "int_V": it.int_V, "delta": it.delta, "intervention": it.intervention,
            "safe_area": it.safe_area, "time": sum(it.times.values()),
        })
        return True

    def _autonomous(self) -> SynthesisResult:
        """No inputs: only the barrier of the autonomous dynamics."""
        t0 = time.perf_counter()
        if self.trivial:
            cands, notes = [(self.trivial_h(), Poly.zero(self.names), [])], ["no unsafe sets: h = 1"]
        else:
            try:
                cands, notes = self.barrier(list(self.P.f), "the autonomous dynamics")
            except InfeasibleError as exc:
                return self._result("failed", str(exc), "none", exc)
        for h, Z, recs in reversed(cands):
            it = Iterate(0, None, h, Z, None, 0.0, None, None, safe_set_size(h, self.P), recs, notes=notes,
                         times={"total": time.perf_counter() - t0})
            if self._emit(it):
                return self._result("certified", "barrier certified for the autonomous system", "none")
        exc = InfeasibleError("no barrier candidate passed exact verification", condition="C4/C5/C6",
                              suggestion="raise degrees.barrier")
        return self._result("failed", str(exc), "none", exc)

    def _certify_initial(self, u0: list[Poly]) -> InfeasibleError | None:
        """Step 0: barrier B(u0), then evaluation E(u0, h0) on the largest set where delta = 0 works."""
        t0 = time.perf_counter()
        try:
            if self.trivial:
                bcands, bn = [(self.trivial_h(), Poly.zero(self.names), [])], ["no unsafe sets: h = 1, C2/C4 global"]
            else:
                bcands, bn = self.barrier(self.P.closed_loop(u0), "u0")
        except InfeasibleError as exc:
            return exc
        attempts = [(c, False) for c in reversed(bcands)] + [(bcands[0], True)]
        status = "infeasible"
        for (h, Z, brecs), relax in attempts:
            ev = self.evaluate(u0, h, None, allow_delta=relax)
            status = ev.status
            if ev.ok and relax:
                ev.values.setdefault("notes", []).append(
                    f"C2 infeasible with delta = 0 on every certified safe set; relaxed: delta = "
                    f"{ev.values['delta']:.3g} (no cost bound)")
            if not ev.ok:
                continue
            V = ev.values["V"]
            it = Iterate(0, u0, h, Z, V, ev.values["delta"], self.int_box(V), None, safe_set_size(h, self.P),
                         brecs + ev.records, None, bn + ev.values.get("notes", []), {"total": time.perf_counter() - t0})
            if self._emit(it):
                return None
            status = "rejected by the exact verifier"
        return InfeasibleError(f"C2 (performance) infeasible for the initial policy even with delta > 0 ({status})",
                               condition="C2", suggestion="raise degrees.value (and the multiplier degree)")

    def _iteration(self, i: int, prev: Iterate) -> Iterate | None:
        """Steps 1-2 once: improvement candidates, then the evaluation of the first that certifies.

        Returns the kept iterate, or None when the best certified candidate does not improve int V.
        """
        t1 = time.perf_counter()
        V, h = prev.V, prev.h
        cands = self.improve(V, h)
        if not cands:
            up = self.performance_policy(V)
            if max((a - b).degree() for a, b in zip(prev.policy, up)) <= self.deg.safe_input:
                # the previous policy is a feasible point of this step (u_safe = u_prev - u^p with the previous
                # h and Z): the failure is numerical, and the previous iterate is the best certified policy
                self._stop_reason = (f"iteration {i}: the improvement step (C4 with u_safe of degree "
                                     f"{self.deg.safe_input}) failed numerically; the last certified iterate stands")
                return None
            raise InfeasibleError(
                f"iteration {i}: policy improvement infeasible (C4 with u_safe of degree {self.deg.safe_input}); "
                f"kept the {len(self._iterates)} certified iterate(s)",
                condition="C4", suggestion="raise degrees.safe_input or degrees.barrier")
        # the largest safe set first with delta = 0; then delta > 0 on the last candidate
        attempts = [(c, False) for c in reversed(cands)] + [(cands[-1], True)]
        status = "infeasible"
        for (u, us, hc, Zc, recs, inter), relax in attempts:
            ev = self.evaluate_monotone(u, hc, V, allow_delta=relax)
            status = ev.status
            if not ev.ok:
                continue
            if relax:
                ev.values.setdefault("notes", []).append(
                    f"C2 infeasible with delta = 0 for every candidate; relaxed: delta = {ev.values['delta']:.3g} "
                    "(no cost bound)")
            Vn = ev.values["V"]
            int_new = self.int_box(Vn)
            if int_new > prev.int_V and ev.values["delta"] <= prev.delta:
                # no improvement (C3 had to be dropped and the bound got worse): keep prev
                self._stop_reason = f"iteration {i} did not improve int V"
                return None
            if ev.values["delta"] > 0 and prev.delta == 0:
                self._stop_reason = f"iteration {i} would need delta > 0: kept the last iterate with a cost bound"
                return None
            it = Iterate(i, u, hc, Zc, Vn, ev.values["delta"], int_new, inter, safe_set_size(hc, self.P),
                         recs + ev.records, us, ev.values.get("notes", []), {"total": time.perf_counter() - t1})
            if self._emit(it):
                return it
            status = "rejected by the exact verifier"
        raise InfeasibleError(
            f"iteration {i}: policy evaluation failed even with delta > 0 ({status}); "
            f"kept the {len(self._iterates)} certified iterate(s)",
            condition="C2", suggestion="raise degrees.value")


def lqr_policy(problem: Problem) -> list[Poly]:
    """LQR of the linearization at the origin (q's quadratic part as the state weight)."""
    from scipy.linalg import solve_continuous_are

    n, m = problem.n, problem.m
    A = linear_part(problem.f)
    zero = np.zeros(n)
    Bm = np.array([[float(problem.g[i][j].evaluate(zero)) for j in range(m)] for i in range(n)]).reshape(n, m)
    Hq, _, _ = quadratic_part(problem.q)
    Qw = Hq + 1e-6 * np.eye(n)
    try:
        Pr = solve_continuous_are(A, Bm, Qw, problem.R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InfeasibleError(f"the linearization is not stabilizable ({exc}); give an initial_policy",
                              condition="initial policy") from None
    K = np.linalg.solve(problem.R, Bm.T @ Pr)
    names = problem.states
    return [Poly(names, np.eye(n, dtype=np.int64), -K[j]) for j in range(m)]
