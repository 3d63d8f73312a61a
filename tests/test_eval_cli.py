"""`lan-o3dp eval success|avoidance|calibrate|probe`: the JSON contract, per-mode rows, and clear errors.

The checkpoint is an untrained model whose normalisers are fitted to two scripted
reach_target episodes: it exercises the real closed loop (simulator, clouds, batched
guided sampling) in seconds; the success figures themselves are the experiments' job.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import policy
import sim
from policy.train import build_model
from tests._policy_data import reach_target_checkpoint


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> str:
    return reach_target_checkpoint(tmp_path_factory.mktemp("ckpt"))


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studio", "eval", *args], capture_output=True, text=True, timeout=600)


def test_eval_success_reports_every_seeded_episode(checkpoint):
    out = run("success", "--task", "reach_target", "--checkpoint", checkpoint, "--episodes", "2", "--seed", "7",
              "--backend", "onnx-loop", "--json")  # the one-call denoising loop, in a real closed loop
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    assert doc["task"] == "reach_target" and doc["episodes"] == 2 and doc["backend"] == "onnx-loop"
    assert [e["seed"] for e in doc["per_episode"]] == [7, 8]
    assert 0.0 <= doc["success_rate"] <= 1.0
    assert doc["success_rate"] == np.mean([e["success"] for e in doc["per_episode"]])


def test_eval_probe_reports_spread_and_push_survival_per_denoising_step(checkpoint):
    out = run("probe", "--task", "reach_target", "--checkpoint", checkpoint, "--episodes", "1", "--steps-before", "3",
              "--noise-seeds", "4", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    steps = policy.load_model(checkpoint).config.guidance.steps
    assert len(doc["survival"]) == steps and doc["scenes"][0]["seed"] == 0
    # A push after the last step is the output's own displacement: all of it survives.
    assert doc["survival"][-1] == pytest.approx(1.0, abs=1e-3)
    assert doc["spread_mm"] > 0  # an untrained policy's samples differ between noise seeds
    bad = run("probe", "--task", "reach_target", "--checkpoint", checkpoint, "--noise-seeds", "1", "--json")
    assert bad.returncode == 2 and "--noise-seeds" in json.loads(bad.stdout)["error"]


def test_eval_avoidance_gives_one_row_per_mode_on_the_same_scene(checkpoint):
    out = run("avoidance", "--task", "reach_target", "--checkpoint", checkpoint, "--obstacle", "box",
              "--at", "0.5,0.1", "--episodes", "1", "--modes", "none,clean", "--rho", "clean=0.03",
              "--c-ob", "per_waypoint", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    assert doc["obstacle"] == "box" and [r["mode"] for r in doc["results"]] == ["none", "clean"]
    assert doc["results"][1]["guidance"]["rho"] == 0.03 and doc["results"][1]["guidance"]["mode"] == "clean"
    assert doc["results"][1]["guidance"]["c_ob"] == "per_waypoint"
    for r in doc["results"]:
        assert set(r) >= {"episodes", "success", "collision_free", "success_and_collision_free"}
        assert r["success_and_collision_free"] <= min(r["success"], r["collision_free"])
    (none, clean), = doc["per_episode"]  # one seed: both modes ran it, as sides of one loop
    assert none["seed"] == clean["seed"] == 0 and none["steps"] > 0 and clean["steps"] > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (("success", "--task", "reach_target", "--checkpoint", "/nonexistent", "--json"), "/nonexistent"),
        (("avoidance", "--task", "reach_target", "--obstacle", "bucket", "--json"), "unknown obstacle 'bucket'"),
        (("avoidance", "--task", "reach_target", "--obstacle", "box", "--modes", "none,fancy", "--json"), "--modes takes"),
        (("avoidance", "--task", "reach_target", "--obstacle", "box", "--at", "half", "--json"), "--at must be x,y"),
        (("avoidance", "--task", "pour", "--obstacle", "box", "--json"), "trained on task 'reach_target'"),
        (("avoidance", "--task", "reach_target", "--obstacle", "box", "--rho", "clean=-1", "--json"), "rho"),
        (("success", "--task", "reach_target", "--camera", "side", "--json"), "invalid choice: 'side'"),
        (("success", "--task", "reach_target", "--episodes", "0", "--json"), "integer >= 1"),
        (("avoidance", "--task", "reach_target", "--obstacle", "box", "--obstacle-scale", "0", "--json"), "positive number"),
        (("calibrate", "--task", "reach_target", "--modes", "none", "--json"), "guided modes"),
        (("calibrate", "--task", "reach_target", "--rhos", "0.01,x", "--json"), "--rhos"),
        (("calibrate", "--task", "reach_target", "--obstacles", " ,", "--json"), "--obstacles needs at least one"),
    ],
)
def test_eval_bad_input_is_a_clear_error(checkpoint, args, message, capsys, monkeypatch):
    """In this process (a subprocess spends its seconds importing); the exit code and the one
    JSON document are the CLI's, as ``test_the_eval_command_line_reports_bad_input`` checks."""
    from tests._cli import run_here

    if "--checkpoint" not in args:
        args = (*args, "--checkpoint", checkpoint)
    ran = run_here(capsys, monkeypatch, "eval", *args)
    out = ran.stdout
    assert ran.returncode == 2, out
    assert message in json.loads(out)["error"]


def test_the_eval_command_line_reports_bad_input(checkpoint):
    out = run("avoidance", "--task", "reach_target", "--obstacle", "box", "--modes", "none,fancy", "--checkpoint",
              checkpoint, "--json")
    assert out.returncode == 2, out.stderr[-2000:]
    assert "--modes takes" in json.loads(out.stdout)["error"]


def test_calibrate_writes_each_modes_best_rho_and_avoidance_then_uses_it(checkpoint, tmp_path):
    import shutil

    ckpt = shutil.copytree(checkpoint, tmp_path / "checkpoint")
    out = run("calibrate", "--task", "reach_target", "--checkpoint", str(ckpt), "--obstacles", "box", "--episodes", "1",
              "--rhos", "0.02,0.005", "--q-star", "0.2", "--write", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    assert doc["seeds"] == [500] and doc["grid"] == [0.005, 0.02]
    assert set(doc["score"]) == {"noisy@0.005", "noisy@0.02", "clean@0.005", "clean@0.02"}
    for mode in ("noisy", "clean"):  # the best score; ties to collision-free, success, the smaller rho
        def rank(r):
            key = f"{mode}@{r:g}"
            return (doc["score"][key], doc["rates"][key]["collision_free"], doc["rates"][key]["success"], -r)
        assert doc["rho"][mode] == max(doc["grid"], key=rank)
    meta = json.loads((ckpt / "config.json").read_text())
    assert meta["guidance_calibration"]["rho"] == doc["rho"] and meta["config"]["guidance"]["rho"] == doc["rho"]["clean"]
    assert meta["config"]["guidance"]["q_star"] == 0.2  # the setting it was calibrated at becomes the default
    out = run("avoidance", "--task", "reach_target", "--checkpoint", str(ckpt), "--obstacle", "box", "--episodes", "1",
              "--modes", "none,noisy,clean", "--json")
    used = {r["mode"]: r["guidance"] for r in json.loads(out.stdout)["results"]}
    assert used["noisy"]["rho"] == doc["rho"]["noisy"] and used["clean"]["rho"] == doc["rho"]["clean"]
    assert used["clean"]["q_star"] == 0.2


@pytest.mark.parametrize("obs_type", ["scene", "rgb"])
def test_closed_loop_feeds_the_baselines_their_own_observation(obs_type):
    """The DP3 (scene cloud) and DP (image) baselines run through the same closed loop."""
    from studio.closed_loop import ClosedLoop

    env = sim.Env("reach_target", n_points=64, n_scene_points=128, scene_cloud=obs_type == "scene")
    obs = env.reset(1000)
    key = {"scene": "scene_point_cloud", "rgb": "img"}[obs_type]
    visual = obs.scene_points if obs_type == "scene" else obs.rgb
    episode = {key: np.stack([visual] * 4), "state": np.stack([obs.state] * 4),
               "action": np.tile(np.concatenate([obs.state[:9], [0.0]]), (4, 1)).astype(np.float32)}
    config = policy.PolicyConfig(obs_type=obs_type, encoder="resnet18" if obs_type == "rgb" else "dp3_mlp",
                                 unet_preset="micro", n_points=128, task="reach_target")
    model = build_model([episode], config)
    loop = ClosedLoop(model, [env], guidance=[model.config.guidance.replace(mode="none")], record_history=False)
    loop.reset(0)
    loop.run(3)
    assert loop.n_inferences == 1 and loop.figures()[0].step == 3
    env.close()


def test_slide_clear_takes_the_first_scenes_it_can_place_and_lists_the_rest():
    from studio.evaluation import EvalSpec, slide_clear_spec

    spec = EvalSpec(task="tape_to_drawer", checkpoint="unused: placement only")
    placed, seeds, record = slide_clear_spec(spec, "kettle", 0, 3)
    assert len(seeds) == 3 and seeds == sorted(seeds) and record["rule"] == "slide_clear"
    tried = sorted(seeds + [r["seed"] for r in record["rejected"]])
    assert tried == list(range(seeds[-1] + 1)) and record["tried"] == len(tried)  # none skipped silently
    assert all("and the robot" in r["reason"] for r in record["rejected"])
    scenes = dict(placed.scenes)
    assert sorted(scenes) == seeds and all(s["clear_robot"] and s["at"] is not None for s in scenes.values())


@pytest.mark.parametrize("flag, arm", [([], None), (["--arm"], True), (["--no-arm"], False)])
def test_the_arm_check_is_the_checkpoints_unless_a_flag_says_otherwise(flag, arm):
    """Pour's checkpoint turns the arm's spheres off; --arm brings them back (the rows measured
    with them), --no-arm turns them off for any checkpoint, and no flag leaves the checkpoint's."""
    from studio.cli import build_parser
    from studio.cli.eval import _guidance_flags

    args = build_parser().parse_args(["eval", "avoidance", "--task", "pour", "--obstacle", "bottle", *flag])
    assert _guidance_flags(args).get("arm") is arm
