"""The baselines users deploy instead of safepi: a nominal controller behind a CBF-QP safety filter.

Nominal controllers (each a polynomial feedback law):

``lqr``
    LQR of the linearization at the origin: ``A = df/dx(0)``, ``B = g(0)``, ``Q = Hessian(q)(0) / 2``, R
    (always available when (A, B) is stabilizable and Q > 0);
``pi``
    the policy iteration's own result on the same problem *without unsafe sets* (solved on demand by
    :func:`unconstrained_policy`, when it certifies);
``nominal``
    a user-given ``simulate.nominal: {u1: EXPR, ...}``.

The filter, with a certified barrier h and its C4 multiplier Z::

    min ||u - u_nom(x)||_R^2   s.t.   dh/dx (f + g u) + Z h >= 0.

The constraint is exactly C4's, so the certified policy is a feasible point wherever C4's SOS identity
holds (everywhere): the QP is feasible on the whole state space, and a run that finds it infeasible is a
bug.  One affine constraint ``a + b u >= 0`` has the closed-form minimizer
``u = u_nom + max(0, -(a + b u_nom)) R^-1 b' / (b R^-1 b')``.  With input bounds (``input_bounds`` in the
problem section) it is a small QP, solved exactly by a monotone one-dimensional search (see
:func:`cbf_filter`); then it can be infeasible (the certified policy need not respect the bounds), and every
law is saturated, as an actuator would.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, SafepiError
from .poly import Poly

TINY = 1e-12  # |Lg h|_R^2 below this: the input has no authority on h at x


@dataclass
class Nominal:
    """A nominal feedback law (polynomials in the states) and where it came from."""

    id: str
    label: str
    policy: list[Poly]
    note: str = ""


def lqr_nominal(f: list[Poly], g: list[list[Poly]], q: Poly, R: np.ndarray) -> tuple[Nominal | None, str]:
    """LQR of the linearization at the origin; (None, reason) when it does not exist."""
    import scipy.linalg

    names = f[0].names if f else q.names
    n, m = len(f), R.shape[0]
    zero = np.zeros((1, n))
    A = np.array([[float(fi.diff(j).evaluate(zero)[0]) for j in range(n)] for fi in f])
    B = np.array([[float(g[i][j].evaluate(zero)[0]) if g[i][j].nterms else 0.0 for j in range(m)] for i in range(n)])
    Q = np.array([[float(q.diff(i).diff(j).evaluate(zero)[0]) / 2 for j in range(n)] for i in range(n)])
    Q = (Q + Q.T) / 2
    if np.linalg.eigvalsh(Q).min() <= 0:
        return None, "the quadratic part of q is not positive definite: no LQR of the linearization"
    try:
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return None, f"no stabilizing LQR of the linearization ({exc})"
    K = np.linalg.solve(R, B.T @ P)
    if np.linalg.eigvals(A - B @ K).real.max() >= 0:
        return None, "the linearization is not stabilizable: no LQR"
    eye = np.eye(n, dtype=np.int64)
    pol = [Poly(names, eye, -K[i]) for i in range(m)]
    gains = "; ".join(", ".join(f"{v:.4g}" for v in row) for row in K)
    return Nominal("lqr", "LQR of the linearization", pol, f"u = -K x, K = [{gains}]"), ""


def user_nominal(text: Any, states: tuple[str, ...], inputs: tuple[str, ...]) -> Nominal | None:
    """The user's ``simulate.nominal`` mapping (input -> expression) as polynomials (None when absent)."""
    from .expr import parse_poly

    if not text:
        return None
    if not isinstance(text, dict) or set(text) != set(inputs):
        raise InputError(f"problem.simulate.nominal: must map each input {list(inputs)} to an expression")
    pol = [parse_poly(text[u], states, f"problem.simulate.nominal.{u}") for u in inputs]
    return Nominal("nominal", "user's nominal controller", pol, ", ".join(f"{u} = {text[u]}" for u in inputs))


CAPS = ("max_iterations", "alternation_rounds", "barrier_rounds")  # taken over from the compared run's settings


def unconstrained_policy(problem_section: dict[str, Any], settings: dict[str, Any] | None = None
                         ) -> tuple[Nominal | None, str]:
    """Policy iteration on the same problem without unsafe sets (solved into a temporary directory).

    The problem is re-read from its file (``problem.file``, checked against ``problem.sha256``), with the
    iteration caps of ``settings`` (the compared run's), and solved without unsafe sets; when that certifies
    nothing (a global C2 is often infeasible: with no unsafe set there is no safe set to localize it to), once
    more with only :func:`far_ball` as unsafe set.  Returns (None, reason) when the file is gone or changed,
    or when neither run certifies a policy.
    """
    from .pipeline import solve
    from .spec import load_problem

    path = Path(str(problem_section.get("file") or ""))
    if not path.is_file():
        return None, f"problem file {str(path)!r} not found: the unconstrained policy iteration was not run"
    try:
        caps = {k: (settings or {})[k] for k in CAPS if isinstance((settings or {}).get(k), int)}
        prob = load_problem(path, caps or None)
    except SafepiError as exc:
        return None, f"problem file {path} unreadable ({exc})"
    if problem_section.get("sha256") and prob.sha256 and prob.sha256 != problem_section["sha256"]:
        return None, f"problem file {path} changed since the result was written: unconstrained run skipped"
    if not prob.unsafe:
        return None, "the problem has no unsafe sets: the unconstrained policy is the safe policy"
    tried = []
    for label, unsafe in (("without unsafe sets", []), ("with only a far ball as unsafe set", [far_ball(prob)])):
        free = dataclasses.replace(prob, unsafe=unsafe, name=f"{prob.name}_unconstrained")
        with tempfile.TemporaryDirectory(prefix="safepi_unconstrained_") as tmp:
            try:
                out = solve(free, tmp)
            except SafepiError as exc:
                tried.append(f"{label}: failed ({exc})")
                continue
            except Exception as exc:  # noqa: BLE001 - a baseline's crash must not lose the certified result
                tried.append(f"{label}: crashed ({type(exc).__name__}: {exc})")
                continue
        fin = out.result.final
        if fin is None or fin.policy is None:
            tried.append(f"{label}: certified no policy ({out.result.message})")
            continue
        note = (f"policy iteration {label}: {out.result.status}, {len(out.result.iterates) - 1} iteration(s)"
                + (f" (before: {'; '.join(tried)})" if tried else ""))
        return Nominal("pi", "policy iteration without unsafe sets", list(fin.policy), note), ""
    return None, "the unconstrained policy iteration certified no policy: " + "; ".join(tried)


def far_ball(prob: Any) -> Any:
    """The unsafe set ``sum ((x_i - c_i) / s_i)^2 >= 4 n`` outside the domain box (centre c, half-widths s).

    Without any unsafe set the synthesis has no safe set to localize C2 to, and a global C2 is often
    infeasible (Example 1); this set is far outside the domain, so it constrains nothing that is compared.
    """
    from .spec import SemiSet

    names = prob.states
    n = len(names)
    dom = np.asarray(prob.domain, dtype=float)
    c, w = dom.mean(axis=1), (dom[:, 1] - dom[:, 0]) / 2
    p = Poly.constant(names, -4.0 * n)
    for i in range(n):
        xi = (Poly.variable(names, names[i]) - float(c[i])) / float(w[i])
        p = p + xi * xi
    return SemiSet((p,), (f"outside the ball of radius 2 sqrt(n) around the domain (scaled by {w.tolist()})",))


@dataclass
class Filter:
    """CasADi expressions of one filtered law at the symbolic state ``x``."""

    u: Any  # the filtered input
    residual: Any  # a + b u: >= 0 where the filter met its constraint
    feasible: Any  # 1 where the QP is feasible (b != 0 or a + b u_nom >= 0), else 0


def saturate(u: Any, bounds: np.ndarray | None) -> Any:
    """``clip(u, lo, hi)`` as a CasADi expression (u itself without bounds): what an actuator applies."""
    import casadi as ca

    if bounds is None:
        return u
    return ca.fmin(ca.fmax(u, ca.DM(bounds[:, 0])), ca.DM(bounds[:, 1]))


BISECTIONS = 80
BIG = 1e8  # an infinite bound in the bisection's bracket


def cbf_filter(x: Any, fx: Any, G: Any, R: np.ndarray, u_nom: Any, h: Poly, Z: Poly | None, alpha: float,
               bounds: np.ndarray | None = None) -> Filter:
    """The CBF-QP filter ``min ||u - u_nom||_R^2 s.t. dh/dx (f + g u) + Z h >= 0`` (``alpha h`` when Z is unknown).

    Without bounds: the closed-form min-norm solution.  With bounds lo <= u <= hi (R diagonal): the KKT point
    is ``u(lam) = clip(u_nom + lam R^-1 b', lo, hi)`` with the smallest ``lam >= 0`` such that
    ``a + b u(lam) >= 0``; ``a + b u(lam)`` is continuous and nondecreasing in lam, so lam is found by
    bisection (:data:`BISECTIONS` halvings, unrolled into the expression).  The QP is infeasible exactly when
    even the fully saturated ``u(lam_max)`` misses the constraint; that input is applied and the step flagged.
    """
    import casadi as ca

    hx = h.to_casadi(x)
    grad = ca.gradient(hx, x)
    zx = Z.to_casadi(x) if Z is not None else alpha
    a = ca.dot(grad, fx) + zx * hx
    b = ca.mtimes(grad.T, G)  # 1 x m
    RinvbT = ca.mtimes(ca.DM(np.linalg.inv(R)), b.T)
    den = ca.mtimes(b, RinvbT)
    psi = a + ca.mtimes(b, u_nom)
    if bounds is None:
        lam = ca.if_else(den > TINY, ca.fmax(0, -psi) / ca.fmax(den, TINY), 0)
        u = u_nom + lam * RinvbT
        feasible = ca.if_else(den > TINY, 1, ca.if_else(psi >= 0, 1, 0))
        return Filter(u, a + ca.mtimes(b, u), feasible)
    if np.count_nonzero(R - np.diag(np.diag(R))):
        raise SafepiError("the CBF-QP filter with input bounds needs a diagonal R")
    lo, hi = ca.DM(np.maximum(bounds[:, 0], -BIG)), ca.DM(np.minimum(bounds[:, 1], BIG))

    def u_of(lam: Any) -> Any:
        return ca.fmin(ca.fmax(u_nom + lam * RinvbT, lo), hi)

    def g_of(lam: Any) -> Any:
        return a + ca.mtimes(b, u_of(lam))

    # lam_max: past it every input with authority is saturated in the direction of b
    dirs = ca.fabs(RinvbT)
    safe_d = ca.fmax(dirs, TINY)
    reach = ca.fmax(ca.fmax((hi - u_nom) / safe_d, (u_nom - lo) / safe_d), 0)
    lam_max = ca.mmax(ca.if_else(dirs > TINY, reach, 0)) + 1
    lo_l, hi_l = ca.SX(0), lam_max
    for _ in range(BISECTIONS):
        mid = (lo_l + hi_l) / 2
        ok = g_of(mid) >= 0
        lo_l, hi_l = ca.if_else(ok, lo_l, mid), ca.if_else(ok, mid, hi_l)
    g0 = g_of(0)
    lam = ca.if_else(g0 >= 0, 0, hi_l)
    u = u_of(lam)
    feasible = ca.if_else(g_of(lam_max) >= 0, 1, 0)
    return Filter(u, a + ca.mtimes(b, u), feasible)
