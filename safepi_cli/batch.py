"""`safepi batch`: solve + verify (+ simulate) every problem of a directory, in parallel, and summarize.

For every problem YAML in a directory (files with a ``claim:`` section are verify inputs and are skipped),
one worker process runs :func:`safepi_cli.pipeline.solve`, then :func:`safepi_cli.verify.verify_result` on
the written result file, then ``safepi_cli.simulate.simulate_result`` (when there is a policy). The parent
prints one progress line per problem and writes ``OUT/summary.json`` and ``OUT/summary.md``.

The ``expect:`` section of a problem file (any mapping; the keys below are the ones checked by
``--check``; unknown keys are reported, never silently ignored):

=========================  ===================================================================================
``status``                 the run's final status: ``certified`` | ``no_cost_bound`` | ``failed``
``reason``                 text that must occur in the run's message (case-insensitive), for expected failures
``delta``                  the final delta must be <= this (``0``: a true cost bound)
``tier``                   the weakest verification tier must be at least this good (exact > rigorous > numeric)
``int_V_max``              final int_Omega V <= this (e.g. the published final value)
``int_V_min``              final int_Omega V >= this (e.g. the exact optimum: a certified bound cannot beat it)
``int_V_published``        the published int_Omega V per iteration (shown beside ours; last one = "published")
``safe_volume_min``        final safe-set area/volume estimate >= this
``safe_volume_published``  the published safe-set area/volume (shown beside ours)
``iterations_min``         at least this many improvement iterations certified
``J_ratio_max``            median J/J_opt of the simulations <= this (checked only when simulation ran)
``barrier_degree_published``  informational
``note``                   informational text, copied into the summary
``quick``                  a mapping of the keys above that replace them under ``--profile quick``
=========================  ===================================================================================

Profiles: ``full`` runs each file as written; ``quick`` (for CI) caps ``max_iterations``,
``alternation_rounds`` and ``barrier_rounds`` through the options overrides, so every problem still runs
(in reduced form).
"""

from __future__ import annotations

import json
import math
import os
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, SafepiError

PROFILES = ("quick", "full")
QUICK_CAPS = {"max_iterations": 3, "alternation_rounds": 2, "barrier_rounds": 3}
TIER_ORDER = ("exact", "rigorous", "numeric", "failed")
EXPECT_KEYS = {
    "status", "reason", "delta", "tier", "int_V_max", "int_V_min", "int_V_published", "safe_volume_min",
    "safe_volume_published", "iterations_min", "J_ratio_max", "barrier_degree_published", "note", "quick",
}


@dataclass
class BatchResult:
    """All rows of a batch run and where the summaries were written."""

    rows: list[dict[str, Any]]
    out: Path
    profile: str
    wall: float
    failed_checks: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed_checks


# ---------------------------------------------------------------- discovery


def discover(directory: str | Path) -> list[Path]:
    """Problem files of a directory (sorted); files with a ``claim:`` section are skipped."""
    import yaml

    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"{d}: not a directory")
    out = []
    for p in sorted(list(d.glob("*.yaml")) + list(d.glob("*.yml"))):
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            out.append(p)  # let the worker report the error in its row
            continue
        if isinstance(data, dict) and data.get("claim") is not None:
            continue
        out.append(p)
    return out


def profile_overrides(raw_options: dict[str, Any] | None, profile: str) -> dict[str, Any]:
    """Options overrides for a profile: ``quick`` caps the iteration counts (never raises them)."""
    if profile not in PROFILES:
        raise InputError(f"--profile: must be one of {', '.join(PROFILES)}, got {profile!r}")
    if profile == "full":
        return {}
    from .spec import Options

    base = Options()
    opts = raw_options or {}
    out = {}
    for k, cap in QUICK_CAPS.items():
        cur = opts.get(k, getattr(base, k))
        if isinstance(cur, int) and not isinstance(cur, bool) and cur > cap:
            out[k] = cap
    return out


def expectations(expect: dict[str, Any], profile: str) -> dict[str, Any]:
    """The expectations that apply under a profile (``quick:`` entries replace the others)."""
    exp = {k: v for k, v in (expect or {}).items() if k != "quick"}
    if profile == "quick" and isinstance((expect or {}).get("quick"), dict):
        exp.update(expect["quick"])
    return exp


# ---------------------------------------------------------------- one problem (runs in a worker)


def _solver_times(data: dict[str, Any]) -> dict[str, float]:
    """Formulate / compile / solve seconds of every SOS program of the run (``timing`` of the result file).

    Older result files without ``timing``: the programs whose certificates were kept.
    """
    tm = data.get("timing")
    if isinstance(tm, dict) and "solve" in tm:
        return {k: float(tm.get(k, 0.0)) for k in ("formulate", "compile", "solve", "programs")}
    fo = co = so = 0.0
    n = 0
    for it in data.get("iterates", []) or []:
        seen = set()
        for c in it.get("certificates", []) or []:
            s = c.get("solver") or {}
            key = (s.get("name"), s.get("status"), s.get("iterations"), s.get("formulate_time"),
                   s.get("compile_time"), s.get("solve_time"))
            if key in seen:
                continue
            seen.add(key)
            fo += float(s.get("formulate_time") or 0.0)
            co += float(s.get("compile_time") or 0.0)
            so += float(s.get("solve_time") or 0.0)
            n += 1
    return {"formulate": fo, "compile": co, "solve": so, "programs": n}


def _worst_tier(tiers: list[str]) -> str | None:
    if not tiers:
        return None
    return max(tiers, key=lambda t: TIER_ORDER.index(t) if t in TIER_ORDER else len(TIER_ORDER))


def _num(x: Any) -> float | None:
    if x is None or isinstance(x, bool):
        return None
    if isinstance(x, str):
        return math.inf if x == "inf" else None
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def run_one(path: str, out: str, profile: str = "full") -> dict[str, Any]:
    """Solve, verify and (with a policy) simulate one problem; never raises: errors go into the row."""
    import yaml

    t0 = time.perf_counter()
    row: dict[str, Any] = {"file": str(path), "problem": Path(path).stem, "profile": profile, "n": None, "m": None,
                           "status": "error", "message": "", "iterations": 0, "int_V": None, "int_V_history": [],
                           "delta": None, "safe_volume": None, "tier": None, "verify_ok": None,
                           "J_ratio_median": None, "simulation": "not run", "overrides": {}, "expect": {},
                           "times": {}}
    times = {"formulate": 0.0, "solve": 0.0, "verify": 0.0, "simulate": 0.0}
    try:
        from .pipeline import solve
        from .result import read_result
        from .spec import load_problem
        from .verify import verify_result

        try:
            raw = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise InputError(f"{path}: cannot read: {exc}") from None
        raw_opts = raw.get("options") if isinstance(raw, dict) and isinstance(raw.get("options"), dict) else {}
        overrides = profile_overrides(raw_opts, profile)
        row["overrides"] = overrides
        prob = load_problem(path, overrides or None)
        row.update(problem=prob.name, n=prob.n, m=prob.m, expect=prob.expect)
        outcome = solve(prob, out)
        res = outcome.result
        row["status"], row["message"] = res.status, res.message
        row["notes"] = list(res.notes)
        row["result"] = str(outcome.path)
        its = res.iterates
        row["iterations"] = max(len(its) - 1, 0) if its else 0
        row["certified_iterates"] = len(its)
        row["int_V_history"] = [it.int_V for it in its]
        fin = res.final
        if fin is not None:
            row["int_V"] = fin.int_V
            row["delta"] = float(fin.delta)
            row["safe_volume"] = _num(fin.safe_area if fin.safe_area is None or math.isfinite(fin.safe_area)
                                      else "inf")
            row["barrier_degree"] = fin.h.degree()
        st = _solver_times(outcome.data)
        times["formulate"] = st["formulate"] + st["compile"]
        times["solve"] = st["solve"]
        times["programs"] = st["programs"]
        times["verify"] = outcome.verify_seconds
        t_solve_wall = outcome.wall
        # independent verification of the written file
        tv = time.perf_counter()
        data = read_result(outcome.path)
        rep = verify_result(data)
        times["verify"] += time.perf_counter() - tv
        row["tier"] = _worst_tier([c.tier for c in rep.checks])
        # a run that certified nothing has nothing to verify; that is its status, not a verification failure
        row["verify_ok"] = rep.ok or not its
        row["verify_failures"] = [f"iterate {c.iterate} {c.id}: {c.detail}" for c in rep.checks if not c.ok][:5]
        from .simulate import simulate_result

        if not its or fin is None or fin.policy is None:
            row["simulation"] = "skipped (no policy)"
        else:
            ts = time.perf_counter()
            try:
                sres = simulate_result(data)
                row["simulation"] = "ok"
                row.update(_sim_summary(sres, data))
            except SafepiError as exc:
                row["simulation"] = f"failed: {exc}"
            except Exception as exc:  # noqa: BLE001 - a simulation crash is reported; the certificate stands
                row["simulation"] = f"crashed: {type(exc).__name__}: {exc}"
            times["simulate"] = time.perf_counter() - ts
        times["other"] = max(t_solve_wall - times["formulate"] - times["solve"] - outcome.verify_seconds, 0.0)
    except SafepiError as exc:
        row["status"] = "failed" if row["status"] == "error" and not isinstance(exc, InputError) else row["status"]
        if isinstance(exc, InputError):
            row["status"] = "input_error"
        row["message"] = str(exc)
    except Exception as exc:  # noqa: BLE001 - one problem's crash must not stop the batch
        row["status"] = "crashed"
        row["message"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=6)
    times["wall"] = time.perf_counter() - t0
    solver = times["solve"]
    times["total_over_solver"] = (times["wall"] / solver) if solver > 0 else None
    row["times"] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in times.items()}
    return row


def _median(vals: list[float]) -> float | None:
    vals = sorted(v for v in vals if v is not None and math.isfinite(v))
    if not vals:
        return None
    k = len(vals)
    return vals[k // 2] if k % 2 else 0.5 * (vals[k // 2 - 1] + vals[k // 2])


def _sim_summary(sres: Any, data: dict[str, Any]) -> dict[str, Any]:
    """Median J/J_opt per controller, bound violations and unsafe entries from ``simulate_result``'s dict.

    Unsafe entries count only for runs of the certified policy that start in the safe set {h >= 0}: from
    outside it nothing is claimed (those runs are counted separately).
    """
    out: dict[str, Any] = {"J_ratio_median": None, "J_ratio_by_controller": {}, "bound_violations": None,
                           "safe_entered_unsafe": None}
    if not isinstance(sres, dict):
        return out
    runs = [r for r in sres.get("runs", []) or [] if isinstance(r, dict)]
    cert = sres.get("certified_controller") or "safe"
    by: dict[str, list[float]] = {}
    for r in runs:
        v = _num(r.get("J_over_J_opt"))
        if v is not None:
            by.setdefault(str(r.get("controller")), []).append(v)
    out["J_ratio_by_controller"] = {k: _median(v) for k, v in by.items()}
    out["J_ratio_median"] = out["J_ratio_by_controller"].get(cert)
    out["J_safe_over_J_filtered_LQR"] = _num(sres.get("J_safe_over_J_filtered_LQR"))  # issue 16
    out["filtered_baselines"] = sres.get("baselines")  # issue 16: per filtered nominal, its worst case
    bv = sres.get("bound_violations")
    out["bound_violations"] = len(bv) if isinstance(bv, list) else None
    h = None
    fin = data.get("final") or {}
    if fin.get("barrier") is not None:
        from .result import poly_from_json

        h = poly_from_json(fin["barrier"], tuple(data["problem"]["states"]), "final.barrier")
    inside = outside = 0
    for r in runs:
        if r.get("controller") != cert or not r.get("entered_unsafe"):
            continue
        x0 = r.get("x0")
        if h is not None and x0 is not None and float(h.evaluate(np.asarray([x0], dtype=float))[0]) < 0:
            outside += 1
        else:
            inside += 1
    out["safe_entered_unsafe"] = inside
    out["outside_entered_unsafe"] = outside
    out["sim_ok"] = sres.get("ok")
    return out


# ---------------------------------------------------------------- checking


def check_row(row: dict[str, Any], profile: str) -> tuple[list[str], list[str]]:
    """(missed expectations, remarks) of one row; every miss has a clear reason."""
    exp = expectations(row.get("expect") or {}, profile)
    miss: list[str] = []
    remarks: list[str] = []
    unknown = sorted(set(exp) - EXPECT_KEYS)
    for k in unknown:
        miss.append(f"expect.{k}: unknown expectation key (allowed: {', '.join(sorted(EXPECT_KEYS))})")
    status = row.get("status")
    want = exp.get("status", "certified")
    if status != want:
        miss.append(f"status: expected {want}, got {status} ({row.get('message', '')})")
    if "reason" in exp and str(exp["reason"]).lower() not in str(row.get("message", "")).lower():
        miss.append(f"reason: expected the message to mention {exp['reason']!r}, got {row.get('message', '')!r}")
    if row.get("verify_ok") is False:
        miss.append(f"verify: the result file fails independent verification ({'; '.join(row.get('verify_failures', []))})")
    if row.get("bound_violations"):
        miss.append(f"simulation: {row['bound_violations']} run(s) from the safe set exceed the certified bound V(x0)")
    if row.get("safe_entered_unsafe"):
        miss.append(f"simulation: the certified policy entered an unsafe set in {row['safe_entered_unsafe']} run(s)")
    if row.get("outside_entered_unsafe"):
        remarks.append(f"simulation: {row['outside_entered_unsafe']} run(s) of the certified policy from initial states "
                       "OUTSIDE the safe set entered an unsafe set (nothing is claimed there)")
    if "delta" in exp:
        d = row.get("delta")
        if d is None or d > float(exp["delta"]):
            miss.append(f"delta: expected <= {exp['delta']}, got {d}")
    if "tier" in exp:
        t = row.get("tier")
        w = str(exp["tier"])
        if t is None or w not in TIER_ORDER or TIER_ORDER.index(t) > TIER_ORDER.index(w):
            miss.append(f"tier: expected {w} (or better), got {t}")
    iv = row.get("int_V")
    if "int_V_max" in exp:
        if iv is None or iv > float(exp["int_V_max"]):
            miss.append(f"int_V: expected <= {exp['int_V_max']:.6g}, got {_g(iv)}")
    if "int_V_min" in exp:
        if iv is None or iv < float(exp["int_V_min"]):
            miss.append(f"int_V: expected >= {exp['int_V_min']:.6g} (a lower bound), got {_g(iv)}")
    pub = exp.get("int_V_published")
    if isinstance(pub, list) and pub:
        last = float(pub[-1])
        if iv is None:
            remarks.append(f"published int V {last:.6g} not reached (no value function certified)")
        elif iv > last:
            remarks.append(f"published int V {last:.6g} NOT reached: ours {iv:.6g} (+{100 * (iv / last - 1):.2f}%)")
        else:
            remarks.append(f"published int V {last:.6g} reached: ours {iv:.6g} ({100 * (iv / last - 1):+.2f}%)")
    if "safe_volume_min" in exp:
        sv = row.get("safe_volume")
        if sv is None or sv < float(exp["safe_volume_min"]):
            miss.append(f"safe set: expected size >= {exp['safe_volume_min']:.6g}, got {_g(sv)}")
    if "safe_volume_published" in exp:
        sv, ps = row.get("safe_volume"), float(exp["safe_volume_published"])
        word = "reached" if sv is not None and sv >= ps else "NOT reached"
        remarks.append(f"published safe-set size {ps:.6g} {word}: ours {_g(sv)}")
    if "iterations_min" in exp and row.get("iterations", 0) < int(exp["iterations_min"]):
        miss.append(f"iterations: expected >= {exp['iterations_min']}, got {row.get('iterations', 0)}")
    if "J_ratio_max" in exp:
        jr = row.get("J_ratio_median")
        if jr is None:
            remarks.append(f"J/J_opt <= {exp['J_ratio_max']} not checked (simulation: {row.get('simulation')})")
        elif jr > float(exp["J_ratio_max"]):
            miss.append(f"J/J_opt: expected median <= {exp['J_ratio_max']}, got {jr:.4g}")
    if "note" in exp:
        remarks.append(str(exp["note"]))
    return miss, remarks


def _g(x: Any, digits: int = 6) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if math.isinf(x):
            return "inf"
        return f"{x:.{digits}g}"
    return str(x)


# ---------------------------------------------------------------- the batch


def run_batch(
    directory: str | Path,
    out: str | Path,
    jobs: int = 2,
    profile: str = "full",
    progress: Callable[[str], None] | None = None,
) -> BatchResult:
    """Run every problem of ``directory`` in ``jobs`` worker processes; write the summaries to ``out``."""
    if profile not in PROFILES:
        raise InputError(f"--profile: must be one of {', '.join(PROFILES)}, got {profile!r}")
    if jobs < 1:
        raise InputError(f"--jobs: must be at least 1, got {jobs}")
    files = discover(directory)
    if not files:
        raise InputError(f"{directory}: no problem files (*.yaml) to run")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _s: None)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    total = len(files)
    os.environ.setdefault("RUST_BACKTRACE", "0")
    if jobs == 1:
        for p in files:
            row = run_one(str(p), str(out), profile)
            _finish(row, profile)
            rows.append(row)
            say(_line(len(rows), total, row))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, total)) as ex:
            futs = {ex.submit(run_one, str(p), str(out), profile): p for p in files}
            for fut in as_completed(futs):
                p = futs[fut]
                try:
                    row = fut.result()
                except (KeyboardInterrupt, SystemExit):
                    raise
                except BaseException as exc:  # noqa: BLE001 - a worker died (e.g. a solver abort)
                    row = {"file": str(p), "problem": p.stem, "status": "crashed", "iterations": 0,
                           "message": f"worker process died: {type(exc).__name__}: {exc}", "times": {}, "expect": {}}
                _finish(row, profile)
                rows.append(row)
                say(_line(len(rows), total, row))
    order = {str(p): k for k, p in enumerate(files)}
    rows.sort(key=lambda r: order.get(r["file"], 0))
    wall = time.perf_counter() - t0
    failed = [f"{r['problem']}: {'; '.join(r['missed'])}" for r in rows if r["missed"]]
    res = BatchResult(rows, out, profile, wall, failed)
    write_summaries(res)
    return res


def _finish(row: dict[str, Any], profile: str) -> None:
    miss, remarks = check_row(row, profile)
    row["missed"] = miss
    row["remarks"] = remarks
    row["check"] = "ok" if not miss else "MISSED"
    pub = expectations(row.get("expect") or {}, profile).get("int_V_published")
    row["int_V_published"] = float(pub[-1]) if isinstance(pub, list) and pub else None
    row["int_V_published_history"] = pub if isinstance(pub, list) else None
    sp = (row.get("expect") or {}).get("safe_volume_published")
    row["safe_volume_published"] = float(sp) if sp is not None else None


def _line(k: int, total: int, r: dict[str, Any]) -> str:
    t = (r.get("times") or {}).get("wall")
    pub = f" (published {_g(r['int_V_published'])})" if r.get("int_V_published") is not None else ""
    s = (f"[{k}/{total}] {r['problem']}: {r['status']}, {r.get('iterations', 0)} it, int V {_g(r.get('int_V'))}{pub}, "
         f"set {_g(r.get('safe_volume'), 4)}, tier {r.get('tier') or '-'}, {t if t is not None else 0:.1f} s")
    if r.get("missed"):
        s += f" -- MISSED: {'; '.join(r['missed'])}"
    return s


# ---------------------------------------------------------------- summaries


COLUMNS = ("problem", "n", "m", "status", "iter", "int V", "published int V", "delta", "safe set", "published set",
           "tier", "J/J_opt", "J_safe / J_filtered_LQR", "formulate s", "solve s", "verify s", "simulate s", "wall s", "check")


def _cells(r: dict[str, Any]) -> list[str]:
    t = r.get("times") or {}
    return [
        r["problem"], _g(r.get("n")), _g(r.get("m")), str(r.get("status")), _g(r.get("iterations")),
        _g(r.get("int_V")), _g(r.get("int_V_published")), _g(r.get("delta"), 3), _g(r.get("safe_volume"), 4),
        _g(r.get("safe_volume_published"), 4), _g(r.get("tier")), _g(r.get("J_ratio_median"), 4),
        _g(r.get("J_safe_over_J_filtered_LQR"), 4),
        _s(t.get("formulate")), _s(t.get("solve")), _s(t.get("verify")), _s(t.get("simulate")), _s(t.get("wall")),
        r.get("check", "-"),
    ]


def _s(x: Any) -> str:
    return "-" if x is None else f"{float(x):.2f}"


def write_summaries(res: BatchResult) -> None:
    from .result import write_json_atomic

    summary = {
        "schema": "safepi.batch/1",
        "profile": res.profile,
        "wall": round(res.wall, 3),
        "ok": res.ok,
        "problems": res.rows,
    }
    write_json_atomic(res.out / "summary.json", _jsonable(summary))
    lines = [f"# safepi batch summary (profile {res.profile}, {len(res.rows)} problems, {res.wall:.1f} s)", ""]
    lines.append("| " + " | ".join(COLUMNS) + " |")
    lines.append("|" + "---|" * len(COLUMNS))
    for r in res.rows:
        lines.append("| " + " | ".join(c.replace("|", "/") for c in _cells(r)) + " |")
    lines += ["", "Sizes: safe set = area (2-D) / volume (3-D+) of {h >= 0} (exact for an ellipsoid, else Monte Carlo "
              "in the view box; inf = unbounded). Times: formulate = formulate + compile of every SOS program of the "
              "run (kept or not), solve = their solver time, verify = exact verification (during solve and of "
              "the written file), wall = whole problem.", ""]
    lines.append("## Published numbers, failures and remarks")
    lines.append("")
    for r in res.rows:
        items = [f"status {r.get('status')}: {r.get('message', '')}"]
        items += [f"MISSED {m}" for m in r.get("missed", [])]
        items += list(r.get("remarks", []))
        if r.get("int_V_published_history") and r.get("int_V_history"):
            ours = ", ".join(_g(v) for v in r["int_V_history"])
            pub = ", ".join(_g(float(v)) for v in r["int_V_published_history"])
            items.append(f"int V per iterate: ours [{ours}]; published [{pub}]")
        if r.get("overrides"):
            items.append(f"profile overrides: {r['overrides']}")
        if r.get("simulation") not in (None, "ok"):
            items.append(f"simulation: {r.get('simulation')}")
        lines.append(f"- **{r['problem']}**")
        lines += [f"  - {s}" for s in items]
    (res.out / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return x
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)


def load_summary(path: str | Path) -> dict[str, Any]:
    """Read a summary.json written by :func:`run_batch`."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: cannot read the batch summary: {exc}") from None
