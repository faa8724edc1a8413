"""What ties a result file to its problem, and the fields of the file that repeat what its iterates prove.

The certificates of :mod:`safepi_cli.verify` are proven against the file's ``problem`` section; this module
makes that section trustworthy and the rest of the file consistent with what was proven:

- **source**: the YAML the file names (beside the result, as written at solve time, or given explicitly) must
  have the stored sha256, and must parse (by the same strict parser as ``safepi solve``) into exactly the stored
  problem section: dynamics, cost, every set and its text, names, domain, degrees.  When the YAML is not found,
  the YAML text stored in the file is parsed instead and compared the same way, and the report says the problem
  was not checked against its source.
- **final** is a copy of the last iterate;
- **status** follows from the proven claims of the last iterate (``certified`` needs a proven final iterate with
  delta = 0);
- **objective**: ``int_V`` and ``intervention`` are recomputed from V, u_safe, R and the domain
  (``safe_area`` is an estimate and labelled informative).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from .errors import InputError
from .poly import quadratic_form
from .result import PROVENANCE_KEYS, final_of, poly_from_json, problem_to_json
from .verify import CertCheck

STATUSES = ("certified", "no_cost_bound", "failed", "interrupted", "running")


@dataclass
class Binding:
    """The outcome of the file-level checks."""

    checks: list[CertCheck] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    source: str = ""  # the YAML the problem was checked against ("" when only the stored text was)


def _check(name: str, claim: str, why: str = "") -> CertCheck:
    return CertCheck(-1, "file", name, claim, "failed" if why else "exact", float("inf") if not why else 0.0, why)


def _canonical(x: Any) -> Any:
    return json.loads(json.dumps(x))


def first_difference(a: Any, b: Any, path: str = "problem") -> str:
    """The path of the first place where two JSON values differ ('' when equal)."""
    stack = [(a, b, path)]
    while stack:
        x, y, p = stack.pop()
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y), reverse=True):
                if k not in x or k not in y:
                    return f"{p}.{k}"
                stack.append((x[k], y[k], f"{p}.{k}"))
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                return f"{p} (length {len(y)} instead of {len(x)})"
            stack.extend((x[i], y[i], f"{p}[{i}]") for i in reversed(range(len(x))))
        elif type(x) is not type(y) and not (isinstance(x, (int, float)) and isinstance(y, (int, float))):
            return p
        elif x != y:
            return p
    return ""


def _locate(stored: dict[str, Any], result_path: Path | None, problem_path: Path | None) -> Path | None:
    if problem_path is not None:
        if not problem_path.is_file():
            raise InputError(f"--problem {problem_path}: no such file")
        return problem_path
    cands = []
    rel = stored.get("file_from_result")
    if isinstance(rel, str) and rel and result_path is not None:
        cands.append(result_path.parent / rel)
    if isinstance(stored.get("file"), str) and stored["file"]:
        cands.append(Path(stored["file"]))
    return next((c for c in cands if c.is_file()), None)


def check_source(data: dict[str, Any], result_path: Path | None = None,
                 problem_path: Path | None = None) -> Binding:
    """Bind the stored problem to its YAML: sha256, then a field-by-field comparison with a fresh parse."""
    from .spec import MAX_FILE_BYTES, load_problem, problem_from_text

    out = Binding()
    stored = data["problem"]
    sha = stored.get("sha256")
    path = _locate(stored, result_path, problem_path)
    stem = Path(str(stored.get("file") or "problem")).stem
    if path is not None and path.stat().st_size > MAX_FILE_BYTES:
        out.checks.append(_check("source", "", f"{path} ({path.stat().st_size} bytes) is larger than any problem file "
                                 f"({MAX_FILE_BYTES} bytes): not the problem this result was solved from"))
        return out
    if path is not None:
        raw = path.read_bytes()
        got = hashlib.sha256(raw).hexdigest()
        if got != sha:
            out.checks.append(_check("source", "", f"the problem file {path} is not the one this result was solved "
                                     f"from (sha256 {got[:12]}... != stored {str(sha)[:12]}...): edited since, "
                                     "or the wrong file"))
            return out
        if stored.get("source") not in (None, "") and stored.get("source") != raw.decode("utf-8", "replace"):
            out.checks.append(_check("source", "", "the YAML text stored in the result is not the problem file's "
                                     f"({path}), though the sha256 is: the stored source was edited"))
            return out
        try:
            prob = load_problem(path)
        except InputError as exc:
            out.checks.append(_check("source", "", f"the problem file no longer parses: {exc}"))
            return out
        out.source = str(path)
        origin = f"the problem file {path}"
    else:
        text = stored.get("source")
        out.notes.append("problem not checked against its source: the YAML "
                         f"{stored.get('file')!r} was not found (give it with --problem FILE); the stored problem "
                         "is checked against the YAML text stored in the result")
        if not isinstance(text, str) or not text:
            out.checks.append(_check("source", "", "the result stores no problem source and the YAML was not found: "
                                     "its problem section cannot be checked"))
            return out
        if hashlib.sha256(text.encode("utf-8")).hexdigest() != sha:
            out.checks.append(_check("source", "", "the stored problem source does not match the stored sha256"))
            return out
        try:
            prob = problem_from_text(text, f"stored source of {stored.get('file')}", default_name=stem)
        except InputError as exc:
            out.checks.append(_check("source", "", f"the stored problem source does not parse: {exc}"))
            return out
        origin = "the YAML text stored in the result"
    prob.path = str(stored.get("file") or "")
    expected = {k: v for k, v in _canonical(problem_to_json(prob)).items() if k not in PROVENANCE_KEYS}
    mine = {k: v for k, v in stored.items() if k not in PROVENANCE_KEYS}
    where = first_difference(expected, mine)
    if where:
        out.checks.append(_check("source", "", f"the stored problem differs from {origin} at {where}: the "
                                 "certificates were not proven for that problem"))
        return out
    out.checks.append(_check("source", f"the problem section is exactly what {origin} parses into"))
    return out


def _rel_close(a: Any, b: float, rtol: float = 1e-9) -> bool:
    return isinstance(a, (int, float)) and not isinstance(a, bool) and abs(a - b) <= rtol * max(1.0, abs(b))


def check_fields(data: dict[str, Any], last_ok: bool) -> list[CertCheck]:
    """``final``, ``status`` and ``objective`` against the iterates (``last_ok``: the last iterate verified)."""
    from .result import problem_data

    its = data["iterates"]
    out = []
    bad_index = [i for i, it in enumerate(its) if not isinstance(it, dict) or it.get("index") != i]
    out.append(_check("indices", "iterates are numbered 0, 1, 2, ... in order",
                      f"iterates[{bad_index[0]}] has index {its[bad_index[0]].get('index') if isinstance(its[bad_index[0]], dict) else None!r}"
                      if bad_index else ""))
    bad_z = []
    for it in its:
        c4 = [c for c in it.get("certificates", []) if isinstance(c, dict) and c.get("id") == "C4"]
        if c4 and it.get("Z") != (c4[0].get("data") or {}).get("Z"):
            bad_z.append(f"iterate {it.get('index')}: 'Z' is not the Z of its C4 certificate")
    out.append(_check("Z", "each iterate's Z is the one its C4 certificate proves with", "; ".join(bad_z[:3])))
    if data.get("final") != final_of(its):
        out.append(_check("final", "", "'final' is not a copy of the last iterate (policy, V, barrier, delta): it "
                          "was edited, and what it holds is not certified"))
    else:
        out.append(_check("final", "'final' is the last certified iterate"))
    status = data.get("status")
    delta = its[-1].get("delta", 0.0) if its else None
    has_v = bool(its) and its[-1].get("V") is not None
    why = ""
    if status not in STATUSES:
        why = f"unknown status {status!r}"
    elif status in ("certified", "no_cost_bound") and not its:
        why = f"status {status!r} but the file holds no certified iterate"
    elif status == "certified" and has_v and delta != 0:
        why = f"status 'certified' but the final delta is {delta!r} > 0 (no cost bound)"
    elif status == "certified" and not last_ok:
        why = "status 'certified' but the last iterate does not verify"
    out.append(_check("status", f"status {status!r} follows from the proven claims", why))
    pd = problem_data(data["problem"])
    dom = [tuple(Fraction(v) for v in row) for row in (data["problem"].get("domain") or [[-1, 1]] * pd.n)]
    bad = []
    for it in its:
        idx = it.get("index")
        obj = it.get("objective") or {}
        if it.get("V") is not None:
            exact = float(poly_from_json(it["V"], pd.names, f"iterates[{idx}].V").exact().integral_box(dom))
            if not _rel_close(obj.get("int_V"), exact):
                bad.append(f"iterate {idx}: objective.int_V = {obj.get('int_V')!r}, but V integrates to {exact!r}")
        if it.get("u_safe") is not None:
            us = [poly_from_json(p, pd.names, f"iterates[{idx}].u_safe") for p in it["u_safe"]]
            val = float(quadratic_form(us, pd.R).integral_box(dom))
            if not _rel_close(obj.get("intervention"), val, 1e-6):
                bad.append(f"iterate {idx}: objective.intervention = {obj.get('intervention')!r}, but u_safe gives {val!r}")
    out.append(_check("objective", "objective.int_V and objective.intervention are recomputed from the iterates",
                      "; ".join(bad[:3])))
    return out
