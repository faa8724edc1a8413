"""Improvement step of Algorithm 1: u^p = -1/2 R^-1 (dV/dx g)', then the 2.1 / 2.2 alternation."""

from __future__ import annotations

import numpy as np

from .barrier_step import BarrierStep
from .certificate import CertRecord
from .errors import InfeasibleError
from .formulation import _clean, _sound, _Step
from .poly import Poly

NEGLIGIBLE = 1e-6  # an intervention below this fraction of int ||u^p||_R^2 is dropped when u^p alone certifies
#: with input bounds, step 2.1 first tries the safe set scaled by these factors (about the origin): u_safe that
#: minimizes the intervention makes C7 tight on the boundary of the fixed set, which leaves step 2.2 no room
GROWTH = (1.4, 1.2)


def dilate(h: Poly, rho: float) -> Poly:
    """``h(x / rho)``: the set {h >= 0} scaled by rho about the origin."""
    return Poly(h.names, h.exps, h.coefs * float(rho) ** -h.exps.sum(axis=1).astype(float), canonical=True)


class ImprovementStep(BarrierStep):
    """Policy improvement: the performance policy and the safe correction that keeps {h >= 0} invariant."""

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

        With input bounds, 2.1 chooses u_safe and the multipliers of C7 with Z, so that C4 and C7 hold for
        u^p + u_safe (linear in u_safe for fixed h); 2.2 keeps those multipliers fixed, as it keeps Z.

        Returns the certified (policy, u_safe, h, Z, barrier certificates, intervention) pairs, the latest last.
        """
        up = self.performance_policy(V)
        self.improve_failure: _Step | None = None
        if self.trivial:
            zero = [Poly.zero(self.names) for _ in up]
            return [(up, zero, h, Poly.zero(self.names), [], 0.0)]
        Fp = self.P.closed_loop(up)
        out = []
        # candidates with u_safe = 0 (tried after the alternation's): u^p on the same set, or with a barrier of its own
        extra: list[tuple[list[Poly], list[Poly], Poly, Poly, list[CertRecord], float]] = []
        own = False
        prev_int = None
        for _ in range(max(1, self.o.alternation_rounds)):
            st, h = self._grown_step(h, Fp, up)
            if not st.ok:
                self.improve_failure = st
                break
            us, Z, inter = st.values["u_safe"], st.values["Z"], st.values["intervention"]
            if inter <= NEGLIGIBLE * max(self.int_box(self.B.uRu(up)), 1e-300):
                # a negligible correction raises the policy's degree (and C2's, where its tiny top-degree part
                # can leave no interior): offer u^p itself too
                z0 = self.z_step(h, Fp, u=up)
                fixed0 = self.fixed_barrier_records(h) if z0.ok else None
                if z0.ok and fixed0.ok:
                    zero = [Poly.zero(self.names) for _ in up]
                    extra.append((up, zero, h, z0.values["Z"], self.z_records(z0, "u") + fixed0.records, 0.0))
                else:
                    own = True
            u = [_clean(a + b) for a, b in zip(up, us)]
            F = self.P.closed_loop(u)
            zrecs = self.z_records(st, "u")
            fixed = self.fixed_barrier_records(h)
            if fixed.ok:
                out.append((u, us, h, Z, zrecs + fixed.records, inter))
            hs = self.h_step(F, Z, h, "u", u=u, s7=st.values["s7"])
            if not hs.ok:
                break
            h = hs.values["h"]
            out.append((u, us, h, Z, hs.records, inter))
            if prev_int is not None and abs(prev_int - inter) <= self.o.tolerance * max(abs(prev_int), 1e-12):
                break
            prev_int = inter
        if own or not out:
            # u_safe = 0 is a feasible choice of step 2.1 whenever some barrier certifies u^p itself: search one
            # (Lyapunov sublevel sets, constant-Z seeds) rather than stop on a boundary optimum of 2.1
            extra = self._barrier_of(up, Fp) + extra
        return extra + out

    def _grown_step(self, h: Poly, Fp: list[Poly], up: list[Poly]) -> tuple[_Step, Poly]:
        """Step 2.1 on the largest of the sets {h(x / rho) >= 0}, rho in :data:`GROWTH`, where it holds with
        C5/C6 (input bounds only; u_safe without a linear part there, so that u keeps the linearization of u^p,
        which the evaluation needs); else on {h >= 0} itself."""
        if self.P.input_bounds and self.deg.safe_input >= 2:
            for rho in GROWTH:
                hg = dilate(h, rho)
                # one attempt, without the retries of `robust` (an optional step: a miss costs one solve)
                st = BarrierStep.z_step.__wrapped__(self, hg, Fp, g_free=True, u=up, keep_linear=True)
                if st.ok and st.result is not None and _sound(st.result) and self.fixed_barrier_records(hg).ok:
                    return st, hg
        return self.z_step(h, Fp, g_free=True, u=up), h

    def _barrier_of(self, up: list[Poly], Fp: list[Poly]) -> list[tuple[list[Poly], list[Poly], Poly, Poly,
                                                                         list[CertRecord], float]]:
        """Candidates with u_safe = 0: the barrier search B(u^p) for the performance policy itself."""
        zero = [Poly.zero(self.names) for _ in up]
        try:
            cands, _notes = self.barrier(Fp, "u", u=up)
        except InfeasibleError:
            return []
        return [(up, zero, hh, ZZ, recs, 0.0) for hh, ZZ, recs in cands]

