"""The closed-loop integrator: CasADi CVODES (adaptive BDF, so stiff closed loops are integrated correctly).

One loop ``x' = F(x)`` with accumulated quantities ``c_k' = r_k(x)`` (a running cost, a filter's intervention)
is built once as a CasADi integrator over a time grid and evaluated from one or many initial states. The state
is frozen where ``|x| > bound``: a finite-time blow-up becomes a recorded outcome ("diverged"), not a crash or
an overflow. Used by the simulation (:mod:`safepi_cli.simulate`) and the falsifier (:mod:`safepi_cli.falsify`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .poly import Poly

DEFAULT_TOL = 1e-10


@dataclass
class Loop:
    """One closed loop, built once: an integrator over the whole grid and a one-step fallback."""

    name: str
    full: Any
    step: Any
    n: int
    k: int  # accumulated quantities
    grid: np.ndarray
    bound: float


def build_loop(name: str, x: Any, rhs: Any, accumulate: list[Any], grid: np.ndarray, bound: float,
               tol: float = DEFAULT_TOL) -> Loop:
    """A CVODES integrator of ``x' = rhs(x)``, ``c_k' = accumulate[k](x)`` with outputs at ``grid[1:]``.

    ``x`` is a CasADi SX (or MX, when the law calls a solver) symbol (n x 1), ``rhs`` and each accumulated rate
    CasADi expressions in it.
    """
    import casadi as ca

    n, k = int(x.shape[0]), len(accumulate)
    sym = type(x)
    c = sym.sym("c", k)
    running = ca.sumsqr(x) <= bound**2
    ode = ca.if_else(running, ca.vertcat(rhs, *accumulate), sym.zeros(n + k, 1))
    dae = {"x": ca.vertcat(x, c), "ode": ode}
    opts = {"reltol": tol, "abstol": tol, "max_num_steps": 20000, "disable_internal_warnings": True}
    grid = np.asarray(grid, dtype=float)
    full = ca.integrator(f"loop_{name}", "cvodes", dae, 0.0, grid[1:], opts)
    step = ca.integrator(f"step_{name}", "cvodes", dae, 0.0, [grid[1] - grid[0]], opts)
    return Loop(name, full, step, n, k, grid, bound)


def poly_loop(name: str, F: list[Poly], cost: Poly | None, grid: np.ndarray, bound: float,
              tol: float = DEFAULT_TOL) -> Loop:
    """:func:`build_loop` for a polynomial vector field and running cost."""
    import casadi as ca

    n = len(F)
    x = ca.SX.sym("x", n)
    rhs = ca.vertcat(*[(p.to_float() if p.is_exact else p).to_casadi(x) for p in F])
    c = (cost.to_float() if cost.is_exact else cost).to_casadi(x) if cost is not None else ca.SX(0)
    return build_loop(name, x, rhs, [c], grid, bound, tol)


def integrate(loop: Loop, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, str, str]:
    """Integrate from x0: (states (K, n), accumulated (K, k), outcome, message) on the loop's grid.

    Outcomes: ``ok``, ``diverged`` (left ``|x| <= bound``), ``integrator_failed`` (the trajectory is kept up to
    the failure).
    """
    z0 = np.concatenate([np.asarray(x0, dtype=float), np.zeros(loop.k)])
    nsteps = loop.grid.shape[0] - 1
    try:
        Z = np.vstack([z0, np.array(loop.full(x0=z0)["xf"]).T])
        outcome, msg = "ok", ""
    except RuntimeError:
        rows = [z0]
        outcome, msg = "integrator_failed", "CVODES failed"
        for k in range(nsteps):
            try:
                rows.append(np.array(loop.step(x0=rows[-1])["xf"]).reshape(-1))
            except RuntimeError:
                msg = f"CVODES failed at step {k + 1} of {nsteps}"
                break
        Z = np.array(rows)
    X = Z[:, :loop.n]
    if outcome == "ok" and np.linalg.norm(X[-1]) >= loop.bound * (1 - 1e-9):
        outcome, msg = "diverged", f"left |x| <= {loop.bound:g}"
    return X, Z[:, loop.n:], outcome, msg
