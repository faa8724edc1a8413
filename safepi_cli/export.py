"""`safepi export`: a certified iterate of a result as controller code (C, Python, CasADi, MATLAB, JSON).

The exported quantities are the iterate's polynomials exactly as stored (every float written with its
shortest round-trip text, so the code holds the very binary64 numbers that were verified):

``value``    V(x), the certified cost bound;
``barrier``  h(x), the safe set ``S = {h >= 0}`` (h = 1, S = R^n, when the problem has no unsafe set);
``policy``   u(x), the certified safe policy (m outputs);
``filter``   (``--filter``) the closed-form CBF filter for a user's own nominal input ``u_nom``::

    psi(x, u) = dh/dx (f + g u) + Z h = b(x) + a(x) u,  a = dh/dx g,  b = dh/dx f + Z h
    u = u_nom + lam R^-1 a',  lam = max(0, -psi(x, u_nom)) / (a R^-1 a')   (u = u_nom where a R^-1 a' = 0)

  the minimizer of ``||u - u_nom||_R^2`` subject to ``psi(x, u) >= 0``: the invariance condition C4 with the
  certified Z.  The certified policy satisfies it everywhere (C4 is an SOS identity), so the constraint is
  feasible at every x, and where ``a = 0`` it holds for any u (``psi = C4 >= 0``).  Any input with
  ``psi >= 0`` keeps S forward invariant (the comparison argument of C4), hence keeps the unsafe sets away.
  With input bounds ``lo <= u <= hi`` (R diagonal; C and Python only) the minimizer over the box as well is
  ``u(lam) = clip(u_nom + lam R^-1 a', lo, hi)`` with lam >= 0 the first root of the non-decreasing,
  piecewise-linear ``psi(x, u(lam))``, found exactly from its breakpoints; where no input of the box satisfies
  the constraint the filter returns the box input that comes closest (and the C function returns 0).

This module decides what is exported (a verified iterate, the filter's polynomials, the provenance);
:mod:`safepi_cli.emitters` writes it in each language, in nested Horner form (:mod:`safepi_cli.horner`), one
function per quantity.  The output is deterministic (no time stamps) and states its provenance: result file and
sha256, iterate, safepi version and what the verifier proved about that iterate.
"""

from __future__ import annotations

import hashlib
import keyword
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import InputError, SafepiError
from .poly import Poly, lie_derivative, quadratic_form
from .result import poly_from_json, problem_data, read_result

TARGETS = ("c", "python", "casadi", "matlab", "json")
EXPORT_SCHEMA = "safepi.export/1"
_C_KEYWORDS = {
    "auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else", "enum", "extern",
    "float", "for", "goto", "if", "inline", "int", "long", "register", "restrict", "return", "short", "signed",
    "sizeof", "static", "struct", "switch", "typedef", "union", "unsigned", "void", "volatile", "while", "bool",
}


class ExportRefused(SafepiError):
    """The result cannot back the exported code (it does not verify, or the run failed): exit code 1."""


# --------------------------------------------------------------------------- the exported controller
@dataclass
class Controller:
    """One verified iterate of a result, ready to emit.

    Attributes
    ----------
    name : str
        The problem's name as an identifier valid in C, Python and MATLAB (``NAME`` of the C interface).
    states, inputs : tuple of str
        Variable names: ``x[i]`` is ``states[i]`` and ``u[j]`` is ``inputs[j]``.
    V, h, Z : Poly
        Value (None when the problem has no cost: exported as NaN), barrier and the C4 multiplier of the
        iterate (``h = 1``, ``Z = 0`` without unsafe sets).
    policy : list of Poly
        The certified policy, one polynomial per input.
    f, g, R
        The dynamics ``f + g u`` and the input weight (for the filter).
    iterate : int
        The iterate's index.
    verified : bool
        False only with ``--no-verify``.
    statements : list of str
        What the verifier proved about this iterate (empty when not verified).
    provenance : dict
        Result file, its sha256, the problem file and its sha256, safepi versions.
    input_bounds : list of (lo, hi) or None
        Per input, when the result carries ``problem.input_bounds``.
    """

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    V: Poly | None
    h: Poly
    Z: Poly
    policy: list[Poly]
    f: list[Poly]
    g: list[list[Poly]]
    R: np.ndarray
    iterate: int
    delta: float
    verified: bool
    has_unsafe: bool
    statements: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    input_bounds: list[tuple[float, float]] | None = None

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def bounded(self) -> bool:
        """True when some input has a finite bound (the filter then clips along its optimal path)."""
        return self.input_bounds is not None and any(np.isfinite(b).any() for b in self.input_bounds)


@dataclass
class FilterPolys:
    """The CBF filter's polynomials: ``psi = b + a u``, ``w = R^-1 a'``, ``den = a R^-1 a'``."""

    a: list[Poly]
    b: Poly
    w: list[Poly]
    den: Poly


def identifier(name: str) -> str:
    """A valid C / Python / MATLAB / CasADi identifier made from a problem name (``my-robot.v2`` -> ``my_robot_v2``)."""
    s = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", name)).strip("_") or "problem"
    if not s[0].isalpha() or s in _C_KEYWORDS or keyword.iskeyword(s) or s in ("null", "jac", "hess"):
        s = "p_" + s  # (CasADi function names: no double underscores, not null/jac/hess)
    return s


def load_controller(path: str | Path, iterate: int | None = None, verify: bool = True) -> Controller:
    """Read a result file, verify it exactly, and pick the final (or the ``iterate``-th) iterate.

    Parameters
    ----------
    path : str or Path
        A ``result.json`` written by ``safepi solve``.
    iterate : int, optional
        The iterate's index; default the final one.
    verify : bool
        Re-check every certificate of the file first (:func:`safepi_cli.verify.verify_result`); with False
        the code is emitted unchecked and says so.

    Raises
    ------
    InputError
        The file is malformed, or has no such iterate.
    ExportRefused
        A certificate fails, the file holds no certified iterate, or the run failed and no iterate was asked for.
    """
    p = Path(path)
    data = read_result(p)
    raw_bytes = p.read_bytes()
    its = data["iterates"]
    if not isinstance(its, list) or not its:
        raise ExportRefused(f"{p}: the result holds no certified iterate: nothing to export")
    status = data.get("status")
    if iterate is None and status not in ("certified", "no_cost_bound"):
        raise ExportRefused(f"{p}: the run did not finish certified (status {status!r}): export one of its "
                            f"certified iterates explicitly with --iterate N (0..{len(its) - 1})")
    statements: list[str] = []
    idx = iterate
    if idx is None:
        fin = data.get("final") or {}
        idx = int(fin.get("index", its[-1].get("index", len(its) - 1)))
    chosen = [it for it in its if isinstance(it, dict) and it.get("index") == idx]
    if not chosen:
        have = ", ".join(str(it.get("index")) for it in its if isinstance(it, dict))
        raise InputError(f"{p}: --iterate: no iterate {idx} (the file holds {have})")
    it = chosen[0]
    if verify:
        from .verify import verify_result

        rep = verify_result(data, result_path=p)
        if not rep.ok:
            bad = next((c for c in rep.checks if not c.ok), None)
            why = f"{bad.name} of iterate {bad.iterate} fails: {bad.detail}" if bad is not None else "; ".join(rep.notes)
            raise ExportRefused(f"{p}: the result does not verify ({why}): refusing to export code it cannot back")
        statements = [s for s in rep.statements if s.startswith(f"iterate {idx}: ")]
    pd = problem_data(data["problem"])
    names = pd.names

    def poly(key: str) -> Poly | None:
        d = it.get(key)
        return None if d is None else poly_from_json(d, names, f"iterates[{idx}].{key}")

    V = poly("V")  # None for an autonomous problem without cost: value() is then NaN
    h, Z = poly("h"), poly("Z")
    pol = it.get("policy")
    policy = [poly_from_json(q, names, f"iterates[{idx}].policy[{j}]") for j, q in enumerate(pol or [])]
    if len(policy) != pd.m:
        raise InputError(f"{p}: iterate {idx}: the policy has {len(policy)} components for {pd.m} inputs")
    P = data["problem"]
    prov = {
        "result_file": str(path),
        "result_sha256": hashlib.sha256(raw_bytes).hexdigest(),
        "problem_file": P.get("file", ""),
        "problem_sha256": P.get("sha256", ""),
        "iterate": idx,
        "status": status,
        "solved_by": f"safepi {data.get('safepi_version', '?')}",
        "exported_by": f"safepi {__version__}",
        "verified": verify,
    }
    return Controller(
        name=identifier(str(P.get("name") or p.parent.name or "problem")), states=names, inputs=pd.inputs, V=V,
        h=h if h is not None else Poly.constant(names, 1.0), Z=Z if Z is not None else Poly.zero(names),
        policy=policy, f=pd.f, g=pd.g, R=pd.R, iterate=idx, delta=float(it.get("delta", 0.0)), verified=verify,
        has_unsafe=bool(pd.unsafe), statements=statements, provenance=prov, input_bounds=None if pd.bounds_array() is None else [tuple(r) for r in pd.bounds_array().tolist()],
    )


def filter_polys(ctl: Controller) -> FilterPolys:
    """The polynomials of the closed-form CBF filter (see the module docstring)."""
    if ctl.bounded and np.count_nonzero(ctl.R - np.diag(np.diag(ctl.R))):
        raise InputError("--filter: with input bounds the filter is exported for a diagonal R only (R is not)")
    grad = ctl.h.gradient()
    zero = Poly.zero(ctl.states)
    a = []
    for j in range(ctl.m):
        s = zero
        for i in range(ctl.n):
            s = s + grad[i] * ctl.g[i][j]
        a.append(s)
    b = lie_derivative(ctl.h, ctl.f) + ctl.Z * ctl.h
    Rinv = np.linalg.inv(ctl.R) if ctl.m else np.zeros((0, 0))
    w = []
    for j in range(ctl.m):
        s = zero
        for k in range(ctl.m):
            if Rinv[j, k] != 0:
                s = s + a[k] * float(Rinv[j, k])
        w.append(s)
    den = quadratic_form(a, Rinv) if ctl.m else zero
    return FilterPolys(a, b, w, den)


@dataclass
class ExportOutcome:
    """What `safepi export` wrote."""

    controller: Controller
    files: list[Path]
    warnings: list[str] = field(default_factory=list)


def export(result: str | Path, to: str, out_dir: str | Path | None = None, iterate: int | None = None,
           with_filter: bool = False, verify: bool = True) -> ExportOutcome:
    """Verify a result and write its controller as code.

    Parameters
    ----------
    result : str or Path
        The ``result.json``.
    to : str
        One of :data:`TARGETS`.
    out_dir : str or Path, optional
        Output directory; default ``<result dir>/export/<to>``.
    iterate : int, optional
        The iterate to export; default the final one.
    with_filter : bool
        Also emit the CBF filter for a nominal input.
    verify : bool
        Verify the result first (default); False emits unchecked code with a warning.

    Returns
    -------
    ExportOutcome
    """
    from .emitters import EMITTERS

    if to not in EMITTERS:
        raise InputError(f"--to: must be one of {', '.join(TARGETS)}, got {to!r}")
    ctl = load_controller(result, iterate, verify)
    warnings = [] if verify else ["--no-verify: the result was NOT verified; the exported code states so"]
    files = EMITTERS[to](ctl, with_filter)
    out = Path(out_dir) if out_dir is not None else Path(result).parent / "export" / to
    written = []
    from .result import write_json_atomic

    for name, content in sorted(files.items()):
        path = out / name
        _write_atomic(path, content.encode("utf-8") if isinstance(content, str) else content)
        written.append(path)
    manifest = {"schema": EXPORT_SCHEMA, "target": to, "filter": with_filter, **ctl.provenance,
                "files": {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in written}}
    mpath = out / f"{ctl.name}.manifest.json"
    write_json_atomic(mpath, manifest)
    return ExportOutcome(ctl, [*written, mpath], warnings)


def _write_atomic(path: Path, content: bytes) -> None:
    from .result import write_bytes_atomic

    write_bytes_atomic(path, content)
