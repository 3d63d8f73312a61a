"""The carried-object cost (``GuidanceParams.cost = "carried"``): the held object's points
travel with every waypoint, so an obstacle that the object would hit, but the grasp point
clears, is seen by the cost; perception finds the held object from the segmented clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import sim
from policy import GuidanceParams, build_model, closest_obstacle_point
from policy.guidance import body_offsets, carried_offsets, hinge_cost, hinge_cost_grad, rot6d_to_matrix
from sim.rotations import quat_to_rot6d, rot6d_to_matrix as rot6d_to_matrix_np
from studio.closed_loop import ClosedLoop, env_options, held_object
from tests._policy_data import make_episodes, obs_batch, small_config

IDENTITY6 = torch.tensor([1.0, 0, 0, 0, 1, 0])


def test_torch_rot6d_matches_the_simulators_conversion() -> None:
    quats = Rotation.random(5, random_state=0).as_quat()
    r6 = np.stack([quat_to_rot6d(q) for q in quats])
    ours = rot6d_to_matrix(torch.tensor(r6, dtype=torch.float32)).numpy()
    assert np.allclose(ours, rot6d_to_matrix_np(r6), atol=1e-5)


def test_held_points_come_back_where_they_were_at_the_current_pose() -> None:
    ee, quat = np.array([0.5, -0.2, 0.2]), Rotation.from_euler("xyz", [3.0, 0.2, 1.0]).as_quat()
    r6 = quat_to_rot6d(quat).astype(np.float32)
    points = ee + np.random.default_rng(0).normal(0, 0.05, (20, 3))
    local = carried_offsets(points, ee, r6)
    back = ee + body_offsets(torch.tensor(r6)[None, None], torch.tensor(local)[None])[0, 0].numpy()
    assert np.allclose(back, points, atol=1e-5)


def test_an_obstacle_only_the_held_object_reaches_is_costed_and_pushed_away() -> None:
    # The grasp point is 0.25 m from C_ob, outside Q* = 0.05; the held object reaches to 0.02 m.
    pos = torch.tensor([[[0.25, 0.0, 0.0]]])
    c_ob, q, xy = torch.zeros(1, 3), torch.tensor([0.05]), torch.tensor([False])
    held = torch.tensor([[[-0.23, 0.0, 0.0], [-0.1, 0.0, 0.0]]])  # end-effector frame
    body = body_offsets(IDENTITY6.expand(1, 1, 6), held)
    assert hinge_cost(pos, c_ob, q, xy).item() == 0
    assert hinge_cost(pos, c_ob, q, xy, body).item() == pytest.approx(0.03, abs=1e-6)
    g = hinge_cost_grad(pos, c_ob, q, xy, body)
    assert torch.allclose(g[0, 0], torch.tensor([-1.0, 0.0, 0.0]))  # descent moves the object off C_ob
    # Turned half a revolution about z, the object points away from C_ob: nothing to avoid.
    flipped = body_offsets(torch.tensor([-1.0, 0, 0, 0, -1, 0]).expand(1, 1, 6), held)
    assert hinge_cost(pos, c_ob, q, xy, flipped).item() == 0


def test_c_ob_is_the_obstacle_point_nearest_to_the_held_object() -> None:
    obstacle = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    ee = np.zeros(3)
    assert np.allclose(closest_obstacle_point(obstacle, ee), [0.0, 0.6, 0.0])
    held = np.array([[0.8, 0.0, 0.0]])
    assert np.allclose(closest_obstacle_point(obstacle, ee, held), [1.0, 0.0, 0.0])


def test_schema_names_the_costs_it_takes() -> None:
    with pytest.raises(ValueError, match="cost must be one of"):
        GuidanceParams(cost="arm")
    assert GuidanceParams.from_dict({"cost": "carried"}).cost == "carried"
    assert GuidanceParams().cost == "ee"  # the paper's cost unless asked


def test_only_members_with_the_carried_cost_move_for_the_held_object() -> None:
    torch.manual_seed(0)
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    obs = obs_batch(eps, 2)
    base = model.sample(obs, seed=3, guidance=GuidanceParams(mode="none", steps=8)).actions
    # C_ob 0.1 m below a mid waypoint: the grasp point clears Q* = 0.05, the held point does not.
    c_ob = base[0, 8, :3] - np.array([0.0, 0.0, 0.1], np.float32)
    r6 = base[0, 8, 3:9]
    held_world = base[0, 8, :3] - np.array([0.0, 0.0, 0.08], np.float32)
    local = carried_offsets(held_world[None], base[0, 8, :3], r6)
    carried = np.stack([local, local])  # (B, J=1, 3)
    g = GuidanceParams(mode="clean", rho=0.01, q_star=0.05, steps=8)
    out = model.sample(obs, seed=3, guidance=[g, g.replace(cost="carried")], c_ob=c_ob, carried=carried).actions
    assert np.allclose(out[0], base[0], atol=1e-5)  # the ee cost: nothing within Q*
    assert np.abs(out[1] - base[1]).max() > 0.005  # the carried cost pushed
    with pytest.raises(ValueError, match="carried must be finite points"):
        model.sample(obs, seed=3, guidance=g.replace(cost="carried"), c_ob=c_ob, carried=local)
    with pytest.raises(ValueError, match="needs the held object's points"):
        model.sample(obs, seed=3, guidance=g.replace(cost="carried"), c_ob=c_ob)
    nothing_held = model.sample(obs, seed=3, guidance=[g, g.replace(cost="carried")], c_ob=c_ob,
                                carried=np.zeros((2, 0, 3), np.float32)).actions
    assert np.allclose(nothing_held[1], out[0], atol=1e-5)  # J = 0: the end effector's cost alone


@pytest.mark.slow
def test_perception_finds_the_bowl_only_once_the_fingers_hold_it() -> None:
    env = sim.Env("pour", render=True)
    obs = env.reset(2)
    targets = env.task.target_names(env)
    assert held_object(obs, targets)[0] is None  # open fingers, nothing held
    expert = env.make_expert()
    for _ in range(40):
        obs, _ = env.step(expert.act(obs))
        if env.robot.grasped_body is not None:
            break
    for _ in range(10):  # lifted
        obs, _ = env.step(expert.act(obs))
    assert env.robot.grasped_body == env.objects["bowl"].body
    name, points = held_object(obs, targets)
    assert name == "bowl" and 8 <= len(points) <= 64
    bowl = env.object_position("bowl")
    assert np.linalg.norm(points[:, :2] - bowl[:2], axis=1).max() < 0.1  # the bowl's points, not the pan's
    whole = obs.object_points["bowl"][: obs.object_counts["bowl"]]
    assert len(whole) > len(points)  # a sample of the cloud, spread over all of it (not one patch)
    extent = lambda pts: pts.max(axis=0) - pts.min(axis=0)  # noqa: E731
    assert np.all(extent(points)[:2] > 0.8 * extent(whole)[:2])


@pytest.mark.slow
def test_the_closed_loop_records_what_the_carried_cost_followed() -> None:
    from policy import load_model

    model = load_model("studio/checkpoints/pour")
    env = sim.Env("pour", **env_options(model.config))
    g = model.config.guidance.replace(cost="carried", q_star=0.05)
    loop = ClosedLoop(model, [env], guidance=[g], record_history=False)
    loop.reset(2, obstacles=["bottle"])
    held = []
    while not loop.done and loop.control_step < 48:
        if loop.needs_inference:
            inference = loop.infer()
            assert inference.c_ob is not None and inference.guidance[0].cost == "carried"  # the obstacle is seen
            held.append(inference.held[0])
        loop.step()
    assert held[0] is None and "bowl" in held  # nothing before the grasp, the bowl after it


def test_the_policy_wrapper_passes_the_held_points_on() -> None:
    from policy import Policy

    torch.manual_seed(0)
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    step = {"point_cloud": eps[0]["point_cloud"][0], "state": eps[0]["state"][0]}
    ee = step["state"][:3]
    held = ee + np.array([[0.0, 0.0, -0.08]], np.float32)  # a point of the held object
    obstacle = np.stack([ee + [0.06, 0.0, 0.0], held[0] + [0.0, 0.0, -0.02]]).astype(np.float32)  # 6 and 10 cm off
    seen = {}
    sample = model.sample
    model.sample = lambda *a, **kw: seen.update(kw) or sample(*a, **kw)  # what the wrapper hands on
    g = GuidanceParams(mode="clean", rho=0.02, q_star=0.05, steps=4, cost="carried")
    policy = Policy(model, guidance=g, seed=0)
    policy.select_action(step, obstacle_points=obstacle)
    assert np.allclose(policy.last_c_ob, obstacle[0]) and seen["carried"].shape == (1, 0, 3)  # nothing held
    policy = Policy(model, guidance=g, seed=0)
    policy.select_action(step, obstacle_points=obstacle, carried_points=held)
    assert np.allclose(policy.last_c_ob, obstacle[1])  # nearest to the held object
    assert np.allclose(seen["carried"][0], carried_offsets(held, ee, step["state"][3:9]))
