"""Writing result.json after every kept iterate: re-encoding everything (before issue 11) vs each iterate once.

    .venv/bin/python benchmarks/result_writes.py [--result results/batch/example1/result.json] [--iterates 20]

Takes a result file's iterates, repeats them to ``--iterates`` iterates, and times the writes a run of that length
makes (one after each kept iterate, atomic): ``one-shot`` encodes the whole document each time, ``incremental``
encodes each iterate once (:func:`safepi_cli.result.iterate_text`) and assembles the file
(:func:`safepi_cli.result.result_file_text`). Both produce the same bytes (checked).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from safepi_cli.result import final_of, iterate_text, json_text, result_file_text, write_bytes_atomic  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--result", default=str(ROOT / "results" / "batch" / "example1" / "result.json"))
    ap.add_argument("--iterates", type=int, default=20)
    a = ap.parse_args()
    doc = json.loads(Path(a.result).read_text(encoding="utf-8"))
    doc.pop("simulation", None)  # a batch result's simulation is added after the run's writes
    base = doc["iterates"]
    its = [dict(base[i % len(base)], index=i) for i in range(a.iterates)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "result.json"
        t = time.perf_counter()
        for k in range(1, len(its) + 1):
            write_bytes_atomic(path, json_text({**doc, "iterates": its[:k], "final": final_of(its[:k])}).encode())
        one_shot = time.perf_counter() - t
        ref = path.read_bytes()
        t = time.perf_counter()
        texts: list[str] = []
        for k in range(1, len(its) + 1):
            texts.append(iterate_text(its[k - 1]))
            data = {**doc, "iterates": its[:k], "final": final_of(its[:k])}
            write_bytes_atomic(path, result_file_text(data, texts).encode())
        incremental = time.perf_counter() - t
        same = path.read_bytes() == ref
    size = len(ref)
    print(f"{'iterates':>8} {'file bytes':>11} {'one-shot s':>10} {'incremental s':>13} {'ratio':>6} {'same bytes':>10}")
    print(f"{len(its):8d} {size:11d} {one_shot:10.3f} {incremental:13.3f} {one_shot / incremental:6.1f} {str(same):>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
