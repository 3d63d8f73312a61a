"""The offline parser on the hand-written regression set ``tests/data/parse_regression.json``.

Each case is a scene, an instruction and the expected plan (skill, targets in the skill's
order, obstacles as a set); each bad input names an expected error substring, or null where
either a clear error or a plan naming only real objects and skills is right. To change the
set, edit the JSON by hand and rerun this file; the expected plans are written by a person,
not regenerated from the parser's output.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from studio.language import ParseError, Plan
from studio.language._parse import offline_parser
from studio.skills import SKILLS

DATA = json.loads((Path(__file__).parent / "data" / "parse_regression.json").read_text(encoding="utf-8"))
SCENES = DATA["scenes"]


def _id(case: dict) -> str:
    text = case["text"] if isinstance(case["text"], str) else repr(case["text"])
    return f"{case['scene']}:{text[:40]}"


def assert_only_real_names(plan: Plan, scene: list[dict]) -> None:
    names = {o["name"] for o in scene}
    assert plan.skill in SKILLS
    assert set(plan.targets) <= names and set(plan.obstacles) <= names
    assert not set(plan.targets) & set(plan.obstacles)


def test_the_set_is_large_enough() -> None:
    assert len(DATA["cases"]) >= 40 and len(DATA["bad"]) >= 10
    assert {c["skill"] for c in DATA["cases"]} == set(SKILLS)


@pytest.mark.parametrize("case", DATA["cases"], ids=_id)
def test_instruction_gives_expected_plan(case: dict) -> None:
    plan = offline_parser().parse(case["text"], SCENES[case["scene"]], skills=case.get("skills"))
    assert (plan.skill, list(plan.targets), sorted(plan.obstacles)) == (
        case["skill"], case["targets"], sorted(case["obstacles"])), plan.warnings
    assert plan.source == "offline"
    assert_only_real_names(plan, SCENES[case["scene"]])


@pytest.mark.parametrize("case", DATA["bad"], ids=_id)
def test_bad_input_gives_clear_error_or_real_plan(case: dict) -> None:
    text = case["text"] * case.get("repeat", 1) if isinstance(case["text"], str) else case["text"]
    scene = SCENES[case["scene"]]
    try:
        plan = offline_parser().parse(text, scene, skills=case.get("skills"))
    except ParseError as exc:
        message = str(exc)
        assert 10 < len(message) < 600
        if case["error"] is not None:
            assert case["error"] in message
        return
    assert case["error"] is None, f"expected an error with {case['error']!r}, got {plan}"
    assert_only_real_names(plan, scene)
