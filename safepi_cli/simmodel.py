"""What the simulation and the plots need from a result file, decoded into polynomials (no solver)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError, SafepiError
from .poly import Poly
from .result import poly_from_json, problem_data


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
    u0, h0, V0, Z0 : initial policy, barrier, value and C4 multiplier (iterate 0)
    policy, h, V, delta, Z : final safe policy, barrier, value, slack and C4 multiplier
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
    Z0: Poly | None = None
    Z: Poly | None = None
    problem: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    bounds: np.ndarray | None = None  # (m, 2) input bounds, +-inf where unbounded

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
    fin_index = int(fin.get("index", len(iterates) - 1))
    it_fin = next((it for it in iterates if it.get("index") == fin_index), iterates[-1])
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
        Z0=opt_poly(it0.get("Z"), "iterates[0].Z"), Z=opt_poly(it_fin.get("Z"), f"iterates[{fin_index}].Z"),
        problem=P, settings=dict(settings), bounds=pd.bounds_array(),
    )
