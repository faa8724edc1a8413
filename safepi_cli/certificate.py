"""The certificates C1..C7 of DESIGN.md section 2 and their records.

Each certificate kind is one small class whose docstring states the identity it proves
and whose :meth:`polynomial` rebuilds, from the problem and the stored iterate, the
polynomial that must be SOS.  With exact inputs (``Poly.exact()``) the rebuild is exact:
this is what :mod:`safepi_cli.verify` recomputes instead of trusting a stored field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .poly import Poly, affine_field, lie_derivative, quadratic_form
from .sos import GramRecord, gram_poly


@dataclass
class Context:
    """Everything a certificate identity refers to (exact or float polynomials).

    ``F`` is the closed-loop vector field ``f + g u``; ``uRu`` is ``u' R u``; ``V_prev``, ``h_prev`` belong to
    the previous iterate.
    """

    names: tuple[str, ...]
    F: list[Poly] | None = None
    q: Poly | None = None
    uRu: Poly | None = None
    V: Poly | None = None
    V_prev: Poly | None = None
    h: Poly | None = None
    h_prev: Poly | None = None  # the previous iterate's barrier (C3 localized to where both safe sets overlap)
    Z: Poly | None = None
    delta: Any = 0
    eps_V: Any = 0
    eps_h: Any = 0
    unsafe: list[list[Poly]] = field(default_factory=list)
    initial: list[Poly] = field(default_factory=list)
    policy: list[Poly] | None = None
    bounds: dict[int, tuple[Any, Any]] = field(default_factory=dict)  # input index -> (lo, hi), C7


@dataclass
class CertRecord:
    """A solved certificate: its kind, the SOS term and the multipliers with Gram matrices."""

    kind: str
    name: str
    claim: str
    sos: GramRecord
    multipliers: dict[str, GramRecord] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.data["names"])


def exact_matrix(Q: np.ndarray) -> np.ndarray:
    """The symmetric part of a float matrix, in exact rationals (every float is a binary rational)."""
    from fractions import Fraction

    Q = np.asarray(Q, dtype=float)
    F = np.empty(Q.shape, dtype=object)
    if Q.ndim == 2 and Q.shape[0] == Q.shape[1] and np.array_equal(Q, Q.T):  # (F + F') / 2 = F, exactly
        iu = np.triu_indices(Q.shape[0])
        F[iu] = [Fraction(v) for v in Q[iu].tolist()]
        F.T[iu] = F[iu]  # the same (immutable) rationals below the diagonal
        return F
    F.flat[:] = [Fraction(v) for v in Q.ravel().tolist()]
    return (F + F.T) / 2


def _mult(rec: CertRecord, key: str, exact: bool, names: tuple[str, ...]) -> Poly:
    if key not in rec.multipliers:
        return Poly.zero(names, exact)
    out = Poly.zero(names, exact)
    for basis, gram in rec.multipliers[key].blocks():  # a multi-term multiplier: the sum of its terms
        if basis.shape[0]:
            out = out + gram_poly(basis, exact_matrix(gram) if exact else gram, names)
    return out


class Certificate:
    """Base class: ``polynomial(ctx, rec)`` must be SOS; multipliers must be PSD."""

    kind = ""
    title = ""

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:  # pragma: no cover
        raise NotImplementedError


class C1Value(Certificate):
    """C1 value: ``V - eps_V |x|^2 = m' Q m`` with ``Q >= 0`` and ``V(0) = 0``.

    Proves V positive definite (``V(x) >= eps_V |x|^2``).
    """

    kind, title = "C1", "value"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        sq = Poly.zero(ctx.names, exact)
        for j in range(len(ctx.names)):
            xj = Poly.variable(ctx.names, ctx.names[j])
            sq = sq + xj * xj
        return ctx.V - sq * ctx.eps_V


class C2Performance(Certificate):
    """C2 performance: ``-dV/dx (f + g u) - q - u'Ru + delta - sigma_P h = m' Q m``, sigma_P SOS.

    Proves ``dV/dt <= -q - u'Ru + delta`` on ``{h >= 0}``; with delta = 0 and C4, C1:
    ``J(x0, u) <= V(x0)`` for every x0 in the safe set.  Without unsafe sets sigma_P = 0 (global).
    """

    kind, title = "C2", "performance"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        p = -lie_derivative(ctx.V, ctx.F) - ctx.q - ctx.uRu + ctx.delta
        if "sigma_P" in rec.multipliers:
            p = p - _mult(rec, "sigma_P", exact, ctx.names) * ctx.h
        return p


class C3Improvement(Certificate):
    """C3 improvement: ``V_prev - V - sigma_M h - sigma_N h_prev = m' Q m``, sigma_M, sigma_N SOS (absent: 0).

    Proves ``V <= V_prev`` everywhere (no multiplier), on ``{h >= 0}`` (sigma_M), or on
    ``{h >= 0, h_prev >= 0}`` (sigma_N too): the set where both the new and the previous cost bound are
    proven.  ``h_prev`` is the previous iterate's barrier (``ctx.h_prev``), never a polynomial stored with C3.
    """

    kind, title = "C3", "improvement"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        p = ctx.V_prev - ctx.V
        if "sigma_M" in rec.multipliers:
            p = p - _mult(rec, "sigma_M", exact, ctx.names) * ctx.h
        if "sigma_N" in rec.multipliers:
            p = p - _mult(rec, "sigma_N", exact, ctx.names) * ctx.h_prev
        return p


class C4Invariance(Certificate):
    """C4 invariance: ``dh/dx (f + g u) + Z h = m' Q m`` with Z ANY polynomial.

    Along trajectories ``dh/dt >= -Z h``, so ``h exp(int Z)`` is non-decreasing and
    ``{h >= 0}`` is forward invariant under u (comparison lemma).
    """

    kind, title = "C4", "invariance"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        return lie_derivative(ctx.h, ctx.F) + ctx.Z * ctx.h


def generators(polys: list[Poly] | tuple[Poly, ...]) -> list[Poly]:
    """The S-procedure generators of ``{p_k >= 0}``: each ``p_k``, then each product ``p_i p_j`` (i < j).

    Products are nonnegative on the set too; they are what lets a concave h be bounded below on a box.
    Multiplier ``s{k}`` of C5/C6 belongs to generator k; a missing multiplier is zero.
    """
    out = list(polys)
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            out.append(polys[i] * polys[j])
    return out


class C5Avoidance(Certificate):
    """C5 avoidance of unsafe set j: ``-h - eps_h - sum_k s_k g_k = m' Q m``, s_k SOS, g_k the generators.

    On ``X_u^j = {p_jk >= 0}`` every generator is >= 0, so ``h <= -eps_h < 0``: the safe set avoids X_u^j.
    """

    kind, title = "C5", "avoidance"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        j = int(rec.data["set"])
        p = -ctx.h - ctx.eps_h
        for k, gk in enumerate(generators(ctx.unsafe[j])):
            if f"s{k}" in rec.multipliers:
                p = p - _mult(rec, f"s{k}", exact, ctx.names) * gk
        return p


class C6Containment(Certificate):
    """C6 containment: ``h - sum_k s_k g_k = m' Q m`` (g_k the generators of X_0), s_k SOS, and ``h(0) > 0``.

    Proves the initial set ``X_0 = {p_0k >= 0}`` lies in ``{h >= 0}`` (and the origin with h(0) > 0).
    """

    kind, title = "C6", "containment"

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        p = ctx.h
        for k, gk in enumerate(generators(ctx.initial)):
            if f"s{k}" in rec.multipliers:
                p = p - _mult(rec, f"s{k}", exact, ctx.names) * gk
        return p


class C7InputBound(Certificate):
    """C7 input bound of input j, one side: ``hi_j - u_j - s h = m' Q m`` (side ``hi``) or
    ``u_j - lo_j - s h = m' Q m`` (side ``lo``), s SOS.

    On ``S = {h >= 0}`` the term ``s h`` is >= 0, so ``u_j(x) <= hi_j`` (resp. ``u_j(x) >= lo_j``) for every
    x in S.  With C4 every trajectory from S stays in S: the applied input never leaves its bounds and never
    saturates.  The bound is the problem's (``ctx.bounds``), never a number stored with the certificate.
    """

    kind, title = "C7", "input bound"
    SIDES = ("lo", "hi")

    @classmethod
    def polynomial(cls, ctx: Context, rec: CertRecord, exact: bool = True) -> Poly:
        j, side = int(rec.data["input"]), rec.data["side"]
        lo, hi = ctx.bounds[j]
        u = ctx.policy[j]
        p = (hi - u) if side == "hi" else (u - lo)
        if "s" in rec.multipliers:
            p = p - _mult(rec, "s", exact, ctx.names) * ctx.h
        return p

    @staticmethod
    def name(j: int, side: str) -> str:
        return f"C7_{j}_{side}"

    @staticmethod
    def statement(u: str, side: str, lo: float, hi: float) -> str:
        """What one side proves, for input ``u``: ``u(x) <= hi`` (or ``>= lo``) on ``{h >= 0}``."""
        return f"{u}(x) <= {hi:g} on {{h >= 0}}" if side == "hi" else f"{u}(x) >= {lo:g} on {{h >= 0}}"


KINDS: dict[str, type[Certificate]] = {
    c.kind: c for c in (C1Value, C2Performance, C3Improvement, C4Invariance, C5Avoidance, C6Containment,
                        C7InputBound)
}


def closed_loop_context(problem: Any, policy: list[Poly] | None, exact: bool) -> tuple[list[Poly], Poly | None]:
    """``F = f + g u`` and ``u' R u`` for a problem (exact when asked)."""

    def cv(p: Poly) -> Poly:
        return p.exact() if exact else p

    f = [cv(p) for p in problem.f]
    if not policy:
        return f, None
    u = [cv(p) for p in policy]
    F = affine_field(f, [[cv(gij) for gij in row] for row in problem.g], u)
    if exact:
        from fractions import Fraction

        R = [[Fraction(float(problem.R[a, b])) for b in range(problem.m)] for a in range(problem.m)]
    else:
        R = problem.R
    return F, quadratic_form(u, R)
