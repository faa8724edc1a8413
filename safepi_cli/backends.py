"""Solver backends of the SOS layer: Clarabel (direct), SCS (its own API), MOSEK (through cvxpy), status maps.

Each backend takes the assembled conic data of :meth:`safepi_cli.sos.SOSProgram._conic` and returns
``(status, x, iterations, solve_seconds)`` with a status from :data:`safepi_cli.sos.STATUSES`. Long Clarabel
solves run in a worker thread so Ctrl-C is handled at once.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import structure

_CVXPY_STATUS = {
    "optimal": "optimal",
    "optimal_inaccurate": "optimal_inaccurate",
    "infeasible": "infeasible",
    "infeasible_inaccurate": "infeasible_inaccurate",
    "unbounded": "unbounded",
    "unbounded_inaccurate": "unbounded",
    "user_limit": "iteration_limit",
    "solver_error": "numerical_error",
}


_CLARABEL_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded",
    "MaxIterations": "iteration_limit",
    "MaxTime": "iteration_limit",
    "NumericalError": "numerical_error",
    "InsufficientProgress": "numerical_error",
}


def _exception_status(exc: BaseException) -> str:
    cp = sys.modules.get("cvxpy")  # only the MOSEK path uses cvxpy: never import it to classify an exception
    if cp is not None and isinstance(exc, cp.error.SolverError):
        return "numerical_error"
    return "solver_crash"


class _Worker:
    """One long-lived solver thread (starting a thread per solve costs about as much as a small solve)."""

    def __init__(self) -> None:
        self.jobs: queue.SimpleQueue = queue.SimpleQueue()
        self.busy = False
        threading.Thread(target=self._run, name="safepi-solver", daemon=True).start()

    def _run(self) -> None:
        while True:
            fn, box, done = self.jobs.get()
            try:
                box["out"] = fn()
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                box["exc"] = exc
            done.set()

    def call(self, fn: Any) -> Any:
        box: dict[str, Any] = {}
        done = threading.Event()
        self.busy = True
        self.jobs.put((fn, box, done))
        while not done.wait(0.05):
            pass
        self.busy = False
        if "exc" in box:
            raise box["exc"]
        return box["out"]


_WORKER: dict[str, _Worker] = {}


def _interruptible(fn: Any) -> Any:
    """Call a solver that releases the GIL in a worker thread, so that Ctrl-C reaches the main thread at once.

    (A Python signal handler only runs between bytecodes: during a minute-long Rust solve it would wait for
    the solve to end.) On KeyboardInterrupt the worker is abandoned (it dies with the process) and the next
    call starts a new one.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn()
    w = _WORKER.get("w")
    if w is None or w.busy:  # none yet, or abandoned by an interrupt while it was solving
        w = _WORKER["w"] = _Worker()
    return w.call(fn)


#: a program with a PSD block above this size, or this many nonzeros in A, is solved in the worker thread (so
#: Ctrl-C interrupts it at once); a smaller one directly: waking a thread costs ~1-2 ms on a loaded machine,
#: about what a small solve costs, and a Ctrl-C waits at most that long
THREAD_BLOCK, THREAD_NNZ = 24, 20_000


def _long_solve(data: dict[str, Any]) -> bool:
    return data["A"].nnz > THREAD_NNZ or any(kind == "psd" and k > THREAD_BLOCK for kind, k in data["cones"])


def warm_lapack() -> None:
    """Import the LAPACK that Clarabel's PSD cones call (SciPy's ``cython_blas`` / ``cython_lapack``).

    Clarabel's Python wheel takes BLAS and LAPACK from SciPy: its first solve with a PSD cone imports
    ``scipy.linalg`` (about 0.1 s) *inside* ``solve()``, so the cost showed up as Clarabel time. Called
    before the first solve (and by the batch workers' forkserver, see :mod:`safepi_cli.preload`) it is an
    import like any other, paid once per process.
    """
    import scipy.linalg.cython_blas  # noqa: F401
    import scipy.linalg.cython_lapack  # noqa: F401


def _clarabel_solve(data: dict[str, Any], settings: dict[str, Any]) -> tuple[str, np.ndarray | None, int, float]:
    """Clarabel on the assembled conic data (its default direct solver choice is kept)."""
    import clarabel

    warm_lapack()

    cones = []
    for kind, size in data["cones"]:
        cones.append({"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT,
                      "psd": clarabel.PSDTriangleConeT}[kind](size))
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, val in settings.items():
        setattr(s, key, val)
    P = data["P"] if data["P"].nnz == 0 else sp.triu(data["P"]).tocsc()  # (no objective square: nothing to cut)
    solver = clarabel.DefaultSolver(P, data["q"], data["A"], data["b"], cones, s)
    sol = _interruptible(solver.solve) if _long_solve(data) else solver.solve()
    status = _CLARABEL_STATUS.get(str(sol.status), "numerical_error")
    x = np.asarray(sol.x, dtype=float) if sol.x is not None else None
    return status, x, int(sol.iterations), float(sol.solve_time)


#: SCS's ``info["status_val"]`` (scs/include/glbopts.h); -5 (interrupted by SIGINT) is a KeyboardInterrupt
_SCS_STATUS = {
    1: "optimal",
    2: "optimal_inaccurate",
    -1: "unbounded",
    -6: "unbounded",
    -2: "infeasible",
    -7: "infeasible_inaccurate",
    -3: "numerical_error",  # indeterminate
    -4: "numerical_error",  # failed
}
_SCS_SIGINT = -5


def _scs_rows(cones: list[tuple[str, int]]) -> tuple[np.ndarray, dict[str, Any]]:
    """Row order and cone dictionary of SCS for our rows (zero, nonneg, PSD triangles in Clarabel's layout).

    SCS wants the zero rows first, then the nonnegative ones, then each PSD block as its *lower* triangle in
    column-major order; ours (Clarabel's ``PSDTriangleConeT``) is the *upper* triangle in column-major order.
    Both scale the off-diagonal entries by sqrt(2), so only the order changes: SCS's entry (r, c), r >= c,
    listed by c then r, is our upper entry (c, r), at index ``r (r + 1) / 2 + c``.
    """
    starts, row = [], 0
    for kind, size in cones:
        starts.append(row)
        row += size * (size + 1) // 2 if kind == "psd" else size
    order: list[np.ndarray] = []
    cone: dict[str, Any] = {"z": 0, "l": 0, "s": []}
    for want, key in (("zero", "z"), ("nonneg", "l")):
        for (kind, size), start in zip(cones, starts):
            if kind == want:
                order.append(start + np.arange(size))
                cone[key] += size
    for (kind, size), start in zip(cones, starts):
        if kind == "psd":
            c, r = np.triu_indices(size)  # c <= r, by c then r
            order.append(start + r * (r + 1) // 2 + c)
            cone["s"].append(size)
    return (np.concatenate(order) if order else np.zeros(0, dtype=np.int64)), cone


def _scs_solve(data: dict[str, Any], settings: dict[str, Any]) -> tuple[str, np.ndarray | None, int, float]:
    """SCS through its own Python API (``scs.SCS``) on the assembled conic data, rows reordered for its cones."""
    import scs

    order, cone = _scs_rows(data["cones"])
    A = data["A"].tocsr()[order].tocsc() if order.size else data["A"].tocsc()
    P = sp.triu(data["P"]).tocsc() if data["P"].nnz else None
    prob = {"A": A, "b": np.asarray(data["b"], dtype=float)[order], "c": np.asarray(data["q"], dtype=float)}
    if P is not None:
        prob["P"] = P
    opts = {"verbose": False, **settings}
    sol = _interruptible(lambda: scs.SCS(prob, cone, **opts).solve())
    info = sol["info"]
    if info["status_val"] == _SCS_SIGINT:
        raise KeyboardInterrupt
    status = _SCS_STATUS.get(int(info["status_val"]), "numerical_error")
    x = np.asarray(sol["x"], dtype=float) if sol.get("x") is not None else None
    seconds = (float(info.get("setup_time", 0.0)) + float(info.get("solve_time", 0.0))) / 1000.0
    return status, x, int(info.get("iter", 0)), seconds


def _cvxpy_solve(data: dict[str, Any], solver: str, settings: dict[str, Any]) -> tuple[str, np.ndarray | None, int | None, float]:
    """MOSEK (or anything else cvxpy knows) on the same conic data, through cvxpy (an optional dependency)."""
    import cvxpy as cp

    n = data["n"]
    x = cp.Variable(n)
    A, b = data["A"].tocsr(), data["b"]
    cons = []
    row = 0
    for kind, size in data["cones"]:
        if kind == "zero":
            cons.append(A[row: row + size] @ x == b[row: row + size])
            row += size
        elif kind == "nonneg":
            cons.append(A[row: row + size] @ x <= b[row: row + size])
            row += size
        else:
            r, c = structure.tri_index(size)
            m = r.size
            svec = b[row: row + m] - A[row: row + m] @ x
            M = cp.reshape(structure.sym_map(size, 1.0 / math.sqrt(2.0)) @ svec, (size, size), order="F")
            cons.append(0.5 * (M + M.T) >> 0)
            row += m
    obj = data["q"] @ x
    if data["G"] is not None:
        obj = obj + cp.sum_squares(data["G"] @ x + data["g"]) - 2.0 * (data["G"].T @ data["g"]) @ x
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=solver.upper(), **settings)
    status = _CVXPY_STATUS.get(str(prob.status), "numerical_error")
    stats = prob.solver_stats
    xv = None if x.value is None else np.asarray(x.value, dtype=float)
    return status, xv, getattr(stats, "num_iters", None), float(getattr(stats, "solve_time", 0.0) or 0.0)
