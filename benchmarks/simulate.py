"""Simulation timing: what each part of the comparison costs, per problem, measured in one run.

    .venv/bin/python benchmarks/simulate.py [problem ...]      # default: example1 obstacle_on_path whe3d

Each problem is solved once (quick caps), then ``simulate_result`` is timed in three configurations:
feedback laws only (``optimum=False, unconstrained=False``), plus the constrained optimum (collocation + IPOPT,
path check, replay), plus the unconstrained policy-iteration nominal (a second solve).  Ratios are to the
feedback-only time.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from safepi_cli.batch import QUICK_CAPS  # noqa: E402
from safepi_cli.pipeline import solve  # noqa: E402
from safepi_cli.simulate import simulate_result  # noqa: E402
from safepi_cli.spec import load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(names: list[str]) -> None:
    head = f"{'problem':<20} {'runs':>5} {'feedback s':>10} {'+optimum s':>10} {'ratio':>6} {'+PI s':>8} {'ratio':>6}"
    print(head)
    print("-" * len(head))
    for name in names:
        prob = load_problem(ROOT / "problems" / f"{name}.yaml", QUICK_CAPS)
        with tempfile.TemporaryDirectory() as tmp:
            data = solve(prob, tmp).data
        times = []
        for opt, pi in ((False, False), (True, False), (True, True)):
            t = time.perf_counter()
            sim = simulate_result(data, optimum=opt, unconstrained=pi)
            times.append(time.perf_counter() - t)
        base = times[0]
        print(f"{name:<20} {len(sim['runs']):>5} {times[0]:>10.2f} {times[1]:>10.2f} {times[1] / base:>6.1f} "
              f"{times[2]:>8.2f} {times[2] / base:>6.1f}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["example1", "obstacle_on_path", "whe3d"])
