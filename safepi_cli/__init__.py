"""safepi: safety-certified policy iteration for polynomial systems."""

__version__ = "0.1.0"
