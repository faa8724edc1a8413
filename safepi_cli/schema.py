"""`safepi schema`: a JSON Schema of the problem file, generated from the strict parser's own definitions.

Every key set, option type, choice and range comes from :mod:`safepi_cli.spec` (``TOP_KEYS``,
``OPTION_TYPES``, ``OPTION_CHOICES``, ``Degrees``, ``Options``, ...), so the schema cannot drift from what
``safepi solve`` accepts.  The schema checks structure (fields, types, choices, ranges); what depends on
the declared variables (expressions, one equation per state, matrix shapes, R positive definite) is left to
the parser, which names the file, field and problem in its message.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, fields
from typing import Any

from . import spec

DIALECT = "https://json-schema.org/draft/2020-12/schema"

_DOCS = {
    "name": "Problem name (letters, digits, '_', '-', '.'); default: the file name.",
    "description": "Free text.",
    "states": "State names, e.g. [x1, x2].",
    "inputs": "Input names, e.g. [u]; omit for an autonomous system.",
    "dynamics": "One expression per state: dx/dt = f(x) + g(x) u, affine in the inputs, f(0) = 0.",
    "cost": "Running cost q(x) + u'Ru (required when there are inputs).",
    "unsafe": "Unsafe sets: each an inequality or a list of inequalities (their intersection).",
    "initial_set": "A set (inequality or list) that the safe set must contain.",
    "initial_policy": ("u^0(x) per input, with u^0(0) = 0, and optionally `mode: auto-if-needed` (replace it by a "
                       "policy synthesized by SOS when it cannot be certified); or `auto` (synthesize u^0 by SOS, "
                       "starting from LQR); omitted or `auto-if-needed`: LQR of the linearization, then SOS if LQR "
                       "cannot be certified."),
    "domain": "The box Omega, [[lo, hi], ...] one row per state (default [-1, 1] each).",
    "degrees": "Polynomial degrees of V, h, u_safe and the multipliers.",
    "options": "Algorithm settings (README, section Problem files).",
    "simulate": "Closed-loop simulation settings.",
    "plot": "The plotted slice: axes [xi, xj] and fixed values of the other states.",
    "expect": "What `safepi batch --check` expects (status, delta, tier, ...).",
    "claim": "A published certificate to check with `safepi verify FILE.yaml`.",
    "input_bounds": "Actuator limits {input: [lo, hi]} with finite lo < 0 < hi; missing inputs are unbounded. "
                    "Certified on the whole safe set (certificate C7).",
}


def _expr() -> dict[str, Any]:
    return {"type": ["string", "number"], "description": "a polynomial expression in the declared symbols"}


def _set() -> dict[str, Any]:
    ineq = {"type": "string", "description": "an inequality such as 'x1**2 + x2**2 <= 0.25'"}
    return {"oneOf": [ineq, {"type": "array", "items": ineq, "minItems": 1}]}


def _closed(props: dict[str, Any], keys: set[str] | tuple[str, ...],
            bounds: dict[str, tuple[float, float]] | None = None, **extra: Any) -> dict[str, Any]:
    missing = set(keys) - set(props)
    if missing:  # a key the parser accepts must be described here
        raise RuntimeError(f"schema: no definition for {sorted(missing)}")
    props = {k: {**props[k], **_bounds(bounds[k])} if bounds and k in bounds else props[k] for k in sorted(keys)}
    return {"type": "object", "properties": props, "additionalProperties": False, **extra}


def _caseless(word: str) -> str:
    return "".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else c for c in word)


def _option(name: str, default: Any) -> dict[str, Any]:
    t = spec.OPTION_TYPES[name]
    types = t if isinstance(t, tuple) else (t,)
    if bool in types:
        s: dict[str, Any] = {"type": "boolean"}
    elif float in types:
        s = {"type": "number"}
    elif int in types:
        s = {"type": "integer"}
    else:
        s = {"type": "string"}
    if name in spec.OPTION_CHOICES:
        choices = spec.OPTION_CHOICES[name]
        if name in spec.CASELESS_OPTIONS:
            s["pattern"] = "^(" + "|".join(_caseless(c) for c in choices) + ")$"
        else:
            s["enum"] = list(choices)
        if "off" in choices:  # YAML 1.1 reads an unquoted `off` as false; the parser takes it as "off"
            s = {"anyOf": [s, {"const": False}]}
    if name in spec.OPTION_BOUNDS:
        s.update(_bounds(spec.OPTION_BOUNDS[name]))
    s["default"] = default
    return s


def _bounds(b: tuple[float, float]) -> dict[str, Any]:
    """JSON Schema keywords of spec's ``(lo, hi)`` bounds (a float lo is exclusive, as :func:`spec.within`)."""
    lo, hi = b
    out: dict[str, Any] = {"exclusiveMinimum" if isinstance(lo, float) else "minimum": lo}
    if not math.isinf(hi):
        out["maximum"] = hi
    return out


def _options() -> dict[str, Any]:
    defaults = {f.name: f.default for f in fields(spec.Options)}
    return _closed({k: _option(k, defaults[k]) for k in spec.OPTION_TYPES}, tuple(spec.OPTION_TYPES))


def _degrees() -> dict[str, Any]:
    lo, hi = spec.DEGREE_RANGE
    props: dict[str, Any] = {}
    for f in fields(spec.Degrees):
        s: dict[str, Any] = {"type": "integer", "minimum": max(lo, spec.DEGREE_MINIMA.get(f.name, lo)), "maximum": hi}
        if f.default is not MISSING and f.default is not None:
            s["default"] = f.default
        if f.name == "multiplier":  # None / "auto": matched to each condition's degree
            s = {"anyOf": [s, {"const": None}, {"const": "auto"}], "default": "auto"}
        if f.name == "barrier":  # odd degrees above 1 are rejected (spec.degrees)
            s["anyOf"] = [{"const": 1}, {"multipleOf": 2}]
        props[f.name] = s
    return _closed(props, tuple(props))


def _names(min_items: int) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "string", "pattern": spec.IDENTIFIER_PATTERN},
            "uniqueItems": True, "minItems": min_items}


def problem_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a problem file, as a dict."""
    number = {"type": "number"}
    matrix = {"type": "array", "items": {"type": "array", "items": number}}
    props: dict[str, Any] = {
        "name": {"type": "string", "pattern": spec.NAME_PATTERN},
        "description": {"type": ["string", "null"]},
        "states": _names(1),
        "inputs": {"anyOf": [_names(0), {"type": "null"}]},
        "dynamics": {"type": "object", "additionalProperties": _expr(), "minProperties": 1},
        "cost": _closed({"q": _expr(), "R": {"anyOf": [number, matrix]}}, spec.COST_KEYS),
        "unsafe": {"anyOf": [{"type": "array", "items": _set()}, {"type": "null"}]},
        "initial_set": {"anyOf": [_set(), {"type": "null"}]},
        "initial_policy": {"anyOf": [{"enum": list(spec.POLICY_MODES)},
                                     {"type": "object", "additionalProperties": _expr()}, {"type": "null"}]},
        "domain": {"anyOf": [{"type": "array", "minItems": 1, "items": {"type": "array", "items": number,
                                                                       "minItems": 2, "maxItems": 2}},
                             {"type": "null"}]},
        "degrees": {"anyOf": [_degrees(), {"type": "null"}]},
        "options": {"anyOf": [_options(), {"type": "null"}]},
        "simulate": {"anyOf": [_closed({
            "horizon": number, "initial_states": matrix, "samples": {"type": "integer"}, "alpha": number,
            "steps": {"type": "integer"}, "nominal": {"type": "object", "additionalProperties": _expr()},
        }, spec.SIMULATE_KEYS, bounds=spec.SIMULATE_BOUNDS), {"type": "null"}]},
        "plot": {"anyOf": [_closed({
            "axes": {"type": "array", "items": {"type": "string"}, "minItems": 2, "maxItems": 2},
            "fix": {"type": "object", "additionalProperties": number},
        }, spec.PLOT_KEYS), {"type": "null"}]},
        "expect": {"anyOf": [{"type": "object"}, {"type": "null"}]},
        "claim": {"anyOf": [_closed({"policy": {"type": "object", "additionalProperties": _expr()},
                                     "barrier": _expr(), "value": _expr()}, spec.CLAIM_KEYS), {"type": "null"}]},
        "input_bounds": {"anyOf": [{"type": "object", "additionalProperties": {
            "type": "array", "prefixItems": [{"type": "number", "exclusiveMaximum": 0},
                                             {"type": "number", "exclusiveMinimum": 0}],
            "minItems": 2, "maxItems": 2}}, {"type": "null"}]},
    }
    for k, doc in _DOCS.items():
        props[k] = {"description": doc, **props[k]}
    return {
        "$schema": DIALECT,
        "title": "safepi problem file",
        "description": "Generated by `safepi schema` from the definitions of the strict parser (safepi_cli/spec.py). "
                       "Expressions, dimensions and R > 0 are checked by the parser.",
        **_closed(props, spec.TOP_KEYS, required=["states", "dynamics"]),
        # cost is required when there is an input
        "if": {"properties": {"inputs": {"type": "array", "minItems": 1}}, "required": ["inputs"]},
        "then": {"required": ["cost"]},
    }


def schema_text() -> str:
    """The schema as deterministic JSON text (what `safepi schema` prints and docs/problem.schema.json holds)."""
    return json.dumps(problem_schema(), indent=2, sort_keys=False) + "\n"
