"""Corpus timing: per problem, the wall time split (formulate / solve / verify / simulate / other) and the
ratio total / solver time (how much of the time is spent outside the SDP solver); then, per problem, the Gram
monomials removed by each reduction stage (forced zeros, diagonal facial reduction; summed over every SOS program
of the run) and the number of retries.

    .venv/bin/python benchmarks/corpus.py [--profile quick|full] [--jobs N] [--dir problems] [--out DIR]
    .venv/bin/python benchmarks/corpus.py --from results/batch/summary.json   # no re-run

"formulate" = formulate + compile of every SOS program of the run (kept or discarded); "solve" = their solver
time; "other" = the rest of the solve wall time (Python-side algebra, barrier-size estimates, writing). Runs the corpus with
safepi_cli.batch.run_batch (one worker process per problem).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safepi_cli.batch import load_summary, run_batch  # noqa: E402
from safepi_cli.facial import STAGES  # noqa: E402


def table(rows: list[dict]) -> str:
    head = f"{'problem':<22} {'status':<14} {'formulate':>9} {'solve':>8} {'verify':>8} {'simulate':>9} " \
           f"{'other':>8} {'wall':>8} {'programs':>8} {'wall/solve':>10}"
    out = [head, "-" * len(head)]
    tot = {k: 0.0 for k in ("formulate", "solve", "verify", "simulate", "other", "wall")}
    for r in rows:
        t = r.get("times") or {}
        for k in tot:
            tot[k] += float(t.get(k) or 0.0)
        ratio = t.get("total_over_solver")
        out.append(
            f"{r['problem']:<22} {str(r.get('status')):<14} {float(t.get('formulate') or 0):9.2f} "
            f"{float(t.get('solve') or 0):8.2f} {float(t.get('verify') or 0):8.2f} {float(t.get('simulate') or 0):9.2f} "
            f"{float(t.get('other') or 0):8.2f} {float(t.get('wall') or 0):8.2f} {str(t.get('programs', '-')):>8} "
            f"{(f'{ratio:10.1f}' if ratio else '         -')}"
        )
    ratio = tot["wall"] / tot["solve"] if tot["solve"] > 0 else float("nan")
    out.append("-" * len(head))
    out.append(f"{'total':<22} {'':<14} {tot['formulate']:9.2f} {tot['solve']:8.2f} {tot['verify']:8.2f} "
               f"{tot['simulate']:9.2f} {tot['other']:8.2f} {tot['wall']:8.2f} {'':>8} {ratio:10.1f}")
    return "\n".join(out)


def reductions(rows: list[dict]) -> str:
    """Per problem: status, int V, monomials removed per reduction stage, retries (from each result file)."""
    head = f"{'problem':<22} {'status':<14} {'int_V':>12} " + " ".join(f"{'rm_' + s:>12}" for s in STAGES) + \
        f" {'retries':>8} {'programs':>8}"
    out = [head, "-" * len(head)]
    for r in rows:
        tm: dict = {}
        try:
            tm = json.loads(Path(r["result"]).read_text(encoding="utf-8")).get("timing") or {}
        except (KeyError, OSError, ValueError):
            pass
        iv = r.get("int_V")
        ivs = f"{iv:.6g}" if iv is not None else "-"
        out.append(f"{r['problem']:<22} {str(r.get('status')):<14} {ivs:>12} "
                   + " ".join(f"{str(tm.get('removed_' + s, '-')):>12}" for s in STAGES)
                   + f" {str(tm.get('retries', '-')):>8} {str(tm.get('programs', '-')):>8}")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", default="problems")
    ap.add_argument("--out", default="results/bench_corpus")
    ap.add_argument("--profile", default="quick", choices=("quick", "full"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--from", dest="from_", default=None, help="read an existing summary.json instead of running")
    a = ap.parse_args()
    if a.from_:
        rows = load_summary(a.from_)["problems"]
    else:
        res = run_batch(a.dir, a.out, jobs=a.jobs, profile=a.profile, progress=print)
        rows = res.rows
        print(f"corpus wall time (parallel, {a.jobs} jobs): {res.wall:.1f} s")
    print(table(rows))
    print()
    print(reductions(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
