"""Hostile-user benchmark (issue 10): bad problem files, forged result files and fault runs against `safepi`.

Not a test (not run by ``make test``): it runs the real command line in subprocesses, each with a timeout and an
address-space limit, and classifies every outcome:

- **clean error**: exit 2 (bad input) naming the file (and, where one is named below, the field), no traceback;
  for ``verify`` a refusal (exit 1 or 2) of a forged file;
- **crash**: a traceback, exit 3 ("a bug in safepi"), a signal, or any other exit code;
- **hang**: the timeout was reached;
- **data lost**: a certified result did not survive, a file was written outside ``--out``, a temporary file was
  left behind, or a result file left by an interrupted run does not verify;
- **forged accepted**: ``verify`` exit 0 on an edited result file whose edit changes something a reader relies on
  (edits of informative fields, per docs/result-schema.md, are marked and counted as "ok accepted");
- **accepted** (problem files): solved although it should have been refused (``bad accepted``), or legitimately
  solved (``ok accepted``: the hostile text was harmless, e.g. code in the description).

Usage::

    python benchmarks/hostile.py [--safepi .venv/bin/safepi] [--work DIR] [--timeout 60] [--mem-gb 4] [--jobs 2]
                                 [--only yaml,verify,fault]

It prints the table ``category | tried | clean error | ...`` and every non-clean outcome with its file and the first
lines of stderr. Generated files stay under a temporary directory (printed), never in the repository.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "problems" / "example1.yaml"

# ------------------------------------------------------------------------------------------------- running


@dataclass
class Run:
    """One subprocess run."""

    rc: int | None
    stdout: str
    stderr: str
    seconds: float
    timed_out: bool


@dataclass
class Outcome:
    """A classified case."""

    category: str
    case: str
    kind: str  # clean | ok_accepted | bad_accepted | unclear | crash | hang | data_lost | forged
    detail: str
    run: Run | None = None
    repro: str = ""


@dataclass
class Ctx:
    safepi: str
    work: Path
    timeout: float
    mem_bytes: int
    jobs: int
    results: list[Outcome] = field(default_factory=list)


def _limits(mem_bytes: int, fsize: int | None = None, uid: int | None = None) -> Callable[[], None]:
    def pre() -> None:
        os.setsid()
        # a terminal user's Ctrl-C: a shell starting us in the background leaves SIGINT ignored, and Python keeps that
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        resource.setrlimit(resource.RLIMIT_AS, (mem_bytes, mem_bytes))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        if fsize is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # inherited by exec: a write beyond the limit is EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        if uid is not None:
            os.setgid(uid)
            os.setuid(uid)
    return pre


def run(ctx: Ctx, args: list[str], cwd: Path, timeout: float | None = None, fsize: int | None = None,
        uid: int | None = None, signals: list[tuple[float, int]] | None = None, mem: int | None = None) -> Run:
    """Run ``safepi ARGS`` in ``cwd``; ``signals``: (seconds after start, signal) sent to the process."""
    env = dict(os.environ, COLUMNS="200", NO_COLOR="1", PYTHONHASHSEED="0")
    env.pop("SAFEPI_DEBUG", None)
    t0 = time.perf_counter()
    p = subprocess.Popen([ctx.safepi, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, env=env,
                         preexec_fn=_limits(mem or ctx.mem_bytes, fsize, uid))  # noqa: PLW1509
    tmo = timeout or ctx.timeout
    timed_out = False
    try:
        if signals:
            for at, sig in signals:
                wait = at - (time.perf_counter() - t0)
                if wait > 0:
                    try:
                        p.wait(wait)
                        break
                    except subprocess.TimeoutExpired:
                        pass
                if p.poll() is None:
                    p.send_signal(sig)
        out, err = p.communicate(timeout=max(0.1, tmo - (time.perf_counter() - t0)))
    except subprocess.TimeoutExpired:
        timed_out = True
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = p.communicate()
    return Run(p.returncode, out.decode("utf-8", "replace"), err.decode("utf-8", "replace"),
               time.perf_counter() - t0, timed_out)


def crashed(r: Run) -> str:
    """Why a run is a crash ('' when it is not)."""
    text = r.stdout + r.stderr
    if "Traceback (most recent call last)" in text:
        return "traceback"
    if r.rc is not None and r.rc < 0:
        return f"killed by signal {-r.rc} ({signal.Signals(-r.rc).name})"
    if r.rc == 3 or "a bug in safepi" in text:
        return "exit 3 (a bug in safepi)"
    if r.rc not in (0, 1, 2, 130):
        return f"exit {r.rc}"
    return ""


def head(s: str, n: int = 4) -> str:
    """The first ``n`` lines, the error lines first (numpy warnings would hide them)."""
    lines = [ln for ln in s.strip().splitlines() if ln.strip()]
    key = [ln for ln in lines if ("error" in ln.lower() or "Traceback" in ln) and "Warning" not in ln]
    return "\n".join(ln[:220] for ln in (key + [ln for ln in lines if ln not in key])[:n])


# ------------------------------------------------------------------------------------------------- part 1: YAMLs


def base_problem() -> dict[str, Any]:
    """Example 1 with two iterations (a few seconds): the problem every mutation starts from."""
    d = yaml.safe_load(EXAMPLE.read_text())
    d["options"] = {"K_delta": 100, "max_iterations": 2, "tolerance": 1.0e-4}
    d["simulate"] = {"horizon": 5, "initial_states": [[0.3, 0.3]]}
    return d


def dump(d: Any) -> str:
    return yaml.safe_dump(d, sort_keys=False, width=10_000)


def mut(path: str, value: Any, drop: bool = False) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """A mutation setting (or deleting) the dotted ``path`` of the base problem."""
    def f(d: dict[str, Any]) -> dict[str, Any]:
        keys = path.split(".")
        node: Any = d
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
        last: Any = int(keys[-1]) if isinstance(node, list) else keys[-1]
        if drop:
            del node[last]
        else:
            node[last] = value
        return d
    return f


def text_case(replace: tuple[str, str] | None = None, append: str = "", prefix: str = "",
              whole: str | bytes | None = None, count: int = 1) -> Callable[[str], str | bytes]:
    def f(base: str) -> str | bytes:
        if whole is not None:
            return whole
        s = base
        if replace is not None:
            if replace[0] not in s:
                raise ValueError(f"text case: {replace[0]!r} is not in the base text")
            s = s.replace(replace[0], replace[1], count)
        return prefix + s + append
    return f


BOMB = ("a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
        "b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
        "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n"
        "d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
        "e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]\n"
        "f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]\n"
        "g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]\n"
        "h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]\n")


def bomb_under(key: str, inline: bool = False) -> str:
    """A billion-laughs bomb whose anchors live under ``key`` (a mapping at the top level)."""
    body = textwrap.indent(BOMB, "  ")
    return f"{key}:\n{body}"


INITIAL_BOMB = ("[&a [0.1, 0.1], &b [*a, *a, *a, *a, *a, *a, *a, *a, *a], &c [*b, *b, *b, *b, *b, *b, *b, *b, *b], "
                "&d [*c, *c, *c, *c, *c, *c, *c, *c, *c], &e [*d, *d, *d, *d, *d, *d, *d, *d, *d], "
                "&f [*e, *e, *e, *e, *e, *e, *e, *e, *e], &g [*f, *f, *f, *f, *f, *f, *f, *f, *f], "
                "&h [*g, *g, *g, *g, *g, *g, *g, *g, *g], [*h, *h, *h, *h, *h, *h, *h, *h, *h]]")
INJECT = "__import__('os').system('touch PWNED')"
ABORT_EXPR = "x2 + 0.001*(x1*x2 + x1**2)**32 + 0.4*u1"


def yaml_cases() -> list[tuple[str, Any, str | None, str]]:
    """(id, mutation of the base dict or of its text, field the message must name (None: only the file), expect).

    expect: 'reject' (must be an input error), 'any' (solving is fine too; only a crash or a hang is a failure).
    """
    T = text_case
    big = "x2 + " + " + ".join(["0*x1"] * 1000) + " + 0.4*u1"
    C: list[tuple[str, Any, str | None, str]] = [
        # malformed YAML
        ("unclosed_bracket", T(replace=("states: [x1, x2]", "states: [x1, x2")), None, "reject"),
        ("empty_file", T(whole=""), None, "reject"),
        ("only_null", T(whole="null\n"), None, "reject"),
        ("top_level_list", T(whole="- a\n- b\n"), None, "reject"),
        ("top_level_scalar", T(whole="hello\n"), None, "reject"),
        ("invalid_utf8", T(whole=b"name: \xff\xfe\x00bad\nstates: [x1]\n"), None, "reject"),
        ("two_megabytes", T(append="# " + "x" * 2_000_000 + "\n"), None, "reject"),
        ("unclosed_quote", T(append="description2: 'abc\n"), None, "reject"),
        ("multi_document", T(append="---\nname: other\n"), None, "reject"),
        ("python_tag_system", T(append="extra: !!python/object/apply:os.system ['touch PWNED']\n"), None, "reject"),
        ("python_name_tag", T(replace=("description: ", "description: !!python/name:os.system ")), None, "reject"),
        ("complex_key", T(append="? [a, b]\n: 1\n"), None, "reject"),
        ("tab_indent", T(replace=("dynamics:\n  x1:", "dynamics:\n\tx1:")), None, "reject"),
        # wrong types
        ("states_string", mut("states", "x1"), "states", "reject"),
        ("states_int", mut("states", 5), "states", "reject"),
        ("states_empty", mut("states", []), "states", "reject"),
        ("states_duplicate", mut("states", ["x1", "x1"]), "states", "reject"),
        ("states_numbers", mut("states", [1, 2]), "states", "reject"),
        ("inputs_mapping", mut("inputs", {"a": 1}), "inputs", "reject"),
        ("dynamics_list", mut("dynamics", ["x2", "x1"]), "dynamics", "reject"),
        ("dynamics_expr_list", mut("dynamics.x1", [1, 2]), "dynamics.x1", "reject"),
        ("dynamics_expr_null", mut("dynamics.x1", None), "dynamics.x1", "reject"),
        ("dynamics_missing_state", mut("dynamics.x2", None, drop=True), "dynamics.x2", "reject"),
        ("dynamics_extra_state", mut("dynamics.x3", "x1"), "dynamics.x3", "reject"),
        ("cost_string", mut("cost", "cheap"), "cost", "reject"),
        ("R_string", mut("cost.R", "big"), "cost.R", "reject"),
        ("R_wrong_shape", mut("cost.R", [[0.05]]), "cost.R", "reject"),
        ("R_negative_definite", mut("cost.R", [[-1, 0], [0, -1]]), "cost.R", "reject"),
        ("R_non_symmetric", mut("cost.R", [[1, 2], [0, 1]]), "cost.R", "reject"),
        ("R_nan", T(replace=("R: [[0.05, 0]", "R: [[.nan, 0]")), "cost.R", "reject"),
        ("R_huge", mut("cost.R", [[1e300, 0], [0, 1e300]]), "cost.R", "any"),
        ("q_indefinite", mut("cost.q", "x1**2 - x2**2"), "cost.q", "reject"),
        ("q_semidefinite", mut("cost.q", "x1**2"), "cost.q", "reject"),
        ("q_negative", mut("cost.q", "-x1**2 - x2**2"), "cost.q", "reject"),
        ("q_uses_input", mut("cost.q", "x1**2 + x2**2 + u1**2"), "cost.q", "reject"),
        ("q_quartic_only", mut("cost.q", "x1**4 + x2**4"), "cost.q", "any"),
        # unknown fields
        ("unknown_top", mut("foo", 1), "foo", "reject"),
        ("unknown_option", mut("options.bogus", 1), "options.bogus", "reject"),
        ("unknown_degree", mut("degrees.foo", 3), "degrees.foo", "reject"),
        ("unknown_simulate", mut("simulate.foo", 3), "simulate.foo", "reject"),
        ("unknown_cost", mut("cost.S", 3), "cost.S", "reject"),
        # duplicate keys
        ("dup_top_name", T(append="name: other\n"), "name", "reject"),
        ("dup_dynamics_x1", T(replace=("dynamics:\n", "dynamics:\n  x1: x1\n")), "x1", "reject"),
        ("dup_options", T(replace=("options:\n", "options:\n  max_iterations: 50\n")), "max_iterations", "reject"),
        # alias bombs under any field
        ("bomb_description", T(replace=("description: ", "description_: "), append=bomb_under("description")), None,
         "reject"),
        ("bomb_expect", T(replace=("expect:", "expect_old:"), append=bomb_under("expect")), None, "reject"),
        ("bomb_plot", T(append=bomb_under("plot")), None, "reject"),
        ("bomb_claim", T(append=bomb_under("claim")), None, "reject"),
        ("bomb_initial_states", T(replace=("initial_states: [[0.3, 0.3]]", "initial_states: " + INITIAL_BOMB)),
         None, "reject"),
        ("bomb_in_key", T(append="? &k [" + ", ".join(["lol"] * 9) + "]\n: 1\n"), None, "reject"),
        ("recursive_alias", T(append="plot: &r [*r]\n"), None, "reject"),
        ("deep_yaml_lists", T(append="plot: " + "[" * 20000 + "]" * 20000 + "\n"), None, "reject"),
        ("deep_yaml_maps", T(append="plot: " + "{a: " * 5000 + "1" + "}" * 5000 + "\n"), None, "reject"),
        # huge numbers, NaN, inf
        ("coef_overflow", mut("dynamics.x1", "1e999*x1 + x2 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_nan_name", mut("dynamics.x1", "nan*x1 + x2 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_5000_digits", mut("dynamics.x1", "x2 + " + "9" * 5000 + "*x1**3 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_long_float", mut("dynamics.x1", "x2 + 1" + "0" * 400 + ".0*x1**3 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_tiny", mut("dynamics.x1", "x2 + 1e-320*x1**3 + 0.4*u1"), "dynamics.x1", "any"),
        ("domain_huge", mut("domain", [[-1e308, 1e308], [-1, 1]]), "domain", "reject"),
        ("domain_inf", T(replace=("domain: [[-1, 1]", "domain: [[-.inf, 1]")), "domain", "reject"),
        ("domain_nan", T(replace=("domain: [[-1, 1]", "domain: [[.nan, 1]")), "domain", "reject"),
        ("domain_inverted", mut("domain", [[1, -1], [-1, 1]]), "domain", "reject"),
        ("domain_wrong_length", mut("domain", [[-1, 1]]), "domain", "reject"),
        ("domain_strings", mut("domain", [["a", "b"], [-1, 1]]), "domain", "reject"),
        ("initial_states_inf", T(replace=("[[0.3, 0.3]]", "[[.inf, 0.3]]")),
         "simulate.initial_states", "reject"),
        ("coef_division_subnormal", mut("dynamics.x1", "x2 + x1/1e-320 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_product_overflow", mut("dynamics.x1", "x2 + 1e300*1e300*x1 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_power_overflow", mut("dynamics.x1", "x2 + (1e200*x1)**2 + 0.4*u1"), "dynamics.x1", "reject"),
        ("coef_inf_minus_inf", mut("dynamics.x1", "x2 + 1e300*1e300*x1 - 1e300*1e300*x1 + 0.4*u1"), "dynamics.x1",
         "reject"),
        ("R_tiny", mut("cost.R", [[1e-300, 0], [0, 1]]), "cost.R", "any"),
        ("domain_tiny", mut("domain", [[-1e-300, 1e-300], [-1, 1]]), "domain", "any"),
        ("domain_1e100", mut("domain", [[-1e100, 1e100], [-1, 1]]), "domain", "any"),
        # deep nesting, long sums
        ("deep_parens", mut("dynamics.x1", "(" * 5000 + "x2" + ")" * 5000 + " + 0.4*u1"), "dynamics.x1", "any"),
        ("deep_unary_minus", mut("dynamics.x1", "-" * 5000 + "x2 + 0.4*u1"), "dynamics.x1", "any"),
        ("sum_1000_terms", mut("dynamics.x1", big), "dynamics.x1", "any"),
        ("sum_5000_terms", mut("dynamics.x1", "x2 + " + " + ".join(["0*x1"] * 5000) + " + 0.4*u1"), "dynamics.x1",
         "any"),
        ("product_1000_factors", mut("dynamics.x1", "x2 + " + "*".join(["x1"] * 1000) + " + 0.4*u1"),
         "dynamics.x1", "reject"),
        # huge exponents and products
        ("power_million", mut("dynamics.x1", "x2 + x1**1000000 + 0.4*u1"), "dynamics.x1", "reject"),
        ("power_1e11", mut("dynamics.x1", "x2 + x1**99999999999 + 0.4*u1"), "dynamics.x1", "reject"),
        ("power_tower", mut("dynamics.x1", "x2 + x1**2**2**2**2**2 + 0.4*u1"), "dynamics.x1", "reject"),
        ("binomial_200", mut("dynamics.x1", "x2 + 0.001*(x1 + x2)**200 - 0.001*(x1 + x2)**200 + 0.4*u1"),
         "dynamics.x1", "any"),
        ("const_power_huge", mut("dynamics.x1", "x2 + 2**100000*x1 + 0.4*u1"), "dynamics.x1", "reject"),
        ("const_power_float", mut("dynamics.x1", "x2 + 10.0**400*x1 + 0.4*u1"), "dynamics.x1", "reject"),
        ("power_negative", mut("dynamics.x1", "x2 + x1**-1 + 0.4*u1"), "dynamics.x1", "reject"),
        ("power_fractional", mut("dynamics.x1", "x2 + x1**0.5 + 0.4*u1"), "dynamics.x1", "reject"),
        ("power_variable", mut("dynamics.x1", "x2 + x1**x2 + 0.4*u1"), "dynamics.x1", "reject"),
        ("abort_expression", mut("dynamics.x2", ABORT_EXPR), None, "reject"),
        # code injection
        ("inject_import", mut("dynamics.x1", INJECT), "dynamics.x1", "reject"),
        ("inject_lambda", mut("dynamics.x1", "(lambda: x2)() + 0.4*u1"), "dynamics.x1", "reject"),
        ("inject_attribute", mut("dynamics.x1", "x2.__class__ + 0.4*u1"), "dynamics.x1", "reject"),
        ("inject_subscript", mut("dynamics.x1", "x2[0] + 0.4*u1"), "dynamics.x1", "reject"),
        ("inject_open", mut("dynamics.x1", "open('/etc/passwd') + x2"), "dynamics.x1", "reject"),
        ("inject_exec", mut("cost.q", "exec('import os') + x1**2 + x2**2"), "cost.q", "reject"),
        ("inject_conditional", mut("dynamics.x1", "x2 if x1 else 0"), "dynamics.x1", "reject"),
        ("inject_statement", mut("dynamics.x1", "x2; import os"), "dynamics.x1", "reject"),
        ("inject_string_literal", mut("dynamics.x1", "x2 + 'a'"), "dynamics.x1", "reject"),
        ("inject_comparison", mut("dynamics.x1", "x2 == x1"), "dynamics.x1", "reject"),
        ("inject_walrus", mut("dynamics.x1", "(y := x2) + 0.4*u1"), "dynamics.x1", "reject"),
        ("inject_in_unsafe", mut("unsafe.0", INJECT + " <= 1"), "unsafe", "reject"),
        ("inject_in_policy", mut("initial_policy.u1", INJECT), "initial_policy.u1", "reject"),
        ("inject_in_nominal", mut("simulate.nominal", {"u1": INJECT, "u2": "0"}), "simulate.nominal", "reject"),
        ("inject_in_description", mut("description", INJECT), None, "any"),
        # names
        ("name_dotdot", mut("name", ".."), "name", "reject"),
        ("name_slash", mut("name", "a/b"), "name", "reject"),
        ("name_traversal", mut("name", "../../escaped"), "name", "reject"),
        ("name_empty", mut("name", ""), "name", "reject"),
        ("name_dash", mut("name", "-rf"), "name", "reject"),
        ("name_space", mut("name", "a b"), "name", "reject"),
        ("name_int", mut("name", 12345), "name", "reject"),
        ("name_long", mut("name", "a" * 300), "name", "reject"),
        ("name_nul", mut("name", "a\x00b"), "name", "reject"),
        ("state_keyword", T(replace=("x1", "lambda"), count=-1), None, "any"),
        ("state_dunder", T(replace=("x1", "__import__"), count=-1), None, "any"),
        ("state_is_input", mut("inputs", ["x1", "u2"]), "inputs", "reject"),
        ("state_dotted", mut("states", ["x.1", "x2"]), "states", "reject"),
        # degrees
        ("degree_13", mut("degrees.value", 13), "degrees.value", "reject"),
        ("degree_negative", mut("degrees.value", -1), "degrees.value", "reject"),
        ("degree_float", mut("degrees.value", 1.5), "degrees.value", "reject"),
        ("degree_string", mut("degrees.value", "4"), "degrees.value", "reject"),
        ("degree_bool", mut("degrees.value", True), "degrees.value", "reject"),
        ("degree_barrier_0", mut("degrees.barrier", 0), "degrees.barrier", "reject"),
        ("degree_multiplier_100", mut("degrees.multiplier", 100), "degrees.multiplier", "reject"),
        ("degrees_string", mut("degrees", "high"), "degrees", "reject"),
        ("degree_value_12", mut("degrees.value", 12), None, "any"),
        # options (YAML 1.1: 1e8 without a dot is a string)
        ("barrier_rounds_1e8", T(replace=("max_iterations: 2", "max_iterations: 2\n  barrier_rounds: 1e8")),
         "options.barrier_rounds", "reject"),
        ("barrier_rounds_int", mut("options.barrier_rounds", 100_000_000), "options.barrier_rounds", "reject"),
        ("max_iterations_neg", mut("options.max_iterations", -1), "options.max_iterations", "reject"),
        ("max_iterations_float", mut("options.max_iterations", 1.0e8), "options.max_iterations", "reject"),
        ("tolerance_nan", T(replace=("tolerance: 0.0001", "tolerance: .nan")), "options.tolerance", "reject"),
        ("K_delta_inf", T(replace=("K_delta: 100", "K_delta: .inf")), "options.K_delta", "reject"),
        ("eps_h_zero", mut("options.eps_h", 0), "options.eps_h", "reject"),
        ("solver_shell", mut("options.solver", "rm -rf /"), "options.solver", "reject"),
        ("monotone_yes", T(replace=("max_iterations: 2", "max_iterations: 2\n  monotone: yes")),
         "options.monotone", "reject"),
        ("localize_maybe", mut("options.localize", "maybe"), "options.localize", "reject"),
        ("max_gram_size_huge", mut("options.max_gram_size", 100_000), "options.max_gram_size", "reject"),
        ("seed_negative", mut("options.seed", -1), "options.seed", "reject"),
        ("options_list", mut("options", [1, 2]), "options", "reject"),
        ("gram_margin_1", mut("options.gram_margin", 1), "options.gram_margin", "reject"),
        ("tolerance_1e-3_string", T(replace=("tolerance: 0.0001", "tolerance: 1e-3")), "options.tolerance",
         "reject"),
        # simulate
        ("steps_1e8", T(replace=("horizon: 5", "horizon: 5\n  steps: 1e8")), "simulate.steps", "reject"),
        ("steps_int", mut("simulate.steps", 100_000_000), "simulate.steps", "reject"),
        ("horizon_1e99_string", T(replace=("horizon: 5", "horizon: 1e99")), "simulate.horizon", "reject"),
        ("horizon_negative", mut("simulate.horizon", -5), "simulate.horizon", "reject"),
        ("samples_million", mut("simulate.samples", 1_000_000), "simulate.samples", "reject"),
        ("initial_states_dim", mut("simulate.initial_states", [[1]]), "simulate.initial_states", "reject"),
        ("initial_states_1001", mut("simulate.initial_states", [[0.1, 0.1]] * 1001), "simulate.initial_states",
         "reject"),
        ("alpha_nan", T(replace=("horizon: 5", "horizon: 5\n  alpha: .nan")), "simulate.alpha", "reject"),
        ("simulate_int", mut("simulate", 5), "simulate", "reject"),
        # sets
        ("unsafe_contains_origin", mut("unsafe.0", "x1**2 + x2**2 <= 1"), "unsafe", "reject"),
        ("initial_meets_unsafe", mut("initial_set", "x1**2 + x2**2 <= 9"), "initial_set", "reject"),
        ("unsafe_everything", mut("unsafe.0", "x1**2 >= 0"), "unsafe", "reject"),
        ("unsafe_empty_set", mut("unsafe.0", "x1**2 + x2**2 <= -1"), None, "any"),
        ("unsafe_constant", mut("unsafe.0", "1 <= 2"), "unsafe", "reject"),
        ("unsafe_number", mut("unsafe.0", 5), "unsafe", "reject"),
        ("unsafe_equality", mut("unsafe.0", "x1 = 1"), "unsafe", "reject"),
        ("unsafe_chained", mut("unsafe.0", "0.5 <= x1**2 <= 1"), None, "any"),
        ("unsafe_garbage", mut("unsafe.0", "x1 < 1 and x2"), "unsafe", "reject"),
        ("unsafe_200_sets", mut("unsafe", ["(x1 - 3)**2 + (x2 - 1)**2 <= 0.5"] * 200), None, "any"),
        ("initial_set_uses_input", mut("initial_set", "u1**2 <= 1"), "initial_set", "reject"),
        ("initial_set_away_from_origin", mut("initial_set", "(x1 - 0.5)**2 + x2**2 <= 0.01"), None, "any"),
        # non-affine inputs, f(0) != 0
        ("input_squared", mut("dynamics.x1", "x2 + 0.4*u1**2"), "dynamics.x1", "reject"),
        ("input_product", mut("dynamics.x1", "x2 + 0.4*u1*u2"), "dynamics.x1", "reject"),
        ("input_division", mut("dynamics.x1", "x2 + 1/u1"), "dynamics.x1", "reject"),
        ("input_function", mut("dynamics.x1", "x2 + sin(u1)"), "dynamics.x1", "reject"),
        ("input_power_zero", mut("dynamics.x1", "x2 + u1**0"), "dynamics", "reject"),
        ("f0_constant", mut("dynamics.x1", "x2 + 1 + 0.4*u1"), "dynamics", "reject"),
        ("f0_tiny", mut("dynamics.x1", "x2 + 1e-300 + 0.4*u1"), "dynamics", "reject"),
        ("function_cos", mut("dynamics.x1", "cos(x1) + 0.4*u1"), "dynamics.x1", "reject"),
        # programs too large to build
        ("six_states_degree_12", None, None, "reject"),
        ("twenty_states_degree_4", None, None, "reject"),
        ("dynamics_degree_64", mut("dynamics.x1", "x2 + 1e-9*x1**32*x2**32 + 0.4*u1"), None, "reject"),
        ("unsafe_degree_128", mut("unsafe.0", "((x1 - 3)**32)**4 + x2**2 <= 0.5"), None, "any"),
        ("initial_set_degree_128", mut("initial_set", "(x1**32)**4 + x2**2 <= 0.25"), None, "any"),
        ("policy_degree_128", mut("initial_policy.u1", "-8.316*x1 - 11.295*x2 + 1e-6*(x1**32)**4"), None, "any"),
        ("q_degree_128", mut("cost.q", "x1**2 + x2**2 + (x1**32)**4"), None, "any"),
        ("multiplier_12_six_states", None, None, "reject"),
        ("rounds_all_max", mut("options", {"max_iterations": 200, "alternation_rounds": 50, "barrier_rounds": 50,
                                           "tolerance": 1e-300, "monotone": "off"}), None, "any"),
        ("simulate_all_max", mut("simulate", {"horizon": 1e4, "steps": 100_000, "samples": 1000,
                                              "initial_states": [[0.3, 0.3]] * 1000}), None, "any"),
        ("initial_states_far", mut("simulate.initial_states", [[1e300, 1e300]]), None, "any"),
        # initial policy, expect, claim
        ("policy_unknown_input", mut("initial_policy.u9", "x1"), "initial_policy", "reject"),
        ("policy_uses_input", mut("initial_policy.u1", "u1"), "initial_policy.u1", "reject"),
        ("policy_destabilizing", mut("initial_policy", {"u1": "100*x1", "u2": "100*x2"}), None, "any"),
        ("expect_status_int", mut("expect.status", 5), "expect", "any"),  # expect: is any mapping (documented)
        ("claim_garbage", mut("claim", "trust me"), "claim", "reject"),
        ("description_int", mut("description", 5), "description", "any"),
        ("plot_fix_garbage", mut("plot", {"axes": ["x1", "x2"], "fix": {"x1": "abc"}}), "plot", "reject"),
        ("plot_fix_unknown_state", mut("plot", {"axes": ["x1", "x2"], "fix": {"x9": 0}}), "plot", "reject"),
        ("plot_axes_same", mut("plot", {"axes": ["x1", "x1"]}), "plot.axes", "reject"),
        ("plot_axes_one", mut("plot", {"axes": ["x1"]}), "plot.axes", "reject"),
        ("plot_axes_string", mut("plot", {"axes": "x1"}), "plot.axes", "reject"),
        ("description_900kb", mut("description", "d" * 900_000), None, "any"),
    ]
    return C


def big_problem(n: int, value: int) -> str:
    xs = [f"x{i + 1}" for i in range(n)]
    dyn = {x: (f"-{x} + {xs[i + 1]}" if i + 1 < n else f"-{x} + u1") for i, x in enumerate(xs)}
    d = {"name": f"big{n}", "states": xs, "inputs": ["u1"], "dynamics": dyn,
         "cost": {"q": " + ".join(f"{x}**2" for x in xs), "R": [[1]]},
         "unsafe": [" + ".join(f"({x} - 3)**2" if i == 0 else f"{x}**2" for i, x in enumerate(xs)) + " <= 0.25"],
         "initial_set": " + ".join(f"{x}**2" for x in xs) + " <= 0.25",
         "domain": [[-2, 2] for _ in range(n)], "degrees": {"value": value, "barrier": 2}, "options": {"max_iterations": 1}}
    return dump(d)


SIMULATING = ("steps_", "horizon_", "samples_", "initial_states", "alpha_", "simulate_", "inject_in_nominal", "plot_")


def yaml_part(ctx: Ctx) -> None:
    base = base_problem()
    # the text cases edit Example 1's own (flow-style) text, with the same two-iteration options
    base_text = EXAMPLE.read_text().replace(
        "options: {K_delta: 100, max_iterations: 20, tolerance: 1.0e-4}",
        "options:\n  K_delta: 100\n  max_iterations: 2\n  tolerance: 0.0001").replace(
        "simulate: {horizon: 20, initial_states: [[1, 1], [-1, -1], [1, -1], [-1, 1]]}",
        "simulate:\n  horizon: 5\n  initial_states: [[0.3, 0.3]]")
    root = ctx.work / "yaml"
    jobs = []
    for cid, m, fld, expect in yaml_cases():
        d = root / cid
        d.mkdir(parents=True, exist_ok=True)
        fname = f"{cid}.yaml"
        if cid == "six_states_degree_12":
            content: Any = big_problem(6, 12)
        elif cid == "twenty_states_degree_4":
            content = big_problem(20, 4)
        elif cid == "multiplier_12_six_states":
            content = big_problem(6, 2).replace("barrier: 2", "barrier: 2\n  multiplier: 12")
        elif m is None:
            raise AssertionError(cid)
        elif m.__name__ == "f" and m.__qualname__.startswith("text_case"):
            content = m(base_text)
        else:
            dd = m(copy.deepcopy(base))
            dd.setdefault("name", cid) if isinstance(dd, dict) else None
            if isinstance(dd, dict) and dd.get("name") == base["name"]:
                dd["name"] = cid
            content = dump(dd)
        (d / fname).write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
        jobs.append((cid, d, fname, fld, expect))

    ids = {j[0] for j in jobs}

    def one(job: tuple[str, Path, str, str | None, str]) -> Outcome:
        cid, d, fname, fld, expect = job
        # simulate: fields matter only when the run simulates (no --no-plots)
        plots = [] if cid.startswith(SIMULATING) else ["--no-plots"]
        r = run(ctx, ["solve", fname, "--out", "out", *plots, "-q"], d)
        repro = f"cd {d} && safepi solve {fname} --out out {' '.join(plots)} -q"
        extra = sorted(p.name for p in d.iterdir() if p.name not in (fname, "out"))
        outside = sorted(p.name for p in d.parent.iterdir() if p.name not in ids)
        if r.timed_out:
            return Outcome("problem files", cid, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
        why = crashed(r)
        if why:
            return Outcome("problem files", cid, "crash", why, r, repro)
        if "PWNED" in extra:
            return Outcome("problem files", cid, "data_lost", "injected command ran (PWNED written)", r, repro)
        if extra or outside:
            return Outcome("problem files", cid, "data_lost", f"wrote outside --out: {extra or outside}", r, repro)
        if r.rc == 2:
            named_file = fname in r.stderr
            named_field = fld is None or fld in r.stderr
            if named_file and named_field:
                return Outcome("problem files", cid, "clean", head(r.stderr, 1), r, repro)
            miss = " and ".join(w for w, ok in (("the file", named_file), (f"the field {fld!r}", named_field))
                                if not ok)
            return Outcome("problem files", cid, "unclear", f"exit 2 without naming {miss}", r, repro)
        if expect == "any":
            return Outcome("problem files", cid, "ok_accepted", f"exit {r.rc} ({r.seconds:.1f} s)", r, repro)
        return Outcome("problem files", cid, "bad_accepted", f"exit {r.rc}: solved although it should be refused "
                       f"({r.seconds:.1f} s)", r, repro)

    with ThreadPoolExecutor(ctx.jobs) as ex:
        ctx.results.extend(ex.map(one, jobs))


# ------------------------------------------------------------------------------------------------- part 2: forgeries


def reparse(source: str, where: str) -> dict[str, Any]:
    """The problem section a source text parses into (what a consistent forger would write)."""
    sys.path.insert(0, str(REPO))
    from safepi_cli.result import problem_to_json
    from safepi_cli.spec import problem_from_text

    prob = problem_from_text(source, where, default_name="example1")
    return json.loads(json.dumps(problem_to_json(prob)))


def consistent(old: str, new: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """Edit the stored YAML text, then make sha256 and the problem section agree with it."""
    def f(d: dict[str, Any]) -> dict[str, Any]:
        p = d["problem"]
        assert old in p["source"], old
        src = p["source"].replace(old, new, 1)
        fresh = reparse(src, "forged")
        for k in ("file", "file_from_result"):
            fresh[k] = p[k]
        fresh["sha256"] = hashlib.sha256(src.encode("utf-8")).hexdigest()
        fresh["source"] = src
        d["problem"] = fresh
        return d
    return f


def poly_scale(p: dict[str, Any], k: float) -> None:
    p["coefficients"] = [c * k for c in p["coefficients"]]


def set_last(d: dict[str, Any], fn: Callable[[dict[str, Any]], None], also_final: bool = True) -> dict[str, Any]:
    fn(d["iterates"][-1])
    if also_final:
        it = d["iterates"][-1]
        d["final"] = {"index": it["index"], "V": it["V"], "policy": it["policy"], "barrier": it["h"],
                      "delta": it["delta"]}
    return d


def cert(it: dict[str, Any], name: str) -> dict[str, Any]:
    return next(c for c in it["certificates"] if c["name"] == name)


def E(fn: Callable[[dict[str, Any]], Any]) -> Callable[[dict[str, Any]], dict[str, Any]]:
    """A mutation in place returning the data."""
    def f(d: dict[str, Any]) -> dict[str, Any]:
        fn(d)
        return d
    return f


def tamper_cases() -> list[tuple[str, Any, str, str]]:
    """(id, edit of the data (or a raw text), placement, expectation).

    placement: 'beside' (the YAML is where the result names it), 'absent' (the YAML is not found), 'forged-yaml'
    (the forged YAML text is written where the result names it).
    expectation: 'reject' or 'informative' (exit 0 is fine: the field is informative per docs/result-schema.md,
    or the edit leaves a true statement) or 'informative-if-hidden:TEXT' (fine when TEXT is not printed).
    """
    def last(fn: Callable[[dict[str, Any]], None], also_final: bool = True) -> Callable[[dict[str, Any]], Any]:
        return E(lambda d: set_last(d, fn, also_final))

    def c(name: str, fn: Callable[[dict[str, Any]], None], idx: int = -1) -> Callable[[dict[str, Any]], Any]:
        return E(lambda d: fn(cert(d["iterates"][idx], name)))

    def first_coef(p: dict[str, Any], v: float) -> None:
        p["coefficients"][0] = v

    P = "problem"
    T: list[tuple[str, Any, str, str]] = [
        # problem section edits (the YAML beside it)
        ("f_coefficient", E(lambda d: first_coef(d[P]["f"][0], 2.0)), "beside", "reject"),
        ("f_drop_monomial", E(lambda d: [d[P]["f"][1][k].pop() for k in ("monomials", "coefficients")]), "beside",
         "reject"),
        ("g_coefficient", E(lambda d: first_coef(d[P]["g"][0][0], 4.0)), "beside", "reject"),
        ("g_zero", E(lambda d: d[P].__setitem__("g", [[{"monomials": [], "coefficients": []}] * 2] * 2)), "beside",
         "reject"),
        ("q_coefficient", E(lambda d: first_coef(d[P]["q"], 0.5)), "beside", "reject"),
        ("q_null", E(lambda d: d[P].__setitem__("q", None)), "beside", "reject"),
        ("R_entry", E(lambda d: d[P]["R"][0].__setitem__(0, 5.0)), "beside", "reject"),
        ("unsafe_moved_poly", E(lambda d: d[P]["unsafe"][0]["polys"][0]["coefficients"].__setitem__(0, -1000.0)),
         "beside", "reject"),
        ("unsafe_text_only", E(lambda d: d[P]["unsafe"][0]["text"].__setitem__(0, "(x1 + 9)**2 + x2**2 <= 0.5")),
         "beside", "reject"),
        ("unsafe_dropped", E(lambda d: d[P]["unsafe"].pop()), "beside", "reject"),
        ("unsafe_all_dropped", E(lambda d: d[P].__setitem__("unsafe", [])), "beside", "reject"),
        ("initial_set_poly", E(lambda d: first_coef(d[P]["initial_set"]["polys"][0], 100.0)), "beside", "reject"),
        ("initial_set_text", E(lambda d: d[P]["initial_set"]["text"].__setitem__(0, "x1**2 + x2**2 <= 100")),
         "beside", "reject"),
        ("initial_set_null", E(lambda d: d[P].__setitem__("initial_set", None)), "beside", "reject"),
        ("states_renamed", E(lambda d: d[P].__setitem__("states", ["y1", "y2"])), "beside", "reject"),
        ("inputs_renamed", E(lambda d: d[P].__setitem__("inputs", ["v1", "v2"])), "beside", "reject"),
        ("name_changed", E(lambda d: d[P].__setitem__("name", "certified_by_nasa")), "beside", "reject"),
        ("description_changed", E(lambda d: d[P].__setitem__("description", "the reactor controller")), "beside",
         "reject"),
        ("domain_changed", E(lambda d: d[P].__setitem__("domain", [[-100, 100], [-100, 100]])), "beside", "reject"),
        ("degrees_changed", E(lambda d: d[P]["degrees"].__setitem__("value", 8)), "beside", "reject"),
        ("degrees_dropped", E(lambda d: d[P].pop("degrees")), "beside", "reject"),
        ("dynamics_text", E(lambda d: d[P]["dynamics_text"].__setitem__("x1", "x2")), "beside", "reject"),
        ("initial_policy", E(lambda d: first_coef(d[P]["initial_policy"][0], 1.0)), "beside", "reject"),
        ("simulate_section", E(lambda d: d[P]["simulate"].__setitem__("horizon", 1)), "beside", "reject"),
        ("expect_section", E(lambda d: d[P]["expect"].__setitem__("tier", "rigorous")), "beside", "reject"),
        ("sha256_only", E(lambda d: d[P].__setitem__("sha256", "0" * 64)), "beside", "reject"),
        ("source_only", E(lambda d: d[P].__setitem__("source", d[P]["source"].replace("(x1 + 2)", "(x1 + 9)"))),
         "beside", "reject"),
        ("file_from_result_elsewhere", E(lambda d: d[P].__setitem__("file_from_result", "nowhere.yaml")), "beside",
         "informative-if-note"),
        ("file_from_result_passwd", E(lambda d: d[P].__setitem__("file_from_result", "/etc/passwd")), "beside",
         "reject"),
        ("file_from_result_dev_zero", E(lambda d: d[P].__setitem__("file_from_result", "/dev/zero")), "beside",
         "informative-if-note"),
        ("f_huge_number", E(lambda d: first_coef(d[P]["f"][0], 1e308)), "beside", "reject"),
        # consistent forgeries: the stored text, its sha256 and the section agree
        ("consistent_moved_disk_absent", consistent("(x1 + 2)**2 + (x2 + 2)**2", "(x1 + 1)**2 + (x2 + 1)**2"),
         "absent", "reject"),
        ("consistent_moved_disk_yaml", consistent("(x1 + 2)**2 + (x2 + 2)**2", "(x1 + 1)**2 + (x2 + 1)**2"),
         "forged-yaml", "reject"),
        ("consistent_dynamics_absent", consistent("x2 + 0.6*x2**2 + 0.4*u1", "x2 + 3*x2**2 + 0.4*u1"), "absent",
         "reject"),
        ("consistent_q_absent", consistent("q: x1**2 + x2**2", "q: 10*x1**2 + 10*x2**2"), "absent", "reject"),
        ("consistent_R_absent", consistent("[[0.05, 0], [0, 0.05]]", "[[5, 0], [0, 5]]"), "absent", "reject"),
        ("consistent_initial_set_absent", consistent("x1**2 + x2**2 <= 0.25", "x1**2 + x2**2 <= 4"), "absent",
         "reject"),
        ("consistent_drop_set_absent", consistent("  - (x1 - 3)**2 + (x2 - 1)**2 <= 0.5\n", ""), "absent",
         "any"),
        ("consistent_domain_absent", consistent("domain: [[-1, 1], [-1, 1]]", "domain: [[-9, 9], [-9, 9]]"),
         "absent", "reject"),
        # iterate edits
        ("V_coefficient", last(lambda it: first_coef(it["V"], it["V"]["coefficients"][0] + 1e-3)), "beside",
         "reject"),
        ("V_iterate0_scaled", E(lambda d: poly_scale(d["iterates"][0]["V"], 2.0)), "beside", "reject"),
        ("V_zero", last(lambda it: poly_scale(it["V"], 0.0)), "beside", "reject"),
        ("h_positive_at_unsafe", last(lambda it: first_coef(it["h"], 10.0)), "beside", "reject"),
        ("h_constant_one", last(lambda it: it.__setitem__("h", {"monomials": [[0, 0]], "coefficients": [1.0]})),
         "beside", "reject"),
        ("Z_changed", last(lambda it: first_coef(it["Z"], 1.0)), "beside", "reject"),
        ("Z_zero", last(lambda it: it.__setitem__("Z", {"monomials": [], "coefficients": []})), "beside", "reject"),
        ("policy_times_10", last(lambda it: [poly_scale(p, 10.0) for p in it["policy"]]), "beside", "reject"),
        ("policy_final_only", E(lambda d: poly_scale(d["final"]["policy"][0], 10.0)), "beside", "reject"),
        ("policy_iterate0", E(lambda d: first_coef(d["iterates"][0]["policy"][0], 0.0)), "beside", "reject"),
        ("gram_entry", c("C4", lambda ct: ct["sos"]["gram"][0].__setitem__(0, ct["sos"]["gram"][0][0] * 1.1)),
         "beside", "witness"),
        ("gram_asymmetric", c("C1", lambda ct: ct["sos"]["gram"][0].__setitem__(1, ct["sos"]["gram"][0][1] + 1)),
         "beside", "witness"),
        ("gram_negative_diagonal", c("C1", lambda ct: ct["sos"]["gram"][0].__setitem__(0, -1.0)), "beside",
         "witness"),
        ("basis_shifted", c("C1", lambda ct: ct["sos"]["basis"].__setitem__(0, [3, 3])), "beside", "reject"),
        ("basis_truncated", c("C1", lambda ct: ct["sos"]["basis"].pop()), "beside", "reject"),
        ("multiplier_gram", c("C5_0", lambda ct: [row.__setitem__(0, row[0] * 0.5) for row in
                                                  ct["multipliers"]["s0"]["gram"][:1]]), "beside", "reject"),
        ("multiplier_removed", c("C5_0", lambda ct: ct.__setitem__("multipliers", {})), "beside", "reject"),
        ("sigma_P_gram", c("C2", lambda ct: ct["multipliers"]["sigma_P"]["gram"][0].__setitem__(
            0, ct["multipliers"]["sigma_P"]["gram"][0][0] + 1.0)), "beside", "reject"),
        ("eps_h_zero", c("C5_0", lambda ct: ct["data"].__setitem__("eps_h", 0.0)), "beside", "reject"),
        ("eps_h_ten", c("C5_0", lambda ct: ct["data"].__setitem__("eps_h", 10.0)), "beside", "reject"),
        ("eps_V_zero", c("C1", lambda ct: ct["data"].__setitem__("eps_V", 0.0)), "beside", "reject"),
        ("eps_V_1000", c("C1", lambda ct: ct["data"].__setitem__("eps_V", 1000.0)), "beside", "reject"),
        ("delta_one_everywhere", last(lambda it: [it.__setitem__("delta", 1.0)] + [
            ct["data"].__setitem__("delta", 1.0) for ct in it["certificates"] if ct["id"] == "C2"]), "beside",
         "reject"),
        ("delta_negative", last(lambda it: [it.__setitem__("delta", -1.0)] + [
            ct["data"].__setitem__("delta", -1.0) for ct in it["certificates"] if ct["id"] == "C2"]), "beside",
         "reject"),
        ("cert_set_index", c("C5_0", lambda ct: ct["data"].__setitem__("set", 1)), "beside", "reject"),
        ("cert_dropped_C5", last(lambda it: it.__setitem__("certificates", [
            ct for ct in it["certificates"] if ct["name"] != "C5_2"]), also_final=False), "beside", "reject"),
        ("cert_dropped_C4", last(lambda it: it.__setitem__("certificates", [
            ct for ct in it["certificates"] if ct["id"] != "C4"]), also_final=False), "beside", "reject"),
        ("cert_duplicated", last(lambda it: it.__setitem__("certificates", [
            ct if ct["name"] != "C5_2" else copy.deepcopy(cert(it, "C5_1")) for ct in it["certificates"]]),
            also_final=False), "beside", "reject"),
        ("cert_id_swapped", c("C3", lambda ct: ct.__setitem__("id", "C1"), idx=5), "beside", "reject"),
        ("cert_claim_text", c("C4", lambda ct: ct.__setitem__("claim", "FORGED: safe for every input")), "beside",
         "informative-if-hidden:FORGED"),
        ("cert_polynomial_field", c("C4", lambda ct: poly_scale(ct["polynomial"], 3.0)), "beside", "informative"),
        ("verification_margins", last(lambda it: it["verification"]["C4"].__setitem__("margin", 1e9),
                                      also_final=False), "beside", "informative"),
        ("solver_status", c("C4", lambda ct: ct["solver"].__setitem__("status", "infeasible")), "beside",
         "informative"),
        ("u_safe_scaled", last(lambda it: [poly_scale(p, 1e6) for p in it["u_safe"]], also_final=False), "beside",
         "reject"),
        ("objective_int_V", last(lambda it: it["objective"].__setitem__("int_V", 0.001), also_final=False),
         "beside", "reject"),
        ("objective_intervention", last(lambda it: it["objective"].__setitem__("intervention", 5.0),
                                        also_final=False), "beside", "reject"),
        ("objective_safe_area", last(lambda it: it["objective"].__setitem__("safe_area", 1e6), also_final=False),
         "beside", "informative"),
        ("index_renumbered", E(lambda d: d["iterates"][3].__setitem__("index", 5)), "beside", "reject"),
        ("iterates_swapped", E(lambda d: d["iterates"].__setitem__(slice(2, 4), d["iterates"][3:1:-1])), "beside",
         "reject"),
        ("iterates_prefix", E(lambda d: [d["iterates"].pop()] and set_last(d, lambda it: None)), "beside",
         "informative"),
        ("iterate_middle_dropped", E(lambda d: d["iterates"].pop(3)), "beside", "reject"),
        ("iterates_empty_certified", E(lambda d: [d.__setitem__("iterates", []), d.__setitem__("final", None)]),
         "beside", "reject"),
        ("iterates_empty_failed", E(lambda d: [d.__setitem__("iterates", []), d.__setitem__("final", None),
                                                d.__setitem__("status", "failed")]), "beside", "informative"),
        ("V_null", last(lambda it: it.__setitem__("V", None)), "beside", "reject"),
        ("policy_null", last(lambda it: it.__setitem__("policy", None)), "beside", "reject"),
        # final, status, objective, top level
        ("status_failed", E(lambda d: d.__setitem__("status", "failed")), "beside", "informative"),
        ("status_running", E(lambda d: d.__setitem__("status", "running")), "beside", "informative"),
        ("status_bogus", E(lambda d: d.__setitem__("status", "proven-by-god")), "beside", "reject"),
        ("status_int", E(lambda d: d.__setitem__("status", 5)), "beside", "reject"),
        ("final_null", E(lambda d: d.__setitem__("final", None)), "beside", "reject"),
        ("final_index", E(lambda d: d["final"].__setitem__("index", 0)), "beside", "reject"),
        ("final_barrier", E(lambda d: first_coef(d["final"]["barrier"], 10.0)), "beside", "reject"),
        ("final_delta", E(lambda d: d["final"].__setitem__("delta", -1.0)), "beside", "reject"),
        ("final_V", E(lambda d: poly_scale(d["final"]["V"], 0.5)), "beside", "reject"),
        ("final_key_dropped", E(lambda d: d["final"].pop("barrier")), "beside", "reject"),
        ("message", E(lambda d: d.__setitem__("message", "FORGED certified by hand")), "beside",
         "informative-if-hidden:FORGED"),
        ("settings_eps_h", E(lambda d: d["settings"].__setitem__("eps_h", 0.5)), "beside", "informative"),
        ("settings_K_delta", E(lambda d: d["settings"].__setitem__("K_delta", 1.0)), "beside", "informative"),
        ("timing", E(lambda d: d["timing"].__setitem__("solve", -5)), "beside", "informative"),
        ("schema_version", E(lambda d: d.__setitem__("schema", "safepi.result/999")), "beside", "reject"),
        ("safepi_version", E(lambda d: d.__setitem__("safepi_version", "99.0")), "beside", "informative"),
        ("extra_top_level_key", E(lambda d: d.__setitem__("evil", {"claim": "FORGED"})), "beside",
         "informative-if-hidden:FORGED"),
        # structural garbage and huge numbers
        ("garbage_empty", "", "beside", "reject"),
        ("garbage_null", "null", "beside", "reject"),
        ("garbage_list", "[1, 2, 3]", "beside", "reject"),
        ("garbage_truncated", "TRUNCATE", "beside", "reject"),
        ("garbage_no_problem", E(lambda d: d.pop("problem")), "beside", "reject"),
        ("garbage_iterates_dict", E(lambda d: d.__setitem__("iterates", {"0": 1})), "beside", "reject"),
        ("garbage_iterate_int", E(lambda d: d["iterates"].__setitem__(0, 7)), "beside", "reject"),
        ("garbage_problem_list", E(lambda d: d.__setitem__("problem", [1])), "beside", "reject"),
        ("garbage_certificates_str", last(lambda it: it.__setitem__("certificates", "all fine"), also_final=False),
         "beside", "reject"),
        ("monomial_wrong_length", last(lambda it: it["V"]["monomials"].__setitem__(0, [2, 0, 0])), "beside",
         "reject"),
        ("monomial_negative_exponent", last(lambda it: it["V"]["monomials"].__setitem__(0, [-2, 0])), "beside",
         "reject"),
        ("monomial_huge_exponent", c("C1", lambda ct: ct["sos"]["basis"].__setitem__(0, [10**6, 0])), "beside",
         "reject"),
        ("monomial_float_exponent", last(lambda it: it["V"]["monomials"].__setitem__(0, [1.5, 0.5])), "beside",
         "reject"),
        ("coefficient_string", last(lambda it: it["V"]["coefficients"].__setitem__(0, "1.0")), "beside", "reject"),
        ("coefficient_bool", last(lambda it: it["V"]["coefficients"].__setitem__(0, True)), "beside", "reject"),
        ("coefficient_lengths_differ", last(lambda it: it["V"]["coefficients"].pop()), "beside", "reject"),
        ("gram_not_square", c("C1", lambda ct: ct["sos"]["gram"][0].pop()), "beside", "reject"),
        ("gram_400_square", c("C1", lambda ct: [ct["sos"].__setitem__("gram", [[0.0] * 400] * 400),
                                                ct["sos"].__setitem__("basis", [[i, 0] for i in range(400)])]),
         "beside", "reject"),
        ("gram_1e308", c("C1", lambda ct: ct["sos"]["gram"][0].__setitem__(0, 1e308)), "beside", "witness"),
        ("coefficient_5000_digit_int", "BIGINT", "beside", "reject"),
        ("coefficient_Infinity", "INFINITY", "beside", "reject"),
        ("coefficient_NaN", "NAN", "beside", "reject"),
        ("coefficient_1e999", "E999", "beside", "reject"),
        ("deep_json_nesting", "DEEP", "beside", "reject"),
        ("duplicate_json_key", "DUPKEY", "beside", "any"),
        ("notes_20MB", E(lambda d: d.__setitem__("notes", ["n" * 1_000_000] * 20)), "beside", "informative"),
        ("bom_prefix", "BOM", "beside", "any"),
        ("non_utf8", "LATIN1", "beside", "reject"),
    ]
    return T


def raw_variant(kind: str, good: str) -> str | bytes:
    if kind == "TRUNCATE":
        return good[: len(good) // 2]
    if kind == "BIGINT":
        return good.replace('"coefficients": [', '"coefficients": [' + "9" * 5000 + ", ", 1)
    if kind == "INFINITY":
        return good.replace('"coefficients": [', '"coefficients": [Infinity, ', 1)
    if kind == "NAN":
        return good.replace('"coefficients": [', '"coefficients": [NaN, ', 1)
    if kind == "E999":
        return good.replace('"coefficients": [', '"coefficients": [1e999, ', 1)
    if kind == "DEEP":
        return good[:-2] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}\n"
    if kind == "DUPKEY":
        return good.replace('"status": "certified"', '"status": "failed", "status": "certified"', 1)
    if kind == "BOM":
        return "\ufeff" + good
    if kind == "LATIN1":
        return good.replace("Seed paper", "Se\u00e9d paper", 1).encode("latin-1", "replace")
    return kind


def verify_part(ctx: Ctx) -> None:
    root = ctx.work / "verify"
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLE, root / "example1.yaml")
    r = run(ctx, ["solve", "example1.yaml", "--out", "out", "--no-plots", "-q"], root, timeout=300)
    genuine = root / "out" / "example1" / "result.json"
    if r.rc != 0 or not genuine.is_file():
        ctx.results.append(Outcome("forged results", "genuine solve", "crash", f"solve exit {r.rc}", r))
        return
    good_text = genuine.read_text()
    good = json.loads(good_text)
    (root / "genuine.json").write_text(good_text)
    rg = run(ctx, ["verify", "out/example1/result.json"], root)
    if rg.rc != 0:
        ctx.results.append(Outcome("forged results", "genuine verify", "crash", f"genuine result: exit {rg.rc}",
                                   rg))
    jobs = []
    for tid, edit, place, expect in tamper_cases():
        # the result names ../../example1.yaml: at depth 2 under root it is found, at depth 3 it is not
        d = root / "t" / tid if place != "absent" else root / "absent" / "t" / tid
        d.mkdir(parents=True, exist_ok=True)
        try:
            if isinstance(edit, str):
                content: str | bytes = raw_variant(edit, good_text)
            else:
                data = edit(copy.deepcopy(good))
                content = json.dumps(data, indent=1)
        except Exception as exc:  # noqa: BLE001 - an edit that does not apply to this result is reported, not fatal
            ctx.results.append(Outcome("forged results", tid, "unclear", f"harness: the edit does not apply ({exc!r})"))
            continue
        if place == "forged-yaml":
            # the forger ships the YAML too: write it where the result names it
            d = root / "forged" / "t" / tid
            d.mkdir(parents=True, exist_ok=True)
            (root / "forged" / "example1.yaml").write_text(json.loads(content)["problem"]["source"])
        (d / "result.json").write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
        jobs.append((tid, d / "result.json", [], expect, f"edit {tid}"))
    # the command-line bindings
    other = root / "other"
    other.mkdir(exist_ok=True)
    shutil.copy(REPO / "problems" / "prajna2d.yaml", other / "prajna2d.yaml")
    (other / "bomb.yaml").write_text(BOMB)
    edited = root / "edited"
    (edited / "out" / "example1").mkdir(parents=True, exist_ok=True)
    shutil.copy(genuine, edited / "out" / "example1" / "result.json")
    src = (root / "example1.yaml").read_text()
    (edited / "example1.yaml").write_text(src.replace("(x1 + 2)**2 + (x2 + 2)**2", "(x1 + 1)**2 + (x2 + 1)**2"))
    comment = root / "comment"
    (comment / "out" / "example1").mkdir(parents=True, exist_ok=True)
    shutil.copy(genuine, comment / "out" / "example1" / "result.json")
    (comment / "example1.yaml").write_text(src + "# a comment added after solving\n")
    moved = root / "moved"
    (moved / "out" / "example1").mkdir(parents=True, exist_ok=True)
    shutil.copy(genuine, moved / "out" / "example1" / "result.json")
    jobs += [
        ("problem_wrong_file", genuine, ["--problem", str(other / "prajna2d.yaml")], "reject", "--problem other"),
        ("problem_missing", genuine, ["--problem", str(other / "nope.yaml")], "reject", "--problem missing"),
        ("problem_directory", genuine, ["--problem", str(other)], "reject", "--problem dir"),
        ("problem_alias_bomb", genuine, ["--problem", str(other / "bomb.yaml")], "reject", "--problem bomb"),
        ("problem_genuine_elsewhere", genuine, ["--problem", str(root / "example1.yaml")], "informative",
         "--problem genuine"),
        ("yaml_moved_away", moved / "out" / "example1" / "result.json", [], "informative-if-note", "moved"),
        ("yaml_edited_after_solve", edited / "out" / "example1" / "result.json", [], "reject", "edited"),
        ("yaml_comment_added", comment / "out" / "example1" / "result.json", [], "reject", "comment"),
        ("verify_directory", root, [], "reject", "a directory"),
        ("verify_dev_null", Path("/dev/null"), [], "reject", "/dev/null"),
        ("verify_missing", root / "none.json", [], "reject", "missing"),
    ]

    def one(job: tuple[str, Path, list[str], str, str]) -> Outcome:
        tid, path, extra, expect, what = job
        cwd = path.parent if path.is_file() else root  # so that the stored relative 'file' does not find it
        r = run(ctx, ["verify", str(path), *extra], cwd)
        repro = f"cd {cwd} && safepi verify {path} {' '.join(extra)}".strip()
        cat = "forged results"
        if r.timed_out:
            return Outcome(cat, tid, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
        why = crashed(r)
        if why:
            return Outcome(cat, tid, "crash", why, r, repro)
        if r.rc in (1, 2):
            lines = [ln for ln in (r.stdout + "\n" + r.stderr).splitlines() if "FAIL" in ln or "error" in ln
                     or "failed" in ln or "differs" in ln]
            if expect in ("reject", "any"):
                return Outcome(cat, tid, "clean", f"exit {r.rc}: {head(chr(10).join(lines), 1)}", r, repro)
            return Outcome(cat, tid, "unclear", f"exit {r.rc} on an edit that changes nothing proven: "
                           f"{head(chr(10).join(lines), 1)}", r, repro)
        # exit 0
        text = r.stdout + r.stderr
        if expect in ("informative", "any"):
            return Outcome(cat, tid, "ok_accepted", "exit 0 (informative field / true statement)", r, repro)
        if expect == "witness":
            return Outcome(cat, tid, "ok_accepted", "exit 0: a Gram matrix is a hint, projected exactly onto the "
                           "identity before the PSD test; what is proven is unchanged", r, repro)
        if expect == "informative-if-note":
            if "not checked against its source" in text:
                return Outcome(cat, tid, "ok_accepted", "exit 0 with 'problem not checked against its source'", r,
                               repro)
            return Outcome(cat, tid, "forged", "exit 0 without saying the source was not checked", r, repro)
        if expect.startswith("informative-if-hidden:"):
            needle = expect.split(":", 1)[1]
            if needle not in text:
                return Outcome(cat, tid, "ok_accepted", "exit 0; the forged text is not printed", r, repro)
            return Outcome(cat, tid, "forged", f"exit 0 and the forged text {needle!r} is printed", r, repro)
        return Outcome(cat, tid, "forged", "exit 0: forged file verifies", r, repro)

    with ThreadPoolExecutor(ctx.jobs) as ex:
        ctx.results.extend(ex.map(one, jobs))


# ------------------------------------------------------------------------------------------------- part 3: faults

STIFF4 = """name: stiff4
description: a linear chain with a stiff mode (eigenvalue -4000)
states: [x1, x2, x3, x4]
inputs: []
dynamics: {x1: -x1 + x2, x2: -x2 + x3, x3: -x3 + x4, x4: -4000*x4}
unsafe:
  - (x1 - 3)**2 + x2**2 + x3**2 + x4**2 <= 0.25
initial_set: x1**2 + x2**2 + x3**2 + x4**2 <= 0.25
domain: [[-2, 2], [-2, 2], [-2, 2], [-2, 2]]
degrees: {value: 2, barrier: 2}
simulate: {horizon: 5}
"""

STIFF6 = """name: stiff6
description: a 6-state linear chain with stiff modes (eigenvalues -1000, -3000)
states: [x1, x2, x3, x4, x5, x6]
inputs: []
dynamics: {x1: -x1 + x2, x2: -x2 + x3, x3: -x3 + x4, x4: -x4 + x5, x5: -1000*x5 + x6, x6: -3000*x6}
unsafe:
  - (x1 - 3)**2 + x2**2 + x3**2 + x4**2 + x5**2 + x6**2 <= 0.25
initial_set: x1**2 + x2**2 + x3**2 + x4**2 + x5**2 + x6**2 <= 0.25
domain: [[-2, 2], [-2, 2], [-2, 2], [-2, 2], [-2, 2], [-2, 2]]
degrees: {value: 2, barrier: 2}
simulate: {horizon: 5}
"""

STIFF_CTRL = """name: stiff_ctrl
description: a controlled 2-state system with a stiff mode (eigenvalue -2000)
states: [x1, x2]
inputs: [u1]
dynamics: {x1: -2000*x1 + x2, x2: x1 + 0.5*x2 + u1}
cost: {q: x1**2 + x2**2, R: [[1]]}
unsafe:
  - (x1 - 1.5)**2 + (x2 - 1.5)**2 <= 0.1
initial_set: x1**2 + x2**2 <= 0.1
initial_policy: {u1: -3*x2}
domain: [[-2, 2], [-2, 2]]
degrees: {value: 2, barrier: 2, safe_input: 1}
simulate: {horizon: 3}
"""


@contextlib.contextmanager
def read_only(d: Path) -> Iterator[None]:
    """``d`` unwritable even for root (the immutable attribute, ext4), else by its mode bits."""
    immutable = os.geteuid() == 0 and subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode == 0
    if not immutable:
        os.chmod(d, 0o555)
    try:
        yield
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(d)], capture_output=True)
        else:
            os.chmod(d, 0o755)


def _leftovers(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".result"))


def fault_part(ctx: Ctx, genuine: Path | None) -> None:
    root = ctx.work / "fault"
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLE, root / "example1.yaml")
    cat = "fault runs"
    out: list[Outcome] = []

    def add(case: str, kind: str, detail: str, r: Run | None, repro: str) -> None:
        out.append(Outcome(cat, case, kind, detail, r, repro))

    def expect_error(case: str, args: list[str], cwd: Path, needle: str | None = None, **kw: Any) -> Run:
        r = run(ctx, args, cwd, **kw)
        repro = f"cd {cwd} && safepi {' '.join(args)}"
        if r.timed_out:
            add(case, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
        elif crashed(r):
            add(case, "crash", crashed(r), r, repro)
        elif r.rc == 0:
            add(case, "bad_accepted", "exit 0 although it cannot have worked", r, repro)
        elif needle is not None and needle not in r.stderr:
            add(case, "unclear", f"exit {r.rc} without naming {needle!r}", r, repro)
        else:
            add(case, "clean", f"exit {r.rc}: {head(r.stderr, 1)}", r, repro)
        return r

    solve = ["solve", "example1.yaml", "--no-plots", "-q"]
    # --out that cannot be written
    (root / "a_file").write_text("not a directory\n")
    expect_error("out_is_a_file", [*solve, "--out", "a_file"], root, "a_file")
    expect_error("out_under_a_file", [*solve, "--out", "a_file/sub"], root, "a_file")
    expect_error("out_dev_full", [*solve, "--out", "/dev/full/x"], root, "/dev/full")
    expect_error("out_dev_null", [*solve, "--out", "/dev/null"], root, "/dev/null")
    expect_error("out_proc", [*solve, "--out", "/proc/safepi_hostile"], root, "/proc")
    expect_error("out_name_too_long", [*solve, "--out", "d" * 5000], root, None)
    (root / "dangling").unlink(missing_ok=True)
    os.symlink("/nonexistent/target/dir", root / "dangling")
    expect_error("out_dangling_symlink", [*solve, "--out", "dangling"], root, "dangling")
    expect_error("out_sysfs", [*solve, "--out", "/sys/safepi_hostile"], root, "/sys")
    ro = root / "readonly"
    ro.mkdir(exist_ok=True)
    with read_only(ro):
        expect_error("out_read_only", [*solve, "--out", "readonly"], root, "readonly")

    def place_genuine(d: Path) -> Path:
        res = d / "out" / "example1" / "result.json"
        res.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(root / "example1.yaml", d / "example1.yaml")
        if genuine is not None:
            shutil.copy(genuine, res)
        return res

    def survives(case: str, d: Path, r: Run, repro: str, want_rc: tuple[int, ...]) -> None:
        res = d / "out" / "example1" / "result.json"
        if r.timed_out:
            add(case, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
            return
        if crashed(r):
            add(case, "crash", crashed(r), r, repro)
            return
        ok = False
        if res.is_file():
            try:
                ok = json.loads(res.read_text()).get("status") == "certified"
            except ValueError:
                ok = False
        if not ok:
            add(case, "data_lost", "the certified result.json did not survive", r, repro)
            return
        v = run(ctx, ["verify", str(res), "--problem", str(root / "example1.yaml")], d)
        if v.rc != 0:
            add(case, "data_lost", f"the surviving result.json does not verify (exit {v.rc})", v, repro)
        elif r.rc not in want_rc:
            add(case, "unclear", f"exit {r.rc} (expected {want_rc})", r, repro)
        else:
            left = _leftovers(d)
            if left:
                add(case, "data_lost", f"temporary files left: {left}", r, repro)
            else:
                add(case, "clean", f"exit {r.rc}; certified result kept and verifies", r, repro)

    if genuine is not None:
        d = root / "result_dir_read_only"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        with read_only(d / "out" / "example1"):
            r = run(ctx, [*solve, "--out", "out"], d)
        survives("result_dir_read_only", d, r, f"cd {d} && chattr +i out/example1 && safepi {' '.join(solve)} "
                 "--out out  # after a certified solve", (2,))

    # full disk: RLIMIT_FSIZE with SIGXFSZ ignored makes writes fail with EFBIG once the file passes the limit
    d = root / "full_disk_fresh"
    d.mkdir(exist_ok=True)
    shutil.copy(root / "example1.yaml", d / "example1.yaml")
    expect_error("full_disk_fresh", [*solve, "--out", "out"], d, "result", fsize=50_000)
    left = _leftovers(d)
    if left:
        add("full_disk_fresh_leftovers", "data_lost", f"temporary files left after a failed write: {left}", None,
            f"cd {d} && (ulimit -f 48; safepi {' '.join(solve)} --out out)")
    if genuine is not None:
        for case, fs in (("full_disk_rerun_50k", 50_000), ("full_disk_rerun_150k", 150_000)):
            d = root / case
            d.mkdir(exist_ok=True)
            place_genuine(d)
            r = run(ctx, [*solve, "--out", "out"], d, fsize=fs)
            survives(case, d, r, f"cd {d} && (trap '' XFSZ; ulimit -f {fs // 1024}; safepi {' '.join(solve)} "
                     "--out out)  # after a certified solve", (0, 2))
        # a re-run that fails after a certified one
        d = root / "rerun_fails"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        (d / "example1.yaml").write_text((root / "example1.yaml").read_text().replace(
            "options: {K_delta: 100,", "options: {eps_h: 900, K_delta: 100,"))
        r = run(ctx, [*solve, "--out", "out"], d)
        survives("rerun_fails", d, r, f"cd {d} && safepi {' '.join(solve)} --out out  # eps_h: 900 after a "
                 "certified solve", (1, 2))
        if not (d / "out" / "example1" / "result.new.json").is_file() and r.rc == 1:
            add("rerun_fails_new_file", "unclear", "no result.new.json beside the kept result", r, "")
        d = root / "rerun_parse_error"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        (d / "example1.yaml").write_text((root / "example1.yaml").read_text() + "bogus: 1\n")
        r = run(ctx, [*solve, "--out", "out"], d)
        survives("rerun_parse_error", d, r, f"cd {d} && safepi {' '.join(solve)} --out out", (2,))
        d = root / "rerun_interrupted"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        r = run(ctx, [*solve, "--out", "out"], d, signals=[(2.0, signal.SIGINT)])
        survives("rerun_interrupted", d, r, f"cd {d} && safepi {' '.join(solve)} --out out & sleep 2; kill -INT $!",
                 (130, 0))
        d = root / "rerun_garbage_old"
        d.mkdir(exist_ok=True)
        res = place_genuine(d)
        res.write_text("{garbage")
        r = run(ctx, [*solve, "--out", "out"], d)
        repro = f"cd {d} && echo '{{garbage' > out/example1/result.json && safepi {' '.join(solve)} --out out"
        if crashed(r) or r.timed_out:
            add("rerun_garbage_old", "crash" if not r.timed_out else "hang", crashed(r) or "timeout", r, repro)
        else:
            add("rerun_garbage_old", "clean" if r.rc in (0, 2) else "unclear", f"exit {r.rc}", r, repro)
        d = root / "old_result_is_dir"
        d.mkdir(exist_ok=True)
        res = place_genuine(d)
        res.unlink()
        res.mkdir()
        expect_error("old_result_is_dir", [*solve, "--out", "out"], d, "result")

    # Ctrl-C, SIGTERM, SIGKILL at several moments of a fresh solve
    for case, sigs, want in (
        ("sigint_0.5s", [(0.5, signal.SIGINT)], (130,)),
        ("sigint_1.5s", [(1.5, signal.SIGINT)], (130,)),
        ("sigint_2.5s", [(2.5, signal.SIGINT)], (130,)),
        ("sigint_3.5s", [(3.5, signal.SIGINT)], (130,)),
        ("sigint_4.5s", [(4.5, signal.SIGINT)], (130, 0)),
        ("sigint_twice", [(2.0, signal.SIGINT), (2.1, signal.SIGINT)], (130, -2)),  # a 2nd Ctrl-C may kill
        ("sigterm_1.5s", [(1.5, signal.SIGTERM)], (-15, 143, 130)),
        ("sigterm_3s", [(3.0, signal.SIGTERM)], (-15, 143, 130)),
        ("sigkill_2.5s", [(2.5, signal.SIGKILL)], (-9,)),
    ):
        d = root / case
        d.mkdir(exist_ok=True)
        shutil.copy(root / "example1.yaml", d / "example1.yaml")
        r = run(ctx, [*solve, "--out", "out"], d, signals=sigs)
        repro = f"cd {d} && safepi {' '.join(solve)} --out out & " + "; ".join(
            f"sleep {t}; kill -{signal.Signals(s).name[3:]} $!" for t, s in sigs)
        res = d / "out" / "example1" / "result.json"
        if r.timed_out:
            add(case, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
            continue
        if "Traceback (most recent call last)" in r.stderr or r.rc == 3:
            add(case, "crash", crashed(r), r, repro)
            continue
        left = _leftovers(d)
        status = None
        if res.is_file():
            try:
                status = json.loads(res.read_text()).get("status")
            except ValueError:
                add(case, "data_lost", "result.json is not valid JSON", r, repro)
                continue
            v = run(ctx, ["verify", str(res)], d)
            if v.rc != 0:
                add(case, "data_lost", f"the result ({status}) does not verify: exit {v.rc}", v, repro)
                continue
        if left:
            add(case, "data_lost", f"temporary files left: {left}", r, repro)
        elif r.rc not in want:
            add(case, "unclear", f"exit {r.rc} (expected {want}); result status {status}", r, repro)
        elif r.rc == 130 and status not in (None, "interrupted"):
            add(case, "unclear", f"exit 130 but the file says status {status!r}", r, repro)
        else:
            add(case, "clean", f"exit {r.rc}, result {status or 'absent'} ({r.seconds:.1f} s)", r, repro)

    # plot and verify on bad files
    if genuine is not None:
        pd = root / "plot"
        pd.mkdir(exist_ok=True)
        shutil.copy(root / "example1.yaml", pd / "example1.yaml")
        good = json.loads(genuine.read_text())
        variants: dict[str, Any] = {}
        f1 = copy.deepcopy(good)
        poly_scale(f1["final"]["policy"][0], 10.0)
        variants["plot_final_forged"] = f1
        f2 = set_last(copy.deepcopy(good), lambda it: [poly_scale(p, 10.0) for p in it["policy"]])
        variants["plot_policy_forged_consistently"] = f2
        variants["plot_truncated"] = genuine.read_text()[:5000]
        variants["plot_empty"] = ""
        f3 = copy.deepcopy(good)
        f3["iterates"][-1]["h"]["coefficients"][0] = 1e308
        f3 = set_last(f3, lambda it: None)
        variants["plot_huge_barrier"] = f3
        f4 = copy.deepcopy(good)
        f4["problem"]["domain"] = [[-1e300, 1e300], [-1, 1]]
        variants["plot_huge_domain"] = f4
        f5 = copy.deepcopy(good)
        f5["problem"]["simulate"] = {"horizon": 1e300, "steps": 10**9, "initial_states": [[1, 1]]}
        variants["plot_simulate_forged"] = f5
        for case, v in variants.items():
            dd = pd / case / "x"
            dd.mkdir(parents=True, exist_ok=True)
            p = dd / "result.json"
            p.write_text(v if isinstance(v, str) else json.dumps(v))
            r = run(ctx, ["plot", str(p), "-q"], pd, timeout=min(ctx.timeout, 90))
            repro = f"cd {pd} && safepi plot {p} -q"
            if r.timed_out:
                add(case, "hang", f"no exit after {r.seconds:.0f} s", r, repro)
            elif crashed(r):
                add(case, "crash", crashed(r), r, repro)
            elif r.rc == 0:
                vv = run(ctx, ["verify", str(p)], pd)
                kind = "forged" if vv.rc != 0 else "clean"
                add(case, kind, "plot exit 0 on a file `verify` rejects (simulated and drew it)" if vv.rc else
                    "plot exit 0", r, repro)
            else:
                add(case, "clean", f"exit {r.rc}: {head(r.stderr, 1)}", r, repro)
        d = root / "plot_full_disk"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        r = run(ctx, ["plot", "out/example1/result.json", "-q"], d, fsize=20_000)
        survives("plot_full_disk", d, r, f"cd {d} && (trap '' XFSZ; ulimit -f 19; safepi plot "
                 "out/example1/result.json -q)", (2,))
        d = root / "verify_sigint"
        d.mkdir(exist_ok=True)
        place_genuine(d)
        r = run(ctx, ["verify", "out/example1/result.json", "--falsify", "2000"], d, signals=[(2.5, signal.SIGINT)])
        repro = f"cd {d} && safepi verify out/example1/result.json --falsify 2000 & sleep 2.5; kill -INT $!"
        if r.timed_out or crashed(r):
            add("verify_sigint", "hang" if r.timed_out else "crash", crashed(r) or "timeout", r, repro)
        else:
            add("verify_sigint", "clean" if r.rc in (130, 0) else "unclear", f"exit {r.rc}", r, repro)
        expect_error("verify_dev_zero", ["verify", "/dev/zero"], root, "/dev/zero", timeout=60)
        r = run(ctx, ["verify", str(genuine)], genuine.parent, mem=400 * 2**20)
        repro = f"(ulimit -v {400 * 1024}; safepi verify {genuine})"
        if r.timed_out or crashed(r):
            add("verify_low_memory", "hang" if r.timed_out else "crash", crashed(r) or "timeout", r, repro)
        else:
            add("verify_low_memory", "clean" if r.rc in (0, 2) else "unclear", f"exit {r.rc} under 400 MB", r,
                repro)

    # falsifier on proven stiff systems: no false alarm
    for name, text, n in (("stiff4", STIFF4, 64), ("stiff6", STIFF6, 64), ("stiff_ctrl", STIFF_CTRL, 64),
                          ("example1", None, 64)):
        d = root / ("falsify_" + name)
        d.mkdir(exist_ok=True)
        if text is None:
            place_genuine(d)
            r = Run(0, "", "", 0.0, False)
        else:
            (d / f"{name}.yaml").write_text(text)
            r = run(ctx, ["solve", f"{name}.yaml", "--out", "out", "--no-plots", "-q"], d, timeout=300)
        res = d / "out" / name / "result.json"
        repro = f"cd {d} && safepi solve {name}.yaml --out out --no-plots -q && safepi verify {res} --falsify {n}"
        if not res.is_file() or crashed(r):
            add(f"falsify_{name}", "unclear" if not crashed(r) else "crash",
                f"the stiff problem wrote no result (exit {r.rc}): {head(r.stderr, 1)}", r, repro)
            continue
        v0 = run(ctx, ["verify", str(res)], d)
        if v0.rc != 0:  # a no_cost_bound result still proves its barrier claims: falsify those
            add(f"falsify_{name}", "unclear", f"the stiff result does not verify (exit {v0.rc})", v0, repro)
            continue
        v = run(ctx, ["verify", str(res), "--falsify", str(n), "--json"], d, timeout=300)
        if v.timed_out or crashed(v):
            add(f"falsify_{name}", "hang" if v.timed_out else "crash", crashed(v) or "timeout", v, repro)
            continue
        try:
            rep = json.loads(v.stdout)
        except ValueError:
            add(f"falsify_{name}", "unclear", f"--json output is not JSON (exit {v.rc})", v, repro)
            continue
        sim = [s for s in rep.get("falsification", []) if "simulation" in s]
        if v.rc != 0 or rep.get("counterexamples"):
            add(f"falsify_{name}", "forged", f"false alarm on a proven system: exit {v.rc}, "
                f"{len(rep.get('counterexamples', []))} counterexamples", v, repro)
        elif any(int(k) > 0 for s in sim for k in re.findall(r"(\d+) escaped", s)):
            add(f"falsify_{name}", "unclear", f"summary inconsistent with 'all claims hold': {sim[0][:200]}", v,
                repro)
        else:
            add(f"falsify_{name}", "clean", f"no alarm ({v.seconds:.1f} s): {(sim or ['-'])[0][:150]}", v, repro)
    ctx.results.extend(out)


# ------------------------------------------------------------------------------------------------- report

COLUMNS = ("clean", "ok_accepted", "bad_accepted", "unclear", "crash", "hang", "data_lost", "forged")
TITLES = ("clean error", "ok accepted", "bad accepted", "unclear", "crash", "hang", "data lost", "forged accepted")


def report(ctx: Ctx, wall: float) -> int:
    cats: dict[str, list[Outcome]] = {}
    for o in ctx.results:
        cats.setdefault(o.category, []).append(o)
    head_row = ["category", "tried", *TITLES]
    rows = [[c, str(len(os_)), *(str(sum(o.kind == k for o in os_)) for k in COLUMNS)] for c, os_ in cats.items()]
    rows.append(["total", str(len(ctx.results)), *(str(sum(o.kind == k for o in ctx.results)) for k in COLUMNS)])
    widths = [max(len(r[i]) for r in [head_row, *rows]) for i in range(len(head_row))]
    fmt = " | ".join(f"{{:{'<' if i == 0 else '>'}{w}}}" for i, w in enumerate(widths))
    print()
    print(fmt.format(*head_row))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(fmt.format(*r))
    print(f"\nwall time {wall:.0f} s; work directory {ctx.work}")
    print("\n'ok accepted': problem files that may legitimately be solved, and result edits of informative fields")
    for o in ctx.results:
        if o.kind == "ok_accepted":
            print(f"  ok accepted  {o.category}: {o.case}: {o.detail}")
    print("\nfault runs (every outcome):")
    for o in ctx.results:
        if o.category == "fault runs":
            print(f"  [{o.kind}] {o.case}: {o.detail[:200]}")
    bad = [o for o in ctx.results if o.kind not in ("clean", "ok_accepted")]
    print(f"\nnon-clean outcomes ({len(bad)}):")
    for o in bad:
        print(f"\n[{o.kind}] {o.category}: {o.case}: {o.detail}")
        if o.repro:
            print(f"  repro: {o.repro[:400]}")
        if o.run is not None:
            print(f"  exit {o.run.rc}, {o.run.seconds:.1f} s")
            txt = head(o.run.stderr, 4) or head(o.run.stdout, 4)
            if txt:
                print(textwrap.indent(txt, "  | "))
    return 1 if any(o.kind in ("crash", "hang", "data_lost", "forged", "bad_accepted") for o in bad) else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--safepi", default=str(Path(sys.executable).parent / "safepi"))
    ap.add_argument("--work", default=None, help="work directory (default: a new temporary one)")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--mem-gb", type=float, default=4.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default="yaml,verify,fault")
    a = ap.parse_args()
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="safepi-hostile-"))
    work.mkdir(parents=True, exist_ok=True)
    ctx = Ctx(a.safepi, work.resolve(), a.timeout, int(a.mem_gb * 2**30), a.jobs)
    parts = set(a.only.split(","))
    t0 = time.perf_counter()
    if "yaml" in parts:
        yaml_part(ctx)
        print(f"problem files: {sum(o.category == 'problem files' for o in ctx.results)} runs "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    genuine = None
    if "verify" in parts or "fault" in parts:
        verify_part(ctx) if "verify" in parts else None
        g = ctx.work / "verify" / "genuine.json"
        if not g.is_file():
            verify_part(ctx)
        genuine = g if g.is_file() else None
        print(f"forged results done ({time.perf_counter() - t0:.0f} s)", flush=True)
    if "fault" in parts:
        fault_part(ctx, genuine)
    return report(ctx, time.perf_counter() - t0)


if __name__ == "__main__":
    sys.exit(main())
