"""The shipped policies (studio/checkpoints/<task>/): each loads through the skill registry
and, in one seeded evaluation scene with an obstacle, solves the task with clean guidance and
no collision where the unguided policy hit the obstacle or failed, within the checkpoint size
limit. Random weights
fail these scenes (tests/test_sim.py shows random actions fail every task; an untrained
policy spills or wanders)."""

from __future__ import annotations

import json

import pytest

from studio.skills import CHECKPOINT_ROOT, SKILLS

# task -> (evaluation seed, obstacle, what the unguided member did) of a scene in
# docs/results/<task>_avoid_<obstacle>.json where the clean-guided member succeeded without a
# collision and the unguided one did not: it hit the obstacle ("collides") or failed the task
# ("fails"; on pour no evaluation scene had guidance avoid a hit, see docs/results.md). The test
# replays the evaluation's batch and expects both outcomes again.
SCENES = {
    "pour": (0, "laptop", "fails"),
    "brush": (2, "kettle", "collides"),
    "tape_to_drawer": (7, "bottle", "collides"),
}

SHIPPED = sorted(d.name for d in CHECKPOINT_ROOT.iterdir() if any(d.glob("*.safetensors"))) if CHECKPOINT_ROOT.is_dir() else []


def test_every_shipped_checkpoint_has_a_scene_here_and_a_skill():
    assert set(SHIPPED) == set(SCENES), "add the new checkpoint's evaluation scene to SCENES"
    for task in SHIPPED:
        assert any(s.task == task and s.checkpoint == CHECKPOINT_ROOT / task for s in SKILLS.values())


@pytest.mark.parametrize("task", SHIPPED)
def test_shipped_checkpoint_is_small_calibrated_and_trained_on_its_task(task):
    folder = CHECKPOINT_ROOT / task
    assert sum(f.stat().st_size for f in folder.iterdir()) <= 15 * 2**20
    meta = json.loads((folder / "config.json").read_text())
    assert meta["task"] == task and meta["extra"]["training"]["epochs_done"] == meta["extra"]["training"]["epochs"]
    assert set(meta["guidance_calibration"]["rho"]) == {"noisy", "clean"}


@pytest.mark.parametrize("task", SHIPPED)
def test_shipped_checkpoint_solves_a_guided_scene(task):
    import torch

    from policy import load_model
    from sim import Env, ObstacleRequest
    from studio.evaluation import default_checkpoint, member_guidance
    from studio.rollout import ClosedLoop, env_options

    torch.set_num_threads(1)
    seed, obstacle, unguided_outcome = SCENES[task]
    model = load_model(default_checkpoint(task))
    modes = ["none", "noisy", "clean"]  # the evaluation's batch, so the scene replays as evaluated
    params = member_guidance(model.config.guidance, model.calibrated_rho, modes, [{}] * 3)
    envs = [Env(task, **env_options(model.config)) for _ in modes]
    try:
        loop = ClosedLoop(model, envs, guidance=params, record_history=False)
        loop.reset(seed, obstacles=[ObstacleRequest.parse(obstacle)], noise_seed=seed)
        unguided, _, clean = loop.run(envs[0].max_steps)
    finally:
        for env in envs:
            env.close()
    if unguided_outcome == "collides":
        assert unguided.collisions > 0, f"{task} seed {seed}: the unguided policy no longer meets the {obstacle}"
        assert sum(unguided.collision_parts.values()) > 0, "the contacts are not attributed to any part"
    else:
        assert not unguided.success, f"{task} seed {seed}: the unguided policy now succeeds"
    assert clean.success, f"{task} seed {seed}, clean guidance: {clean.reason or 'ran out of steps'}"
    assert clean.collisions == 0, f"{task} seed {seed}: clean guidance touched the {obstacle} ({clean.collisions} steps)"


@pytest.mark.parametrize("task", SHIPPED)
def test_the_studio_runs_the_shipped_checkpoint_by_default(task):
    from studio.app import default_env_factory
    from studio.state import StudioState

    state = StudioState(task, env_factory=default_env_factory(n_points=256, image_size=(64, 64)))
    try:
        assert not state.source.untrained and state.source.checkpoint == CHECKPOINT_ROOT / task
        assert state.loop.model.calibrated_rho == json.loads((CHECKPOINT_ROOT / task / "config.json").read_text())[
            "guidance_calibration"]["rho"]
    finally:
        for env in state.loop.envs:
            env.close()
