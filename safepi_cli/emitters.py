"""The code emitters of `safepi export`: one function per target language, each returning ``{file name: text}``.

What is emitted (the quantities, the filter, the provenance) is decided in :mod:`safepi_cli.export`; here it is
only written out, in nested Horner form (:mod:`safepi_cli.horner`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .export import EXPORT_SCHEMA, Controller, filter_polys
from .horner import HornerNode, Lang, evaluate_horner, horner, render


# --------------------------------------------------------------------------- text blocks
def _header_lines(ctl: Controller, with_filter: bool) -> list[str]:
    """The provenance and certification statement every emitted file starts with (no comment markers)."""
    pv = ctl.provenance
    lines = [
        f"Certified controller of problem {ctl.name!r}, exported by {pv['exported_by']} (safepi export).",
        "Generated file: do not edit; re-export instead.",
        "",
        f"result file   {pv['result_file']}",
        f"result sha256 {pv['result_sha256']}",
        f"problem file  {pv['problem_file']} (sha256 {pv['problem_sha256']})",
        f"iterate       {ctl.iterate} (run status {pv['status']}, solved by {pv['solved_by']})",
        "",
        "states x = (" + ", ".join(ctl.states) + ")" + (", inputs u = (" + ", ".join(ctl.inputs) + ")" if ctl.m else ""),
        "value V(x): cost bound; barrier h(x): the safe set S = {h >= 0}; policy u(x).",
    ]
    if ctl.V is None:
        lines.append("The problem has no cost: there is no value function (value returns NaN).")
    if not ctl.m:
        lines.append("The problem has no inputs: the policy writes nothing.")
    if not ctl.has_unsafe:
        lines.append("The problem has no unsafe set: every state is safe (h = 1 when the result stores no barrier).")
    if ctl.input_bounds is not None:
        lines.append("input bounds " + ", ".join(f"{u} in [{lo:g}, {hi:g}]" for u, (lo, hi)
                                                 in zip(ctl.inputs, ctl.input_bounds, strict=True)))
    lines.append("")
    if ctl.verified:
        lines.append("Proven by `safepi verify` (exact rational arithmetic) before this export:")
        lines += [f"  - {s.split(': ', 1)[1]}" for s in ctl.statements]
    else:
        lines.append("NOT VERIFIED: exported with --no-verify; nothing above is proven for these numbers.")
    if with_filter:
        lines += [
            "",
            "filter(x, u_nom): the closed-form CBF filter, the minimizer of ||u - u_nom||_R^2 subject to",
            "  dh/dx (f + g u) + Z h >= 0 (C4 with the certified Z): u = u_nom + lam R^-1 a',",
            "  lam = max(0, -(b + a u_nom)) / (a R^-1 a'), a = dh/dx g, b = dh/dx f + Z h.",
            "  The certified policy satisfies the constraint everywhere, so it is feasible at every x; any input",
            "  satisfying it keeps S forward invariant (up to floating-point rounding).",
        ]
        if ctl.bounded:
            lines += [
                "  With the input bounds (R diagonal) the filter minimizes over the box as well: u = clip(u_nom +",
                "  lam R^-1 a') with lam >= 0 the first root of b + a u (piecewise linear: exact, no iterations);",
                "  where no input in the box satisfies the constraint it returns the input closest to it (C: 0).",
                "  The box contains a feasible input wherever the certified policy respects the bounds.",
            ]
    return [ln.replace("*/", "* /") for ln in lines]


def _comment(lines: list[str], prefix: str) -> str:
    return "\n".join((prefix + " " + ln).rstrip() for ln in lines) + "\n"


def _quantities(ctl: Controller, with_filter: bool) -> dict[str, Any]:
    """Horner trees of every emitted polynomial."""
    q: dict[str, Any] = {"value": horner(ctl.V) if ctl.V is not None else float("nan"), "barrier": horner(ctl.h), "policy": [horner(u) for u in ctl.policy]}
    if with_filter:
        fp = filter_polys(ctl)
        q["filter"] = {"a": [horner(p) for p in fp.a], "b": horner(fp.b), "w": [horner(p) for p in fp.w],
                       "den": horner(fp.den)}
    return q


# --------------------------------------------------------------------------- emitters
def emit_c(ctl: Controller, with_filter: bool = False) -> dict[str, str]:
    """``NAME.h`` and ``NAME.c``: no dependencies, ``double`` in and out, Horner form."""
    N = ctl.name
    NU = f"{N.upper()}_NU"
    q = _quantities(ctl, with_filter)
    lang = Lang(lambda i: f"x[{i}]")
    head = "/*\n" + _comment(_header_lines(ctl, with_filter), " *") + " */\n"
    guard = f"SAFEPI_{N.upper()}_H"
    h = [head, f"#ifndef {guard}", f"#define {guard}", "", "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         f"#define {N.upper()}_NX {ctl.n} /* x[i]: " + ", ".join(f"{i} {s}" for i, s in enumerate(ctl.states)) + " */",
         f"#define {N.upper()}_NU {ctl.m}" + (" /* u[j]: " + ", ".join(f"{j} {s}" for j, s in enumerate(ctl.inputs))
                                              + " */" if ctl.m else ""), ""]
    if ctl.input_bounds is not None:
        h += [f"extern const double {N}_u_min[{N.upper()}_NU]; /* -HUGE_VAL: unbounded */",
              f"extern const double {N}_u_max[{N.upper()}_NU];", ""]
    h += ["/* V(x): the certified value (cost bound) at x[NX]. */", f"double {N}_value(const double *x);",
          "/* h(x): the barrier; the safe set is {h >= 0}. */", f"double {N}_barrier(const double *x);",
          "/* u = u(x): the certified safe policy; writes u[NU]. */", f"void {N}_policy(const double *x, double *u);"]
    if with_filter:
        h += ["/* u = filter(x, u_nom): the CBF filter of a nominal input u_nom[NU]; writes u[NU]. Returns 1 when u",
              " * satisfies the constraint, 0 when no input within the bounds does (u is then the closest one). */",
              f"int {N}_filter(const double *x, const double *u_nom, double *u);"]
    h += ["", "#ifdef __cplusplus", "}", "#endif", "", f"#endif /* {guard} */", ""]
    c = [head, "#include <math.h>", f'#include "{N}.h"', ""]
    if ctl.input_bounds is not None:

        def b(v: float) -> str:
            return "HUGE_VAL" if v == np.inf else "-HUGE_VAL" if v == -np.inf else repr(v)

        c += [f"const double {N}_u_min[{N.upper()}_NU] = {{{', '.join(b(lo) for lo, _ in ctl.input_bounds)}}};",
              f"const double {N}_u_max[{N.upper()}_NU] = {{{', '.join(b(hi) for _, hi in ctl.input_bounds)}}};", ""]
    def body(lines: list[str], args: tuple[str, ...] = ("x",)) -> list[str]:
        unused = [f"    (void){a};" for a in args if not any(f"{a}[" in ln for ln in lines)]
        return ["{", *unused, *lines, "}", ""]

    c += [f"double {N}_value(const double *x)", *body([f"    return {render(q['value'], lang)};"]),
          f"double {N}_barrier(const double *x)", *body([f"    return {render(q['barrier'], lang)};"]),
          f"void {N}_policy(const double *x, double *u)",
          *body([f"    u[{j}] = {render(t, lang)};" for j, t in enumerate(q["policy"])], ("x", "u"))]
    if with_filter:
        fq = q["filter"]
        lines: list[str] = []
        if ctl.bounded:
            c += _c_bounded_helpers(ctl)
            lines = [f"    double a[{NU}], tmp[{NU}];"] + [f"    a[{j}] = {render(t, lang)};" for j, t in enumerate(fq["a"])]
            lines += [f"    const double b = {render(fq['b'], lang)};", _C_BOUNDED_BODY.replace("NAME", N).replace("NU", NU)]
        elif ctl.m:
            lines = [f"    const double den = {render(fq['den'], lang)};", f"    double psi = {render(fq['b'], lang)};"]
            lines += [f"    psi += ({render(t, lang)}) * u_nom[{j}];" for j, t in enumerate(fq["a"])]
            lines += ["    const double lam = (psi < 0.0 && den > 0.0) ? -psi / den : 0.0;"]
            lines += [f"    u[{j}] = u_nom[{j}] + lam * ({render(t, lang)});" for j, t in enumerate(fq["w"])]
        if not ctl.bounded:
            lines.append("    return 1;")
        c += [f"int {N}_filter(const double *x, const double *u_nom, double *u)", *body(lines, ("x", "u_nom", "u"))]
    return {f"{N}.h": "\n".join(h), f"{N}.c": "\n".join(c)}


_C_BOUNDED_BODY = """\
    double phi = NAME_path_(a, b, u_nom, 0.0, u);
    if (phi >= 0.0)
        return 1;
    double best = b; /* the largest b + a u over the box */
    for (int j = 0; j < NU; j++)
        best += a[j] > 0.0 ? a[j] * NAME_u_max[j] : (a[j] < 0.0 ? a[j] * NAME_u_min[j] : 0.0);
    if (!(best >= 0.0)) { /* no input within the bounds satisfies the constraint: the closest one */
        for (int j = 0; j < NU; j++)
            u[j] = a[j] > 0.0 ? NAME_u_max[j] : (a[j] < 0.0 ? NAME_u_min[j] : NAME_clip_(u_nom[j], j));
        return 0;
    }
    /* phi(lam) = b + a u(lam) is non-decreasing and piecewise linear in lam; find its first root */
    double tlo = 0.0, plo = phi, thi = HUGE_VAL;
    for (int j = 0; j < NU; j++) {
        if (a[j] == 0.0)
            continue;
        for (int s = 0; s < 2; s++) {
            const double bound = s ? NAME_u_max[j] : NAME_u_min[j];
            const double t = (bound - u_nom[j]) * NAME_r_[j] / a[j];
            if (!isfinite(t) || !(t > 0.0))
                continue;
            const double p = NAME_path_(a, b, u_nom, t, tmp);
            if (p < 0.0) {
                if (t > tlo) {
                    tlo = t;
                    plo = p;
                }
            } else if (t < thi) {
                thi = t;
            }
        }
    }
    const double tm = thi < HUGE_VAL ? 0.5 * (tlo + thi) : tlo + 1.0;
    double slope = 0.0; /* of phi on (tlo, thi): the inputs not at a bound */
    for (int j = 0; j < NU; j++) {
        const double v = u_nom[j] + tm * a[j] / NAME_r_[j];
        if (v > NAME_u_min[j] && v < NAME_u_max[j])
            slope += a[j] * a[j] / NAME_r_[j];
    }
    double lam = slope > 0.0 ? tlo - plo / slope : thi;
    if (lam > thi)
        lam = thi;
    NAME_path_(a, b, u_nom, lam, u);
    return 1;"""


def _c_bounded_helpers(ctl: Controller) -> list[str]:
    N, NU = ctl.name, f"{ctl.name.upper()}_NU"
    r = ", ".join(repr(float(v)) for v in np.diag(ctl.R))
    return [
        f"static const double {N}_r_[{NU}] = {{{r}}}; /* the diagonal of R */", "",
        f"static double {N}_clip_(double v, int j)", "{",
        f"    return v < {N}_u_min[j] ? {N}_u_min[j] : (v > {N}_u_max[j] ? {N}_u_max[j] : v);", "}", "",
        "/* u = clip(u_nom + lam R^-1 a'), the optimal path; returns b + a u */",
        f"static double {N}_path_(const double *a, double b, const double *u_nom, double lam, double *u)", "{",
        "    double phi = b;", f"    for (int j = 0; j < {NU}; j++) {{",
        f"        u[j] = {N}_clip_(u_nom[j] + lam * a[j] / {N}_r_[j], j);", "        phi += a[j] * u[j];", "    }",
        "    return phi;", "}", "",
    ]


_PY_BOUNDED = """

def _path(a, b, u_nom, lam):
    \"\"\"u = clip(u_nom + lam R^-1 a'), the optimal path, and b + a u.\"\"\"
    u = np.clip(u_nom + lam[..., None] * a / R_DIAG, U_MIN, U_MAX)
    return u, b + np.sum(a * u, axis=-1)


def _bounded_filter(a, b, u_nom):
    \"\"\"min ||u - u_nom||_R^2 s.t. b + a u >= 0 and U_MIN <= u <= U_MAX (R diagonal): the first root of the
    non-decreasing piecewise-linear phi(lam) = b + a u(lam); where no input in the box satisfies the constraint,
    the one closest to it.\"\"\"
    zero = np.zeros(b.shape)
    u0, phi = _path(a, b, u_nom, zero)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        best = b + np.sum(np.where(a > 0, a * U_MAX, np.where(a < 0, a * U_MIN, 0.0)), axis=-1)
        T = np.concatenate([(U_MIN - u_nom) * R_DIAG / a, (U_MAX - u_nom) * R_DIAG / a], axis=-1)
    valid = np.isfinite(T) & (T > 0)
    T = np.where(valid, T, 0.0)
    UT = np.clip(u_nom[..., None, :] + T[..., :, None] * (a / R_DIAG)[..., None, :], U_MIN, U_MAX)
    PT = b[..., None] + np.sum(a[..., None, :] * UT, axis=-1)
    below = valid & (PT < 0)
    tlo = np.max(np.where(below, T, 0.0), axis=-1, initial=0.0)
    k = np.argmax(np.where(below, T, -1.0), axis=-1)
    plo = np.where(tlo > 0, np.take_along_axis(PT, k[..., None], axis=-1)[..., 0], phi)
    thi = np.min(np.where(valid & (PT >= 0), T, np.inf), axis=-1, initial=np.inf)
    tm = np.where(np.isfinite(thi), 0.5 * (tlo + thi), tlo + 1.0)
    v = u_nom + tm[..., None] * a / R_DIAG
    slope = np.sum(np.where((v > U_MIN) & (v < U_MAX), a * a / R_DIAG, 0.0), axis=-1)
    lam = np.minimum(np.where(slope > 0, tlo - plo / np.where(slope > 0, slope, 1.0), thi), thi)
    act = (phi < 0) & (best >= 0)
    u, _ = _path(a, b, u_nom, np.where(act, lam, 0.0))
    closest = np.where(a > 0, U_MAX, np.where(a < 0, U_MIN, u0))
    return np.where(((phi < 0) & ~(best >= 0))[..., None], closest, u)
"""


def emit_python(ctl: Controller, with_filter: bool = False) -> dict[str, str]:
    """``NAME.py``: numpy-vectorized ``value``, ``barrier``, ``policy`` (and ``safety_filter``).

    Each function takes ``x`` of shape ``(n,)`` or ``(..., n)``; ``policy`` returns shape ``(..., m)``.
    """
    N = ctl.name
    q = _quantities(ctl, with_filter)
    lang = Lang(lambda i: f"x{i}", nan="np.nan")
    unpack = "    " + ", ".join(f"x{i}" for i in range(ctl.n)) + (",", "")[ctl.n > 1] + " = _split(x)"
    text = "\n".join(_header_lines(ctl, with_filter)).replace("\\", "\\\\").replace('"""', "'''")
    doc = '"""' + text + '\n"""'
    L = [doc, "", "import numpy as np", "",
         f"NAME = {ctl.name!r}", f"STATES = {tuple(ctl.states)!r}", f"INPUTS = {tuple(ctl.inputs)!r}",
         f"PROVENANCE = {dict(sorted(ctl.provenance.items()))!r}", f"INPUT_BOUNDS = {_py_bounds(ctl.input_bounds)}"]
    if with_filter and ctl.bounded:
        L += [f"R_DIAG = np.array({[float(v) for v in np.diag(ctl.R)]!r})",
              "U_MIN = np.array([b[0] for b in INPUT_BOUNDS])", "U_MAX = np.array([b[1] for b in INPUT_BOUNDS])"]
    L += ["", "",
         "def _split(x):",
         "    x = np.asarray(x, dtype=float)",
         f"    if x.shape[-1:] != ({ctl.n},):",
         f"        raise ValueError(f'x must have shape ({ctl.n},) or (..., {ctl.n}), got {{x.shape}}')",
         f"    return tuple(x[..., i] for i in range({ctl.n}))", "", "",
         "def _full(x, v):",
         "    return np.zeros(np.shape(x)[:-1]) + v", "", "",
         "def value(x):", '    """V(x): the certified value (cost bound)."""', unpack,
         f"    return _full(x, {render(q['value'], lang)})", "", "",
         "def barrier(x):", '    """h(x): the barrier; the safe set is {h >= 0}."""', unpack,
         f"    return _full(x, {render(q['barrier'], lang)})", "", "",
         "def policy(x):", '    """u(x): the certified safe policy, shape (..., m)."""', unpack,
         ("    return np.stack([" + ", ".join(f"_full(x, {render(t, lang)})" for t in q["policy"]) + "], axis=-1)"
          if ctl.m else "    return np.zeros(np.shape(x)[:-1] + (0,))")]
    if with_filter:
        fq = q["filter"]
        L += ["", "", "def safety_filter(x, u_nom):",
              '    """The CBF filter of a nominal input: the u nearest u_nom (R-norm) with dh/dx (f + g u) + Z h >= 0."""',
              unpack, "    u_nom = np.asarray(u_nom, dtype=float)",
              f"    den = _full(x, {render(fq['den'], lang)})",
              f"    psi = _full(x, {render(fq['b'], lang)})"]
        L += [f"    psi = psi + ({render(t, lang)}) * u_nom[..., {j}]" for j, t in enumerate(fq["a"])]
        if ctl.bounded:
            L += ["    a = np.stack([" + ", ".join(f"_full(x, {render(t, lang)})" for t in fq["a"]) + "], axis=-1)",
                  "    return _bounded_filter(a, _full(x, " + render(fq["b"], lang) + "), np.broadcast_to(u_nom, a.shape))"]
        elif ctl.m:
            L += ["    lam = np.where((psi < 0) & (den > 0), -psi / np.where(den > 0, den, 1.0), 0.0)",
                  "    w = np.stack([" + ", ".join(f"_full(x, {render(t, lang)})" for t in fq["w"]) + "], axis=-1)",
                  "    return u_nom + lam[..., None] * w"]
        else:
            L += ["    return u_nom"]
        if ctl.bounded:
            L += [_PY_BOUNDED.rstrip("\n")]
    return {f"{N}.py": "\n".join(L) + "\n"}


def _py_bounds(b: list[tuple[float, float]] | None) -> str:
    def num(v: float) -> str:
        return repr(v) if np.isfinite(v) else ("float('inf')" if v > 0 else "-float('inf')")

    return "None" if b is None else "[" + ", ".join(f"({num(lo)}, {num(hi)})" for lo, hi in b) + "]"


def casadi_functions(ctl: Controller, with_filter: bool = False) -> dict[str, Any]:
    """CasADi Functions of the controller: ``NAME(x) -> (value, barrier, policy)`` and ``NAME_filter(x, u_nom)``."""
    import casadi as ca

    _unbounded_only(ctl, with_filter, "casadi")
    q = _quantities(ctl, with_filter)
    x = ca.SX.sym("x", ctl.n)
    xs = [x[i] for i in range(ctl.n)]

    def ex(node: Any) -> Any:
        return ca.SX(evaluate_horner(node, xs)) if not isinstance(node, HornerNode) else evaluate_horner(node, xs)

    u = ca.vertcat(*[ex(t) for t in q["policy"]]) if ctl.m else ca.SX(0, 1)
    out = {ctl.name: ca.Function(ctl.name, [x], [ex(q["value"]), ex(q["barrier"]), u],
                                 ["x"], ["value", "barrier", "policy"])}
    if with_filter:
        fq = q["filter"]
        un = ca.SX.sym("u_nom", ctl.m)
        psi = ex(fq["b"]) + sum((ex(t) * un[j] for j, t in enumerate(fq["a"])), ca.SX(0))
        den = ex(fq["den"])
        lam = ca.if_else(ca.logic_and(psi < 0, den > 0), -psi / ca.if_else(den > 0, den, 1), 0)
        w = ca.vertcat(*[ex(t) for t in fq["w"]]) if ctl.m else ca.SX(0, 1)
        out[f"{ctl.name}_filter"] = ca.Function(f"{ctl.name}_filter", [x, un], [un + lam * w],
                                                ["x", "u_nom"], ["u"])
    return out


def emit_casadi(ctl: Controller, with_filter: bool = False) -> dict[str, bytes | str]:
    """``NAME.casadi`` (and ``NAME_filter.casadi``): serialized ``casadi.Function``; load with
    ``casadi.Function.load(path)``.  ``NAME.txt`` states the provenance."""
    out: dict[str, bytes | str] = {}
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        for name, fn in casadi_functions(ctl, with_filter).items():
            fn.save(str(Path(tmp) / name))  # the format casadi.Function.load reads
            out[f"{name}.casadi"] = (Path(tmp) / name).read_bytes()
    out[f"{ctl.name}.txt"] = _comment(_header_lines(ctl, with_filter) + [
        "", f"{ctl.name}.casadi: casadi.Function.load(path) -> F; F(x) returns (value, barrier, policy)."]
        + ([f"{ctl.name}_filter.casadi: F(x, u_nom) returns the filtered u."] if with_filter else []), "#")
    return out


def _unbounded_only(ctl: Controller, with_filter: bool, to: str) -> None:
    if with_filter and ctl.bounded:
        raise InputError(f"--filter: with input bounds the filter is exported to c and python only, not {to}")


def emit_matlab(ctl: Controller, with_filter: bool = False) -> dict[str, str]:
    """``NAME_value.m``, ``NAME_barrier.m``, ``NAME_policy.m`` (and ``NAME_filter.m``): x is n-by-K."""
    N = ctl.name
    _unbounded_only(ctl, with_filter, "matlab")
    q = _quantities(ctl, with_filter)
    lang = Lang(lambda i: f"x{i + 1}", ".*", "NaN")
    head = _comment(_header_lines(ctl, with_filter), "%")
    unpack = "\n".join(f"x{i + 1} = x({i + 1},:);" for i in range(ctl.n)) + "\nK = size(x, 2);"

    def fn(name: str, sig: str, doc: str, body: str) -> str:
        return f"function {sig}\n%{name.upper()}  {doc}\n%   x is n-by-K (one column per point).\n%\n{head}\n" \
               f"{unpack}\n{body}\nend\n"

    files = {
        f"{N}_value.m": fn(f"{N}_value", f"v = {N}_value(x)", "Certified value V(x) (1-by-K).",
                           f"v = zeros(1, K) + {render(q['value'], lang)};"),
        f"{N}_barrier.m": fn(f"{N}_barrier", f"h = {N}_barrier(x)", "Barrier h(x) (1-by-K); safe set {h >= 0}.",
                             f"h = zeros(1, K) + {render(q['barrier'], lang)};"),
        f"{N}_policy.m": fn(f"{N}_policy", f"u = {N}_policy(x)", "Certified safe policy u(x) (m-by-K).",
                            f"u = zeros({ctl.m}, K);\n" + "\n".join(
                                f"u({j + 1},:) = zeros(1, K) + {render(t, lang)};" for j, t in enumerate(q["policy"]))),
    }
    if with_filter:
        fq = q["filter"]
        body = [f"den = zeros(1, K) + {render(fq['den'], lang)};", f"psi = zeros(1, K) + {render(fq['b'], lang)};"]
        body += [f"psi = psi + ({render(t, lang)}) .* u_nom({j + 1},:);" for j, t in enumerate(fq["a"])]
        body += ["lam = zeros(1, K);", "act = (psi < 0) & (den > 0);", "lam(act) = -psi(act) ./ den(act);",
                 "u = u_nom;"]
        body += [f"u({j + 1},:) = u_nom({j + 1},:) + lam .* (zeros(1, K) + {render(t, lang)});"
                 for j, t in enumerate(fq["w"])]
        files[f"{N}_filter.m"] = fn(f"{N}_filter", f"u = {N}_filter(x, u_nom)",
                                    "CBF filter of a nominal input u_nom (m-by-K).", "\n".join(body))
    return files


def emit_json(ctl: Controller, with_filter: bool = False) -> dict[str, str]:
    """``NAME.json``: the polynomials only (``{monomials, coefficients}`` over ``states``)."""
    from .result import poly_to_json

    d: dict[str, Any] = {
        "schema": EXPORT_SCHEMA, "name": ctl.name, "states": list(ctl.states), "inputs": list(ctl.inputs),
        "provenance": ctl.provenance, "proven": [s.split(": ", 1)[1] for s in ctl.statements],
        "value": None if ctl.V is None else poly_to_json(ctl.V), "barrier": poly_to_json(ctl.h), "Z": poly_to_json(ctl.Z),
        "policy": [poly_to_json(u) for u in ctl.policy], "delta": ctl.delta,
        "input_bounds": None if ctl.input_bounds is None else [list(b) for b in ctl.input_bounds],
    }
    if with_filter:
        fp = filter_polys(ctl)
        d["filter"] = {"a": [poly_to_json(p) for p in fp.a], "b": poly_to_json(fp.b),
                       "R_inv_a": [poly_to_json(p) for p in fp.w], "den": poly_to_json(fp.den)}
    return {f"{ctl.name}.json": json.dumps(d, indent=1, allow_nan=False) + "\n"}


EMITTERS: dict[str, Callable[..., dict[str, Any]]] = {
    "c": emit_c, "python": emit_python, "casadi": emit_casadi, "matlab": emit_matlab, "json": emit_json,
}
