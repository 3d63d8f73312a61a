"""Instruction parsing: skill registry, plan schema, embeddings, grounding, the parse CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import studio.skills as skills_module
from studio.language import Embedder, ParseError, Plan, finish_plan, load_objects, model_path, parse
from studio.skills import SKILLS, UnknownSkillError, get_skill, skill_names

ROOT = Path(__file__).resolve().parents[1]


def obj(name: str, category: str, color: str, x: float, y: float) -> dict:
    return {"name": name, "category": category, "color": color, "position": [x, y, 0.0]}


KITCHEN = [obj("bowl", "bowl", "blue", 0.5, 0.12), obj("pan", "pan", "black", 0.55, -0.15),
           obj("kettle", "kettle", "silver", 0.65, 0.0), obj("laptop", "laptop", "gray", 0.4, -0.3)]


# Skill registry ---------------------------------------------------------------------------

def test_registry_lists_tasks_with_target_categories_in_order() -> None:
    assert skill_names()[:4] == ("pour", "bottle_upright", "tape_to_drawer", "brush")
    assert get_skill("pour").targets == ("bowl", "pan")
    assert get_skill("tape_to_drawer").targets == ("tape", "drawer")
    assert all(s.task == name for name, s in SKILLS.items())


def test_unknown_skill_error_lists_the_skills() -> None:
    with pytest.raises(UnknownSkillError) as info:
        get_skill("fly")
    assert str(info.value).startswith("no skill named 'fly'; skills: pour, bottle_upright")
    assert isinstance(info.value, KeyError)


def test_checkpoint_is_none_until_weights_ship(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(skills_module, "CHECKPOINT_ROOT", tmp_path)
    assert get_skill("pour").checkpoint is None
    (tmp_path / "pour").mkdir()
    (tmp_path / "pour" / "config.json").write_text("{}")
    assert get_skill("pour").checkpoint is None
    (tmp_path / "pour" / "model.safetensors").write_bytes(b"")
    assert get_skill("pour").checkpoint == tmp_path / "pour"


# Plan schema and scene files --------------------------------------------------------------

def test_plan_to_dict_has_exactly_the_wire_keys() -> None:
    plan = Plan("pour", ("bowl", "pan"), ("kettle",), "offline", ("a note",))
    assert plan.to_dict() == {"skill": "pour", "targets": ["bowl", "pan"], "obstacles": ["kettle"],
                              "source": "offline", "warnings": ["a note"]}
    with pytest.raises(ValueError, match="source"):
        Plan("pour", (), (), "gpt")


def test_finish_plan_orders_targets_and_refuses_misfits() -> None:
    from studio.language import as_scene

    scene, allowed = as_scene(KITCHEN), tuple(SKILLS.values())
    assert finish_plan("pour", ["pan", "bowl"], [], scene, allowed, source="llm").targets == ("bowl", "pan")
    with pytest.raises(ParseError, match="skill pour expects targets bowl, pan; kettle is a kettle"):
        finish_plan("pour", ["kettle"], [], scene, allowed, source="llm")
    with pytest.raises(ParseError, match="no object named 'bucket'; the scene has bowl, pan, kettle, laptop"):
        finish_plan("pour", ["bowl", "bucket"], [], scene, allowed, source="llm")


@pytest.mark.parametrize("content, message", [
    ("[1, 2", "cannot read objects file"),
    ('{"name": "bowl"}', "must be a list"),
    ('[{"name": "bowl", "category": "bowl"}]', "object 0 lacks position"),
    ('[{"name": "bowl", "category": "bowl", "position": [0, "a", 0]}]', "three finite numbers"),
    ('[{"name": "b", "category": "bowl", "position": [0, 0, 0]}, {"name": "b", "category": "pan", "position": [1, 0, 0]}]',
     "repeated: b"),
])
def test_bad_objects_file_says_what_is_wrong(tmp_path, content: str, message: str) -> None:
    path = tmp_path / "OBJECTS.json"
    path.write_text(content)
    with pytest.raises(ParseError, match=message):
        load_objects(path)


def test_objects_file_from_sim_scene_wrapper(tmp_path) -> None:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps({"instruction": "pour", "objects": KITCHEN}))
    assert [o.name for o in load_objects(path).objects] == ["bowl", "pan", "kettle", "laptop"]


# Embeddings -------------------------------------------------------------------------------

def test_model_ships_inside_site_packages() -> None:
    path = model_path()
    assert "site-packages" in str(path) and (path / "model.safetensors").is_file()


def test_embedder_loads_lazily_offline_and_caches() -> None:
    embedder = Embedder()
    assert not embedder.loaded
    vectors = embedder.encode(["teapot", "kettle", "laptop"])
    assert embedder.loaded and os.environ.get("HF_HUB_OFFLINE") == "1"
    assert vectors.shape == (3, 384)
    np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    assert vectors[0] @ vectors[1] > vectors[0] @ vectors[2]
    assert embedder.encode(["teapot"])[0] is not None and "teapot" in embedder._cache


# Grounding by meaning ---------------------------------------------------------------------

@pytest.mark.parametrize("text, obstacle", [
    ("pour the bowl into the pan, avoid the teapot", "kettle"),
    ("pour the bowl into the pan without touching the notebook computer", "laptop"),
])
def test_synonyms_find_the_object_and_weak_matches_are_reported(text: str, obstacle: str) -> None:
    plan = parse(text, KITCHEN)
    assert plan.obstacles == (obstacle,)
    if obstacle == "kettle":  # 'teapot' is a weaker match than 'notebook computer'
        assert any("teapot" in w and "weak match" in w for w in plan.warnings)


def test_skillet_is_the_pan() -> None:
    assert parse("empty the bowl into the skillet", KITCHEN).targets == ("bowl", "pan")


def test_implicit_target_is_filled_with_a_warning() -> None:
    plan = parse("pour the bowl", KITCHEN)
    assert plan.targets == ("bowl", "pan")
    assert plan.warnings == ("the instruction names no pan; using pan, the only pan in the scene",)


def test_errors_from_the_issue() -> None:
    with pytest.raises(ParseError, match=r"^no object matches 'bucket'; the scene has bowl, pan, kettle"):
        parse("pour the bowl into the bucket", KITCHEN)
    with pytest.raises(ParseError, match=r"^no skill matches 'fly to the moon'; skills: pour, bottle_upright"):
        parse("fly to the moon", KITCHEN)


def test_skills_option_limits_the_choice() -> None:
    scene = [obj("drawer", "drawer", "brown", 0.6, 0.0), obj("tape", "tape", "yellow", 0.45, 0.1)]
    assert parse("put the tape in the drawer", scene).skill == "tape_to_drawer"
    with pytest.raises(ParseError, match="no skill matches"):
        parse("put the tape in the drawer", scene, skills=["push_button"])
    with pytest.raises(ParseError, match="unknown skill 'fly'"):
        parse("put the tape in the drawer", scene, skills=["fly"])


def test_spatial_words_use_the_world_frame() -> None:
    bottles = [obj("bottle", "bottle", "red", 0.45, 0.25), obj("bottle_2", "bottle", "green", 0.70, 0.0),
               obj("bottle_3", "bottle", "blue", 0.50, -0.25)]
    pick = lambda text: parse(text, bottles).targets  # noqa: E731
    assert pick("stand up the left bottle") == ("bottle",)       # larger y
    assert pick("stand up the right bottle") == ("bottle_3",)    # smaller y
    assert pick("stand up the far bottle") == ("bottle_2",)      # larger x
    assert pick("stand up the nearest bottle") == ("bottle",)    # closest to the base
    assert pick("stand up the middle bottle") == ("bottle_2",)
    assert pick("stand up the third bottle") == ("bottle_3",)    # counted from the left


def test_parse_is_bounded_on_hostile_input() -> None:
    scene = KITCHEN
    for text in ["avoid " * 160, "the " * 400, "a" * 999, "bowl " * 190 + "pan"]:
        try:
            plan = parse(text, scene)
        except ParseError as exc:
            assert str(exc)
        else:
            assert set(plan.targets) | set(plan.obstacles) <= {o["name"] for o in scene}


# Command line -----------------------------------------------------------------------------

def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "LAN_O3DP_LLM_BASE_URL": ""})


def test_cli_parse_prints_the_plan_or_the_error(tmp_path, capsys, monkeypatch) -> None:
    from tests._cli import run_here

    path = tmp_path / "OBJECTS.json"
    path.write_text(json.dumps(KITCHEN))
    ok = _cli("parse", "tip the bowl into the skillet, keep away from the teapot", "--objects", str(path), "--json")
    assert ok.returncode == 0, ok.stderr  # the entry point itself, in a subprocess
    plan = json.loads(ok.stdout)
    assert plan["skill"] == "pour" and plan["targets"] == ["bowl", "pan"] and plan["obstacles"] == ["kettle"]
    bad = run_here(capsys, monkeypatch, "parse", "pour the bowl into the bucket", "--objects", str(path), "--skills",
                   "pour,brush", "--json", env={"LAN_O3DP_LLM_BASE_URL": ""})
    assert bad.returncode == 2
    assert json.loads(bad.stdout) == {"error": "no object matches 'bucket'; the scene has bowl, pan, kettle, laptop"}


def test_bench_parse_reports_latency(tmp_path, capsys, monkeypatch) -> None:
    from tests._cli import run_here

    cases = {"scenes": {"k": KITCHEN}, "cases": [{"scene": "k", "text": "pour the bowl into the pan"},
                                                  {"scene": "k", "text": "fly to the moon"}]}
    path = tmp_path / "cases.json"
    path.write_text(json.dumps(cases))
    run = run_here(capsys, monkeypatch, "bench", "parse", "--cases", str(path), "--repeat", "2", "--json",
                   env={"LAN_O3DP_LLM_BASE_URL": ""})
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["parses"] == 4 and 0 < result["median_ms"] <= result["p90_ms"] <= result["max_ms"]
