"""The teleoperation wire schema: the one definition of every message on `/ws/teleop`.

JSON objects with a ``type`` field. Client → server: :class:`TwistMessage`,
:class:`GripperMessage`, :class:`RecordMessage`, :class:`ResetMessage`. Server → client:
:class:`StateMessage` (at least 10 times a second), :class:`RecordReply` (the answer to a
record message), :class:`ErrorMessage` (a malformed or refused message; nothing changed).
``docs/teleop.md`` documents the same schema for people writing clients.

Twists are normalised: each component lies in [-1, 1] and the server scales it by its speed
limits (0.25 m/s, 0.6 rad/s by default), in the world frame of docs/design.md (x forward across
the table, y to the robot's left, z up; angular components are a rotation vector rate about
those axes).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

# Normalised twist component: a JSON number (not a string or a boolean), finite, in [-1, 1].
Unit = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False, strict=True)]
MAX_SEED = 2**32 - 1
Vec3 = tuple[Unit, Unit, Unit]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# Client -> server ---------------------------------------------------------------------------


class TwistMessage(_Message):
    """Move the end-effector target: linear and angular velocity, normalised to [-1, 1]."""

    type: Literal["twist"]
    linear: Vec3 = (0.0, 0.0, 0.0)
    angular: Vec3 = (0.0, 0.0, 0.0)


class GripperMessage(_Message):
    """Open, close or toggle the gripper."""

    type: Literal["gripper"]
    command: Literal["open", "close", "toggle"]


class RecordMessage(_Message):
    """Start recording an episode, save it to the demonstration store, or discard it."""

    type: Literal["record"]
    action: Literal["start", "save", "discard"]


class ResetMessage(_Message):
    """A new scene: ``seed`` (default: the next one) and optionally another ``task``."""

    type: Literal["reset"]
    seed: Annotated[int, Field(ge=0, le=MAX_SEED, strict=True)] | None = None
    task: str | None = None


ClientMessage = Annotated[
    Union[TwistMessage, GripperMessage, RecordMessage, ResetMessage], Field(discriminator="type")
]
CLIENT_TYPES = ("twist", "gripper", "record", "reset")
_client_adapter: TypeAdapter[Any] = TypeAdapter(ClientMessage)


# Server -> client ---------------------------------------------------------------------------


class StateMessage(_Message):
    """What the operator sees: the arm, the gripper, the recording and the task."""

    type: Literal["state"] = "state"
    ee_position: tuple[float, float, float]  # measured grasp point, world frame, metres
    ee_target: tuple[float, float, float]  # commanded end-effector target, metres
    ee_quaternion: tuple[float, float, float, float]  # commanded orientation, x y z w
    gripper: float  # measured opening between the fingers, metres
    gripper_closed: bool  # the gripper command
    recording: bool
    steps: int  # steps recorded in the current episode (0 when not recording)
    episodes: int  # episodes of this task in the store
    target_episodes: int  # how many the operator aims for (40 by default, as in the paper)
    task: str
    instruction: str
    seed: int
    success: bool  # the task's success check, live
    moving: bool  # a fresh twist or a gizmo goal is driving the arm
    problem: str | None = None  # why the simulation is unhappy (IK out of reach, ...)


class RecordReply(_Message):
    """The answer to a record message."""

    type: Literal["record"] = "record"
    status: Literal["started", "saved", "discarded"]
    episode: int | None = None  # index in the store of a saved episode
    length: int = 0  # steps in the saved or discarded episode
    success: bool | None = None  # the success check stored with a saved episode


class ErrorMessage(_Message):
    """A message that was malformed or refused; the server changed nothing."""

    type: Literal["error"] = "error"
    error: str


class MessageError(ValueError):
    """A client message that does not fit the schema; the text says what would."""


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        where = ".".join(str(x) for x in err["loc"] if not str(x).endswith("Message")) or "message"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


def parse_client_message(raw: str | bytes | dict[str, Any]) -> TwistMessage | GripperMessage | RecordMessage | ResetMessage:
    """Validate one client message (JSON text or an already decoded object).

    Raises:
        MessageError: not JSON, not an object, an unknown ``type`` or a bad field.
    """
    if isinstance(raw, (str, bytes)):
        try:
            raw = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MessageError(f"a message must be a JSON object, got text that is not JSON ({exc})") from None
        except RecursionError:
            raise MessageError("a message must be a flat JSON object; this one nests too deeply to read") from None
        except ValueError as exc:  # e.g. an integer of more than 4300 digits
            raise MessageError(f"a message must be a JSON object of ordinary numbers and strings ({exc})") from None
    if not isinstance(raw, dict):
        raise MessageError(f"a message must be a JSON object with a 'type', got {type(raw).__name__}")
    kind = raw.get("type")
    if kind not in CLIENT_TYPES:
        raise MessageError(f"unknown message type {kind!r}; expected one of {', '.join(CLIENT_TYPES)}")
    try:
        return _client_adapter.validate_python(raw)
    except ValidationError as exc:
        raise MessageError(f"bad {kind} message: {_describe(exc)}") from None
