"""safepi: safety-certified policy iteration for polynomial systems.

The Python API (:mod:`safepi_cli.api`), imported on first use so that ``safepi --help`` stays fast::

    from safepi_cli import load_problem, solve, verify, simulate, load_result, Result

``safepi_cli.verify`` and ``safepi_cli.simulate`` are these functions; their modules are imported as
``from safepi_cli.verify import verify_result`` (``sys.modules`` keeps the modules).
"""

import types as _types

__version__ = "0.1.0"

_API = frozenset({"load_problem", "solve", "verify", "simulate", "load_result", "Result", "Problem", "Report",
                  "FIGURES", "InputError", "SafepiError"})
__all__ = sorted(_API)


class _Package(_types.ModuleType):
    """The package module: the API names resolve to :mod:`safepi_cli.api` even after a submodule of the same name
    (``verify``, ``simulate``) has been imported and bound on the package."""

    def __getattribute__(self, name: str):  # noqa: ANN204
        if name in _API:
            from . import api

            return getattr(api, name)
        return super().__getattribute__(name)

    def __dir__(self) -> list[str]:
        return sorted(set(super().__dir__()) | _API)


__import__("sys").modules[__name__].__class__ = _Package
