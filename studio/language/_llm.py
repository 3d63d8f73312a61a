"""The optional LLM backend: any OpenAI-compatible ``/v1/chat/completions`` server.

As in the paper (whose prompt follows VoxPoser's), a language model turns the instruction
into a policy, target objects and obstacles. The prompt lists the scene's objects and the
skill library and asks for one JSON object; the reply is parsed as data (never run as
code) and checked like any plan (:func:`finish_plan`). A reply that names unknown skills or
objects is sent back with the reason, up to ``retries`` times; then the error is raised.
When the server cannot be reached (or is not configured) the offline parser answers, and
the plan says so in its warnings.

Configuration: ``LAN_O3DP_LLM_BASE_URL`` (e.g. ``http://127.0.0.1:8080/v1`` for llama.cpp,
``http://127.0.0.1:11434/v1`` for Ollama), ``LAN_O3DP_LLM_MODEL``, ``LAN_O3DP_LLM_API_KEY``,
or the same as arguments of :class:`LLMConfig`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Iterable, Protocol, Sequence

from studio.language._plan import ParseError, Plan, Scene, as_scene, finish_plan, resolve_skills
from studio.language._text import clean
from studio.skills import Skill

MAX_REPLY_CHARS: int = 20_000


@dataclass(frozen=True)
class LLMConfig:
    """How to reach the chat server.

    Attributes:
        base_url: Server root, with or without the trailing ``/v1``; None = not configured.
        model: Model name sent with each request (llama.cpp ignores it; Ollama needs it).
        api_key: Bearer token, if the server wants one.
        timeout: Seconds to wait for a reply (read), per request.
        connect_timeout: Seconds to wait for the connection.
        retries: Extra requests after a reply that fails validation.
    """

    base_url: str | None = None
    model: str = "default"
    api_key: str | None = None
    timeout: float = 30.0
    connect_timeout: float = 3.0
    retries: int = 2

    def __post_init__(self) -> None:
        if self.timeout <= 0 or self.connect_timeout <= 0:
            raise ValueError(f"timeouts must be positive, got {self.timeout=}, {self.connect_timeout=}")
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries=}")

    @classmethod
    def from_env(cls, **overrides: Any) -> "LLMConfig":
        """Settings from ``LAN_O3DP_LLM_*`` environment variables; ``overrides`` win when not None."""
        values: dict[str, Any] = {
            "base_url": os.environ.get("LAN_O3DP_LLM_BASE_URL") or None,
            "model": os.environ.get("LAN_O3DP_LLM_MODEL") or "default",
            "api_key": os.environ.get("LAN_O3DP_LLM_API_KEY") or None,
        }
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @property
    def endpoint(self) -> str:
        base = (self.base_url or "").rstrip("/")
        if not base.endswith("/v1"):
            base += "/v1"
        return base + "/chat/completions"


class _Fallback(Protocol):
    def parse(self, text: str, objects: Any, *, skills: Iterable[str] | None = None) -> Plan: ...


# The prompt -------------------------------------------------------------------------------

_SYSTEM = """You turn a person's instruction for a robot arm into a plan, as JSON.
The robot has a library of trained skills; each skill expects target objects of given
categories, in order. You are told the objects the cameras see (name, category, colour,
position) and the skills. Choose the one skill the instruction asks for, the target objects
it acts on (in the skill's order), and the obstacles the instruction says to avoid.
Coordinates are metres in the robot's frame: x grows away from the robot, y grows to the
robot's left ("left" = larger y, "front" = larger x, "nearest" = closest to the robot).
Use only names from the object list and skills from the skill list. Objects the instruction
does not mention are not obstacles. If the instruction cannot be carried out with these
skills and objects, answer {"error": "<short reason>"}.
Answer with one JSON object and nothing else:
{"skill": "<skill>", "targets": ["<object name>", ...], "obstacles": ["<object name>", ...]}"""

_EXAMPLES = """Examples (other scenes):
objects = [bowl (bowl, blue), pan (pan, black), kettle (kettle, silver)]
# Query: tip the blue bowl into the skillet and keep clear of the teapot
{"skill": "pour", "targets": ["bowl", "pan"], "obstacles": ["kettle"]}
objects = [bottle (bottle, red, y 0.20), bottle_2 (bottle, green, y -0.15), box (box, brown)]
# Query: stand up the bottle on the right without hitting the box
{"skill": "bottle_upright", "targets": ["bottle_2"], "obstacles": ["box"]}
objects = [bowl (bowl, white), pan (pan, black)]
# Query: fly to the moon
{"error": "no skill can fly to the moon"}"""


def _describe_scene(scene: Scene) -> str:
    rows = [f'  {{"name": "{o.name}", "category": "{o.category}", "color": "{o.color}", '
            f'"x": {o.position[0]:.2f}, "y": {o.position[1]:.2f}, "z": {o.position[2]:.2f}}}' for o in scene.objects]
    return "objects = [\n" + ",\n".join(rows) + "\n]"


def _describe_skills(skills: Sequence[Skill]) -> str:
    rows = [f'  "{s.name}": targets {list(s.targets)}: {s.description}' for s in skills]
    return "skills = {\n" + ",\n".join(rows) + "\n}"


def build_messages(text: str, scene: Scene, skills: Sequence[Skill]) -> list[dict[str, str]]:
    """The chat messages for one instruction: system rules with examples, then the query."""
    user = f"{_describe_scene(scene)}\n{_describe_skills(skills)}\n# Query: {text}"
    return [{"role": "system", "content": f"{_SYSTEM}\n\n{_EXAMPLES}"}, {"role": "user", "content": user}]


# The reply --------------------------------------------------------------------------------

def read_reply(content: str) -> dict[str, Any]:
    """The JSON plan in a model's reply (code fences and chatter around it are tolerated).

    Raises:
        ParseError: no JSON object, or one without the plan's fields and types.
    """
    if not isinstance(content, str) or len(content) > MAX_REPLY_CHARS:
        raise ParseError("the reply is not a short text holding one JSON object")
    start = content.find("{")
    if start < 0:
        raise ParseError("the reply holds no JSON object")
    try:
        document, _ = json.JSONDecoder().raw_decode(content[start:])
    except json.JSONDecodeError as exc:
        raise ParseError(f"the reply's JSON is malformed ({exc.msg})") from None
    if not isinstance(document, dict):
        raise ParseError("the reply's JSON is not an object")
    if "error" in document and "skill" not in document:
        return {"error": str(document["error"])[:300]}
    skill = document.get("skill")
    targets = document.get("targets", [])
    obstacles = document.get("obstacles", [])
    if not isinstance(skill, str):
        raise ParseError('the reply lacks "skill" as a string')
    for key, value in (("targets", targets), ("obstacles", obstacles)):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ParseError(f'"{key}" must be a list of object names')
    return {"skill": skill, "targets": targets, "obstacles": obstacles}


class _Unreachable(Exception):
    """The server could not be asked (connection, timeout, HTTP error, not chat protocol)."""


class LLMBackend:
    """Instruction parsing through an OpenAI-compatible chat-completions server.

    Args:
        config: Server settings.
        fallback: Parser used when the server is unreachable (the offline parser).
    """

    source = "llm"

    def __init__(self, config: LLMConfig, *, fallback: _Fallback | None = None) -> None:
        self.config = config
        self.fallback = fallback

    def _ask(self, client, messages: list[dict[str, str]]) -> str:
        import httpx

        headers = {"Content-Type": "application/json"}
        if self.config.api_key:
            headers["Authorization"] = f"Bearer {self.config.api_key}"
        body = {"model": self.config.model, "messages": messages, "temperature": 0, "max_tokens": 300}
        try:
            response = client.post(self.config.endpoint, json=body, headers=headers)
        except httpx.HTTPError as exc:
            raise _Unreachable(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__) from None
        if response.status_code >= 400:
            raise _Unreachable(f"HTTP {response.status_code}")
        try:
            return str(response.json()["choices"][0]["message"]["content"])
        except (ValueError, KeyError, IndexError, TypeError):
            raise _Unreachable("the reply is not a chat completion") from None

    def parse(self, text: str, objects: Any, *, skills: Iterable[str] | None = None) -> Plan:
        """Parse ``text`` with the language model (see :func:`studio.language.parse`).

        Raises:
            ParseError: the model's replies stayed invalid after the retries, the model
                refused, or (without a fallback) the server is unreachable.
        """
        import httpx

        scene = as_scene(objects)
        allowed = resolve_skills(skills)
        cleaned = clean(text)
        if not self.config.base_url:
            return self._fall_back(text, scene, skills, "no LLM server is configured (set LAN_O3DP_LLM_BASE_URL)")
        messages = build_messages(cleaned, scene, allowed)
        timeout = httpx.Timeout(self.config.timeout, connect=self.config.connect_timeout)
        last_error = ""
        with httpx.Client(timeout=timeout) as client:
            for attempt in range(self.config.retries + 1):
                try:
                    content = self._ask(client, messages)
                except _Unreachable as exc:
                    return self._fall_back(text, scene, skills, f"the LLM server at {self.config.base_url} "
                                           f"could not be used ({exc})")
                try:
                    reply = read_reply(content)
                    if "error" in reply:
                        raise ParseError(f"the language model found no plan: {reply['error']}")
                    notes = [f"valid after {attempt + 1} tries"] if attempt else []
                    return finish_plan(reply["skill"], reply["targets"], reply["obstacles"], scene, allowed,
                                       source="llm", warnings=notes)
                except ParseError as exc:
                    if str(exc).startswith("the language model found no plan"):
                        raise
                    last_error = str(exc)
                messages = [*messages, {"role": "assistant", "content": content[:MAX_REPLY_CHARS]},
                            {"role": "user", "content": f"That answer is invalid: {last_error}. Use only the "
                             "skills and object names listed above. Reply with the JSON object only."}]
        raise ParseError(f"the language model gave no valid plan in {self.config.retries + 1} tries; "
                         f"last problem: {last_error}")

    def _fall_back(self, text: str, scene: Scene, skills: Iterable[str] | None, reason: str) -> Plan:
        if self.fallback is None:
            raise ParseError(reason)
        plan = self.fallback.parse(text, scene, skills=skills)
        warning = f"{reason}; the offline parser made this plan"
        return Plan(plan.skill, plan.targets, plan.obstacles, plan.source, (warning, *plan.warnings))
