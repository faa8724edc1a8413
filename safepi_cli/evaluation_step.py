"""Evaluation step E(u, h) of Algorithm 1: min int_Omega V (+ K_delta delta^2) s.t. C1, C2, C3."""

from __future__ import annotations

import math

import numpy as np

from .formulation import StepContext, _clean, _mons, _sq_norm, _Step, describe, robust
from .poly import Poly
from .sos import AffinePoly


class EvaluationStep(StepContext):
    """E(u, h): the value of a fixed policy, certified by C1, C2 (on {h >= 0} when localized) and C3."""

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
    def evaluate(self, u: list[Poly], h: Poly, V_prev: Poly | None, allow_delta: bool, use_c3: bool = True,
                 h_prev: Poly | None = None) -> _Step:
        """E(u, h): min int_Omega V (+ K_delta delta^2) s.t. C1, C2 (on {h >= 0}), C3.

        C3 localized (``monotone: local``) holds on ``{h >= 0, h_prev >= 0}``, the set where both the new and
        the previous cost bound are proven: ``V_prev - V - sigma_M h - sigma_N h_prev`` is SOS.  ``h_prev`` is
        the previous iterate's barrier (None: on {h >= 0} only).
        """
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
        notes: list[str] = []
        localized = o.localize and not self.trivial
        d2 = max(e2.degree(), 0)
        if localized and B.mdeg(d2, h.degree()) < 2:
            # sigma_P must vanish at the origin (at x = 0, C2 reads delta - sigma_P(0) h(0)): a constant
            # multiplier would force delta > 0, so without room for a quadratic one C2 is global
            localized = False
            notes.append(f"C2 global: degree {d2} leaves no room for a multiplier sigma_P that vanishes at the origin")
        if localized:
            sP = B.sos_mult(prog, B.mdeg(d2, h.degree()), "C2_sigma_P", vanish=True)
            e2 = e2 - sP * h
            mults2["sigma_P"] = "C2_sigma_P"
        prog.add_sos(e2, "C2", B.margin(rest, floor=0.0))
        mults3: dict[str, str] = {}
        use_c3 = use_c3 and V_prev is not None and o.monotone != "off"
        if use_c3:
            e3 = AffinePoly.from_poly(V_prev) - V
            if o.monotone == "local" and not self.trivial and B.mdeg(self.deg.value, h.degree()) >= 2:
                sM = B.sos_mult(prog, B.mdeg(self.deg.value, h.degree()), "C3_sigma_M", vanish=True)
                e3 = e3 - sM * h
                mults3["sigma_M"] = "C3_sigma_M"
                if h_prev is not None and B.mdeg(self.deg.value, h_prev.degree()) >= 2:
                    sN = B.sos_mult(prog, B.mdeg(self.deg.value, h_prev.degree()), "C3_sigma_N", vanish=True)
                    e3 = e3 - sN * h_prev
                    mults3["sigma_N"] = "C3_sigma_N"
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
            where = ("on {h >= 0, h_prev >= 0}" if "sigma_N" in mults3 else "on {h >= 0}" if mults3
                     else "everywhere")
            recs.append(B.record("C3", "C3", f"V <= V_prev {where}", res, "C3", mults3, {}))
        notes = B.take_notes() + notes  # sparsity and dense fallbacks since the last iterate
        return _Step(True, res.status, recs, {"V": Vp, "delta": dval, "notes": notes}, res)

    def evaluate_monotone(self, u: list[Poly], h: Poly, V_prev: Poly | None, allow_delta: bool,
                          h_prev: Poly | None = None) -> _Step:
        """E(u, h) with C3; when C3 makes it fail, without C3 (and say so).

        With ``sparsity: auto`` a failed C3-constrained sparse program is not re-solved dense: the evaluation
        without C3 comes next, and it has its own dense fallback.
        """
        droppable = V_prev is not None and self.o.monotone != "off"
        st = self.evaluate(u, h, V_prev, allow_delta, h_prev=h_prev, dense_fallback=not droppable)
        if st.ok or not droppable:
            return st
        st2 = self.evaluate(u, h, V_prev, allow_delta, use_c3=False)
        if st2.ok:
            st2.values.setdefault("notes", []).append(
                f"C3 (V <= V_prev) fails ({describe(st)}): evaluated without the monotonicity constraint")
        return st2

