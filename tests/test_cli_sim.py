"""The `lan-o3dp sim ...` contract of docs/design.md, run as a user runs it (subprocess), its
bad-input and help cases in this process (tests/_cli.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio", *args], capture_output=True, text=True, timeout=300)


def test_sim_info_lists_tasks_with_their_objects():
    out = run("sim", "info", "--json")
    assert out.returncode == 0, out.stderr
    tasks = {t["name"]: t for t in json.loads(out.stdout)["tasks"]}
    assert {"pour", "bottle_upright", "tape_to_drawer", "brush"} <= set(tasks)
    assert len(tasks) >= 8
    pour = tasks["pour"]
    assert pour["description"]
    assert {o["category"] for o in pour["objects"]} == {"bowl", "pan"}
    assert all(set(o) == {"name", "category", "color"} for t in tasks.values() for o in t["objects"])


def test_sim_scene_is_an_objects_json_with_instruction():
    out = run("sim", "scene", "--task", "bottle_upright", "--seed", "3", "--perturb", "similar", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["task"] == "bottle_upright" and doc["seed"] == 3
    bottles = [o for o in doc["objects"] if o["category"] == "bottle"]
    assert len(bottles) == 3 and all(len(o["position"]) == 3 for o in bottles)
    target = next(o for o in bottles if o["name"] == "bottle")
    assert target["color"] in doc["instruction"]
    again = json.loads(run("sim", "scene", "--task", "bottle_upright", "--seed", "3", "--perturb", "similar", "--json").stdout)
    assert again == doc  # same seed, same scene


def test_sim_expert_reports_per_seed():
    out = run("sim", "expert", "--task", "push_button", "--seeds", "0:2", "--json")
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert doc["task"] == "push_button"
    assert [r["seed"] for r in doc["results"]] == [0, 1]
    assert all(r["success"] and r["steps"] > 0 for r in doc["results"])


@pytest.mark.parametrize(
    "args, message",
    [
        (("sim", "expert", "--task", "fly", "--json"), "unknown task 'fly'; tasks: pour"),
        (("sim", "expert", "--task", "pour", "--seeds", "5:2", "--json"), "--seeds A:B needs"),
        (("sim", "scene", "--json"), "--task"),
        (("sim", "scene", "--task", "pour", "--seed", "-1", "--json"), "non-negative integer"),
        (("bench", "sim", "--seeds", "0", "--json"), "integer >= 1"),
        (("bench", "studio", "--speed", "-1", "--no-page", "--json"), "--speed must be 0 (as fast as possible)"),
    ],
)
def test_bad_input_exits_2_with_a_json_error(args, message, capsys, monkeypatch):
    from tests._cli import run_here

    out = run_here(capsys, monkeypatch, *args)  # the exit code and JSON are main()'s; the tests above run the entry point
    assert out.returncode == 2
    assert message in json.loads(out.stdout)["error"]


def test_every_command_has_help(capsys, monkeypatch):
    from tests._cli import run_here

    top = run("--help")
    assert top.returncode == 0 and "sim" in top.stdout
    for cmd in (("sim", "info"), ("sim", "scene"), ("sim", "expert"), ("bench", "sim")):
        ran = run_here(capsys, monkeypatch, *cmd, "--help")
        assert ran.returncode == 0 and "usage: lan-o3dp" in ran.stdout, ran


def test_the_help_loads_no_workcell_and_no_policy():
    """Building the parser imported the workcell (open3d, trimesh): `lan-o3dp --help`, and the
    start of every command, took about 5 s. A command loads what it runs."""
    code = ("import sys; from studio.cli import build_parser; build_parser().format_help(); "
            "print(sorted(m for m in ('sim.env', 'open3d', 'trimesh', 'torch', 'policy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"the parser imported {out.stdout.strip()}"
