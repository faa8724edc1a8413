"""Check a claim from the literature: a published policy, barrier and value for a problem file.

A problem YAML may carry ``claim: {policy: {u1: EXPR, ...}, barrier: EXPR, value: EXPR}`` (barrier
and value optional).  :func:`check_claim` keeps the claimed u, h and V FIXED and searches only for
the certificates' multipliers (an SOS program per condition, so each is a convex feasibility
problem):

* C5 for every unsafe set, maximizing the strictness ``t`` in ``-h - t - sum s_k p_k in Sigma``
  (a claim need not have a margin; the certificate is written with ``eps_h = t/2 > 0`` and the
  strictness found is reported);
* C4 with Z a free polynomial; C6 when there is an initial set; C7 for every side of every bounded input
  (``input_bounds``: the claimed policy respects its limits on ``{h >= 0}``); C1 and C2 (delta = 0, localized
  to ``{h >= 0}`` by sigma_P) when a value is claimed.

Every certificate found is then proven by the exact verifier (:func:`safepi_cli.verify.verify_iterate`),
so nothing rests on the solver; a condition for which no certificate is found is reported as not
proven, and the falsifier (:mod:`safepi_cli.falsify`) looks for a concrete counterexample.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .certificate import CertRecord
from .errors import InputError
from .expr import parse_poly
from .falsify import Counterexample, falsify, subject_from_parts
from .poly import Poly, linear_part, monomials_of_degree
from .result import cert_to_json, poly_to_json
from .sos import AffinePoly, SOSProgram
from .spec import Problem
from .verify import CertCheck, Report, statements, verify_iterate

#: a claimed margin below this is treated as no strict margin
MIN_STRICTNESS = 1e-9


@dataclass
class Claim:
    """A parsed claim: the policy (one polynomial per input), and optionally h and V."""

    policy: list[Poly]
    h: Poly | None
    V: Poly | None


@dataclass
class ClaimOutcome:
    """The report of a claim check and its counterexamples (structured)."""

    report: Report
    counterexamples: list[Counterexample] = field(default_factory=list)
    claim: Claim | None = None


def parse_claim(problem: Problem) -> Claim:
    """Parse ``problem.claim`` (raw YAML) with the safe expression parser."""
    raw = problem.claim
    where = f"{problem.path}: claim"
    if raw is None:
        raise InputError(f"{problem.path}: no 'claim:' section: nothing to check (use `safepi solve` for a problem)")
    pol = raw.get("policy")
    if problem.m and not isinstance(pol, dict):
        raise InputError(f"{where}.policy: required: one expression per input ({', '.join(problem.inputs)})")
    pol = pol or {}
    for k in pol:
        if k not in problem.inputs:
            raise InputError(f"{where}.policy.{k}: not a declared input")
    policy = []
    for u in problem.inputs:
        if u not in pol:
            raise InputError(f"{where}.policy.{u}: missing")
        policy.append(parse_poly(pol[u], problem.states, f"{where}.policy.{u}"))
    h = parse_poly(raw["barrier"], problem.states, f"{where}.barrier") if raw.get("barrier") is not None else None
    V = parse_poly(raw["value"], problem.states, f"{where}.value") if raw.get("value") is not None else None
    return Claim(policy, h, V)


def _builder(problem: Problem) -> Any:
    from .synthesis import _Builder

    return _Builder(problem)


def _not_found(kind: str, name: str, claim: str, why: str) -> CertCheck:
    return CertCheck(-1, kind, name, claim, "failed", 0.0, f"not proven: {why}")


def _c5(problem: Problem, B: Any, h: Poly, j: int) -> tuple[CertRecord | None, str, float | None]:
    """C5 for unsafe set j with the largest strictness t; returns (record, message, t)."""
    S = problem.unsafe[j]
    prog = SOSProgram(problem.states)
    t = prog.new_scalar("t")
    cname = f"C5_{j}"
    expr, mults = B.s_procedure(prog, -AffinePoly.from_poly(h) - t, S.polys, h.degree(), cname)
    prog.add_sos(expr, cname, B.margin(expr))
    tv = prog.coef(t)
    prog.add_le(tv - 1.0)
    prog.minimize(-tv)
    res = B.solve(prog)
    if not res.ok:
        return None, f"SOS program {res.status}", None
    tstar = res.scalar(t)
    if tstar <= MIN_STRICTNESS:
        return None, (f"the best SOS bound is h <= {-tstar:.6g} on unsafe set {j + 1} "
                      f"(multiplier degree {B.mdeg(max(h.degree(), 2), 2)}): no certificate of h < 0"), tstar
    eps = float(tstar) / 2
    rec = B.record("C5", cname, f"h <= -eps_h = -{eps:.3g} on unsafe set {j}", res, cname, mults,
                   {"set": j, "eps_h": eps})
    return rec, f"strictness found: h <= -{tstar:.3g} on unsafe set {j + 1} (certificate written with eps_h = {eps:.3g})", tstar


def _c4(problem: Problem, B: Any, h: Poly, F: list[Poly]) -> tuple[CertRecord | None, str]:
    prog = SOSProgram(problem.states)
    zdeg = B.z_degree(h.degree(), F)
    Z = prog.new_poly(monomials_of_degree(problem.n, 0, zdeg), "Z")
    expr = B.c4_expr(h, F, Z)
    prog.add_sos(expr, "C4", B.margin(expr))
    res = B.solve(prog)
    if not res.ok:
        return None, f"no Z of degree {zdeg} makes dh/dx (f + g u) + Z h SOS ({res.status})"
    Zp = res.value(Z).prune(1e-12, relative=True)
    return B.record("C4", "C4", "{h >= 0} is forward invariant under the claimed policy", res, "C4", {}, {"Z": Zp}), ""


def _c6(problem: Problem, B: Any, h: Poly) -> tuple[CertRecord | None, str]:
    prog = SOSProgram(problem.states)
    c6 = B.containment(prog, h, h.degree())
    if c6 is None:
        return None, ""
    res = B.solve(prog)
    if not res.ok:
        return None, f"no SOS certificate that the initial set lies in {{h >= 0}} ({res.status})"
    cname, mults = c6
    return B.record("C6", cname, "the initial set lies in {h >= 0}", res, cname, mults, {}), ""


def _c7(problem: Problem, B: Any, h: Poly, u: list[Poly]) -> tuple[list[CertRecord], list[CertCheck]]:
    """C7 for every bounded input and side, one SOS program each: ``hi_j - u_j - s h`` (``u_j - lo_j - s h``)
    SOS with s SOS, the claimed u and h fixed.  Returns the records found and the sides not proven."""
    from .certificate import C7InputBound

    recs: list[CertRecord] = []
    missing: list[CertCheck] = []
    for j, lo, hi in problem.bounded_inputs():
        uj = AffinePoly.from_poly(u[j])
        top = max(u[j].degree(), h.degree())
        top += top % 2
        for side in C7InputBound.SIDES:
            cname = C7InputBound.name(j, side)
            text = C7InputBound.statement(problem.inputs[j], side, lo, hi)
            prog = SOSProgram(problem.states)
            s = B.sos_mult(prog, B.mdeg(top, h.degree()), f"{cname}_s")
            expr = ((-uj + hi) if side == "hi" else (uj - lo)) - s * h
            prog.add_sos(expr, cname, B.margin(expr))
            res = B.solve(prog)
            if res.ok:
                recs.append(B.record("C7", cname, f"{text} under the claimed policy", res, cname, {"s": f"{cname}_s"},
                                     {"input": j, "side": side}))
            else:
                missing.append(_not_found("C7", cname, text, f"no SOS multiplier s of degree "
                                          f"{B.mdeg(top, h.degree())} proves it ({res.status})"))
    return recs, missing


def _c1c2(problem: Problem, B: Any, V: Poly, h: Poly | None, u: list[Poly], F: list[Poly]) -> tuple[list[CertRecord], list[str]]:
    from .synthesis import _sq_norm

    o = problem.options
    recs, why = [], []
    prog = SOSProgram(problem.states)
    sq = _sq_norm(problem.states)
    e1 = AffinePoly.from_poly(V - sq * o.eps_V)
    prog.add_sos(e1, "C1", B.margin(AffinePoly.from_poly(sq)))
    res = B.solve(prog)
    if res.ok:
        recs.append(B.record("C1", "C1", "V is positive definite: V >= eps_V |x|^2", res, "C1", {}, {"eps_V": o.eps_V}))
    else:
        why.append(f"C1: V - {o.eps_V:g} |x|^2 is not SOS ({res.status})")
    from .poly import lie_derivative

    prog = SOSProgram(problem.states)
    rest = -problem.q - B.uRu(u)
    e2 = AffinePoly.from_poly(-lie_derivative(V, F) + rest)
    mults = {}
    if h is not None and problem.unsafe:
        sP = B.sos_mult(prog, B.mdeg(max(e2.degree(), 0), h.degree()), "C2_sigma_P", vanish=True)
        e2 = e2 - sP * h
        mults["sigma_P"] = "C2_sigma_P"
    prog.add_sos(e2, "C2", B.margin(AffinePoly.from_poly(rest)))
    res = B.solve(prog)
    if res.ok:
        recs.append(B.record("C2", "C2", "dV/dt <= -q - u'Ru on {h >= 0} (delta = 0)", res, "C2", mults, {"delta": 0.0}))
    else:
        why.append(f"C2: no sigma_P makes -dV/dt - q - u'Ru - sigma_P h SOS ({res.status})")
    return recs, why


def check_claim(problem: Problem, falsify_n: int = 300, seed: int = 0, tier: str = "exact") -> ClaimOutcome:
    """Search the SOS certificates of a published claim, prove them exactly, and falsify it by sampling.

    Parameters
    ----------
    problem : Problem
        A problem with a ``claim:`` section.
    falsify_n : int
        Samples per falsification check (0: no falsification).
    seed : int
        Seed of the falsifier.
    tier : str
        Verification tier of the certificates found.

    Returns
    -------
    ClaimOutcome
        ``report.ok`` is True only when every claimed property is proven and no counterexample is found.
    """
    from .pipeline import problem_data_of

    t0 = time.perf_counter()
    claim = parse_claim(problem)
    B = _builder(problem)
    F = problem.closed_loop(claim.policy) if claim.policy else list(problem.f)
    recs: list[CertRecord] = []
    missing: list[CertCheck] = []
    notes: list[str] = []
    if claim.h is not None:
        for j in range(len(problem.unsafe)):
            rec, msg, _ = _c5(problem, B, claim.h, j)
            if rec is None:
                missing.append(_not_found("C5", f"C5_{j}", f"h < 0 on unsafe set {j + 1}", msg))
            else:
                recs.append(rec)
                notes.append(f"C5_{j}: {msg}")
        rec, msg = _c4(problem, B, claim.h, F)
        if rec is None:
            missing.append(_not_found("C4", "C4", "{h >= 0} is forward invariant", msg))
        else:
            recs.append(rec)
        if problem.initial_set is not None:
            rec, msg = _c6(problem, B, claim.h)
            if rec is None:
                missing.append(_not_found("C6", "C6", "the initial set lies in {h >= 0}", msg))
            else:
                recs.append(rec)
        if problem.input_bounds and claim.policy:
            r7, m7 = _c7(problem, B, claim.h, claim.policy)
            recs += r7
            missing += m7
    elif problem.unsafe or problem.input_bounds:
        notes.append("no barrier claimed: safety and the input bounds (they hold on the safe set) are not checked")
    if claim.V is not None:
        if problem.q is None:
            raise InputError(f"{problem.path}: claim.value needs a running cost (cost.q)")
        r12, why = _c1c2(problem, B, claim.V, claim.h, claim.policy, F)
        recs += r12
        for w in why:
            kind = w.split(":")[0]
            missing.append(_not_found(kind, kind, "value certificate", w))
    pd = problem_data_of(problem)
    it = {
        "V": poly_to_json(claim.V),
        "policy": [poly_to_json(p) for p in claim.policy] if claim.policy else None,
        "h": poly_to_json(claim.h),
        "delta": 0.0,
        "certificates": [cert_to_json(r) for r in recs],
    }
    checks = verify_iterate(pd, it, None, tier) + missing
    texts = [" and ".join(S.text) for S in problem.unsafe]
    rep = Report(checks=checks, statements=statements(pd, it, checks, texts), notes=notes)
    ces: list[Counterexample] = []
    if falsify_n > 0:
        horizon = float(problem.simulate.get("horizon", 20.0))
        s = subject_from_parts(problem.states, problem.f, problem.g, problem.q, problem.R, claim.policy, claim.h,
                               claim.V, 0.0, [list(S.polys) for S in problem.unsafe], texts, problem.domain,
                               horizon, "claim", bounds={j: (lo, hi) for j, lo, hi in problem.bounded_inputs()})
        fr = falsify(s, falsify_n, seed)
        ces = fr.counterexamples
        rep.counterexamples = [c.describe(problem.states) for c in ces]
        rep.falsification = fr.summary
    rep.seconds = time.perf_counter() - t0
    return ClaimOutcome(rep, ces, claim)


def closed_loop_eigenvalues(problem: Problem, policy: list[Poly]) -> np.ndarray:
    """Eigenvalues of the linearization of ``f + g u`` at the origin (a quick sanity check of a claim)."""
    return np.linalg.eigvals(linear_part(problem.closed_loop(policy)))
