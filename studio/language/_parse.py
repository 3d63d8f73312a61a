"""One entry point over the backends: ``parse(text, objects, backend=...)``."""

from __future__ import annotations

import threading
from typing import Any, Iterable

from studio.language._llm import LLMBackend, LLMConfig
from studio.language._offline import OfflineParser
from studio.language._plan import ParseError, Plan

BACKENDS: tuple[str, ...] = ("offline", "llm")

_OFFLINE: OfflineParser | None = None
_LOCK = threading.Lock()


def offline_parser() -> OfflineParser:
    """The process-wide offline parser (its model loads on the first parse)."""
    global _OFFLINE
    with _LOCK:
        if _OFFLINE is None:
            _OFFLINE = OfflineParser()
        return _OFFLINE


def parse(text: str, objects: Any, *, skills: Iterable[str] | None = None, backend: str = "offline",
          llm: LLMConfig | None = None) -> Plan:
    """Parse an instruction into a :class:`Plan` for the scene ``objects``.

    Args:
        text: The user's instruction.
        objects: A Scene, SceneObjects, or OBJECTS.json dictionaries.
        skills: Skill names the plan may use; the whole registry when None.
        backend: ``offline`` (embedded default) or ``llm`` (OpenAI-compatible server,
            falling back to offline with a warning when the server is unreachable).
        llm: Server settings for the llm backend; from the environment when None.

    Raises:
        ParseError: the instruction cannot be carried out; the message says why.
    """
    if backend == "offline":
        return offline_parser().parse(text, objects, skills=skills)
    if backend == "llm":
        return LLMBackend(llm or LLMConfig.from_env(), fallback=offline_parser()).parse(text, objects, skills=skills)
    raise ParseError(f"unknown backend {backend!r}; backends: {', '.join(BACKENDS)}")
