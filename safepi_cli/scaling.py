"""Exact state scaling ``x = D z`` with ``D`` a diagonal of powers of two.

Badly scaled problems (a domain of [-0.5, 0.5] x [-10, 10], say) are solved in ``z`` and every
polynomial and Gram matrix is mapped back to ``x`` before it is verified and written.  Because
every factor is a power of two, the maps are exact in binary floating point: a certificate
``p_z = m(z)' Q_z m(z)`` becomes ``p_x = m(x)' (S Q_z S) m(x)`` with ``S = diag(d^-e)``, the same
identity in the original coordinates.  The synthesis itself knows nothing of this.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .certificate import CertRecord
from .poly import Poly
from .sos import GramRecord
from .spec import Problem, SemiSet
from .synthesis import Iterate


def _pow2(v: float) -> float:
    return 2.0 ** round(math.log2(v)) if v > 0 else 1.0


@dataclass(frozen=True)
class Scaling:
    """``x = diag(d) z``; every ``d_i`` is a power of two."""

    d: tuple[float, ...]

    @classmethod
    def for_problem(cls, problem: Problem) -> Scaling:
        """Balance the domain's half-widths (powers of two, the widest state unscaled; identity when off).

        Only the ratios matter for conditioning: an overall factor would only shrink the cost and its
        margins against the solver's absolute tolerances (measured: it hurt gadp_fault_tolerant).
        """
        if not problem.options.scale_states:
            return cls(tuple(1.0 for _ in problem.states))
        half = [_pow2(max(abs(a), abs(b))) for a, b in problem.domain]
        top = max(half)
        return cls(tuple(v / top for v in half))

    @property
    def identity(self) -> bool:
        return all(v == 1.0 for v in self.d)

    def _factors(self, exps: np.ndarray, sign: int) -> np.ndarray:
        return np.prod(np.array(self.d)[None, :] ** (sign * exps), axis=1) if exps.size else np.ones(exps.shape[0])

    def to_z(self, p: Poly) -> Poly:
        """``p(D z)``."""
        return Poly(p.names, p.exps, p.coefs * self._factors(p.exps, 1), canonical=True)

    def to_x(self, p: Poly | None) -> Poly | None:
        """``p(D^-1 x)``."""
        if p is None:
            return None
        return Poly(p.names, p.exps, p.coefs * self._factors(p.exps, -1), canonical=True)

    def gram_to_x(self, g: GramRecord) -> GramRecord:
        if g.terms:
            terms = [self.gram_to_x(t) for t in g.terms]
            min_eig = min(t.min_eig for t in terms)
            return GramRecord.of_terms(g.name, terms, residual=g.residual, min_eig=min_eig, margin=g.margin,
                                       projected_min_eig=min_eig, poly=self.to_x(g.poly))
        s = self._factors(g.basis, -1)
        Q = g.gram * np.outer(s, s)
        min_eig = float(np.linalg.eigvalsh(Q).min()) if Q.size else 0.0
        return GramRecord(g.name, g.basis, Q, g.residual, min_eig, g.margin, min_eig, self.to_x(g.poly))

    # ------------------------------------------------------------ problem → z
    def problem_to_z(self, P: Problem) -> Problem:
        """The same problem in the coordinates ``z = D^-1 x``."""
        inv = [1.0 / v for v in self.d]
        f = [self.to_z(fi) * inv[i] for i, fi in enumerate(P.f)]
        g = [[self.to_z(gij) * inv[i] for gij in row] for i, row in enumerate(P.g)]

        def sset(S: SemiSet | None) -> SemiSet | None:
            return None if S is None else SemiSet(tuple(self.to_z(p) for p in S.polys), S.text)

        return dataclasses.replace(
            P, f=f, g=g,
            q=self.to_z(P.q) if P.q is not None else None,
            unsafe=[sset(S) for S in P.unsafe],
            initial_set=sset(P.initial_set),
            initial_policy=None if P.initial_policy is None else [self.to_z(u) for u in P.initial_policy],
            domain=[(a / v, b / v) for (a, b), v in zip(P.domain, self.d)],
            state_scale=self.d,
        )

    # ------------------------------------------------------------ iterate → x
    def iterate_to_x(self, it: Iterate) -> Iterate:
        """An iterate solved in z, with every polynomial and Gram matrix mapped back to x (exactly)."""
        if self.identity:
            return dataclasses.replace(it, certificates=list(it.certificates), notes=list(it.notes))
        certs = []
        for c in it.certificates:
            data = {k: (self.to_x(v) if isinstance(v, Poly) else v) for k, v in c.data.items()}
            certs.append(CertRecord(c.kind, c.name, c.claim, self.gram_to_x(c.sos),
                                    {k: self.gram_to_x(g) for k, g in c.multipliers.items()}, data, c.solver))
        return dataclasses.replace(
            it,
            policy=None if it.policy is None else [self.to_x(u) for u in it.policy],
            h=self.to_x(it.h), Z=self.to_x(it.Z), V=self.to_x(it.V),
            u_safe=None if it.u_safe is None else [self.to_x(u) for u in it.u_safe],
            certificates=certs, notes=list(it.notes),
        )
