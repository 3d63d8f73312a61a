"""The offline parser on the blind set ``tests/data/parse_blind.json``.

That set was written by someone who had not read the parser, and the parser is not tuned to
its sentences; its accuracy is printed (run with ``-s`` to see it). The test asserts only a
floor: every case ends in a plan or a :class:`ParseError` (no other exception), every plan
names only objects of its scene and skills it was offered, and the accuracy is at least
50%. A case is right when the expected error is raised, or when skill, targets (in order)
and obstacles (as a set) all match.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from studio.language import ParseError
from studio.language._parse import offline_parser

BLIND = Path(__file__).parent / "data" / "parse_blind.json"
FLOOR = 0.5


def _right(case: dict) -> bool:
    expect = case["expect"]
    try:
        plan = offline_parser().parse(case["text"], case["objects"], skills=case.get("skills"))
    except ParseError as exc:
        assert str(exc), case["id"]
        return bool(expect.get("error"))
    names = {o["name"] for o in case["objects"]}
    assert set(plan.targets) | set(plan.obstacles) <= names, case["id"]
    assert case.get("skills") is None or plan.skill in case["skills"], case["id"]
    if expect.get("error"):
        return False
    return (plan.skill == expect["skill"] and list(plan.targets) == expect["targets"]
            and sorted(plan.obstacles) == sorted(expect["obstacles"]))


@pytest.mark.skipif(not BLIND.is_file(), reason="no blind set at tests/data/parse_blind.json")
def test_blind_set_accuracy() -> None:
    cases = json.loads(BLIND.read_text(encoding="utf-8"))["cases"]
    results = {case["id"]: _right(case) for case in cases}
    accuracy = sum(results.values()) / len(results)
    wrong = sorted(k for k, ok in results.items() if not ok)
    print(f"\nblind set: {sum(results.values())}/{len(results)} right ({accuracy:.1%}); wrong: {', '.join(wrong)}")
    assert accuracy >= FLOOR
