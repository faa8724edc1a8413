"""The one executor of `safepi batch` and `safepi sweep`: isolated tasks on a Dask cluster (or in this process).

Every task runs :func:`safepi_cli.task.run_task` through :func:`safepi_cli.isolate.run_isolated` in its own
child process with a timeout and a memory limit, so a crash or a hang is one failed row and never takes down a
worker or the run. Where the children live:

* ``scheduler`` given: on the workers of that Dask cluster (``dask scheduler`` / ``dask worker ADDRESS``);
* ``workers > 1``: on a ``distributed.LocalCluster`` of that many worker processes (one thread each);
* ``workers == 1``: children of this process, one after another (no Dask cluster is started).

Workers receive the problem text and return the row and the result document; the client writes every file.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from . import __version__
from .errors import InputError
from .isolate import Limits, Outcome, run_isolated

DEFAULT_TIMEOUT = 1800.0


@dataclass(frozen=True)
class ExecutorSettings:
    """Where and how tasks run.

    ``workers``: local worker processes (ignored with ``scheduler``); ``scheduler``: a Dask scheduler address
    such as ``tcp://host:8786``; ``timeout``: wall seconds per task (None or 0: none); ``memory``: bytes of
    address space per task (None: :func:`default_memory`); ``dask``: use a LocalCluster even for one worker
    (None: only for more than one).
    """

    workers: int = 1
    scheduler: str | None = None
    timeout: float | None = DEFAULT_TIMEOUT
    memory: int | None = None
    dask: bool | None = None

    def limits(self) -> Limits:
        mem = self.memory if self.memory is not None else default_memory(self.workers if not self.scheduler else 1)
        return Limits(timeout=self.timeout or None, memory=mem or None)


@dataclass(frozen=True)
class Tick:
    """Progress after a finished task: its one-line report and the counts (for a progress bar)."""

    line: str
    done: int
    total: int
    failed: int

    def __str__(self) -> str:
        return self.line


def default_memory(workers: int) -> int:
    """The default memory limit per task: 3/4 of the machine's RAM shared by the local workers (at least 1 GiB),
    so a task that asks for too much fails at once instead of driving the machine into swap."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return 0
    return max(int(0.75 * total // max(workers, 1)), 2**30)


def parse_memory(text: str | None) -> int | None:
    """``--memory-limit``: ``8GiB``, ``500MB``, ``2e9`` (bytes) or ``0`` (none); None: the default."""
    if text is None:
        return None
    s = str(text).strip().lower().replace(" ", "")
    units = {"kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40, "kb": 10**3, "mb": 10**6, "gb": 10**9,
             "tb": 10**12, "k": 2**10, "m": 2**20, "g": 2**30, "b": 1}
    for u in sorted(units, key=len, reverse=True):
        if s.endswith(u):
            num, mult = s[: -len(u)], units[u]
            break
    else:
        num, mult = s, 1
    try:
        val = float(num) * mult
    except ValueError:
        raise InputError(f"--memory-limit: expected a size such as 8GiB or 500MB, got {text!r}") from None
    if not val >= 0 or val == float("inf"):
        raise InputError(f"--memory-limit: must be a non-negative size, got {text!r}")
    if 0 < val < 2**28:
        raise InputError(f"--memory-limit: {text!r} is below 256 MiB, too small to load the solver")
    return int(val)


def check_settings(s: ExecutorSettings) -> None:
    if s.workers < 1:
        raise InputError(f"--workers: must be at least 1, got {s.workers}")
    if s.timeout is not None and not s.timeout >= 0:
        raise InputError(f"--timeout: must be a non-negative number of seconds (0: none), got {s.timeout}")
    if s.scheduler is not None and "://" not in s.scheduler:
        raise InputError(f"--scheduler: expected an address such as tcp://HOST:8786, got {s.scheduler!r}")


def remote(task: Any, limits: Limits, version: str) -> Outcome:
    """Run one task in an isolated child (on a worker); never raises."""
    if version != __version__:
        return Outcome(failure="error", message=f"this worker runs safepi {__version__}, the client {version}: "
                                                "install the same version on every worker")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="safepi-task-") as work:
        from .task import run_task

        out = run_isolated(run_task, (task, work), limits, label=task.key)
    out.seconds = time.perf_counter() - t0
    return out


def execute(tasks: list[Any], settings: ExecutorSettings) -> Iterator[tuple[Any, Outcome]]:
    """Run every task; yield ``(task, outcome)`` as each one finishes (in completion order)."""
    check_settings(settings)
    limits = settings.limits()
    if not tasks:
        return
    if settings.scheduler is None and not (settings.dask if settings.dask is not None else settings.workers > 1):
        for t in tasks:
            yield t, remote(t, limits, __version__)
        return
    yield from _dask(tasks, settings, limits)


def _dask(tasks: list[Any], settings: ExecutorSettings, limits: Limits) -> Iterator[tuple[Any, Outcome]]:
    import dask
    from distributed import Client, LocalCluster, as_completed

    config = {
        # a worker thread runs one task at a time and takes the next only when it is free
        "distributed.scheduler.worker-saturation": 1.0,
        "distributed.worker.daemon": False,
        "distributed.admin.tick.limit": "1h",  # a long solve holding a worker thread is normal, not a hang
    }
    with dask.config.set(config):
        cluster = None
        try:
            if settings.scheduler is None:
                cluster = LocalCluster(n_workers=min(settings.workers, len(tasks)), threads_per_worker=1,
                                       processes=True, dashboard_address=None, memory_limit=0,
                                       silence_logs=logging.ERROR)
                client = Client(cluster)
            else:
                try:
                    client = Client(settings.scheduler, timeout=20)
                except (OSError, TimeoutError) as exc:
                    raise InputError(f"--scheduler {settings.scheduler}: cannot connect: {exc}") from None
            with client:
                futures = [client.submit(remote, t, limits, __version__, pure=False) for t in tasks]
                by_key = {f.key: t for f, t in zip(futures, tasks)}
                for fut in as_completed(futures):
                    t = by_key[fut.key]
                    try:
                        out = fut.result()
                    except Exception as exc:  # noqa: BLE001 - the worker itself was lost: one failed row
                        out = Outcome(failure="crashed", message=f"the Dask worker running it was lost "
                                                                  f"({type(exc).__name__}: {exc})")
                    fut.release()
                    yield t, out
        finally:
            if cluster is not None:
                cluster.close()

