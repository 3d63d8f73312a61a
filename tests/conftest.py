"""Shared test set-up.

- Under pytest-xdist (``make test`` runs one worker per core) every worker uses one torch
  thread: two workers with two intra-op threads each oversubscribe a 2-core machine (the
  policy tests run up to 10x slower). Files that time or compare sampling use the
  ``one_torch_thread`` fixture, so they run so when started alone too.
- Shared data helpers live in plain modules (``tests/_policy_data.py``, ``tests/_teleop_server.py``);
  test files never import from each other.
"""

from __future__ import annotations

import importlib
import os
import pkgutil

import pytest


def _import_anyio_eagerly() -> None:
    """anyio imports its parts lazily, at first use: a FastAPI FileResponse in a server thread
    imported ``anyio._core._fileio`` while another thread imported other modules. anyio is a
    pytest plugin, so pytest's assertion rewriter compiles its modules as they import, and
    CPython 3.11's compile is not safe in two threads at once ("SystemError: AST constructor
    recursion depth mismatch", seen once in a full run). Import them all here, in one thread."""
    import anyio._core

    for info in pkgutil.iter_modules(anyio._core.__path__):
        try:
            importlib.import_module(f"anyio._core.{info.name}")
        except ImportError:  # a part for an optional backend
            pass


_import_anyio_eagerly()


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
