"""Closed-loop simulation of a result against baselines (returns data; draws nothing).

From the same initial states, four controllers are compared (DESIGN.md section 6):

``initial``
    the initial policy u^0 (iterate 0's policy);
``cbf_qp``
    a CBF-QP safety filter on u^0 with iterate 0's certified barrier h^0,
    ``min ||u - u0(x)||_R^2  s.t.  dh/dx (f + g u) + alpha h >= 0`` (closed form for one constraint);
``safe``
    the final certified safe policy;
``optimal``
    the constrained open-loop optimum from each initial state (CasADi ``Opti`` + IPOPT, multiple
    shooting with RK4 steps, every unsafe set a path constraint at the nodes): the reference that no
    feedback policy can beat.

Each feedback closed loop is built once as a CasADi function and integrated by CVODES with the running
cost ``q + u'Ru`` as an extra state.  Finite-time blow-up (``|x|`` above a large bound: the state is
frozen there) and integrator failures are recorded outcomes of that run, never a crash.

Sign conventions: an unsafe set is ``{x : p_k(x) >= 0 for all k}``; its *margin* at x is
``-min_k p_k(x)`` (the paper's ``t_j(x)``), positive outside the set.  A run's ``unsafe_min[j]`` is the
minimum over time of that margin: ``<= 0`` means the trajectory touched or entered set j.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .errors import InputError, SafepiError
from .poly import Poly
from .result import poly_from_json, problem_data

CONTROLLERS = ("initial", "cbf_qp", "safe", "optimal")
LABELS = {
    "initial": "initial policy u0",
    "cbf_qp": "CBF-QP filter on u0",
    "safe": "safe policy (final)",
    "optimal": "constrained optimum",
    "autonomous": "autonomous dynamics",
}
SHORT = {"initial": "u0", "cbf_qp": "CBF-QP", "safe": "safe", "optimal": "optimum", "autonomous": "autonomous"}
DEFAULT_HORIZON = 20.0
DEFAULT_STEPS = 400
DEFAULT_ALPHA = 1.0
DEFAULT_SAMPLES = 6
BOUND_RTOL = 1e-6
UNSAFE_MARGIN = 1e-6  # the optimum keeps this margin from the (closed) unsafe sets at every node  # relative slack of the check J <= V(x0) (integration error)


class SimulationError(SafepiError):
    """A result cannot be simulated (no certified iterate, inconsistent data)."""


# --------------------------------------------------------------------------- the result, decoded
@dataclass
class ResultModel:
    """What the simulation and the plots need from a result file, as polynomials.

    Attributes
    ----------
    states, inputs : tuple of str
        Variable names.
    f, g : list of Poly, list of list of Poly
        Drift (n) and input matrix (n x m).
    q, R : Poly, ndarray
        Running cost ``q(x) + u'Ru``.
    unsafe : list of list of Poly
        Unsafe set j is ``{p >= 0 for every p in unsafe[j]}``.
    domain : ndarray, shape (n, 2)
        The box Omega.
    u0, h0, V0 : initial policy, barrier and value (iterate 0)
    policy, h, V, delta : final safe policy, barrier, value and slack
    """

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    f: list[Poly]
    g: list[list[Poly]]
    q: Poly
    R: np.ndarray
    unsafe: list[list[Poly]]
    unsafe_text: list[str]
    domain: np.ndarray
    u0: list[Poly] | None
    h0: Poly | None
    V0: Poly | None
    policy: list[Poly] | None
    h: Poly | None
    V: Poly | None
    delta: float
    final_index: int
    simulate: dict[str, Any]
    plot: dict[str, Any]
    seed: int
    iterates: list[dict[str, Any]] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)


def _polys(d: Any, names: tuple[str, ...], where: str) -> list[Poly] | None:
    if d is None:
        return None
    if not isinstance(d, list):
        raise InputError(f"{where}: expected a list of polynomials")
    return [poly_from_json(p, names, f"{where}[{i}]") for i, p in enumerate(d)]


def model_from_result(data: dict[str, Any]) -> ResultModel:
    """Decode the parts of a result file that simulation and plotting use.

    Parameters
    ----------
    data : dict
        A parsed ``result.json`` (see :func:`safepi_cli.result.read_result`).

    Returns
    -------
    ResultModel

    Raises
    ------
    InputError
        The problem section is malformed.
    SimulationError
        The result holds no certified iterate.
    """
    if not isinstance(data.get("problem"), dict):
        raise InputError("result file: 'problem' must be a mapping")
    P = data["problem"]
    pd = problem_data(P)
    names, inputs, f, g, R, unsafe, unsafe_text = pd.names, pd.inputs, pd.f, pd.g, pd.R, pd.unsafe, pd.unsafe_text
    q = pd.q if pd.q is not None else Poly.zero(names)
    if pd.domain is None:
        raise InputError("problem section: domain is missing")
    domain = pd.domain
    iterates = data.get("iterates") or []
    if not iterates:
        raise SimulationError("the result holds no certified iterate: nothing to simulate or plot")
    it0 = iterates[0]
    fin = data.get("final") or {
        "index": iterates[-1].get("index", len(iterates) - 1),
        "V": iterates[-1].get("V"), "policy": iterates[-1].get("policy"),
        "barrier": iterates[-1].get("h"), "delta": iterates[-1].get("delta", 0.0),
    }

    def opt_poly(d: Any, where: str) -> Poly | None:
        return None if d is None else poly_from_json(d, names, where)

    settings = data.get("settings") or {}
    return ResultModel(
        name=str(P.get("name", "result")), states=names, inputs=inputs, f=f, g=g, q=q, R=R,
        unsafe=unsafe, unsafe_text=unsafe_text, domain=domain,
        u0=_polys(it0.get("policy"), names, "iterates[0].policy"),
        h0=opt_poly(it0.get("h"), "iterates[0].h"), V0=opt_poly(it0.get("V"), "iterates[0].V"),
        policy=_polys(fin.get("policy"), names, "final.policy"),
        h=opt_poly(fin.get("barrier"), "final.barrier"), V=opt_poly(fin.get("V"), "final.V"),
        delta=float(fin.get("delta") or 0.0), final_index=int(fin.get("index", len(iterates) - 1)),
        simulate=dict(P.get("simulate") or {}), plot=dict(P.get("plot") or {}),
        seed=int(settings.get("seed", 0) or 0), iterates=list(iterates),
    )


# --------------------------------------------------------------------------- records
@dataclass
class SimSettings:
    """Simulation settings (from the problem's ``simulate:`` section)."""

    horizon: float = DEFAULT_HORIZON
    steps: int = DEFAULT_STEPS
    alpha: float = DEFAULT_ALPHA
    samples: int = DEFAULT_SAMPLES
    bound: float = 1e3
    initial_states_source: str = "problem"


@dataclass
class Run:
    """One controller from one initial state.

    ``J`` is the cost over the horizon (None when the run blew up or failed); ``x`` the trajectory on the
    shared time grid (truncated at a blow-up or failure).
    """

    controller: str
    x0_index: int
    x0: list[float]
    outcome: str  # ok | diverged | integrator_failed | solver_failed | infeasible | skipped
    message: str = ""
    J: float | None = None
    J_over_J_opt: float | None = None
    V_x0: float | None = None
    bound_applies: bool = False
    bound_holds: bool | None = None
    h_min: float | None = None
    h0_min: float | None = None
    unsafe_min: list[float | None] = field(default_factory=list)
    entered_unsafe: bool = False
    entered_sets: list[int] = field(default_factory=list)
    final_distance: float | None = None
    seconds: float = 0.0
    x: list[list[float]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("J", "J_over_J_opt", "V_x0", "h_min", "h0_min", "final_distance"):
            d[k] = _clean(d[k])
        d["unsafe_min"] = [_clean(v) for v in self.unsafe_min]
        d["x"] = [[_clean(v) for v in row] for row in self.x]
        return d


def _clean(v: Any) -> float | None:
    """A JSON-safe float (None for missing, NaN or infinite values)."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def settings_of(model: ResultModel) -> SimSettings:
    """The simulation settings of a result, defaults filled in."""
    s = model.simulate
    scale = float(np.abs(model.domain).max()) if model.domain.size else 1.0
    try:
        out = SimSettings(
            horizon=float(s.get("horizon", DEFAULT_HORIZON)),
            steps=int(s.get("steps", DEFAULT_STEPS)),
            alpha=float(s.get("alpha", DEFAULT_ALPHA)),
            samples=int(s.get("samples", DEFAULT_SAMPLES)),
            bound=1e3 * max(scale, 1.0),
            initial_states_source="problem" if s.get("initial_states") else "sampled",
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"problem.simulate: {exc}") from None
    if out.horizon <= 0 or out.steps < 2 or out.samples < 1:
        raise InputError("problem.simulate: horizon must be positive, steps >= 2, samples >= 1")
    return out


# --------------------------------------------------------------------------- initial states
def default_initial_states(model: ResultModel, samples: int = DEFAULT_SAMPLES) -> np.ndarray:
    """A seeded sample of states of the final safe set inside the domain, half of them on its boundary.

    The boundary points lie on the boundary of ``{h >= 0} ∩ Omega`` (rays from the origin, bisection),
    just inside, so that the certified cost bound applies to every point.
    """
    rng = np.random.default_rng(model.seed)
    lo, hi = model.domain[:, 0], model.domain[:, 1]
    h = model.h if model.h is not None else model.h0
    n_bnd = samples // 2
    n_in = samples - n_bnd
    pts = lo + (hi - lo) * rng.random((4000, model.n))
    ok = _inside_safe(model, h, pts)
    interior = pts[ok][:n_in]
    # boundary: along rays x = t d from the origin, the first exit from {h >= 0} ∩ Omega ∩ safe
    d = rng.standard_normal((max(n_bnd, 1) * 4, model.n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        tmax = np.min(np.where(d > 0, hi / d, np.where(d < 0, lo / d, np.inf)), axis=1)
    tmax = np.where(np.isfinite(tmax) & (tmax > 0), tmax, 0.0)
    ts = np.linspace(0.0, 1.0, 201)[None, :] * tmax[:, None]  # (K, 201)
    ray = d[:, None, :] * ts[:, :, None]
    inside = _inside_safe(model, h, ray.reshape(-1, model.n)).reshape(ray.shape[:2])
    inside[:, 0] = True
    first_out = np.where(~inside.all(axis=1), np.argmin(inside, axis=1), inside.shape[1])
    a = ts[np.arange(len(d)), first_out - 1]
    b = np.where(first_out < inside.shape[1], ts[np.arange(len(d)), np.minimum(first_out, 200)], a)
    for _ in range(40):  # vectorized bisection: a inside, b outside
        mid = 0.5 * (a + b)
        mi = _inside_safe(model, h, d * mid[:, None])
        a, b = np.where(mi, mid, a), np.where(mi, b, mid)
    boundary = d * (a * (1 - 1e-6))[:, None]
    boundary = boundary[np.linalg.norm(boundary, axis=1) > 1e-6][:n_bnd]
    out = np.vstack([interior, boundary]) if n_bnd else interior
    if out.shape[0] == 0:
        raise SimulationError("no point of the domain lies in the safe set: give simulate.initial_states")
    return out


def _inside_safe(model: ResultModel, h: Poly | None, pts: np.ndarray) -> np.ndarray:
    lo, hi = model.domain[:, 0], model.domain[:, 1]
    ok = np.all((pts >= lo) & (pts <= hi), axis=1)
    if h is not None:
        ok &= h.evaluate(pts) >= 0
    for S in model.unsafe:
        ok &= ~np.all(np.stack([p.evaluate(pts) >= 0 for p in S]), axis=0)
    return ok


def initial_states(model: ResultModel, settings: SimSettings) -> np.ndarray:
    """The problem's ``simulate.initial_states``, or a seeded sample of the final safe set."""
    given = model.simulate.get("initial_states")
    if given:
        try:
            arr = np.array(given, dtype=float).reshape(-1, model.n)
        except (TypeError, ValueError):
            raise InputError("problem.simulate.initial_states: must be a list of points") from None
        return arr
    return default_initial_states(model, settings.samples)


# --------------------------------------------------------------------------- CasADi closed loops
def _casadi_vec(polys: list[Poly], x: Any) -> Any:
    import casadi as ca

    return ca.vertcat(*[p.to_casadi(x) for p in polys]) if polys else ca.SX(0, 1)


def _g_matrix(model: ResultModel, x: Any) -> Any:
    """The input matrix g(x) as a CasADi SX matrix (n x m)."""
    import casadi as ca

    G = ca.SX(model.n, model.m)
    for i in range(model.n):
        for j in range(model.m):
            if model.g[i][j].nterms:
                G[i, j] = model.g[i][j].to_casadi(x)
    return G


def _open_loop(model: ResultModel, x: Any, u: Any) -> tuple[Any, Any]:
    """``f(x) + g(x) u`` and ``q(x) + u'Ru`` as CasADi expressions."""
    import casadi as ca

    fx = _casadi_vec(model.f, x)
    if model.m:
        G = _g_matrix(model, x)
        rhs = fx + ca.mtimes(G, u)
        cost = model.q.to_casadi(x) + ca.mtimes([u.T, ca.DM(model.R), u])
    else:
        rhs, cost = fx, model.q.to_casadi(x)
    return rhs, cost


def cbf_qp_expression(model: ResultModel, x: Any, u0: Any, h: Poly, alpha: float) -> Any:
    """The CBF-QP filtered input as one CasADi expression.

    ``u = u0 + max(0, -(Lf h + Lg h u0 + alpha h)) R^-1 Lg h' / (Lg h R^-1 Lg h')`` (u0 where Lg h = 0).
    """
    import casadi as ca

    hx = h.to_casadi(x)
    grad = ca.gradient(hx, x)
    Gm = _g_matrix(model, x)
    rhs0 = _casadi_vec(model.f, x)
    Lf = ca.dot(grad, rhs0)
    Lg = ca.mtimes(grad.T, Gm)  # 1 x m
    Rinv = ca.DM(np.linalg.inv(model.R))
    RLg = ca.mtimes(Rinv, Lg.T)  # m x 1
    den = ca.mtimes(Lg, RLg)
    psi = Lf + ca.mtimes(Lg, u0) + alpha * hx
    lam = ca.fmax(0, -psi)
    tiny = 1e-12
    gain = ca.if_else(den > tiny, lam / ca.fmax(den, tiny), 0)
    return u0 + gain * RLg


def controller_expressions(model: ResultModel, x: Any, alpha: float) -> dict[str, Any]:
    """The feedback laws compared, as CasADi expressions in ``x`` (empty dict entries are skipped)."""
    import casadi as ca

    if model.m == 0:
        return {"autonomous": ca.SX(0, 1)}
    out: dict[str, Any] = {}
    if model.u0 is not None:
        u0 = _casadi_vec(model.u0, x)
        out["initial"] = u0
        if model.h0 is not None:
            out["cbf_qp"] = cbf_qp_expression(model, x, u0, model.h0, alpha)
    if model.policy is not None:
        out["safe"] = _casadi_vec(model.policy, x)
    return out


@dataclass
class _Loop:
    """One closed loop, built once: integrator over the whole grid and a one-step fallback."""

    name: str
    full: Any
    step: Any
    ufun: Any


def _build_loop(model: ResultModel, name: str, x: Any, u: Any, grid: np.ndarray, bound: float) -> _Loop:
    import casadi as ca

    rhs, cost = _open_loop(model, x, u)
    c = ca.SX.sym("c")
    # freeze the state at |x| = bound: a finite-time blow-up becomes a recorded outcome, not a crash
    running = ca.sumsqr(x) <= bound**2
    ode = ca.if_else(running, ca.vertcat(rhs, cost), ca.SX.zeros(model.n + 1, 1))
    dae = {"x": ca.vertcat(x, c), "ode": ode}
    opts = {"reltol": 1e-10, "abstol": 1e-10, "max_num_steps": 20000, "disable_internal_warnings": True}
    full = ca.integrator(f"loop_{name}", "cvodes", dae, 0.0, grid[1:], opts)
    step = ca.integrator(f"step_{name}", "cvodes", dae, 0.0, [grid[1] - grid[0]], opts)
    ufun = ca.Function(f"u_{name}", [x], [u])
    return _Loop(name, full, step, ufun)


def _integrate(loop: _Loop, x0: np.ndarray, nsteps: int) -> tuple[np.ndarray, np.ndarray, str, str]:
    """Integrate from x0: (states (K, n), accumulated cost (K,), outcome, message)."""
    z0 = np.concatenate([x0, [0.0]])
    try:
        Z = np.array(loop.full(x0=z0)["xf"]).T
        Z = np.vstack([z0, Z])
        outcome, msg = "ok", ""
    except RuntimeError:
        # step interval by interval to keep the trajectory up to the failure
        rows = [z0]
        outcome, msg = "integrator_failed", "CVODES failed"
        for k in range(nsteps):
            try:
                rows.append(np.array(loop.step(x0=rows[-1])["xf"]).reshape(-1))
            except RuntimeError:
                msg = f"CVODES failed at step {k + 1} of {nsteps}"
                break
        Z = np.array(rows)
    return Z[:, :-1], Z[:, -1], outcome, msg


# --------------------------------------------------------------------------- metrics
def _unsafe_margins(model: ResultModel, X: np.ndarray) -> np.ndarray:
    """Margin ``-min_k p_k(x)`` of every unsafe set along X: shape (J, K), positive outside."""
    if not model.unsafe:
        return np.zeros((0, X.shape[0]))
    return np.stack([-np.min(np.stack([p.evaluate(X) for p in S]), axis=0) for S in model.unsafe])


def _fill_metrics(run: Run, model: ResultModel, X: np.ndarray, cost: np.ndarray | None) -> None:
    good = np.all(np.isfinite(X), axis=1)
    X = X[good]
    run.x = X.tolist()
    if X.shape[0] == 0:
        return
    if run.outcome == "ok" and cost is not None:
        run.J = float(cost[good][-1])
    if model.h is not None:
        run.h_min = float(model.h.evaluate(X).min())
    if model.h0 is not None:
        run.h0_min = float(model.h0.evaluate(X).min())
    marg = _unsafe_margins(model, X)
    run.unsafe_min = [float(v) for v in marg.min(axis=1)] if marg.size else [None] * len(model.unsafe)
    run.entered_sets = [j for j in range(marg.shape[0]) if marg[j].min() <= 0]
    run.entered_unsafe = bool(run.entered_sets)
    run.final_distance = float(np.linalg.norm(X[-1]))


# --------------------------------------------------------------------------- the optimum
@dataclass
class _OptimalProblem:
    """The multiple-shooting NLP, built once and re-solved per initial state."""

    opti: Any
    X: Any
    U: Any
    x0: Any
    J: Any
    N: int


def _build_optimal(model: ResultModel, settings: SimSettings, substeps: int = 2) -> _OptimalProblem:
    """Multiple shooting over the horizon, RK4 steps, first-order-hold inputs, unsafe sets as constraints."""
    import casadi as ca

    n, m, N = model.n, model.m, settings.steps
    dt = settings.horizon / N
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    rhs, cost = _open_loop(model, xs, us)
    dyn = ca.Function("dyn", [xs, us], [ca.vertcat(rhs, cost)])
    # one interval: RK4 substeps on (x, cost) with u linear between the nodes (first-order hold)
    xa, ua, ub = ca.SX.sym("xa", n), ca.SX.sym("ua", m), ca.SX.sym("ub", m)
    z = ca.vertcat(xa, 0)
    hs = dt / substeps
    for s in range(substeps):
        def u_at(frac: float, s: int = s) -> Any:
            w = (s + frac) / substeps
            return (1 - w) * ua + w * ub

        k1 = dyn(z[:n], u_at(0.0))
        k2 = dyn(z[:n] + hs / 2 * k1[:n], u_at(0.5))
        k3 = dyn(z[:n] + hs / 2 * k2[:n], u_at(0.5))
        k4 = dyn(z[:n] + hs * k3[:n], u_at(1.0))
        z = z + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.Function("interval", [xa, ua, ub], [z[:n], z[n]]).map(N)
    opti = ca.Opti()
    X = opti.variable(n, N + 1)
    U = opti.variable(m, N + 1)
    x0 = opti.parameter(n)
    Xn, C = F(X[:, :N], U[:, :N], U[:, 1:])
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, 1:] == Xn)
    for S in model.unsafe:
        # outside the set {p_k >= 0 for all k}: at least one p_k < 0 at every node after the first
        pk = ca.vertcat(*[p.to_casadi(xs) for p in S])
        viol = ca.mmin(pk) if len(S) > 1 else pk
        g = ca.Function("unsafe", [xs], [viol]).map(N)
        opti.subject_to(g(X[:, 1:]) <= -UNSAFE_MARGIN)
    J = ca.sum2(C)
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False, "error_on_fail": False, "show_eval_warnings": False},
                {"print_level": 0, "sb": "yes", "max_iter": 500, "tol": 1e-10, "acceptable_tol": 1e-8})
    return _OptimalProblem(opti, X, U, x0, J, N)


def _solve_optimal(op: _OptimalProblem, x0: np.ndarray, warm: list[tuple[np.ndarray, np.ndarray]]
                   ) -> tuple[float | None, np.ndarray | None, str, str]:
    """Solve from x0 warm-started from each (X, U) guess in turn; keep the best successful solution."""
    best: tuple[float | None, np.ndarray | None, str, str] = (None, None, "solver_failed", "IPOPT did not converge")
    for Xw, Uw in warm:
        op.opti.set_value(op.x0, x0)
        op.opti.set_initial(op.X, Xw.T)
        op.opti.set_initial(op.U, Uw.T)
        try:
            sol = op.opti.solve()
        except RuntimeError as exc:  # defensive: error_on_fail is off
            best = best if best[0] is not None else (None, None, "solver_failed", str(exc).splitlines()[-1])
            continue
        stats = op.opti.stats()
        status = str(stats.get("return_status", ""))
        if not stats.get("success", False) and status not in ("Solved_To_Acceptable_Level",):
            if best[0] is None:
                best = (None, None, "solver_failed", f"IPOPT: {status}")
            continue
        J = float(sol.value(op.J))
        if best[0] is None or J < best[0]:
            Xs = np.array(sol.value(op.X)).reshape(-1, op.N + 1).T
            best = (J, Xs, "ok", f"IPOPT: {status}")
    return best


def _pad(X: np.ndarray, K: int) -> np.ndarray:
    if X.shape[0] >= K:
        return X[:K]
    return np.vstack([X, np.repeat(X[-1:], K - X.shape[0], axis=0)])


# --------------------------------------------------------------------------- public API
def simulate_result(data: dict[str, Any], optimum: bool = True) -> dict[str, Any]:
    """Simulate the controllers of a result from its initial states.

    Parameters
    ----------
    data : dict
        A parsed ``result.json``.
    optimum : bool
        Also compute the constrained optimum (IPOPT) from every initial state.

    Returns
    -------
    dict
        JSON-ready: ``settings``, ``controllers``, ``initial_states``, ``t`` (shared time grid),
        ``runs`` (one per controller and initial state, see :class:`Run`), ``bound_violations``
        (runs of the certified policy with delta = 0 from a point of the safe set where J > V(x0):
        a bug when not empty), ``ok`` and ``seconds``.
    """
    import casadi as ca

    t_start = time.perf_counter()
    model = model_from_result(data)
    st = settings_of(model)
    X0 = initial_states(model, st)
    grid = np.linspace(0.0, st.horizon, st.steps + 1)
    x = ca.SX.sym("x", model.n)
    laws = controller_expressions(model, x, st.alpha)
    certified = "autonomous" if model.m == 0 else "safe"
    runs: list[Run] = []
    traj: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
    for name, u in laws.items():
        loop = _build_loop(model, name, x, u, grid, st.bound)
        for i, x0 in enumerate(X0):
            t = time.perf_counter()
            Xt, cost, outcome, msg = _integrate(loop, x0, st.steps)
            run = Run(name, i, x0.tolist(), outcome, msg)
            norms = np.linalg.norm(Xt, axis=1)
            blown = np.nonzero(~np.isfinite(norms) | (norms >= st.bound * (1 - 1e-9)))[0]
            if blown.size:
                k = int(blown[0])
                run.outcome = "diverged"
                run.message = f"|x| reached {st.bound:g} at t = {grid[min(k, len(grid) - 1)]:.3g} (finite-time blow-up)"
                Xt, cost = Xt[: k + 1], cost[: k + 1]
            _fill_metrics(run, model, Xt, cost)
            if run.outcome == "ok":
                U = np.array(loop.ufun.map(Xt.shape[0])(Xt.T)).T.reshape(Xt.shape[0], -1)
                traj[(name, i)] = (Xt, U)
            run.seconds = time.perf_counter() - t
            runs.append(run)
    if optimum and model.m > 0:
        op = _build_optimal(model, st)
        for i, x0 in enumerate(X0):
            t = time.perf_counter()
            run = Run("optimal", i, x0.tolist(), "ok")
            if _unsafe_margins(model, x0[None, :]).size and _unsafe_margins(model, x0[None, :]).min() < 0:
                run.outcome, run.message = "infeasible", "the initial state lies in an unsafe set"
                runs.append(run)
                continue
            order = ["safe", "cbf_qp", "initial"]
            warm = [traj[(c, i)] for c in order if (c, i) in traj]
            warm = [(_pad(Xw, st.steps + 1), _pad(Uw, st.steps + 1)) for Xw, Uw in warm]
            if not warm:
                warm = [(np.repeat(x0[None, :], st.steps + 1, axis=0), np.zeros((st.steps + 1, model.m)))]
            # first the safe policy's trajectory; the others only when the first optimum is not below them
            Jopt, Xs, outcome, msg = _solve_optimal(op, x0, warm[:1])
            feedback_J = [r.J for r in runs if r.x0_index == i and r.J is not None and not r.entered_unsafe]
            if len(warm) > 1 and (Jopt is None or (feedback_J and Jopt > min(feedback_J))):
                J2, X2, o2, m2 = _solve_optimal(op, x0, warm[1:])
                if J2 is not None and (Jopt is None or J2 < Jopt):
                    Jopt, Xs, outcome, msg = J2, X2, o2, m2
            run.outcome, run.message, run.J = outcome, msg, Jopt
            if Xs is not None:
                J_keep = run.J
                _fill_metrics(run, model, Xs, None)
                run.J = J_keep
            run.seconds = time.perf_counter() - t
            runs.append(run)
    # ratios and the certified bound
    jopt = {r.x0_index: r.J for r in runs if r.controller == "optimal" and r.J is not None}
    violations = []
    for r in runs:
        if r.J is not None and r.x0_index in jopt and jopt[r.x0_index] > 0:
            r.J_over_J_opt = r.J / jopt[r.x0_index]
        if r.controller == certified and model.V is not None:
            x0 = np.array(r.x0)
            r.V_x0 = float(model.V.evaluate(x0))
            in_safe = model.h is None or float(model.h.evaluate(x0)) >= 0
            r.bound_applies = bool(model.delta == 0 and in_safe)
            if r.bound_applies:
                if r.J is None:
                    r.bound_holds = False
                    r.message = (r.message + "; " if r.message else "") + "no finite cost although certified"
                else:
                    r.bound_holds = bool(r.J <= r.V_x0 * (1 + BOUND_RTOL) + 1e-9)
                if not r.bound_holds:
                    violations.append({"x0_index": r.x0_index, "x0": r.x0, "J": _clean(r.J), "V_x0": r.V_x0,
                                       "outcome": r.outcome})
    return {
        "settings": asdict(st),
        "certified_controller": certified,
        "delta": model.delta,
        "controllers": [{"id": c, "label": LABELS[c]} for c in (*laws, *(["optimal"] if optimum and model.m else []))],
        "initial_states": X0.tolist(),
        "t": grid.tolist(),
        "runs": [r.to_json() for r in runs],
        "bound_violations": violations,
        "ok": not violations,
        "seconds": time.perf_counter() - t_start,
    }


def format_table(sim: dict[str, Any]) -> Any:
    """A :class:`rich.table.Table` of a simulation: one row per initial state and controller."""
    from rich import box
    from rich.table import Table

    def num(v: Any, digits: int = 4) -> str:
        return "-" if v is None else f"{v:.{digits}g}"

    s = sim.get("settings", {})
    t = Table(title=f"closed loop over the horizon T = {s.get('horizon', '?')}: cost J, bound V(x0) (safe policy)",
              caption="u0 initial policy, CBF-QP filter on u0 with h0, safe final policy, optimum IPOPT (J*)",
              box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    for col in ("x0", "ctrl", "outcome", "J", "J/J*", "V(x0)", "min h", "unsafe", "|x(T)|"):
        t.add_column(col, justify="left" if col in ("ctrl", "outcome") else "right", no_wrap=True)
    for r in sim.get("runs", []):
        x0 = "(" + ",".join(f"{v:.3g}" for v in r["x0"]) + ")"
        V = num(r.get("V_x0"))
        if r.get("bound_applies") and r.get("bound_holds") is False:
            V = f"[bold red]{V} < J![/bold red]"
        elif r.get("bound_applies"):
            V = f"[green]{V}[/green]"
        entered = ",".join(str(j + 1) for j in r.get("entered_sets", [])) or "out"
        if entered != "out":
            entered = f"[red]IN {entered}[/red]"
        outcome = r["outcome"] if r["outcome"] == "ok" else f"[yellow]{r['outcome']}[/yellow]"
        t.add_row(x0, SHORT.get(r["controller"], r["controller"]), outcome, num(r.get("J")),
                  num(r.get("J_over_J_opt")), V, num(r.get("h_min"), 3), entered, num(r.get("final_distance"), 2))
    return t


def bound_warnings(sim: dict[str, Any]) -> list[str]:
    """Loud messages for every violated certified bound J <= V(x0) (empty when all hold)."""
    return [
        f"CERTIFIED BOUND VIOLATED from x0 = {v['x0']}: J = {v['J']} > V(x0) = {v['V_x0']:.6g} "
        f"(delta = 0, x0 in the safe set; outcome {v['outcome']}) - this is a bug"
        for v in sim.get("bound_violations", [])
    ]
