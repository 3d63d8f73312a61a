"""Waiting in tests for a condition a server, a page or a loop thread reaches."""

from __future__ import annotations

import time
from typing import Callable


def poll(cond: Callable[[], object], timeout: float = 30.0, every: float = 0.05) -> bool:
    """Whether ``cond()`` turned true within ``timeout`` seconds (asked every ``every`` s)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(every)
    return False
