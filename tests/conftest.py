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


# ----- scheduling under pytest-xdist (`make test`: --dist loadfile) -----
# The files that drive Chromium share one work unit, so two browsers (each with a studio and
# software WebGL) never run at once on a 2-core machine; a full run measured each browser test
# at about twice its time alone when they overlapped. The longest units start first, so the
# run does not end with one worker busy on a late long file while the other waits (xdist's own
# order, by number of tests, started the browser files last).
BROWSER_FILES = ("test_studio_browser.py", "test_collect_browser.py", "test_teleop_browser.py", "test_teleop_panel.py")
LONG_FIRST = ("browser", "test_shipped_checkpoints.py", "test_shipped_avoidance.py", "test_demos_commands.py",
              "test_sim.py", "test_eval_cli.py")


def _unit(path_name: str) -> str:
    """The scheduling unit of a test file: its own name, or "browser" for the browser files."""
    return "browser" if path_name in BROWSER_FILES else path_name


def pytest_collection_modifyitems(items):
    rank = {u: i for i, u in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(_unit(item.path.name), len(rank)))  # stable: file order kept otherwise


@pytest.hookimpl(optionalhook=True)  # a hook of pytest-xdist's: unknown without it (-p no:xdist)
def pytest_xdist_make_scheduler(config, log):
    if config.getoption("dist", None) != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    config.option.loadscopereorder = False  # xdist would sort units by test count: a few long browser tests last

    class BrowsersTogether(LoadFileScheduling):
        def _split_scope(self, nodeid: str) -> str:
            path = nodeid.split("::", 1)[0]
            unit = _unit(path.rsplit("/", 1)[-1])
            return unit if unit == "browser" else path  # xdist's unit is the path: keep it for the others

    return BrowsersTogether(config, log)
