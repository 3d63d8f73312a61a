"""The skill registry: one table, skill name -> task -> checkpoint -> target categories.

The instruction parser (``studio.language``), the studio and evaluation all read this table
(docs/design.md, "Contract surfaces"). A skill is a trained policy for one simulator task; its
``targets`` are the object categories whose segmented clouds condition the policy, in the
order the policy was trained with them (pour: bowl, then pan). A plan whose targets do not
fit these categories is refused.

Checkpoints ship as package data under ``studio/checkpoints/<task>/`` (safetensors weights
plus a JSON config); :attr:`Skill.checkpoint` is that folder once it holds weights, else
``None``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

CHECKPOINT_ROOT: Path = Path(__file__).resolve().parent / "checkpoints"


@dataclass(frozen=True)
class Skill:
    """One trained (or trainable) policy of the library.

    Attributes:
        name: The skill's name, as users and the parser see it.
        task: The simulator task it was trained on (``lan-o3dp sim info`` lists tasks).
        targets: Target object categories in the order the policy expects their clouds.
        description: One sentence saying what it does; the parser matches meaning against it.
    """

    name: str
    task: str
    targets: tuple[str, ...]
    description: str

    def __post_init__(self) -> None:
        if not self.targets:
            raise ValueError(f"skill {self.name!r} needs at least one target category, got {self.targets=}")

    @property
    def checkpoint(self) -> Path | None:
        """The shipped checkpoint folder ``studio/checkpoints/<task>/``, or None until it holds weights."""
        folder = CHECKPOINT_ROOT / self.task
        if folder.is_dir() and any(folder.glob("*.safetensors")):
            return folder
        return None


def _table(*skills: Skill) -> dict[str, Skill]:
    return {skill.name: skill for skill in skills}


# The library: the paper's four real-world tasks, then the simulated benchmark tasks.
SKILLS: dict[str, Skill] = _table(
    Skill("pour", "pour", ("bowl", "pan"),
          "grasp the bowl holding small spheres and pour them into the pan"),
    Skill("bottle_upright", "bottle_upright", ("bottle",),
          "grasp a lying bottle and stand it upright"),
    Skill("tape_to_drawer", "tape_to_drawer", ("tape", "drawer"),
          "put the tape roll into the open drawer and close the drawer"),
    Skill("brush", "brush", ("brush", "pan"),
          "grasp the brush and sweep it across the pan"),
    Skill("reach_target", "reach_target", ("sphere",),
          "move the gripper to the target sphere"),
    Skill("pick_and_lift", "pick_and_lift", ("cube",),
          "pick up the cube and lift it"),
    Skill("push_button", "push_button", ("button",),
          "press the button"),
    Skill("close_drawer", "close_drawer", ("drawer",),
          "push the open drawer closed"),
)


class UnknownSkillError(KeyError):
    """No skill of that name; the message lists the skills there are."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


def skill_names() -> tuple[str, ...]:
    """Names of all skills in the library, in table order."""
    return tuple(SKILLS)


def get_skill(name: str) -> Skill:
    """The skill called ``name``.

    Raises:
        UnknownSkillError: (a ``KeyError``) no such skill; the message lists the skills.
    """
    try:
        return SKILLS[name]
    except (KeyError, TypeError):
        raise UnknownSkillError(f"no skill named {name!r}; skills: {', '.join(SKILLS)}") from None
