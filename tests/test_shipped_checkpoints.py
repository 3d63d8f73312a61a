"""The shipped policies (studio/checkpoints/<task>/): each loads through the skill registry,
stays within the checkpoint size limit, is what the studio runs by default, and solves its task
on most of a few evaluation scenes. Their avoidance: tests/test_shipped_avoidance.py.

Rates over several scenes with margins, never one replay's outcome: a closed-loop rollout is
chaotic, and float differences between CPUs change single episodes (a fresh clone on an AMD
EPYC failed two seeded replays that passed where they were written). Random weights fail
these rates (tests/test_sim.py shows random actions fail every task; an untrained policy spills
or wanders).
"""

from __future__ import annotations

import json

import pytest

from studio.skills import CHECKPOINT_ROOT
from tests._shipped import SHIPPED, episodes

SUCCESS_SCENES = range(4)  # evaluation seeds (studio/evaluation.py: evaluation starts at 0)


@pytest.mark.parametrize("task", SHIPPED)
def test_shipped_checkpoint_is_small_calibrated_and_trained_on_its_task(task):
    folder = CHECKPOINT_ROOT / task
    assert sum(f.stat().st_size for f in folder.iterdir()) <= 15 * 2**20
    meta = json.loads((folder / "config.json").read_text())
    assert meta["task"] == task and meta["extra"]["training"]["epochs_done"] == meta["extra"]["training"]["epochs"]
    assert set(meta["guidance_calibration"]["rho"]) == {"noisy", "clean"}


@pytest.mark.slow
@pytest.mark.parametrize("task", SHIPPED)
def test_shipped_checkpoint_solves_most_scenes(task):
    records = [r[0] for r in episodes(task, None, ("none",), SUCCESS_SCENES)]
    solved = sum(r["success"] for r in records)
    # Measured 85-100% over 20 episodes (docs/results.md); half of four fails at 85% with p = 0.005.
    assert solved >= len(records) // 2, f"{task}: solved {solved} of {len(records)} scenes: {records}"


@pytest.mark.parametrize("task", SHIPPED)
def test_the_studio_runs_the_shipped_checkpoint_by_default(task):
    from studio.web.app import default_env_factory
    from studio.web.state import StudioState

    state = StudioState(task, env_factory=default_env_factory(n_points=256, image_size=(64, 64)))
    try:
        assert not state.source.untrained and state.source.checkpoint == CHECKPOINT_ROOT / task
        assert state.loop.model.calibrated_rho == json.loads((CHECKPOINT_ROOT / task / "config.json").read_text())[
            "guidance_calibration"]["rho"]
    finally:
        for env in state.loop.envs:
            env.close()
