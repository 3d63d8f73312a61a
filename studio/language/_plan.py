"""The plan schema, the scene's objects, and the checks every backend's plan must pass.

A plan (docs/design.md) is ``{"skill", "targets", "obstacles", "source", "warnings"}``: the skill
to run, the names of its target objects in the order the skill expects their categories,
the names of the obstacles, which backend made it, and notices for the user. Every name
is an object of the scene; :func:`finish_plan` makes sure of it, fills a target the sentence
left implicit when exactly one object fits, and refuses targets that do not fit the skill.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from studio.skills import SKILLS, Skill

SOURCES: tuple[str, ...] = ("offline", "llm")


class ParseError(ValueError):
    """An instruction that cannot be carried out; the message says why and what would work."""


@dataclass(frozen=True)
class SceneObject:
    """One object of the scene, as segmentation (or OBJECTS.json) reports it.

    Attributes:
        name: Unique name in the scene (``bottle_2``).
        category: Object category (``bottle``).
        color: Colour name (``red``); empty when unknown.
        position: ``(x, y, z)`` in the world frame, metres.
    """

    name: str
    category: str
    color: str
    position: tuple[float, float, float]

    @classmethod
    def from_dict(cls, item: Any, index: int = 0) -> "SceneObject":
        """Read one OBJECTS.json entry; raises ParseError naming the entry and the fault."""
        where = f"object {index}"
        if not isinstance(item, Mapping):
            raise ParseError(f"{where} is {type(item).__name__}, expected an object with name, category, color, position")
        missing = [key for key in ("name", "category", "position") if key not in item]
        if missing:
            raise ParseError(f"{where} lacks {', '.join(missing)}; each object needs name, category, color, position")
        name, category, color = item["name"], item["category"], item.get("color") or ""
        if not isinstance(name, str) or not name.strip():
            raise ParseError(f"{where}: name must be a non-empty string, got {name!r}")
        if not isinstance(category, str) or not category.strip():
            raise ParseError(f"{where} ({name}): category must be a non-empty string, got {category!r}")
        if not isinstance(color, str):
            raise ParseError(f"{where} ({name}): color must be a string, got {color!r}")
        position = item["position"]
        if (not isinstance(position, Sequence) or isinstance(position, str) or len(position) != 3
                or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in position)):
            raise ParseError(f"{where} ({name}): position must be three finite numbers [x, y, z], got {position!r}")
        return cls(name.strip(), category.strip().lower(), color.strip().lower(),
                   (float(position[0]), float(position[1]), float(position[2])))

    def describe(self) -> str:
        """``bottle_2 (blue, x 0.52 y -0.10)`` for messages."""
        colour = f"{self.color}, " if self.color else ""
        return f"{self.name} ({colour}x {self.position[0]:.2f} y {self.position[1]:.2f})"


@dataclass(frozen=True)
class Scene:
    """The objects a plan may name, with lookups by name and category."""

    objects: tuple[SceneObject, ...]

    def __post_init__(self) -> None:
        names = [o.name for o in self.objects]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ParseError(f"object names must be unique in a scene; repeated: {', '.join(duplicates)}")

    def get(self, name: str) -> SceneObject | None:
        return next((o for o in self.objects if o.name == name), None)

    def of_category(self, category: str) -> list[SceneObject]:
        return [o for o in self.objects if o.category == category]

    @property
    def categories(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(o.category for o in self.objects))

    def names_text(self) -> str:
        return ", ".join(o.name for o in self.objects) if self.objects else "no objects"


def as_scene(objects: "Scene | Iterable[SceneObject | Mapping[str, Any]]") -> Scene:
    """A :class:`Scene` from a Scene, SceneObjects, or OBJECTS.json dictionaries."""
    if isinstance(objects, Scene):
        return objects
    if isinstance(objects, (str, bytes, Mapping)) or not isinstance(objects, Iterable):
        raise ParseError(f"the objects must be a list of {{name, category, color, position}}, got {type(objects).__name__}")
    items = [o if isinstance(o, SceneObject) else SceneObject.from_dict(o, i) for i, o in enumerate(objects)]
    return Scene(tuple(items))


def load_objects(path: str | Path) -> Scene:
    """Read an OBJECTS.json file (a list of ``{name, category, color, position}``)."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParseError(f"no objects file at {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParseError(f"cannot read objects file {path}: {exc}") from None
    if isinstance(document, Mapping) and isinstance(document.get("objects"), list):
        document = document["objects"]  # `sim scene --json` wraps the list with its instruction
    return as_scene(document)


def resolve_skills(skills: Iterable[str] | None) -> tuple[Skill, ...]:
    """The skills a plan may use: the named ones, or the whole registry when None."""
    if skills is None:
        return tuple(SKILLS.values())
    names = [s.strip() for s in skills if s and s.strip()]
    unknown = [n for n in names if n not in SKILLS]
    if unknown:
        raise ParseError(f"unknown skill {', '.join(map(repr, unknown))}; skills: {', '.join(SKILLS)}")
    if not names:
        raise ParseError(f"the skill list is empty; skills: {', '.join(SKILLS)}")
    return tuple(SKILLS[n] for n in dict.fromkeys(names))


@dataclass(frozen=True)
class Plan:
    """What to run: a skill, its target objects in the skill's order, and the obstacles."""

    skill: str
    targets: tuple[str, ...]
    obstacles: tuple[str, ...]
    source: str
    warnings: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source=}")

    def to_dict(self) -> dict[str, Any]:
        """The wire form: ``{"skill", "targets", "obstacles", "source", "warnings"}``."""
        return {"skill": self.skill, "targets": list(self.targets), "obstacles": list(self.obstacles),
                "source": self.source, "warnings": list(self.warnings)}


def _fit_targets(skill: Skill, targets: Sequence[str], scene: Scene) -> list[str | None]:
    """Place each named target in the skill's slot for its category (None = not named)."""
    slots: list[str | None] = [None] * len(skill.targets)
    for name in targets:
        obj = scene.get(name)
        assert obj is not None  # checked by the caller
        free = [i for i, c in enumerate(skill.targets) if c == obj.category and slots[i] is None]
        if not free:
            if obj.category in skill.targets:
                raise ParseError(f"skill {skill.name} takes one {obj.category}; the plan names {obj.category}s "
                                 f"{', '.join(t for t in targets if scene.get(t).category == obj.category)}")  # type: ignore[union-attr]
            raise ParseError(f"skill {skill.name} expects targets {', '.join(skill.targets)}; "
                             f"{name} is a {obj.category}")
        slots[free[0]] = name
    return slots


def _fill_implicit(skill: Skill, slots: list[str | None], scene: Scene, used: set[str],
                   warnings: list[str]) -> list[str]:
    """Fill unnamed slots with the only object of that category, or refuse."""
    filled: list[str] = []
    for category, name in zip(skill.targets, slots):
        if name is not None:
            filled.append(name)
            continue
        candidates = [o for o in scene.of_category(category) if o.name not in used]
        if len(candidates) == 1:
            filled.append(candidates[0].name)
            used.add(candidates[0].name)
            warnings.append(f"the instruction names no {category}; using {candidates[0].name}, "
                            f"the only {category} in the scene")
        elif not candidates:
            raise ParseError(f"skill {skill.name} needs a {category}, and the scene has none; "
                             f"the scene has {scene.names_text()}")
        else:
            options = "; ".join(o.describe() for o in candidates)
            raise ParseError(f"skill {skill.name} needs one {category}, and the scene has {len(candidates)}: "
                             f"{options}; say which (by colour, side or position)")
    return filled


def finish_plan(skill_name: str, targets: Sequence[str], obstacles: Sequence[str], scene: Scene,
                skills: Sequence[Skill], *, source: str, warnings: Sequence[str] = ()) -> Plan:
    """Check a proposed plan against the scene and the skills, and complete it.

    Targets are ordered as the skill expects; an unnamed target is filled in (with a
    warning) when exactly one object of that category is free; obstacles that are also
    targets are dropped.

    Raises:
        ParseError: unknown skill or object, targets that do not fit the skill, or an
            implicit target that is missing or ambiguous.
    """
    notes = list(warnings)
    by_name = {s.name: s for s in skills}
    if skill_name not in by_name:
        raise ParseError(f"no skill named {skill_name!r}; skills: {', '.join(by_name)}")
    skill = by_name[skill_name]
    for name in [*targets, *obstacles]:
        if scene.get(name) is None:
            raise ParseError(f"no object named {name!r}; the scene has {scene.names_text()}")
    targets = list(dict.fromkeys(targets))
    slots = _fit_targets(skill, targets, scene)
    used = set(targets) | set(obstacles)
    ordered = _fill_implicit(skill, slots, scene, used, notes)
    kept = [o for o in dict.fromkeys(obstacles) if o not in ordered]
    if len(kept) < len(set(obstacles)):
        notes.append("an object cannot be both a target and an obstacle; kept it as a target")
    return Plan(skill.name, tuple(ordered), tuple(kept), source, tuple(notes))
