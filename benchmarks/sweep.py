"""Sweep benchmark: a 16-variant sweep of Example 1 (solve + exact verify + simulate per variant) run with the
executor in three set-ups, measured in one run:

* ``1, no Dask``  - one worker, tasks one after another in isolated children of this process;
* ``1, Dask``     - a LocalCluster of one worker process;
* ``2, Dask``     - a LocalCluster of two worker processes.

Per set-up: wall time, the sum of the tasks' own times (measured inside each task's process), the speed-up
against ``1, no Dask``, and the overhead per task::

    overhead per task = (workers * wall - sum of task times) / tasks

i.e. everything that is not the task's own work: cluster start-up, scheduling, forking the isolated child,
sending the problem and the result document, writing files and summaries, and idle workers at the tail.
``isolation`` is the part measured on the worker around each task (fork, IPC, temporary directory), ``store``
the client writing the result file. ``dask per task`` is Dask's own cost: 400 no-op tasks on a 2-worker
LocalCluster. The machine's load average is printed: on a shared machine the speed-up is only as good as the
free cores.

    .venv/bin/python benchmarks/sweep.py [--problem problems/example1.yaml] [--out results/bench_sweep]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safepi_cli.executor import ExecutorSettings  # noqa: E402
from safepi_cli.sweep import parse_set, run_sweep  # noqa: E402

AXES = ["cost.R=0.02,0.05,0.1,0.2", "options.eps_h=0.001,0.003,0.01,0.03"]
SETUPS = (("1, no Dask", 1, False), ("1, Dask", 1, True), ("2, Dask", 2, True))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", default="problems/example1.yaml")
    ap.add_argument("--out", default="results/bench_sweep")
    a = ap.parse_args()
    axes = [parse_set(s) for s in AXES]
    load0 = os.getloadavg()
    rows = []
    for label, workers, dask in SETUPS:
        out = Path(a.out) / label.replace(", ", "_").replace(" ", "_")
        t0 = time.perf_counter()
        res = run_sweep(a.problem, axes, out, settings=ExecutorSettings(workers=workers, dask=dask), force=True,
                        plot=False)
        wall = time.perf_counter() - t0
        n = len(res.rows)
        task = sum(float((r.get("times") or {}).get("wall") or 0) for r in res.rows)
        iso = sum(float((r.get("times") or {}).get("task") or 0) - float((r.get("times") or {}).get("wall") or 0)
                  for r in res.rows) / n
        store = sum(float((r.get("times") or {}).get("store") or 0) for r in res.rows) / n
        bad = [r["variant"] for r in res.rows if r.get("status") != "certified"]
        rows.append((label, workers, n, wall, task, iso, store, bad))
        print(f"{label}: {n} variants in {wall:.1f} s ({len(bad)} not certified), load average now "
              f"{os.getloadavg()[0]:.2f}", flush=True)
    base = rows[0][3]
    start, noop = dask_noop_overhead()
    print(f"\n16-variant sweep of {a.problem} ({' x '.join(AXES)}); {os.cpu_count()} cores, load average "
          f"{load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    head = (f"{'set-up':<12} {'wall s':>8} {'sum task s':>10} {'mean task s':>11} {'speed-up':>8} "
            f"{'overhead/task s':>15} {'overhead %':>10} {'isolation s':>11} {'store s':>8}")
    print(head)
    print("-" * len(head))
    for label, workers, n, wall, task, iso, store, _bad in rows:
        over = (workers * wall - task) / n
        mean = task / n
        print(f"{label:<12} {wall:8.1f} {task:10.1f} {mean:11.2f} {base / wall:8.2f} {over:15.3f} "
              f"{100 * over / mean:9.1f}% {iso:11.3f} {store:8.3f}")
    print(f"dask alone: {1000 * noop:.2f} ms per no-op task (2 workers); starting a 2-worker LocalCluster: "
          f"{start:.1f} s once per run (included in the Dask rows' wall)")
    print("\noverhead/task = (workers x wall - sum of task times) / tasks: start-up, scheduling, isolation, I/O, "
          "idle tail; isolation = fork + IPC + temporary directory per task, measured on the worker; store = "
          "the client writing result.json.")
    return 0


def dask_noop_overhead(n: int = 400) -> tuple[float, float]:
    """(seconds to start a 2-worker LocalCluster, seconds per task of Dask alone over ``n`` no-op tasks)."""
    import logging

    from distributed import Client, LocalCluster, wait

    t0 = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, memory_limit=0,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.gather(client.map(abs, range(-8, 0)))  # warm
        start = time.perf_counter() - t0
        t0 = time.perf_counter()
        wait(client.map(abs, range(-n, 0)))
        return start, (time.perf_counter() - t0) / n


if __name__ == "__main__":
    sys.exit(main())
