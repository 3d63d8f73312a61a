"""Per-waypoint obstacle points (``GuidanceParams.c_ob = "per_waypoint"``): every waypoint is
measured against its own nearest obstacle point, so a long obstacle beside the path is seen
along its whole length, not only near the point closest to where the gripper is now."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sim
from policy import GuidanceParams, Policy, build_model
from policy.guidance import (CLOUD_POINTS, hinge_cost, hinge_cost_grad, nearest_obstacle_points,
                             subsample_cloud)
from studio.closed_loop import ClosedLoop, env_options
from tests._policy_data import make_episodes, obs_batch, small_config

# A path along +x at y = 0 and a long obstacle beside it: points along x from 0.40 to 0.60 at y = 0.05.
PATH = torch.stack([torch.linspace(0.30, 0.70, 16), torch.zeros(16), torch.full((16,), 0.2)], dim=-1)[None]
WALL = torch.stack([torch.linspace(0.40, 0.60, 41), torch.full((41,), 0.05), torch.full((41,), 0.2)], dim=-1)[None]
Q = torch.tensor([0.1])
NO = torch.tensor([False])


def test_each_waypoint_takes_its_own_nearest_obstacle_point() -> None:
    near = nearest_obstacle_points(PATH, WALL, NO)[0]  # (16, 3)
    x = PATH[0, :, 0]
    assert torch.allclose(near[:, 0], x.clamp(0.40, 0.60), atol=0.003)  # the wall point level with it
    assert torch.allclose(near[:, 1], torch.full((16,), 0.05))
    # xy only: a point straight above counts as touching
    high = torch.tensor([[[0.5, 0.05, 0.9], [0.5, 0.2, 0.2]]])
    waypoint = torch.tensor([[[0.5, 0.05, 0.2]]])
    assert torch.equal(nearest_obstacle_points(waypoint, high, torch.tensor([True]))[0, 0], high[0, 0])
    assert torch.equal(nearest_obstacle_points(waypoint, high, NO)[0, 0], high[0, 1])


def test_the_nearest_pair_counts_the_held_points_and_matches_brute_force() -> None:
    waypoint, body = torch.zeros(1, 1, 3), torch.tensor([[[[0.3, 0.0, 0.0]]]])  # a held point 0.3 m ahead
    cloud = torch.tensor([[[0.35, 0.0, 0.0], [-0.2, 0.0, 0.0]]])
    assert torch.equal(nearest_obstacle_points(waypoint, cloud, NO)[0, 0], cloud[0, 1])  # gripper alone
    assert torch.equal(nearest_obstacle_points(waypoint, cloud, NO, body)[0, 0], cloud[0, 0])  # the held point's
    gen = torch.Generator().manual_seed(0)
    pos, held = torch.rand(2, 16, 3, generator=gen), torch.rand(2, 16, 5, 3, generator=gen) * 0.1
    cloud = torch.rand(2, 40, 3, generator=gen)
    xy = torch.tensor([False, True])
    got = nearest_obstacle_points(pos, cloud, xy, held)
    query = torch.cat([pos[:, :, None], pos[:, :, None] + held], dim=2)  # (B, Ta, 6, 3)
    for i in range(2):
        scale = torch.tensor([1.0, 1.0, 0.0 if xy[i] else 1.0])
        d = (((query[i][:, :, None] - cloud[i][None, None]) * scale) ** 2).sum(-1)  # (Ta, 6, K)
        want = cloud[i][d.flatten(1).argmin(-1) % 40]
        assert torch.equal(got[i], want)


def test_the_far_end_of_a_long_obstacle_is_costed_only_per_waypoint() -> None:
    once = WALL[:, 0]  # (1, 3): the wall point nearest the gripper at the path's start
    g_once = hinge_cost_grad(PATH, once, Q, NO)[0]
    near = nearest_obstacle_points(PATH, WALL, NO)
    g_each = hinge_cost_grad(PATH, near, Q, NO)[0]
    past = PATH[0, :, 0] > 0.52  # waypoints level with the wall's far half
    assert g_once[past].abs().max() == 0  # 0.1 m from C_ob or more: the once cost ignores them
    assert (g_each[past & (PATH[0, :, 0] < 0.6), 1] > 0).all()  # pushed in -y by descent (gradient +y)
    assert hinge_cost(PATH, near, Q, NO) > hinge_cost(PATH, once, Q, NO)


def test_subsample_keeps_at_most_the_cloud_budget_spread_over_the_cloud() -> None:
    pts = np.stack([np.linspace(0, 1, 1000), np.zeros(1000), np.zeros(1000)], axis=-1)
    sub = subsample_cloud(pts)
    assert sub.shape == (CLOUD_POINTS, 3) and sub[0, 0] == 0 and sub[-1, 0] == 1
    assert subsample_cloud(pts[:10]).shape == (10, 3)
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        subsample_cloud(np.zeros((0, 3)))


def test_sampler_per_waypoint_with_one_point_equals_once_and_needs_its_cloud() -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    obs = obs_batch(eps, 2)
    base = model.sample(obs, seed=3, guidance=GuidanceParams(mode="none", steps=8)).actions
    c_ob = base[0, 8, :3]
    g = GuidanceParams(mode="clean", rho=0.01, q_star=0.05, steps=8)
    once = model.sample(obs, seed=3, guidance=g, c_ob=c_ob).actions
    each = model.sample(obs, seed=3, guidance=g.replace(c_ob="per_waypoint"), c_ob=c_ob,
                        obstacle_cloud=np.broadcast_to(c_ob, (2, 1, 3))).actions
    assert np.allclose(once, each, atol=1e-5)
    # a cloud along the unguided path: per waypoint, the whole path is pushed, not one spot
    along = np.broadcast_to(base[0, :, :3], (2, 16, 3))
    spread = model.sample(obs, seed=3, guidance=g.replace(c_ob="per_waypoint"), c_ob=c_ob, obstacle_cloud=along).actions
    clear = lambda a: np.linalg.norm(a[0, :, None, :3] - base[0, None, :, :3], axis=-1).min(axis=1)  # noqa: E731
    assert (clear(spread) > clear(once) + 1e-4).sum() > (clear(spread) < clear(once) - 1e-4).sum()
    with pytest.raises(ValueError, match="per_waypoint' needs the obstacle points"):
        model.sample(obs, seed=3, guidance=g.replace(c_ob="per_waypoint"), c_ob=c_ob)
    with pytest.raises(ValueError, match=r"obstacle_cloud must be finite points with shape \(2, K, 3\)"):
        model.sample(obs, seed=3, guidance=g.replace(c_ob="per_waypoint"), c_ob=c_ob, obstacle_cloud=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"holds 300 points a member; give at most 256"):
        model.sample(obs, seed=3, guidance=g.replace(c_ob="per_waypoint"), c_ob=c_ob,
                     obstacle_cloud=np.zeros((2, 300, 3)))
    with pytest.raises(ValueError, match="c_ob must be one of"):
        g.replace(c_ob="everywhere")


def test_a_mixed_batch_gives_each_member_what_it_would_get_alone() -> None:
    """The studio's batch: a per-waypoint side beside a once side and an unguided one."""
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    base = model.sample(obs_batch(eps, 1), seed=3, guidance=GuidanceParams(mode="none", steps=8)).actions
    c_ob = base[0, 8, :3]
    g = GuidanceParams(mode="clean", rho=0.01, q_star=0.05, steps=8)
    each = g.replace(c_ob="per_waypoint")
    cloud = np.stack([base[0, :, :3]] * 3)  # along the unguided path; members 1 and 2 never read theirs
    mixed = model.sample(obs_batch(eps, 3), seed=3, guidance=[each, g, None], c_ob=c_ob, obstacle_cloud=cloud).actions
    alone_each = model.sample(obs_batch(eps, 1), seed=3, guidance=each, c_ob=c_ob, obstacle_cloud=cloud[:1]).actions
    alone_once = model.sample(obs_batch(eps, 1), seed=3, guidance=g, c_ob=c_ob).actions
    assert np.allclose(mixed[0], alone_each[0], atol=1e-4) and np.allclose(mixed[1], alone_once[0], atol=1e-4)
    assert np.allclose(mixed[2], base[0], atol=1e-4)
    assert np.abs(mixed[0] - mixed[1]).max() > 1e-3  # the cloud changed the per-waypoint member


def test_policy_wrapper_and_closed_loop_hand_the_obstacle_cloud_to_the_sampler() -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    g = GuidanceParams(mode="clean", rho=0.01, q_star=0.05, steps=4, c_ob="per_waypoint")
    seen = []
    sample = model.sample
    model.sample = lambda *a, **kw: seen.append(kw.get("obstacle_cloud")) or sample(*a, **kw)  # spy
    policy = Policy(model, guidance=g, seed=0)
    step = {"point_cloud": eps[0]["point_cloud"][0], "state": eps[0]["state"][0]}
    wall = np.stack([np.linspace(0.3, 0.7, 600), np.full(600, 0.05), np.full(600, 0.2)], axis=-1)
    assert policy.select_action(step, obstacle_points=wall).shape == (10,)
    assert seen[0].shape == (1, CLOUD_POINTS, 3) and np.allclose(seen[0][0], subsample_cloud(wall))
    seen.clear()
    env = sim.Env("pour", **env_options(model.config))
    loop = ClosedLoop(model, [env], guidance=[g], seed=0)
    loop.reset(0, obstacles=["kettle"])
    kettle = loop.sides[0].obs.obstacle_points  # what the first inference sees
    loop.run(1)
    assert seen and seen[0].shape == (1, min(len(kettle), CLOUD_POINTS), 3)
    assert np.allclose(seen[0][0], subsample_cloud(kettle))  # the kettle's own points, no others
    env.close()
