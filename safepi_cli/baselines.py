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
problem section) it is a small dense QP, solved by Clarabel at every evaluation of the closed loop (see
:class:`BoundedQP`); then it can be infeasible (the certified policy need not respect the bounds), and every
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
    feasible: Any  # 1 where the QP is feasible, else 0
    qp: Any = None  # (:class:`BoundedQP`, its CasADi callback) the expressions call: kept alive with them; its
    # ``failed`` counts the evaluations where Clarabel failed (the run is then reported as solver_failed)


def saturate(u: Any, bounds: np.ndarray | None) -> Any:
    """``clip(u, lo, hi)`` as a CasADi expression (u itself without bounds): what an actuator applies."""
    import casadi as ca

    if bounds is None:
        return u
    return ca.fmin(ca.fmax(u, ca.DM(bounds[:, 0])), ca.DM(bounds[:, 1]))


QP_TOLS = (1e-10, None)  # Clarabel's gap and feasibility tolerances, tried in turn (None: its defaults)


class BoundedQP:
    """The CBF-QP with input bounds at one state, solved by Clarabel (a dense QP with m variables).

    ``min (u - u_nom)' R (u - u_nom)  s.t.  a + b u >= 0,  lo <= u <= hi`` for any symmetric positive definite
    R (infinite bounds omitted).  Feasibility is decided exactly before the solve: the QP is feasible iff
    ``a + max_{lo <= u <= hi} b u >= 0`` (a box: ``sum_j max(b_j lo_j, b_j hi_j)``).  When it is infeasible the
    input that comes closest to the constraint is applied (every input with authority on h at the bound in the
    direction of b, the others the QP's choice) and the step is flagged.
    """

    def __init__(self, R: np.ndarray, bounds: np.ndarray) -> None:
        self.R = np.asarray(R, dtype=float)
        self.lo, self.hi = np.asarray(bounds[:, 0], dtype=float), np.asarray(bounds[:, 1], dtype=float)
        self.m = self.R.shape[0]
        self.solves = 0
        self.failed = 0  # evaluations of the closed loop where Clarabel failed (:meth:`applied`)
        self.last_failure = ""

    def feasible(self, a: float, b: np.ndarray) -> bool:
        """Whether the QP is feasible: ``a + max_{lo <= u <= hi} b u >= 0`` (each input at its bound along b)."""
        b = np.asarray(b, dtype=float).reshape(self.m)
        with np.errstate(invalid="ignore"):  # 0 * inf: an input without authority on h
            reach = np.where(b > 0, b * self.hi, np.where(b < 0, b * self.lo, 0.0))
        return bool(a + float(np.sum(reach)) >= 0)

    def solve(self, a: float, b: np.ndarray, u_nom: np.ndarray) -> tuple[np.ndarray, bool]:
        """The QP's minimizer and whether the QP is feasible."""
        import clarabel
        import scipy.sparse as sp

        m, lo, hi = self.m, self.lo, self.hi
        b = np.asarray(b, dtype=float).reshape(m)
        u_nom = np.asarray(u_nom, dtype=float).reshape(m)
        feasible = self.feasible(a, b)
        if feasible and a + float(b @ u_nom) >= 0 and np.all(u_nom >= lo) and np.all(u_nom <= hi):
            return u_nom.copy(), True  # the unconstrained minimizer is feasible: it is the QP's solution
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        rows = [np.eye(m)[fin_hi], -np.eye(m)[fin_lo]]
        rhs = [hi[fin_hi], -lo[fin_lo]]
        cones = []
        if feasible:
            rows.insert(0, -b[None, :])
            rhs.insert(0, np.array([a]))
        else:  # the inputs with authority at their bound in the direction of b; the others free
            auth = b != 0
            corner = np.where(b > 0, hi, lo)[auth]
            if auth.any():
                cones.append(clarabel.ZeroConeT(int(auth.sum())))
            rows.insert(0, np.eye(m)[auth])
            rhs.insert(0, corner)
        A = np.vstack(rows)
        bb = np.concatenate(rhs)
        nz = A.shape[0] - (int((b != 0).sum()) if not feasible else 0)
        if nz:
            cones.append(clarabel.NonnegativeConeT(nz))
        P = sp.csc_matrix(np.triu(2.0 * self.R))
        status = ""
        for tol in QP_TOLS:  # tight first; Clarabel's defaults when it stalls there
            st = clarabel.DefaultSettings()
            st.verbose = False
            if tol is not None:
                st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = tol
            try:
                sol = clarabel.DefaultSolver(P, -2.0 * self.R @ u_nom, sp.csc_matrix(A), bb, cones, st).solve()
            except Exception as exc:  # noqa: BLE001 - bad data (inf, nan) is a failed solve, reported as such
                status = f"{type(exc).__name__}: {exc}"
                continue
            finally:
                self.solves += 1
            status = str(sol.status)
            if status in ("Solved", "AlmostSolved"):
                return np.asarray(sol.x, dtype=float), feasible
        raise SafepiError(f"the CBF-QP filter's QP could not be solved at a = {a:g}, b = {b.tolist()} "
                          f"(Clarabel: {status})")

    def applied(self, a: float, b: np.ndarray, u_nom: np.ndarray) -> tuple[np.ndarray, bool]:
        """What the closed loop applies: the QP's minimizer, or, where Clarabel fails, the nominal input clipped
        to the bounds (counted in ``failed``, the status in ``last_failure``: the run reports it).  Never raises:
        this runs inside CVODES, where an exception would only print a traceback and abort the integration."""
        try:
            return self.solve(a, b, u_nom)
        except SafepiError as exc:
            self.failed += 1
            self.last_failure = str(exc)
            return np.clip(np.asarray(u_nom, dtype=float).reshape(self.m), self.lo, self.hi), self.feasible(a, b)


def _qp_callback(qp: BoundedQP) -> Any:
    """``(a, b, u_nom) -> (u, feasible)`` as a CasADi Function calling :class:`BoundedQP` (derivatives by finite
    differences, which CVODES needs only for its Newton matrix)."""
    import casadi as ca

    class _QP(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.construct("cbf_qp", {"enable_fd": True})

        def get_n_in(self) -> int:
            return 3

        def get_n_out(self) -> int:
            return 2

        def get_sparsity_in(self, i: int) -> Any:
            return ca.Sparsity.dense(*((1, 1), (1, qp.m), (qp.m, 1))[i])

        def get_sparsity_out(self, i: int) -> Any:
            return ca.Sparsity.dense(*((qp.m, 1), (1, 1))[i])

        def eval(self, arg: list[Any]) -> list[Any]:
            u, ok = qp.applied(float(arg[0]), np.array(arg[1]).reshape(-1), np.array(arg[2]).reshape(-1))
            return [ca.DM(u), ca.DM(float(ok))]

    return _QP()


def cbf_filter(x: Any, fx: Any, G: Any, R: np.ndarray, u_nom: Any, h: Poly, Z: Poly | None, alpha: float,
               bounds: np.ndarray | None = None) -> Filter:
    """The CBF-QP filter ``min ||u - u_nom||_R^2 s.t. dh/dx (f + g u) + Z h >= 0`` (``alpha h`` when Z is unknown).

    Without bounds: the closed-form min-norm solution ``u = u_nom + max(0, -(a + b u_nom)) R^-1 b' / (b R^-1 b')``
    (exact for any symmetric positive definite R).  With bounds lo <= u <= hi: the QP solved by Clarabel at every
    evaluation of the closed loop (:class:`BoundedQP`), which needs ``x`` to be a CasADi MX symbol; it is
    infeasible exactly when ``a + max_{lo <= u <= hi} b u < 0``, and then flagged.
    """
    import casadi as ca

    hx = h.to_casadi(x)
    grad = ca.gradient(hx, x)
    zx = Z.to_casadi(x) if Z is not None else alpha
    a = ca.dot(grad, fx) + zx * hx
    b = ca.mtimes(grad.T, G)  # 1 x m
    if bounds is None:
        RinvbT = ca.mtimes(ca.DM(np.linalg.inv(R)), b.T)
        den = ca.mtimes(b, RinvbT)
        psi = a + ca.mtimes(b, u_nom)
        lam = ca.if_else(den > TINY, ca.fmax(0, -psi) / ca.fmax(den, TINY), 0)
        u = u_nom + lam * RinvbT
        feasible = ca.if_else(den > TINY, 1, ca.if_else(psi >= 0, 1, 0))
        return Filter(u, a + ca.mtimes(b, u), feasible)
    if not isinstance(x, ca.MX):
        raise SafepiError("the CBF-QP filter with input bounds calls a QP solver: build it on a CasADi MX symbol")
    qp = BoundedQP(R, np.asarray(bounds, dtype=float))
    fn = _qp_callback(qp)
    u, feasible = fn(a, b, u_nom)
    flt = Filter(u, a + ca.mtimes(b, u), feasible, qp=(qp, fn))
    return flt
