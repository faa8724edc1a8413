"""The solver stack, imported once by the batch workers' forkserver (:data:`safepi_cli.isolate.PRELOAD`).

Every task is forked from that server, so a task starts with these modules in memory instead of importing them
itself (the library imports them lazily, inside the functions that need them, so that ``safepi --help`` stays
fast). Measured by ``benchmarks/startup.py``: about 1.5 s of imports per process on a quiet machine, most of it
``scipy.stats`` (the Sobol sampler of the prechecks and the safe-set measure), ``scipy.optimize`` and
``scipy.linalg`` (whose LAPACK Clarabel's PSD cones call: see :func:`safepi_cli.backends.warm_lapack`).
"""

from __future__ import annotations

import casadi  # noqa: F401 - the integrators of the simulation
import clarabel  # noqa: F401
import flint  # noqa: F401 - exact PSD proofs of the verifier
import scipy.optimize  # noqa: F401 - linprog of the Newton polytope and the facial reduction
import scs  # noqa: F401
import yaml  # noqa: F401
from scipy.stats import qmc  # noqa: F401

from .backends import warm_lapack

warm_lapack()
