"""Instructions: parsing a sentence into a plan, and grounding its object names in the scene.

``parse(text, objects)`` turns "pour the bowl into the skillet, keep away from the teapot"
into ``Plan(skill="pour", targets=("bowl", "pan"), obstacles=("kettle",), ...)``: the
offline parser (sentence embeddings, no network) by default, or an OpenAI-compatible chat
server with ``backend="llm"``. Every plan names only objects of the scene and one skill of
the registry (``studio.skills``); anything else is a :class:`ParseError` with a message a
person can act on.
"""

from studio.language._embed import Embedder, default_embedder, model_path
from studio.language._llm import LLMBackend, LLMConfig
from studio.language._offline import OfflineParser
from studio.language._parse import BACKENDS, parse
from studio.language._plan import ParseError, Plan, Scene, SceneObject, as_scene, finish_plan, load_objects
from studio.language._text import MAX_CHARS

__all__ = [
    "BACKENDS",
    "MAX_CHARS",
    "Embedder",
    "LLMBackend",
    "LLMConfig",
    "OfflineParser",
    "ParseError",
    "Plan",
    "Scene",
    "SceneObject",
    "as_scene",
    "default_embedder",
    "finish_plan",
    "load_objects",
    "model_path",
    "parse",
]
