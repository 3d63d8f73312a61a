"""Cost guidance on the controlled problem (policy/controlled.py): orderings between modes.

The policy is the shipped controlled-problem checkpoint (``policy/data/controlled``;
regenerate with ``python -m policy.controlled --out policy/data/controlled --steps 5000``).
Each mode runs at its own best ρ from ``lan-o3dp bench guidance``'s sweep on calibration
seeds 0..49; these tests use seeds 5000..5063 (64 samples a row). A clear-rate difference
of 0.3 is about 3.5 standard errors at 64 samples, so the margins below do not flake.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy import GuidanceParams, load_model
from policy.benchmark import SHIPPED_CONTROLLED
from policy.controlled import ControlledProblem, evaluate

SEEDS = list(range(5000, 5064))
PROBLEM = ControlledProblem()
# Best ρ per (scheduler, mode, grad, last_step) from the calibration sweep (docs/policy.md).
RHO = {
    ("ddpm", "noisy", "exact", False): 0.01,
    ("ddpm", "clean", "exact", True): 0.3,
    ("ddpm", "clean", "cheap", True): 0.003,
    ("ddpm", "clean", "cheap", False): 0.003,
    ("ddim", "noisy", "exact", False): 0.03,
    ("ddim", "clean", "exact", True): 0.3,
    ("ddim", "clean", "cheap", True): 0.01,
    ("ddim", "clean", "cheap", False): 0.01,
}
STEPS = {"ddpm": 100, "ddim": 16}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model():
    return load_model(SHIPPED_CONTROLLED)


def run(model, scheduler: str, mode: str, grad: str = "exact", last_step: bool = True) -> dict[str, float]:
    rho = 0.0 if mode == "none" else RHO[(scheduler, mode, grad, last_step)]
    g = GuidanceParams(mode=mode, grad=grad, rho=rho, q_star=PROBLEM.q_star, scheduler=scheduler,
                       steps=STEPS[scheduler], last_step=last_step)
    return evaluate(model, PROBLEM, g, SEEDS, chunk=64)


def test_unguided_samples_mostly_hit_the_obstacle(model) -> None:
    for scheduler in STEPS:
        assert run(model, scheduler, "none")["clear_rate"] <= 0.35


@pytest.mark.parametrize("scheduler", ["ddpm", "ddim"])
@pytest.mark.parametrize("grad", ["exact", "cheap"])
def test_clean_guidance_clears_far_more_often_than_none(model, scheduler: str, grad: str) -> None:
    none = run(model, scheduler, "none")
    clean = run(model, scheduler, "clean", grad)
    assert clean["clear_rate"] >= none["clear_rate"] + 0.3, (none, clean)
    assert clean["mean_min_dist"] > none["mean_min_dist"] + 0.02


@pytest.mark.parametrize("scheduler, margin", [("ddim", 0.3), ("ddpm", 0.15)])
def test_without_the_last_step_clean_clears_more_often_than_noisy(model, scheduler: str, margin: float) -> None:
    """DDIM-16: far more (bench: 0.97 vs 0.13). DDPM-100: more, not far more (bench: 0.99 vs 0.68)."""
    noisy = run(model, scheduler, "noisy", last_step=False)
    clean = run(model, scheduler, "clean", "cheap", last_step=False)
    assert clean["clear_rate"] >= noisy["clear_rate"] + margin, (noisy, clean)


def test_guided_trajectories_still_go_from_start_to_goal(model) -> None:
    g = GuidanceParams(mode="clean", grad="cheap", rho=RHO[("ddim", "clean", "cheap", True)],
                       q_star=PROBLEM.q_star, scheduler="ddim", steps=16)
    obs = PROBLEM.observation(32, model.config.n_obs_steps)
    actions = model.sample(obs, guidance=g, c_ob=PROBLEM.obstacle, seed=SEEDS[:32]).actions
    assert np.abs(np.median(actions[:, 0, 0]) - PROBLEM.start_x) < 0.03
    assert np.abs(np.median(actions[:, -1, 0]) - PROBLEM.end_x) < 0.03
