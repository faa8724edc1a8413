"""Closed-loop simulation of a result against baselines (returns data; draws nothing).

From the same initial states these controllers are compared (DESIGN.md section 6, issue 16):

``safe``
    the final certified safe policy;
``lqr``, ``pi``, ``nominal``
    nominal controllers (:mod:`safepi_cli.baselines`): LQR of the linearization, the policy iteration's
    result on the problem without unsafe sets (when asked for and when it certifies), the user's
    ``simulate.nominal``;
``<nominal>_cbf``
    that nominal behind the CBF-QP filter with the *final* certified barrier h and its C4 multiplier Z,
    ``min ||u - u_nom||_R^2 s.t. dh/dx (f + g u) + Z h >= 0`` (the baseline a control engineer deploys;
    the QP is feasible everywhere because the certified policy satisfies that constraint, by C4);
``<nominal>_cbf0``
    the same nominal filtered with iterate 0's barrier h^0 and Z^0;
``initial``, ``cbf_qp``
    the initial policy u^0, and u^0 filtered with its own h^0, Z^0 (a reference only: h^0 is certified
    for u^0, so that filter never acts);
``optimal``
    the constrained open-loop optimum from each initial state (:mod:`safepi_cli.optimum`: collocation,
    every unsafe set a path constraint, checked on a fine grid): the reference no feedback beats.

Each feedback closed loop is built once as a CasADi function and integrated by CVODES with the running
cost ``q + u'Ru`` and, for a filtered law, the intervention ``||u - u_nom||_R^2`` as extra states.
Finite-time blow-up (``|x|`` above a large bound: the state is frozen there) and integrator failures are
recorded outcomes of that run, never a crash.

Sign conventions: an unsafe set is ``{x : p_k(x) >= 0 for all k}``; its *margin* at x is
``-min_k p_k(x)`` (the paper's ``t_j(x)``), positive outside the set.  A run's ``unsafe_min[j]`` is the
minimum over time of that margin: ``<= 0`` means the trajectory touched or entered set j.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .baselines import (
    Filter,
    Nominal,
    cbf_filter,
    lqr_nominal,
    saturate,
    unconstrained_policy,
    user_nominal,
)
from .errors import InputError
from .optimum import build_optimal, solve_optimal
from .poly import Poly
from .simmodel import ResultModel, SimulationError, model_from_result

NOMINALS = ("lqr", "pi", "nominal")
CONTROLLERS = ("initial", "cbf_qp", *(f"{c}{s}" for c in NOMINALS for s in ("", "_cbf", "_cbf0")), "safe",
               "optimal")
_NOMINAL_LABEL = {"lqr": "LQR", "pi": "unconstrained PI", "nominal": "user nominal"}
LABELS = {
    "initial": "initial policy u0",
    "cbf_qp": "u0 + CBF-QP(h0, Z0) (never acts: h0 is certified for u0)",
    "safe": "safe policy (final)",
    "optimal": "constrained optimum",
    "autonomous": "autonomous dynamics",
    **{c: _NOMINAL_LABEL[c] for c in NOMINALS},
    **{f"{c}_cbf": f"{_NOMINAL_LABEL[c]} + CBF-QP(h, Z) final" for c in NOMINALS},
    **{f"{c}_cbf0": f"{_NOMINAL_LABEL[c]} + CBF-QP(h0, Z0)" for c in NOMINALS},
}
SHORT = {"initial": "u0", "cbf_qp": "u0+CBF0", "safe": "safe", "optimal": "optimum", "autonomous": "autonomous",
         "lqr": "LQR", "lqr_cbf": "LQR+CBF", "lqr_cbf0": "LQR+CBF0", "pi": "PI", "pi_cbf": "PI+CBF",
         "pi_cbf0": "PI+CBF0", "nominal": "nom", "nominal_cbf": "nom+CBF", "nominal_cbf0": "nom+CBF0"}
HEADLINE = "lqr_cbf"  # the baseline of the column "J_safe / J_filtered_LQR"
DEFAULT_HORIZON = 20.0
DEFAULT_STEPS = 400
DEFAULT_ALPHA = 1.0  # class-K gain of the filter only for old result files without Z
DEFAULT_SAMPLES = 6
BOUND_RTOL = 1e-6  # relative slack of the check J <= V(x0) (integration error)
RESIDUAL_TOL = 1e-7  # a filter residual below -RESIDUAL_TOL * (1 + |a|) at a grid point counts as QP infeasible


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
    J_over_J_filtered_LQR: float | None = None  # noqa: N815 - the name of the summary column
    intervention: float | None = None
    filter_min_residual: float | None = None
    filter_deficit: float | None = None  # int max(0, -(a + b u)) dt: > 0 iff the QP was infeasible somewhere
    qp_infeasible_steps: int | None = None
    optimality: str | None = None
    path_min_margin: float | None = None
    J_replay: float | None = None
    replay_defect: float | None = None
    #: per input, max over the run of u_j / hi_j (u_j > 0) or u_j / lo_j (u_j < 0) of the input the law asks for
    #: before saturation: above 1 where the actuator saturates (None: unbounded input or no bounds)
    input_ratio: list[float | None] | None = None
    #: with input bounds: the input the law asks for (before saturation) on the grid, and the grid times where
    #: its CBF-QP filter was infeasible (what states.png draws)
    u: list[list[float]] = field(default_factory=list)
    infeasible_t: list[float] = field(default_factory=list)
    x: list[list[float]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("J", "J_over_J_opt", "V_x0", "h_min", "h0_min", "final_distance", "J_over_J_filtered_LQR",
                  "intervention", "filter_min_residual", "filter_deficit", "path_min_margin", "J_replay", "replay_defect"):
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
    """The input matrix g(x) as a CasADi matrix (n x m) of the symbol's type (SX, or MX)."""
    G = type(x)(model.n, model.m)  # SX, or MX when a law calls a QP solver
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


@dataclass
class Law:
    """One feedback law compared: its input, and for a filtered law the nominal input and the filter."""

    id: str
    u: Any
    u_nom: Any = None
    filt: Filter | None = None
    demand: Any = None  # the law's input before saturation (None: ``u`` itself)


def nominal_controllers(model: ResultModel, unconstrained: bool = False) -> tuple[list[Nominal], list[str]]:
    """The nominal controllers of a result (LQR, unconstrained PI when asked for, the user's) and notes."""
    notes: list[str] = []
    out: list[Nominal] = []
    if model.m == 0:
        return out, notes
    lqr, why = lqr_nominal(model.f, model.g, model.q, model.R)
    if lqr is not None:
        out.append(lqr)
        notes.append(f"LQR nominal: {lqr.note}")
    else:
        notes.append(f"LQR nominal skipped: {why}")
    if unconstrained:
        pi, why = unconstrained_policy(model.problem, model.settings)
        if pi is not None:
            out.append(pi)
            notes.append(f"PI nominal: {pi.note}")
        else:
            notes.append(f"PI nominal skipped: {why}")
    user = user_nominal(model.simulate.get("nominal"), model.states, model.inputs)
    if user is not None:
        out.append(user)
        notes.append(f"user nominal: {user.note}")
    return out, notes


def controller_expressions(model: ResultModel, x: Any, alpha: float, nominals: list[Nominal] | None = None
                           ) -> dict[str, Law]:
    """The feedback laws compared, as CasADi expressions in ``x``."""
    import casadi as ca

    if model.m == 0:
        return {"autonomous": Law("autonomous", ca.SX(0, 1))}
    fx, G = _casadi_vec(model.f, x), _g_matrix(model, x)
    out: dict[str, Law] = {}

    B = model.bounds

    def filtered(name: str, un: Any, h: Poly | None, Z: Poly | None) -> None:
        if h is not None:
            flt = cbf_filter(x, fx, G, model.R, un, h, Z, alpha, B)
            out[name] = Law(name, flt.u, saturate(un, B), flt, flt.u)

    if model.u0 is not None:
        u0 = _casadi_vec(model.u0, x)
        out["initial"] = Law("initial", saturate(u0, B), demand=u0)
        filtered("cbf_qp", u0, model.h0, model.Z0)
    for nom in nominals or []:
        un = _casadi_vec(nom.policy, x)
        out[nom.id] = Law(nom.id, saturate(un, B), demand=un)
        filtered(f"{nom.id}_cbf", un, model.h, model.Z)
        filtered(f"{nom.id}_cbf0", un, model.h0, model.Z0)
    if model.policy is not None:
        us = _casadi_vec(model.policy, x)
        out["safe"] = Law("safe", saturate(us, B), demand=us)
    return out


@dataclass
class _Loop:
    """One closed loop (:class:`safepi_cli.integrate.Loop`) and the law's outputs along it."""

    loop: Any
    ufun: Any  # x -> (u, filter residual, QP feasible)
    columns: tuple[int, ...]  # where each accumulated quantity goes in (cost, intervention, deficit)


def _build_loop(model: ResultModel, law: Law, x: Any, grid: np.ndarray, bound: float) -> _Loop:
    import casadi as ca

    from .integrate import build_loop

    rhs, cost = _open_loop(model, x, law.u)
    acc, cols = [cost], [0]
    if law.u_nom is not None:
        du = law.u - law.u_nom
        acc.append(ca.mtimes([du.T, ca.DM(model.R), du]))
        cols.append(1)
    if law.filt is not None:
        # the filter's deficit max(0, -(a + b u)), integrated: positive iff the QP was infeasible on a set of
        # positive measure of the run (seen at every internal CVODES step, not only at the output grid)
        acc.append(ca.fmax(0, -law.filt.residual))
        cols.append(2)
    loop = build_loop(law.id, x, rhs, acc, grid, bound)
    if law.filt is not None:
        outs = [law.u, law.filt.residual, law.filt.feasible]
    else:
        outs = [law.u, type(x)(0), type(x)(1)]
    outs.append(law.u if law.demand is None else law.demand)
    ufun = ca.Function(f"u_{law.id}", [x], outs)
    return _Loop(loop, ufun, tuple(cols))


def _integrate(loop: _Loop, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, str, str]:
    """Integrate from x0: (states (K, n), accumulated (cost, intervention, deficit) (K, 3), outcome, message)."""
    from .integrate import integrate

    X, A, outcome, msg = integrate(loop.loop, x0)
    acc = np.zeros((X.shape[0], 3))
    acc[:, list(loop.columns)] = A
    return X, acc, outcome, msg


# --------------------------------------------------------------------------- metrics
def input_ratio(U: np.ndarray, bounds: np.ndarray) -> list[float | None]:
    """Per input, ``max_t u_j / hi_j`` (u_j > 0) or ``u_j / lo_j`` (u_j < 0): 1 on a bound, above it saturates."""
    out: list[float | None] = []
    for j in range(U.shape[1]):
        lo, hi = bounds[j]
        if not (np.isfinite(lo) or np.isfinite(hi)):
            out.append(None)
            continue
        u = U[:, j]
        r = np.where(u > 0, u / hi if np.isfinite(hi) else 0.0, u / lo if np.isfinite(lo) else 0.0)
        out.append(float(r.max(initial=0.0)))
    return out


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


# --------------------------------------------------------------------------- runs
def _feedback_runs(model: ResultModel, st: SimSettings, X0: np.ndarray, grid: np.ndarray, laws: dict[str, Law],
                   x: Any) -> tuple[list[Run], dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]]:
    """Every feedback law from every initial state; the (X, U) of each successful run (warm starts)."""
    runs: list[Run] = []
    traj: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
    for name, law in laws.items():
        loop = _build_loop(model, law, x, grid, st.bound)
        qp = law.filt.qp[0] if law.filt is not None and law.filt.qp is not None else None
        for i, x0 in enumerate(X0):
            t = time.perf_counter()
            failed0 = qp.failed if qp is not None else 0
            Xt, acc, outcome, msg = _integrate(loop, x0)
            run = Run(name, i, x0.tolist(), outcome, msg)
            norms = np.linalg.norm(Xt, axis=1)
            blown = np.nonzero(~np.isfinite(norms) | (norms >= st.bound * (1 - 1e-9)))[0]
            if blown.size:
                k = int(blown[0])
                run.outcome = "diverged"
                run.message = f"|x| reached {st.bound:g} at t = {grid[min(k, len(grid) - 1)]:.3g} (finite-time blow-up)"
                Xt, acc = Xt[: k + 1], acc[: k + 1]
            _fill_metrics(run, model, Xt, acc[:, 0])
            good = np.all(np.isfinite(Xt), axis=1)
            if good.any():
                Xg = Xt[good]
                U, res, feas, D = (np.array(v) for v in loop.ufun.map(Xg.shape[0])(Xg.T))
                U = U.T.reshape(Xg.shape[0], -1)
                if model.bounds is not None:
                    Dg = D.T.reshape(Xg.shape[0], -1)
                    run.input_ratio = input_ratio(Dg, model.bounds)
                    run.u = Dg.tolist()
                if law.filt is not None:
                    run.intervention = _clean(acc[good][-1, 1]) if run.outcome == "ok" else None
                    run.filter_deficit = _clean(acc[good][-1, 2])
                    run.filter_min_residual = float(res.min())
                    run.qp_infeasible_steps = int(np.sum(feas.reshape(-1) < 0.5))
                    if run.qp_infeasible_steps:
                        tk = np.asarray(grid)[: Xt.shape[0]][good][feas.reshape(-1) < 0.5]
                        run.infeasible_t = tk.tolist() if model.bounds is not None else []
                        run.message = "; ".join(filter(None, [run.message, f"filter infeasible at t = {tk[0]:.3g}"]))
                if qp is not None and qp.failed > failed0:  # the run did not apply the QP's minimizer throughout
                    run.outcome, run.J = "solver_failed", None
                    run.message = "; ".join(filter(None, [run.message, (
                        f"the filter's QP solver failed at {qp.failed - failed0} evaluation(s) (last: "
                        f"{qp.last_failure}); the nominal input clipped to the bounds was applied there")]))
                if run.outcome == "ok":
                    traj[(name, i)] = (Xg, U)
            run.seconds = time.perf_counter() - t
            runs.append(run)
    return runs, traj


def _pad(X: np.ndarray, K: int) -> np.ndarray:
    if X.shape[0] >= K:
        return X[:K]
    return np.vstack([X, np.repeat(X[-1:], K - X.shape[0], axis=0)])


WARM_ORDER = ("safe", "lqr_cbf", "pi_cbf", "nominal_cbf", "cbf_qp", "initial")


def _optimal_runs(model: ResultModel, st: SimSettings, X0: np.ndarray, runs: list[Run],
                  traj: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]) -> list[Run]:
    """The constrained optimum from every initial state, warm-started from the feedback trajectories."""
    op = build_optimal(model.f, model.g, model.q, model.R, model.unsafe, st.horizon, st.steps, model.bounds)
    out = []
    for i, x0 in enumerate(X0):
        t = time.perf_counter()
        run = Run("optimal", i, x0.tolist(), "ok")
        if _unsafe_margins(model, x0[None, :]).size and _unsafe_margins(model, x0[None, :]).min() < 0:
            run.outcome, run.message = "infeasible", "the initial state lies in an unsafe set"
            out.append(run)
            continue
        warm = [traj[(c, i)] for c in WARM_ORDER if (c, i) in traj]
        warm = [(_pad(Xw, st.steps + 1), _pad(Uw, st.steps + 1)) for Xw, Uw in warm]
        if not warm:
            warm = [(np.repeat(x0[None, :], st.steps + 1, axis=0), np.zeros((st.steps + 1, model.m)))]
        # first the safe policy's trajectory; the others only when that optimum is not below every feedback J
        rec = solve_optimal(op, x0, warm[:1])
        feedback_J = [r.J for r in runs if r.x0_index == i and r.J is not None and not r.entered_unsafe]
        if len(warm) > 1 and (rec.J is None or (feedback_J and rec.J > min(feedback_J))):
            rec2 = solve_optimal(op, x0, warm[1:])
            if rec2.J is not None and (rec.J is None or rec2.J < rec.J) and rec2.path_feasible is not False:
                rec = rec2
            rec.starts = len(warm)
            rec.message = rec.message.replace("best of 1 start(s)", f"best of {len(warm)} start(s)")
        run.outcome, run.message, run.optimality, run.path_min_margin = (rec.status, "; ".join([rec.message, *rec.notes]),
                                                                         rec.optimality, rec.path_min_margin)
        run.J_replay, run.replay_defect = rec.J_replay, rec.defect
        if rec.X is not None:
            _fill_metrics(run, model, rec.X, None)
            run.J = rec.J
            if rec.path_feasible is False:
                run.entered_unsafe = True
        run.seconds = time.perf_counter() - t
        out.append(run)
    return out


def _ratios_and_bounds(model: ResultModel, runs: list[Run], certified: str) -> list[dict[str, Any]]:
    """J / J_opt, J / J_filtered_LQR and the certified bound of every run; the bound violations."""
    jopt = {r.x0_index: r.J for r in runs if r.controller == "optimal" and r.J is not None}
    jlqr = {r.x0_index: r.J for r in runs if r.controller == HEADLINE and r.J is not None}
    violations = []
    for r in runs:
        if r.J is not None and r.x0_index in jopt and jopt[r.x0_index] > 0:
            r.J_over_J_opt = r.J / jopt[r.x0_index]
        if r.J is not None and jlqr.get(r.x0_index):
            r.J_over_J_filtered_LQR = r.J / jlqr[r.x0_index]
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
    return violations


def _median(vals: list[float]) -> float | None:
    v = [float(a) for a in vals if a is not None and np.isfinite(a)]
    return float(np.median(v)) if v else None


def baseline_summary(runs: list[Run], model: ResultModel) -> dict[str, dict[str, Any]]:
    """Per filtered nominal: the safe policy's cost ratio to it and its worst case over the initial states.

    ``J_safe_over_J_median`` / ``_max`` compare the safe policy with the filter run by run (runs where either
    has no J are left out); ``worst_J_over_J_opt``, ``max_intervention``, ``min_h`` (of the filter's barrier,
    over the runs that start in its safe set: ``starts_outside`` counts the others, where nothing is claimed),
    ``unsafe_entries``, ``qp_infeasible_steps`` (grid points), ``max_qp_deficit`` (integrated) and ``not_ok`` (runs that diverged or failed) are its worst case.
    """
    safe = {r.x0_index: r for r in runs if r.controller == "safe"}
    out: dict[str, dict[str, Any]] = {}
    for c in dict.fromkeys(r.controller for r in runs):
        if not (c.endswith("_cbf") or c.endswith("_cbf0") or c == "cbf_qp"):
            continue
        rs = [r for r in runs if r.controller == c]
        ratios = [safe[r.x0_index].J / r.J for r in rs
                  if r.x0_index in safe and safe[r.x0_index].J is not None and r.J]
        key = "h0_min" if c.endswith("0") or c == "cbf_qp" else "h_min"
        hb = model.h0 if key == "h0_min" else model.h
        inside = [r for r in rs if hb is not None and float(hb.evaluate(np.array(r.x0))) >= 0]
        hs = [getattr(r, key) for r in inside if getattr(r, key) is not None]
        out[c] = {
            "label": LABELS.get(c, c),
            "barrier": "h0, Z0 (iterate 0)" if key == "h0_min" else f"h, Z (final, iterate {model.final_index})",
            "J_safe_over_J_median": _median(ratios),
            "J_safe_over_J_max": max(ratios) if ratios else None,
            "worst_J_over_J_opt": max((r.J_over_J_opt for r in rs if r.J_over_J_opt is not None), default=None),
            "max_intervention": max((r.intervention for r in rs if r.intervention is not None), default=None),
            "min_h": min(hs) if hs else None,
            "starts_outside": len(rs) - len(inside),
            "unsafe_entries": sum(1 for r in rs if r.entered_unsafe),
            "qp_infeasible_steps": sum(r.qp_infeasible_steps or 0 for r in rs),
            "max_qp_deficit": max((r.filter_deficit for r in rs if r.filter_deficit is not None), default=None),
            "not_ok": sum(1 for r in rs if r.outcome != "ok"),
        }
    return out


# --------------------------------------------------------------------------- public API
def simulate_result(data: dict[str, Any], optimum: bool = True, unconstrained: bool = True) -> dict[str, Any]:
    """Simulate the controllers of a result from its initial states.

    Parameters
    ----------
    data : dict
        A parsed ``result.json``.
    optimum : bool
        Also compute the constrained optimum (IPOPT) from every initial state.
    unconstrained : bool
        Also run policy iteration on the problem without unsafe sets (a second ``solve`` with the same
        iteration caps, re-reading the problem file; skipped with a note when the file is not there) and
        compare with that policy, raw and filtered.

    Returns
    -------
    dict
        JSON-ready: ``settings``, ``controllers``, ``initial_states``, ``t`` (shared time grid),
        ``runs`` (one per controller and initial state, see :class:`Run`), ``baselines`` (see
        :func:`baseline_summary`), ``J_safe_over_J_filtered_LQR`` (median over the initial states of
        J_safe / J of LQR behind the final CBF-QP filter; None without that baseline), ``notes``,
        ``bound_violations`` (runs of the certified policy with delta = 0 from a point of the safe set where
        J > V(x0): a bug when not empty), ``ok`` and ``seconds``.
    """
    import casadi as ca

    t_start = time.perf_counter()
    model = model_from_result(data)
    st = settings_of(model)
    X0 = initial_states(model, st)
    grid = np.linspace(0.0, st.horizon, st.steps + 1)
    # with input bounds the filters call a QP solver (Clarabel) at every evaluation: an MX graph
    x = (ca.MX if model.bounds is not None and model.m else ca.SX).sym("x", model.n)
    nominals, notes = nominal_controllers(model, unconstrained)
    if model.bounds is not None:
        notes.append("input bounds " + ", ".join(f"{u} in [{lo:g}, {hi:g}]" for u, (lo, hi)
                                                 in zip(model.inputs, model.bounds, strict=True))
                     + ": every law is saturated (as the actuator would), each filter is the QP with the bounds, "
                       "the optimum respects them")
    if model.m and (model.Z is None or model.Z0 is None):
        notes.append(f"no C4 multiplier Z stored: the filters use the class-K term alpha h, alpha = {st.alpha:g}")
    laws = controller_expressions(model, x, st.alpha, nominals)
    certified = "autonomous" if model.m == 0 else "safe"
    runs, traj = _feedback_runs(model, st, X0, grid, laws, x)
    if optimum and model.m > 0:
        runs += _optimal_runs(model, st, X0, runs, traj)
    violations = _ratios_and_bounds(model, runs, certified)
    ratios = [r.J_over_J_filtered_LQR for r in runs if r.controller == certified]
    if model.bounds is not None:
        inside = [r for r in runs if r.controller == certified
                  and (model.h is None or float(model.h.evaluate(np.array(r.x0))) >= 0)]
        top = [max((v for v in r.input_ratio or [] if v is not None), default=0.0) for r in inside]
        if top:
            notes.append(f"safe policy from the {len(top)} initial state(s) in its safe set: max |u_j| / bound = "
                         f"{max(top):.4g}" + (" (never saturates)" if max(top) <= 1 + 1e-9 else " (SATURATES)"))
    return {
        "settings": asdict(st),
        "certified_controller": certified,
        "delta": model.delta,
        "controllers": [{"id": c, "label": LABELS[c]} for c in (*laws, *(["optimal"] if optimum and model.m else []))],
        "initial_states": X0.tolist(),
        "t": grid.tolist(),
        "runs": [r.to_json() for r in runs],
        "baselines": baseline_summary(runs, model),
        "J_safe_over_J_filtered_LQR": _median(ratios),
        "notes": notes,
        "bound_violations": violations,
        "ok": not violations,
        "seconds": time.perf_counter() - t_start,
    }


__all__ = ["LABELS", "ResultModel", "SimulationError", "model_from_result", "simulate_result"]
