"""Ctrl-C during a solve: the first SIGINT ends the run at its last certified iterate.

A KeyboardInterrupt can be swallowed on its way up (a solver turns it into an error status, a Rust
extension into a panic). The handler therefore also records that an interrupt was asked for, so the
caller can refuse to go on (and to call the run certified) even when the exception never reached it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


@dataclass
class InterruptFlag:
    """Whether a SIGINT arrived while the guard was active."""

    raised: bool = False

    def check(self) -> None:
        """Raise KeyboardInterrupt when an interrupt was asked for (it may have been swallowed since)."""
        if self.raised:
            raise KeyboardInterrupt


@contextmanager
def sigint_flag() -> Iterator[InterruptFlag]:
    """Record SIGINT (and raise KeyboardInterrupt as usual) while active; a no-op outside the main thread."""
    flag = InterruptFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: object) -> None:
        flag.raised = True
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)
