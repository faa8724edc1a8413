"""The Python API: what the CLI does, as functions and a result type for scripts and notebooks.

>>> from safepi_cli import load_problem, solve, verify, simulate
>>> prob = load_problem("problems/example1.yaml")      # or a dict with the fields of a problem file
>>> res = solve(prob, out_dir="results")               # writes results/example1/result.json
>>> res.policy([[0.1, 0.2], [0.3, -0.1]])              # u(x) at two states, shape (2, m)
>>> verify(res).ok                                     # exact re-check of every certificate
>>> sim = simulate(res)                                # closed loops against the baselines
>>> res.plot("safe_set", ax=ax)                        # draw into your own matplotlib Axes

The CLI is a thin layer over the same library calls (:func:`safepi_cli.pipeline.solve`,
:func:`safepi_cli.verify.verify_result`, :func:`safepi_cli.simulate.simulate_result`, :mod:`safepi_cli.plot`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, SafepiError
from .poly import Poly
from .result import poly_from_json, read_result
from .spec import Problem
from .spec import load_problem as _load_yaml
from .spec import parse_problem as _parse
from .verify import Report

FIGURES = ("safe_set", "states", "convergence", "cost")

__all__ = ["FIGURES", "InputError", "Problem", "Report", "Result", "SafepiError", "load_problem", "load_result", "simulate", "solve", "verify"]


def load_problem(source: str | Path | Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
                 name: str | None = None) -> Problem:
    """Read a problem file, or build a problem from a mapping with the fields of a problem file.

    Parameters
    ----------
    source : str, Path or mapping
        A YAML path, or a dict such as ``{"states": ["x"], "inputs": ["u"], "dynamics": {"x": "-x**3 + u"}, ...}``.
    overrides : mapping, optional
        Option values that replace those of ``options:`` (e.g. ``{"solver": "scs"}``).
    name : str, optional
        For a mapping without ``name:``: the problem's name (default ``"problem"``).

    Returns
    -------
    Problem
        The strictly validated problem.

    Raises
    ------
    InputError
        The file or mapping is invalid; the message names the field.
    """
    ov = dict(overrides) if overrides else None
    if isinstance(source, Mapping):
        return _parse(dict(source), f"<{name or source.get('name') or 'problem'}>", name or "problem", ov)
    return _load_yaml(source, ov)


@dataclass
class Result:
    """A result file (``result.json``): its certified iterates as callables, and what can be done with it.

    Attributes
    ----------
    data : dict
        The parsed result file (schema ``safepi.result/1``, see docs/result-schema.md).
    path : Path or None
        Where it is stored (``None`` for a result built in memory).
    problem : Problem or None
        The parsed problem when the result comes from :func:`solve`.
    """

    data: dict[str, Any]
    path: Path | None = None
    problem: Problem | None = None
    _cache: dict[int, dict[str, Any]] = field(default_factory=dict, repr=False)

    # ----------------------------------------------------------------- summary
    @property
    def status(self) -> str:
        """``certified``, ``no_cost_bound``, ``failed`` or ``running``."""
        return str(self.data.get("status"))

    @property
    def certified(self) -> bool:
        """True when the run finished certified (final delta = 0: the cost bound holds)."""
        return self.status == "certified"

    @property
    def message(self) -> str:
        return str(self.data.get("message", ""))

    @property
    def states(self) -> tuple[str, ...]:
        return tuple(self.data["problem"]["states"])

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(self.data["problem"].get("inputs") or ())

    @property
    def iterates(self) -> list[int]:
        """Indices of the certified iterates held by the file."""
        return [int(it["index"]) for it in self.data.get("iterates", [])]

    @property
    def final_index(self) -> int:
        """Index of the final iterate."""
        if not self.iterates:
            raise InputError("the result holds no certified iterate")
        fin = self.data.get("final") or {}
        return int(fin.get("index", self.iterates[-1]))

    # ----------------------------------------------------------------- polynomials and callables
    def polynomials(self, iterate: int | None = None) -> dict[str, Any]:
        """The iterate's polynomials: ``V``, ``h``, ``Z`` (Poly or None) and ``policy`` (list of Poly or None)."""
        idx = self.final_index if iterate is None else int(iterate)
        if idx not in self._cache:
            its = [it for it in self.data.get("iterates", []) if it.get("index") == idx]
            if not its:
                raise InputError(f"no iterate {idx} (the result holds {self.iterates})")
            it, names = its[0], self.states

            def one(key: str) -> Poly | None:
                return None if it.get(key) is None else poly_from_json(it[key], names, f"iterates[{idx}].{key}")

            pol = it.get("policy")
            self._cache[idx] = {
                "V": one("V"), "h": one("h"), "Z": one("Z"),
                "policy": None if pol is None else [poly_from_json(p, names, f"iterates[{idx}].policy") for p in pol],
            }
        return self._cache[idx]

    def _points(self, x: Any) -> tuple[np.ndarray, tuple[int, ...]]:
        X = np.asarray(x, dtype=float)
        n = len(self.states)
        if X.shape[-1:] != (n,):
            raise InputError(f"x must have shape ({n},) or (..., {n}) for the states {self.states}, got {X.shape}")
        return X.reshape(-1, n), X.shape[:-1]

    def value(self, x: Any, iterate: int | None = None) -> np.ndarray:
        """V(x), the certified value (an upper bound on the cost from x in the safe set when delta = 0).

        Parameters
        ----------
        x : array_like, shape (n,) or (..., n)
        iterate : int, optional
            Default: the final iterate.

        Returns
        -------
        ndarray, shape (...)
        """
        P, shape = self._points(x)
        V = self.polynomials(iterate)["V"]
        if V is None:
            raise InputError("the iterate has no value function")
        return V.evaluate(P).reshape(shape)

    def barrier(self, x: Any, iterate: int | None = None) -> np.ndarray:
        """h(x): the safe set is ``{h >= 0}`` (h = 1 everywhere when the problem has no unsafe set).

        Returns
        -------
        ndarray, shape (...)
        """
        P, shape = self._points(x)
        h = self.polynomials(iterate)["h"]
        return (np.ones(P.shape[0]) if h is None else h.evaluate(P)).reshape(shape)

    def policy(self, x: Any, iterate: int | None = None) -> np.ndarray:
        """u(x), the certified safe policy.

        Returns
        -------
        ndarray, shape (..., m)
        """
        P, shape = self._points(x)
        pol = self.polynomials(iterate)["policy"] or []
        U = np.stack([u.evaluate(P) for u in pol], axis=-1) if pol else np.zeros((P.shape[0], 0))
        return U.reshape(*shape, len(pol))

    def safe(self, x: Any, iterate: int | None = None) -> np.ndarray:
        """True where x lies in the certified safe set ``{h >= 0}``."""
        return self.barrier(x, iterate) >= 0

    # ----------------------------------------------------------------- actions
    def verify(self, final_only: bool = False, tier: str = "exact", falsify: int = 0, seed: int = 0) -> Report:
        """Re-check every certificate exactly; see :func:`verify`."""
        return verify(self, final_only, tier, falsify, seed)

    def simulate(self, optimum: bool = True) -> dict[str, Any]:
        """Simulate the closed loops; see :func:`simulate`."""
        return simulate(self, optimum)

    def plot(self, figure: str, ax: Any = None, path: str | Path | None = None) -> Any:
        """Draw one figure into a matplotlib Axes (or into a new figure written to ``path``).

        Parameters
        ----------
        figure : {"safe_set", "states", "convergence", "cost"}
        ax : matplotlib Axes, or an array of them, optional
            ``safe_set`` and ``cost`` draw into one Axes (``safe_set`` of a 1-state problem into 2),
            ``states`` into n (one per state), ``convergence`` into 4 (2 x 2).  The simulation is run first when
            the figure needs it and the result holds none.
        path : str or Path, optional
            With no ``ax``: write a PNG there.

        Returns
        -------
        The Axes drawn into, or the path written.
        """
        from . import plot as plot_module

        fns: dict[str, Callable[..., Any]] = {
            "safe_set": plot_module.plot_safe_set, "states": plot_module.plot_states,
            "convergence": plot_module.plot_convergence, "cost": plot_module.plot_cost,
        }
        if figure not in fns:
            raise InputError(f"figure: must be one of {', '.join(FIGURES)}, got {figure!r}")
        if ax is None and path is None:
            raise InputError("plot: give ax= (a matplotlib Axes) or path= (a PNG file)")
        sim = self.data.get("simulation")
        if sim is None and figure in ("safe_set", "states", "cost"):
            sim = self.simulate()
        written = fns[figure](self.data, None if path is None else Path(path), sim, ax=ax)
        return ax if ax is not None else written

    def export(self, to: str, out_dir: str | Path | None = None, iterate: int | None = None,
               with_filter: bool = False) -> Any:
        """Verify and write the controller as code (`safepi export`); see :func:`safepi_cli.export.export`."""
        from .export import export

        if self.path is None:
            raise InputError("export: the result has no file (save it first)")
        return export(self.path, to, out_dir, iterate, with_filter)


def load_result(path: str | Path) -> Result:
    """Read a ``result.json``.

    Raises
    ------
    InputError
        When the file is not a safepi result.
    """
    return Result(read_result(path), Path(path))


def solve(problem: Problem | str | Path | Mapping[str, Any], out_dir: str | Path = "results",
          progress: Callable[[dict[str, Any]], None] | None = None) -> Result:
    """Run the certified policy iteration; every kept iterate is verified exactly before it is written.

    Parameters
    ----------
    problem : Problem, path or mapping
        A problem from :func:`load_problem`, or what :func:`load_problem` accepts.
    out_dir : str or Path
        The result is written to ``<out_dir>/<name>/result.json`` (atomically, after each iterate).
    progress : callable, optional
        Called with one dict per certified iterate (``iteration``, ``int_V``, ``delta``, ...).

    Returns
    -------
    Result
        ``status`` says whether the run finished certified; failed runs keep their certified iterates.
    """
    from .pipeline import solve as run

    prob = problem if isinstance(problem, Problem) else load_problem(problem)
    out = run(prob, out_dir, progress)
    return Result(out.data, out.path, prob)


def _data(result: Result | str | Path | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(result, Result):
        return result.data
    if isinstance(result, Mapping):
        return dict(result)
    return read_result(result)


def verify(result: Result | str | Path | Mapping[str, Any], final_only: bool = False, tier: str = "exact",
           falsify: int = 0, seed: int = 0) -> Report:
    """Prove or refute every certificate of a result, without a solver (`safepi verify`).

    Parameters
    ----------
    result : Result, path or dict
    final_only : bool
        Check the final iterate only.
    tier : {"exact", "rigorous", "numeric"}
    falsify : int
        Also sample this many points per check looking for a counterexample.
    seed : int

    Returns
    -------
    Report
        ``ok`` is True when every claim holds; ``statements`` says what is proven.
    """
    from .verify import verify_result

    if tier not in ("exact", "rigorous", "numeric"):
        raise InputError(f"tier: must be exact, rigorous or numeric, got {tier!r}")
    where = Path(result) if isinstance(result, (str, Path)) else getattr(result, "path", None)
    return verify_result(_data(result), final_only=final_only, tier=tier, falsify=falsify, seed=seed,
                         result_path=where)


def simulate(result: Result | str | Path | Mapping[str, Any], optimum: bool = True) -> dict[str, Any]:
    """Closed loops of the initial policy, the CBF-QP baseline and the certified policy (and the optimum).

    Parameters
    ----------
    result : Result, path or dict
    optimum : bool
        Also compute the constrained optimum per initial state (IPOPT; the slow part).

    Returns
    -------
    dict
        The ``simulation`` section (see :func:`safepi_cli.simulate.simulate_result`); for a :class:`Result` it
        is also stored in ``result.data["simulation"]`` (in memory: the file is not rewritten).
    """
    from .simulate import simulate_result

    sim = simulate_result(_data(result), optimum=optimum)
    if isinstance(result, Result):
        result.data["simulation"] = sim
    return sim
