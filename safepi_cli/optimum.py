"""The constrained optimum: the open-loop reference no feedback policy can beat (CasADi Opti + IPOPT).

Direct collocation (Radau IIA, degree 3) on the simulation grid: states and inputs are polynomials on every
interval, the dynamics hold at the collocation points, the running cost ``q + u'Ru`` is integrated by the
Radau quadrature.  Every unsafe set ``{p_k >= 0 for all k}`` is a *path* constraint
``min_k p_k(x) <= -margin`` at every collocation point (Radau's last point is the interval end, so every
node is constrained too).  After solving, the state polynomials are evaluated on a fine grid
(:data:`CHECK_POINTS` per interval), every interval is replayed by CVODES from its node under its input
polynomial (a true trajectory piece, sampled on the same grid), and the unsafe margins are checked on both; a violation between collocation
points re-solves with a larger margin (at most :data:`REFINE_ROUNDS` times), and what the check found is
reported, never hidden.

Optimality: IPOPT returns a KKT point.  The program is convex (so that point is the global optimum of the
discretized problem) only when the dynamics are affine with constant g, q is a convex quadratic and every
unsafe set is one polynomial ``p >= 0`` with p convex of degree <= 2 (its complement ``p < 0`` is then convex).
Otherwise the answer is only locally optimal (best of the warm starts tried), and the record says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .poly import Poly

DEGREE = 3
CHECK_POINTS = 10  # fine-grid points per interval for the path check
REFINE_ROUNDS = 3
UNSAFE_MARGIN = 1e-6  # the optimum keeps this margin from the (closed) unsafe sets at the collocation points


@dataclass
class OptimumRecord:
    """One solve of the constrained optimum from one initial state.

    Attributes
    ----------
    J : float or None
        Cost over the horizon (None when IPOPT failed).
    X : ndarray or None
        States at the grid nodes, shape (N + 1, n).
    status : str
        ``ok`` | ``solver_failed``.
    message : str
        IPOPT's return status and the optimality statement.
    optimality : str
        ``global`` (convex discretized program) or ``local`` (a KKT point of a nonconvex program).
    path_min_margin : float or None
        Minimum over the fine grid of every unsafe margin ``-min_k p_k`` (>= 0: outside every set), on the
        collocation polynomials and on the replay.
    J_replay, defect : float or None
        The cost of the replay (every interval integrated by CVODES from its node under its input polynomial)
        and its largest node defect: how far the collocation path is from a true trajectory.
    path_feasible : bool or None
        ``path_min_margin >= 0`` (None without unsafe sets).
    margin : float
        The margin the accepted solve enforced at the collocation points.
    """

    J: float | None
    X: np.ndarray | None
    status: str
    message: str
    optimality: str = "local"
    path_min_margin: float | None = None
    path_feasible: bool | None = None
    margin: float = UNSAFE_MARGIN
    J_replay: float | None = None
    defect: float | None = None
    U: np.ndarray | None = None  # inputs at the collocation points, shape (N * d, m)
    starts: int = 0
    notes: list[str] = field(default_factory=list)


def _radau() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Collocation points tau (with 0 first), derivative matrix C and quadrature weights B of Radau IIA."""
    import casadi as ca

    tau = np.append(0.0, ca.collocation_points(DEGREE, "radau"))
    d = DEGREE
    C = np.zeros((d + 1, d + 1))  # C[j, r]: derivative of Lagrange basis j at point r
    B = np.zeros(d + 1)
    for j in range(d + 1):
        p = np.poly1d([1.0])
        for r in range(d + 1):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dp = np.polyder(p)
        C[j] = dp(tau)
        B[j] = np.polyint(p)(1.0)
    return tau, C, B


def lagrange_matrix(tau: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Values of the Lagrange basis on ``tau`` at the points ``s``: shape (len(s), len(tau))."""
    L = np.ones((len(s), len(tau)))
    for j in range(len(tau)):
        for r in range(len(tau)):
            if r != j:
                L[:, j] *= (s - tau[r]) / (tau[j] - tau[r])
    return L


def is_convex(f: list[Poly], g: list[list[Poly]], q: Poly, unsafe: list[list[Poly]]) -> bool:
    """Whether the optimal-control program is convex (see the module docstring)."""
    if any(p.nterms and p.degree() > 1 for p in f):
        return False
    if any(p.nterms and p.degree() > 0 for row in g for p in row):
        return False

    def convex_quadratic(p: Poly) -> bool:
        if not p.nterms:
            return True
        if p.degree() > 2:
            return False
        n = p.nvars
        H = np.zeros((n, n))
        for e, c in p.as_dict().items():
            if sum(e) == 2:
                idx = [i for i in range(n) for _ in range(e[i])]
                a, b = idx
                H[a, b] += float(c) if a != b else 2 * float(c)
                if a != b:
                    H[b, a] += float(c)
        return bool(np.linalg.eigvalsh(H).min() >= -1e-12)

    if not convex_quadratic(q):
        return False
    return all(len(S) == 1 and convex_quadratic(S[0]) for S in unsafe)


@dataclass
class OptimalProblem:
    """The collocation NLP, built once and re-solved per initial state (and per margin)."""

    opti: Any
    X: Any
    Xc: Any
    U: Any
    x0: Any
    margin: Any
    J: Any
    N: int
    n: int
    m: int
    tau: np.ndarray
    unsafe: list[list[Poly]]
    convex: bool
    replay: Any = None  # CVODES over each interval from its node with the interval's input polynomial (mapped)


def build_optimal(f: list[Poly], g: list[list[Poly]], q: Poly, R: np.ndarray, unsafe: list[list[Poly]],
                  horizon: float, N: int, bounds: np.ndarray | None = None) -> OptimalProblem:
    """The Radau collocation program over ``N`` intervals of the horizon (see the module docstring).

    ``bounds`` (m, 2), +-inf where unbounded: input bounds, enforced at every collocation point.
    """
    import casadi as ca

    n, m, d = len(f), R.shape[0], DEGREE
    tau, C, B = _radau()
    h = horizon / N
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    fx = ca.vertcat(*[p.to_casadi(xs) for p in f])
    G = ca.SX(n, m)
    for i in range(n):
        for j in range(m):
            if g[i][j].nterms:
                G[i, j] = g[i][j].to_casadi(xs)
    rhs = fx + ca.mtimes(G, us)
    cost = q.to_casadi(xs) + ca.mtimes([us.T, ca.DM(R), us])
    dyn = ca.Function("dyn", [xs, us], [rhs, cost])
    # one interval: start node xk, collocation states xc (n x d), inputs uc (m x d)
    xk, xc, uc = ca.SX.sym("xk", n), ca.SX.sym("xc", n, d), ca.SX.sym("uc", m, d)
    pts = ca.horzcat(xk, xc)  # n x (d + 1)
    res, J = [], 0
    for r in range(1, d + 1):
        xp = ca.mtimes(pts, ca.DM(C[:, r]))
        fr, cr = dyn(xc[:, r - 1], uc[:, r - 1])
        res.append(xp - h * fr)
        J = J + B[r] * cr * h
    marg = []
    for S in unsafe:
        for r in range(d):
            pk = ca.vertcat(*[p.to_casadi(xc[:, r]) for p in S])
            marg.append(ca.mmin(pk) if len(S) > 1 else pk)
    interval = ca.Function("interval", [xk, xc, uc], [ca.vertcat(*res), J, ca.vertcat(*marg) if marg else ca.SX(0, 1)])
    F = interval.map(N)
    opti = ca.Opti()
    X = opti.variable(n, N + 1)
    Xc = opti.variable(n, N * d)
    U = opti.variable(m, N * d)
    x0 = opti.parameter(n)
    margin = opti.parameter()
    Res, Jk, Mk = F(X[:, :N], Xc, U)
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(ca.vec(Res) == 0)
    opti.subject_to(X[:, 1:] == Xc[:, d - 1::d])  # Radau: the last collocation point is the interval end
    if unsafe:
        opti.subject_to(ca.vec(Mk) <= -margin)
    for j in range(m if bounds is not None else 0):
        if np.isfinite(bounds[j, 0]):
            opti.subject_to(U[j, :] >= float(bounds[j, 0]))
        if np.isfinite(bounds[j, 1]):
            opti.subject_to(U[j, :] <= float(bounds[j, 1]))
    Jtot = ca.sum2(Jk)
    opti.minimize(Jtot)
    opti.solver("ipopt", {"print_time": False, "error_on_fail": False, "show_eval_warnings": False},
                {"print_level": 0, "sb": "yes", "max_iter": 1000, "tol": 1e-10, "acceptable_tol": 1e-8})
    # the replay: each interval integrated by CVODES from its node under u(t) = the Lagrange polynomial
    # through the interval's collocation inputs, sampled at CHECK_POINTS points
    t, c, p = ca.SX.sym("t"), ca.SX.sym("c"), ca.SX.sym("p", m * d)
    Lc = [1.0] * d
    s_ = t / h
    for j in range(d):
        for r in range(d):
            if r != j:
                Lc[j] = Lc[j] * (s_ - tau[1 + r]) / (tau[1 + j] - tau[1 + r])
    u_t = ca.mtimes(ca.reshape(p, m, d), ca.vertcat(*Lc))
    rhs_t, cost_t = dyn(xs, u_t)
    sub = list(h * np.linspace(0.0, 1.0, CHECK_POINTS + 1)[1:])
    replay = ca.integrator("replay", "cvodes", {"x": ca.vertcat(xs, c), "p": p, "t": t, "ode": ca.vertcat(rhs_t, cost_t)},
                           0.0, sub, {"reltol": 1e-10, "abstol": 1e-10, "max_num_steps": 20000,
                                      "disable_internal_warnings": True}).map(N)
    return OptimalProblem(opti, X, Xc, U, x0, margin, Jtot, N, n, m, tau, unsafe, is_convex(f, g, q, unsafe),
                          replay)


def replay(op: OptimalProblem, X: np.ndarray, U: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Integrate every interval from its node under its input polynomial (CVODES).

    Returns the replayed cost (sum over the intervals), the largest node defect ``|x_end - X_{k+1}|`` and the
    replayed states on :data:`CHECK_POINTS` points per interval, shape (N * P, n).
    """
    z0 = np.vstack([X[:-1].T, np.zeros((1, op.N))])
    p = U.reshape(op.N, DEGREE * op.m).T
    Zs = np.array(op.replay(x0=z0, p=p)["xf"]).T.reshape(op.N, CHECK_POINTS, op.n + 1)
    defect = float(np.abs(Zs[:, -1, :op.n] - X[1:]).max())
    return float(Zs[:, -1, op.n].sum()), defect, Zs[:, :, :op.n].reshape(-1, op.n)


def _interior(tau: np.ndarray, Xg: np.ndarray, N: int) -> np.ndarray:
    """Linear interpolation of node values (N + 1, k) at the collocation points: shape (k, N * d)."""
    s = (np.arange(N)[:, None] + tau[None, 1:]).reshape(-1)
    return np.stack([np.interp(s, np.arange(N + 1), Xg[:, c]) for c in range(Xg.shape[1])])


def fine_path(op: OptimalProblem, X: np.ndarray, Xc: np.ndarray) -> np.ndarray:
    """The collocation state polynomials on :data:`CHECK_POINTS` points per interval: shape (N * P + 1, n)."""
    d = DEGREE
    s = np.linspace(0.0, 1.0, CHECK_POINTS + 1)[:-1]
    L = lagrange_matrix(op.tau, s)  # (P, d + 1)
    pts = np.concatenate([X[:-1, None, :], Xc.reshape(op.N, d, op.n)], axis=1)  # (N, d + 1, n)
    fine = np.einsum("pj,kjn->kpn", L, pts).reshape(-1, op.n)
    return np.vstack([fine, X[-1:]])


def path_margin(unsafe: list[list[Poly]], P: np.ndarray) -> float | None:
    """Minimum over the points of every unsafe margin ``-min_k p_k`` (None without unsafe sets)."""
    if not unsafe:
        return None
    return float(min((-np.min(np.stack([p.evaluate(P) for p in S]), axis=0)).min() for S in unsafe))


def _solve_once(op: OptimalProblem, x0: np.ndarray, Xw: np.ndarray, Uw: np.ndarray, margin: float,
                guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                ) -> tuple[float | None, tuple[np.ndarray, np.ndarray, np.ndarray] | None, str]:
    op.opti.set_value(op.x0, x0)
    op.opti.set_value(op.margin, margin)
    if guess is not None:
        op.opti.set_initial(op.X, guess[0].T)
        op.opti.set_initial(op.Xc, guess[1].T)
        op.opti.set_initial(op.U, guess[2].T)
    else:
        op.opti.set_initial(op.X, Xw.T)
        op.opti.set_initial(op.Xc, _interior(op.tau, Xw, op.N))
        op.opti.set_initial(op.U, _interior(op.tau, Uw, op.N))
    try:
        sol = op.opti.solve()
    except RuntimeError as exc:  # defensive: error_on_fail is off
        return None, None, str(exc).splitlines()[-1]
    stats = op.opti.stats()
    status = str(stats.get("return_status", ""))
    if not stats.get("success", False) and status != "Solved_To_Acceptable_Level":
        return None, None, status
    X = np.array(sol.value(op.X)).reshape(op.n, -1).T
    Xc = np.array(sol.value(op.Xc)).reshape(op.n, -1).T
    U = np.array(sol.value(op.U)).reshape(op.m, -1).T
    return float(sol.value(op.J)), (X, Xc, U), status


def solve_optimal(op: OptimalProblem, x0: np.ndarray, warm: list[tuple[np.ndarray, np.ndarray]]) -> OptimumRecord:
    """Solve from ``x0`` warm-started from each (X, U) node guess in turn; keep the best path-checked solution.

    Each start's solution is checked on the fine grid; where it enters an unsafe set between collocation
    points the margin is raised by twice the violation and the program re-solved from that solution.
    """
    best: OptimumRecord | None = None
    last = "IPOPT did not converge"
    for Xw, Uw in warm:
        margin = UNSAFE_MARGIN
        J, sol, status = _solve_once(op, x0, Xw, Uw, margin)
        rounds = 0
        pm = None
        while sol is not None:
            J_rep, defect, Xrep = replay(op, sol[0], sol[2])
            pm = path_margin(op.unsafe, np.vstack([fine_path(op, sol[0], sol[1]), Xrep]))
            if pm is None or pm >= 0 or rounds >= REFINE_ROUNDS:
                break
            rounds += 1
            margin = margin + 2 * (-pm)
            J, sol2, status = _solve_once(op, x0, Xw, Uw, margin, guess=sol)
            if sol2 is None:
                break
            sol = sol2
        if sol is None or J is None:
            last = f"IPOPT: {status}"
            continue
        feasible = None if pm is None else bool(pm >= 0)
        rec = OptimumRecord(J, sol[0], "ok", f"IPOPT: {status}", "global" if op.convex else "local",
                            pm, feasible, margin, J_replay=J_rep, defect=defect, U=sol[2])
        if abs(J_rep - J) > 1e-3 * max(abs(J), 1e-12):
            rec.notes.append(f"the replayed cost {J_rep:.6g} differs from the collocation cost by more than 0.1%: "
                             "refine simulate.steps")
        if rounds:
            rec.notes.append(f"path constraint violated between collocation points: re-solved {rounds} time(s) "
                             f"with margin {margin:.3g}")
        if best is None or (rec.path_feasible is not False and (best.path_feasible is False or J < best.J)):
            best = rec
    if best is None:
        return OptimumRecord(None, None, "solver_failed", last, "local" if not op.convex else "global",
                             starts=len(warm))
    best.starts = len(warm)
    if best.optimality == "global":
        best.message += "; convex program: globally optimal (for the discretization)"
    else:
        best.message += f"; nonconvex program: locally optimal (best of {len(warm)} start(s))"
    if best.path_feasible is False:
        best.message += f"; ENTERS an unsafe set between collocation points (margin {best.path_min_margin:.3g})"
    return best
