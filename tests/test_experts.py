"""Expert styles and blocked-path scenes: a teleoperator's spread in the scripted demonstrations,
and obstacles that stand where the expert goes with room to go around (sim/experts.py,
sim/blocked_path.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sim import Env
from sim.blocked_path import BLOCK_HEIGHT, check_scene
from sim.experts import STYLES, ExpertStyle
from sim.episode import run_episode, styled_expert


def _lateral_deviation(task: str, style: str, seeds: range) -> np.ndarray:
    """Per seed, how far (m) the grasp point strays sideways from the grasp -> place line while carrying."""
    out = []
    with Env(task, render=False) as env:
        for seed in seeds:
            obs = env.reset(seed)
            start, end = env.task.path_endpoints(env)
            normal = np.array([-(end - start)[1], (end - start)[0]]) / np.linalg.norm(end - start)
            follower = env.make_expert(style=style)
            side = []
            while (action := follower.act(obs)) is not None:
                obs, info = env.step(action)
                if env.robot.grasped_body is not None:
                    side.append(float(np.dot(obs.robot.ee_position[:2] - start, normal)))
                if info.done:
                    break
            out.append(max(side) - min(side))
    return np.array(out)


@pytest.mark.slow
def test_human_style_spreads_the_transfer_and_scripted_does_not():
    seeds = range(1000, 1004)
    scripted = _lateral_deviation("pour", "scripted", seeds)
    human = _lateral_deviation("pour", "human", seeds)
    assert scripted.max() < 0.04, f"the scripted transfer strays {scripted.max():.3f} m sideways"
    assert (human - scripted).max() > 0.04, f"the human style strays at most {(human - scripted).max():.3f} m more"
    assert np.std(human - scripted) > 0.01, "every human-style episode strayed alike"


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pour", "brush"])
def test_human_style_expert_still_succeeds(task):
    with Env(task, render=False) as env:
        results = [run_episode(env, seed, styled_expert("human")).success for seed in range(1000, 1005)]
    # Measured 60/60 on pour and brush (seeds 1000-1059): 4 of 5 leaves room for another CPU.
    assert sum(results) >= 4, f"{task}: the human-style expert solved {sum(results)} of 5 seeds"


def test_styles_refuse_bad_values_with_the_values_named():
    with pytest.raises(ValueError, match="speed"):
        ExpertStyle("bad", speed=(1.2, 0.8))
    with pytest.raises(ValueError, match="probabilities"):
        ExpertStyle("bad", via_probability=1.5)


def test_dart_noise_perturbs_the_executed_action_not_the_label():
    action = np.zeros(10, np.float32)
    rng = np.random.default_rng(0)
    style = STYLES["human"]
    moved = [style.perturb(action, rng) for _ in range(50)]
    assert np.all(action == 0), "perturb changed the expert's own action"
    shifts = np.array([m[:3] for m in moved])
    assert 0 < np.abs(shifts).max() <= style.noise_clip + 1e-6 and np.all(np.array([m[3:] for m in moved]) == 0)


@pytest.mark.slow
def test_blocked_scene_is_touched_by_the_expert_and_cleared_by_its_detour():
    with Env("pour", render=False) as env:
        verdicts = []
        for seed in range(0, 10):  # until the first accepted scene (seeds 1 and 3 of 0-9 were, here)
            verdicts.append(check_scene("pour", seed, "bottle", env=env))
            if verdicts[-1].accepted:
                break
        accepted = [v for v in verdicts if v.accepted]
        assert accepted, [v.reason for v in verdicts]
        v = accepted[0]
        assert v.expert_contact_steps > 0 and v.detour in ("left", "right", "over")
        # The recorded request rebuilds the same obstacle, on the path between the targets.
        env.reset(v.seed, obstacles=[v.request()])
        name = env.names_by_role("obstacle")[0]
        start, end = env.task.path_endpoints(env)
        import pybullet as p

        lo, hi = p.getAABB(env.objects[name].body, physicsClientId=env.cid)
        xy = 0.5 * (np.asarray(lo) + np.asarray(hi))[:2]  # the footprint's centre
        fraction = float(np.dot(xy - start, end - start) / np.dot(end - start, end - start))
        assert 0.3 < fraction < 0.7
        assert np.linalg.norm(xy - (start + fraction * (end - start))) < 0.01
        # Rejections name their reason; none is slid into place.
        assert all(v.reason for v in verdicts if not v.accepted)


def test_low_obstacles_are_stood_up_to_block():
    with Env("pour", render=False) as env:
        v = check_scene("pour", 1, "phone", env=env)
        env.reset(v.seed, obstacles=[v.request()])
        name = env.names_by_role("obstacle")[0]
        import pybullet as p

        lo, hi = p.getAABB(env.objects[name].body, physicsClientId=env.cid)
        assert hi[2] - lo[2] >= BLOCK_HEIGHT - 0.01, f"the phone stands {hi[2] - lo[2]:.3f} m tall"
        centre = 0.5 * (np.asarray(lo) + np.asarray(hi))[:2]
        start, end = env.task.path_endpoints(env)
        d = (end - start) / np.linalg.norm(end - start)
        offset = centre - start
        assert abs(offset[0] * d[1] - offset[1] * d[0]) < 0.005, "the stood-up phone's centre is off the path"


@pytest.mark.slow
def test_sim_blocked_reports_acceptance_per_obstacle(tmp_path):
    out = subprocess.run([sys.executable, "-m", "studio", "sim", "blocked", "--task", "pour", "--obstacles", "bottle",
                          "--seeds", "7:9", "--json"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout)["obstacles"][0]
    assert row["tried"] == 2 and row["accepted"] == len(row["accepted_seeds"])
    assert all(s["reason"] for s in row["scenes"] if not s["accepted"])
    bad = subprocess.run([sys.executable, "-m", "studio", "sim", "blocked", "--task", "bottle_upright", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "transfer" in json.loads(bad.stdout)["error"]
