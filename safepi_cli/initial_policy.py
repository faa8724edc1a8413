"""An initial policy u^0 by SOS (issue 15): a V-u alternation for region enlargement, started from LQR.

The region is a sublevel set ``S = {h >= 0}`` with ``h = 1 - W`` of a Lyapunov function W (W(0) = 0).
Two convex steps alternate (the product ``sigma * h`` makes the joint problem bilinear):

- u step (fix W): find u = u_lqr + u_safe (u_safe of degree 2 .. ``degrees.safe_input``: the LQR's linear part,
  locally optimal, is kept) and an SOS multiplier sigma with ``-dW/dx (f + g u) - eps |x|^2 - sigma h in Sigma``
  (decrease on S), minimizing int_Omega ||u_safe||_R^2;
- W step (fix u, sigma): find W with the same decrease, ``W - eps |x|^2 in Sigma``, C5 for h = 1 - W
  (every unsafe set outside S) and, once it is feasible, C6 (the initial set inside S); minimize int_Omega W.

With input bounds both steps impose C7 on S (``hi_j - u_j - s h``, ``u_j - lo_j - s h`` SOS): in the u step
with s variables (h fixed), in the W step with the u step's s fixed (as sigma is), so the policy found respects
its limits on its region.

Decrease on S gives invariance of S for free: ``dh/dx F - sigma h = -dW/dx F - sigma h`` is SOS plus
``eps |x|^2``, which is C4 with Z = -sigma (DESIGN.md 2: Z may be any polynomial). This is the alternation of
Jarvis-Wilson, Tan & Packard for region-of-attraction enlargement, with the policy as the second block of
variables; the decrease is the fallback form ``dW/dt <= -eps |x|^2`` (C2 with the running cost is quadratic in
u, so it is left to step 0's evaluation). Nothing here is a certificate: the pair found
is handed to step 0 of Algorithm 1, which certifies it (C4, C5, C6, then C1/C2) and verifies it exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .barrier_step import BarrierStep
from .errors import InfeasibleError
from .formulation import _clean, _mons, _sq_norm, _Step, robust
from .poly import Poly, lie_derivative
from .safe_set import safe_set_size
from .sos import AffinePoly

METHOD = "V-u alternation from LQR (Lyapunov region enlargement, Jarvis-Wilson/Tan-Packard)"
EPS_DECREASE = 1e-3  # dW/dt <= -eps |x|^2 on the region
ROUNDS = 8
LEVELS = 8  # initial levels of the LQR Lyapunov function tried, each half the previous


@dataclass
class InitialPolicy:
    """A synthesized initial policy and the region on which its decrease was found."""

    policy: list[Poly]
    h: Poly
    W: Poly
    method: str = METHOD
    rounds: int = 0
    notes: list[str] = field(default_factory=list)


class InitialPolicyStep(BarrierStep):
    """Synthesis of u^0: the u step and the W step, and their alternation."""

    def _lgW(self, W: Poly) -> list[Poly]:
        grad = W.gradient()
        out = []
        for j in range(self.P.m):
            acc = Poly.zero(self.names)
            for i in range(self.n):
                if self.P.g[i][j].nterms and grad[i].nterms:
                    acc = acc + grad[i] * self.P.g[i][j]
            out.append(acc)
        return out

    def _sigma_degree(self, W_deg: int, F_deg: int) -> int:
        gdeg = max((self.P.g[i][j].degree() for i in range(self.n) for j in range(self.P.m)), default=0)
        top = W_deg - 1 + max(F_deg, gdeg + self.deg.safe_input)
        top += top % 2
        return self.B.mdeg(top, W_deg)

    @robust
    def u_step(self, W: Poly, u_ref: list[Poly], keep_linear: bool = True) -> _Step:
        """Fix W (region {W <= 1}); find u_safe and sigma with the decrease of W on the region."""
        P, B = self.P, self.B
        prog = B.program()
        F_ref = P.closed_loop(u_ref)
        h = Poly.constant(self.names, 1.0) - W
        expr = AffinePoly.from_poly(-lie_derivative(W, F_ref) - _sq_norm(self.names) * EPS_DECREASE)
        us_aff = []
        for j, lg in enumerate(self._lgW(W)):
            # the LQR's linear part is kept (locally optimal); the correction is of degree 2..d_u
            lo = 2 if keep_linear and self.deg.safe_input >= 2 else 1
            us = B.input_poly(prog, _mons(self.n, lo, self.deg.safe_input), f"u_safe_{j}", j)
            us_aff.append(us)
            if lg.nterms:
                expr = expr - us * lg
        sdeg = self._sigma_degree(W.degree(), max(p.degree() for p in F_ref))
        sigma = B.sos_mult(prog, sdeg, "sigma", vanish=True)
        expr = expr - sigma * h
        prog.add_sos(expr, "decrease", B.margin(expr))
        # input bounds: C7 for u = u_ref + u_safe on the region (h fixed: the multipliers are variables)
        c7 = B.input_bounds(prog, [AffinePoly.from_poly(a) + b for a, b in zip(u_ref, us_aff)], h, h.degree()) \
            if P.input_bounds else []
        prog.minimize(squares=[self.input_energy(prog, us_aff)])
        res = B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        # float leftovers (relative 1e-9) would only raise C2's size: u0 is certified afterwards as it is
        u = [(a + res.value(b)).prune(1e-9, relative=True) for a, b in zip(u_ref, us_aff)]
        return _Step(True, res.status, values={"u": u, "sigma": _clean(res.value(sigma)),
                                               "s7": B.bound_multipliers(res, c7)}, result=res)

    @robust
    def w_step(self, u: list[Poly], sigma: Poly, contain: bool, s7: dict | None = None) -> _Step:
        """Fix u and sigma; find W (region {1 - W >= 0}) with the decrease, C5, (``contain``) C6 and, with input
        bounds, C7 with the multipliers ``s7`` of the u step fixed (as sigma is: bilinear otherwise)."""
        B = self.B
        F = self.P.closed_loop(u)
        dW = max(2, self.deg.barrier)
        prog = B.program()
        W = prog.new_poly(_mons(self.n, 2, dW), "W")
        eps = _sq_norm(self.names) * EPS_DECREASE
        h = -W + 1.0
        expr = -W.lie(F) - eps - h * sigma
        prog.add_sos(expr, "decrease", B.margin(expr))
        pos = W - eps
        prog.add_sos(pos, "positive", B.margin(pos))
        B.avoidance(prog, h, dW)
        if contain:
            B.containment(prog, h, dW)
        if self.P.input_bounds:
            B.input_bounds(prog, u, h, dW, fixed=s7 or {})
        wv = prog.coef(W)
        prog.add_le(wv - 1e6)
        prog.add_le(-wv - 1e6)
        # enlarge the region toward the initial set: the mean of W over points of X0 (and, lightly, over Omega)
        vol = float(np.prod([b - a for a, b in self.P.domain]))
        weights = 0.01 * self.moments(W.exps) / vol
        pts = self._initial_points()
        if pts is not None and not contain:
            weights = weights + np.prod(pts[:, None, :] ** W.exps[None, :, :], axis=2).mean(axis=0)
        prog.minimize(np.atleast_2d(weights) @ wv)
        res = B.solve(prog)
        if not res.ok:
            return _Step(False, res.status, result=res)
        return _Step(True, res.status, values={"W": _clean(res.value(W))}, result=res)

    def seeded_barriers(self, h: Poly, F: list[Poly], u: list[Poly] | None = None) -> list[tuple[Poly, Poly, list]]:
        """Certified barriers for u0 from the region found: h itself (C4 by a Z step, C5, C6, and C7 for the
        policy ``u`` when the inputs are bounded), then the Z/h enlargement of the barrier step. Smallest set
        first (as :meth:`barrier` returns them)."""
        out: list[tuple[Poly, Poly, list]] = []
        zs = self.z_step(h, F, u=u)
        if not zs.ok:
            return out
        fb = self.fixed_barrier_records(h)
        if not fb.ok:
            return out
        Z, s7 = zs.values["Z"], zs.values["s7"]
        out.append((h, Z, self.z_records(zs, "u0") + fb.records))
        area = safe_set_size(h, self.P) or 0.0
        for _ in range(self.o.barrier_rounds):
            hs = self.h_step(F, Z, h, "u0", u=u, s7=s7)
            if not hs.ok:
                break
            area_new = safe_set_size(hs.values["h"], self.P) or 0.0
            if area_new <= area * (1 + 1e-2):
                break
            h, area = hs.values["h"], area_new
            out.append((h, Z, hs.records))
            zs = self.z_step(h, F, u=u)
            if not zs.ok:
                break
            Z, s7 = zs.values["Z"], zs.values["s7"]
        return out

    def _initial_points(self) -> np.ndarray | None:
        """Seeded sample points of the initial set (inside a box 1.5 times the domain), or None."""
        if self.P.initial_set is None:
            return None
        if not hasattr(self, "_x0_points"):
            lo = np.array([a for a, _ in self.P.domain], dtype=float)
            hi = np.array([b for _, b in self.P.domain], dtype=float)
            mid, half = 0.5 * (lo + hi), 0.75 * (hi - lo)
            x = np.random.default_rng(self.o.seed).uniform(mid - half, mid + half, size=(4000, self.n))
            inside = np.all([np.asarray(p.evaluate(x), dtype=float) >= 0 for p in self.P.initial_set.polys], axis=0)
            self._x0_points = x[inside] if inside.sum() >= 5 else None
        return self._x0_points

    def start_levels(self, Wq: Poly) -> list[float]:
        """Levels c of the LQR Lyapunov function x'Px to start from: the smallest that holds X0, then halves."""
        top = None
        if self.P.initial_set is not None:
            prog = self.B.program()
            c = prog.new_scalar("c", nonneg=True)
            expr = c - Wq
            for k, pk in enumerate(self.P.initial_set.polys):
                sk = self.B.sos_mult(prog, max(0, 2 * ((2 - pk.degree() + 1) // 2)), f"s{k}")
                expr = expr - sk * pk
            prog.add_sos(expr, "level")
            cv = prog.coef(c)
            prog.add_le(cv - 1e8)
            prog.minimize(cv)
            res = self.B.solve(prog)
            if res.ok:
                top = 1.01 * res.scalar(c)
        if top is None or not np.isfinite(top) or top <= 0:
            lo = np.array([a for a, _ in self.P.domain])
            hi = np.array([b for _, b in self.P.domain])
            corners = np.array(np.meshgrid(*[[a, b] for a, b in zip(lo, hi)])).reshape(self.n, -1).T
            top = float(max(Wq.evaluate(x) for x in corners))
        return [top * 0.5 ** k for k in range(LEVELS)]

    def synthesize_initial(self, u_lqr: list[Poly], P_lqr: np.ndarray) -> InitialPolicy:
        """The V-u alternation from LQR; raises InfeasibleError naming the condition that does not hold.

        First with the LQR's linear part kept (u_safe of degree >= 2), then with it free too.
        """
        Wq = _quadratic(self.names, P_lqr)
        why = ""
        for keep in (True, False) if self.deg.safe_input >= 2 else (False,):
            found, why = self._alternate(Wq, u_lqr, keep)
            if found is not None:
                if not keep:
                    found.notes.append("the LQR's linear part was changed too")
                return found
        if why == "decrease":
            raise InfeasibleError(
                f"no initial policy of degree {self.deg.safe_input}: the decrease dW/dt <= -{EPS_DECREASE:g} |x|^2 "
                "fails on every sublevel set of the LQR Lyapunov function tried", condition="initial policy (decrease)",
                suggestion="raise degrees.safe_input, or give an initial_policy")
        if self.P.initial_set is not None:
            what, cond = "every unsafe set lies outside (C5) and the initial set inside (C6)", "C6"
        else:
            what, cond = "every unsafe set lies outside (C5)", "C5"
        raise InfeasibleError(
            f"no initial policy of degree {self.deg.safe_input} found: no region {{W <= 1}} on which dW/dt <= "
            f"-{EPS_DECREASE:g} |x|^2 holds and {what}, after the V-u alternation from LQR ({ROUNDS} rounds, "
            f"with the LQR's linear part kept and free{'; last step: ' + why if why else ''})",
            condition=cond,
            suggestion="raise degrees.safe_input or degrees.barrier, shrink the initial set, or give an initial_policy")

    def _alternate(self, Wq: Poly, u_lqr: list[Poly], keep_linear: bool) -> tuple[InitialPolicy | None, str]:
        """One V-u alternation: the policy found, or None and the step that failed."""
        u_step: _Step | None = None
        for c in self.start_levels(Wq):
            u_step = self.u_step(Wq * (1.0 / c), u_lqr, keep_linear)
            if u_step.ok:
                break
        if u_step is None or not u_step.ok:
            return None, "decrease"
        u, sigma, s7 = u_step.values["u"], u_step.values["sigma"], u_step.values["s7"]
        for r in range(1, ROUNDS + 1):
            ws = self.w_step(u, sigma, contain=self.P.initial_set is not None, s7=s7)
            if ws.ok:
                W = ws.values["W"]
                return InitialPolicy(u, Poly.constant(self.names, 1.0) - W, W, rounds=r), ""
            grow = self.w_step(u, sigma, contain=False, s7=s7)
            if not grow.ok:
                return None, f"W step {grow.status}"
            us = self.u_step(grow.values["W"], u_lqr, keep_linear)
            if not us.ok:
                return None, f"u step {us.status}"
            u, sigma, s7 = us.values["u"], us.values["sigma"], us.values["s7"]
        return None, ""


def _quadratic(names: tuple[str, ...], Pm: np.ndarray) -> Poly:
    n = len(names)
    out = Poly.zero(names)
    for i in range(n):
        for j in range(n):
            e = np.zeros((1, n), dtype=np.int64)
            e[0, i] += 1
            e[0, j] += 1
            out = out + Poly(names, e, np.array([Pm[i, j]]))
    return out
