"""Shared test set-up.

- Under pytest-xdist (``make test`` runs one worker per core) every worker uses one torch
  thread: two workers with two intra-op threads each oversubscribe a 2-core machine (the
  policy tests run up to 10x slower). Files that time or compare sampling use the
  ``one_torch_thread`` fixture, so they run so when started alone too.
- Shared data helpers live in plain modules (``tests/_policy_data.py``, ``tests/_teleop_server.py``);
  test files never import from each other.
"""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _one_thread_per_worker():
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op torch thread for a module (``pytestmark = pytest.mark.usefixtures(...)``)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
