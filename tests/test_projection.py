"""Mode ``project`` (beyond the paper): the sampled plan moved out of a clearance margin.

What a user would notice: a plan that runs through an obstacle comes back clear of it by the
margin, smoothly and no faster than the policy moved, rotations and gripper untouched; a plan
that is clear is left alone; the held object and the arm count; the detour keeps its side."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy import GuidanceParams, build_model
from policy.projection import Bodies, executed_steps, project, step_limit
from tests._policy_data import make_episodes, obs_batch, small_config

DOWN6 = np.array([1.0, 0, 0, 0, -1, 0])  # the hand pointing down


def straight_plan(y: float = 0.0, n: int = 16, z: float = 0.2) -> np.ndarray:
    plan = np.zeros((n, 10))
    plan[:, 0] = np.linspace(0.3, 0.7, n)
    plan[:, 1] = y
    plan[:, 2] = z
    plan[:, 3:9] = DOWN6
    plan[:, 9] = np.linspace(0, 1, n)
    return plan


def cylinder(x: float = 0.5, y: float = 0.0, radius: float = 0.03, height: float = 0.3) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    zs = np.linspace(0.0, height, 10)
    return np.array([[x + radius * np.cos(a), y + radius * np.sin(a), z] for a in th for z in zs])


def clearance(plan: np.ndarray, cloud: np.ndarray, radius: float = 0.02) -> np.ndarray:
    d = np.linalg.norm(plan[:, None, :3] - cloud[None], axis=-1).min(axis=1)
    return d - radius


def test_a_plan_through_an_obstacle_comes_back_clear_by_the_margin_and_smooth() -> None:
    plan, cloud = straight_plan(y=0.005), cylinder()
    assert clearance(plan, cloud).min() < 0  # it runs through the post
    out = project(plan, cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert clearance(out.actions, cloud)[1:].min() >= 0.04 - 2e-3
    assert out.verified == 8 and out.active
    # only positions move; the held waypoint (before start) stays where it was
    assert np.allclose(out.actions[:, 3:], plan[:, 3:], atol=1e-6)
    assert np.allclose(out.actions[0, :3], plan[0, :3])
    # a smooth detour: no step longer than the policy's (times the allowance), no kink
    steps = np.linalg.norm(np.diff(out.actions[:, :3], axis=0), axis=1)
    assert steps.max() <= step_limit(plan[:, :3]) + 1e-6
    kink = np.linalg.norm(np.diff(out.actions[:, :3], n=2, axis=0), axis=1).max()
    assert kink < 0.02
    # around, not along: the waypoints keep their progress along the path (x), the detour is sideways
    assert np.abs(out.actions[:, 0] - plan[:, 0]).max() < 0.01
    assert np.abs(out.actions[:, 1]).max() > 0.05


def test_the_push_is_proportional_to_the_intrusion() -> None:
    cloud = cylinder()
    shallow = project(straight_plan(y=0.085), cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    deep = project(straight_plan(y=0.06), cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert 0 < shallow.moved < deep.moved
    assert shallow.moved < 0.02  # 1.5 cm missing: no metre-sized jump as a unit-slope push of rho would be


def test_a_clear_plan_is_left_alone() -> None:
    plan = straight_plan(y=0.2)
    out = project(plan, cylinder(), Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert not out.active and out.iterations == 0
    assert np.array_equal(out.actions, plan.astype(np.float32))


def test_the_held_object_and_the_arm_are_kept_clear_too() -> None:
    plan, cloud = straight_plan(y=0.12), cylinder()  # the grasp point clears the post by 7 cm
    assert project(plan, cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8).moved == 0
    # a bowl-like object hanging 10 cm toward -y from the grasp point (end-effector frame, hand down:
    # the frame's y axis is the world's -y)
    held = np.array([[0.0, dy, 0.0] for dy in np.linspace(0.0, 0.1, 11)])
    out = project(plan, cloud, Bodies(held=held), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert out.moved > 0.03 and "grasped" in out.part
    world = out.actions[:, None, :3] + np.einsum("ij,nj->ni", np.stack([DOWN6[:3], DOWN6[3:], np.cross(DOWN6[:3], DOWN6[3:])], 1), held)[None]
    d = np.linalg.norm(world[1:, :, None] - cloud[None, None], axis=-1).min()
    assert d >= 0.04 - 2e-3
    # an arm link sphere reaching 10 cm from the grasp point toward the post, as a forearm would
    arm = np.tile(np.array([[0.0, -0.1, 0.05]]), (16, 1, 1))
    out = project(plan, cloud, Bodies(arm=arm, arm_radius=0.06), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert out.moved > 0.03 and "arm" in out.part


def test_the_part_that_intruded_is_named_for_the_sampled_plan() -> None:
    """Where the sampled plan was inside the margin, ``part_before`` names what was there (the
    held object: the grasp point clears the post by 7 cm), whatever is nearest after the push."""
    plan, cloud = straight_plan(y=0.12), cylinder()
    held = np.array([[0.0, dy, 0.0] for dy in np.linspace(0.0, 0.1, 11)])
    out = project(plan, cloud, Bodies(held=held), margin=0.04, smooth=20.0, start=1, n_execute=8)
    inside = np.flatnonzero(out.before < 0.04)
    assert len(out.part_before) == len(plan) and len(inside) > 0
    assert {out.part_before[i] for i in inside} == {"grasped"}


def test_the_detour_keeps_the_side_it_chose() -> None:
    cloud = cylinder()
    left = project(straight_plan(y=0.01), cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    assert left.side is not None and left.side[1] > 0.9 and left.actions[8, 1] > 0.05  # passes on the left
    # next inference the plan drifts just right of the post's centre: the kept side wins
    kept = project(straight_plan(y=-0.01), cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8,
                   side=left.side)
    assert kept.actions[8, 1] > 0.05
    fresh = project(straight_plan(y=-0.01), cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8,
                    side=left.side, hysteresis=False)
    assert fresh.actions[8, 1] < -0.05


def test_without_smoothing_only_the_intruding_waypoints_move() -> None:
    plan, cloud = straight_plan(y=0.005), cylinder()
    rough = project(plan, cloud, Bodies(), margin=0.04, smooth=0.0, start=1, n_execute=8)
    smooth = project(plan, cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    moved = lambda r: int((np.linalg.norm(r.actions[:, :3] - plan[:, :3], axis=1) > 1e-4).sum())  # noqa: E731
    assert moved(rough) < moved(smooth)


def test_the_correction_starts_from_where_the_robot_was_sent() -> None:
    plan, cloud = straight_plan(y=0.005), cylinder()
    anchor = np.array([0.3, 0.1, 0.2])  # last sent 10 cm left of the plan's own first waypoint
    out = project(plan, cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8, anchor=anchor)
    assert np.allclose(out.actions[0, :3], anchor)
    assert np.linalg.norm(out.actions[1, :3] - anchor) <= step_limit(plan[:, :3]) + 1e-6


def test_unverified_waypoints_shorten_the_executed_horizon() -> None:
    # a post the plan cannot leave in time: it starts inside the margin and the post is wide
    plan, cloud = straight_plan(y=0.0), cylinder(x=0.33, radius=0.05)
    out = project(plan, cloud, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8)
    g = GuidanceParams(mode="project")
    assert executed_steps(8, [g], [out]) == max(min(out.verified, 8), 1)
    assert executed_steps(8, [g.replace(execute=4)], [out]) <= 4
    assert executed_steps(8, [GuidanceParams(mode="none")], [None]) == 8


def test_the_schema_checks_the_project_fields() -> None:
    g = GuidanceParams(mode="project")
    assert g.active and g.projects and not g.guides_step(15, 16)  # no push while denoising
    with pytest.raises(ValueError, match="margin"):
        GuidanceParams(mode="project", margin=0.0)
    with pytest.raises(ValueError, match="smooth"):
        GuidanceParams(smooth=-1.0)
    with pytest.raises(ValueError, match="execute"):
        GuidanceParams(execute=0)
    assert GuidanceParams.from_dict({"mode": "project", "margin": 0.05}).margin == 0.05


def test_a_project_member_is_the_unguided_sample_with_its_positions_moved() -> None:
    torch.manual_seed(0)
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    obs = obs_batch(eps, 2)
    base = model.sample(obs, seed=3, guidance=GuidanceParams(mode="none", steps=8)).actions
    mid = base[0, 8, :3]
    cloud = np.stack([cylinder(x=float(mid[0]), y=float(mid[1]) + 0.01, height=float(mid[2]) + 0.1)[::2]] * 2)
    cloud = cloud[:, :256].astype(np.float32)
    params = [GuidanceParams(mode="none", steps=8), GuidanceParams(mode="project", steps=8, arm=False)]
    out = model.sample(obs, seed=3, guidance=params, c_ob=cloud[:, 0], obstacle_cloud=cloud)
    assert np.allclose(out.actions[0], base[0], atol=1e-5)  # the unguided member is untouched
    assert np.allclose(out.sampled[1], base[1], atol=1e-5)  # the plan before the correction: the same sample
    assert out.projection[0] is None and out.projection[1] is not None and out.projection[1].active
    assert np.allclose(out.actions[1, :, 3:], base[1, :, 3:], atol=1e-5)  # rotations and gripper kept
    assert not np.allclose(out.actions[1, :, :3], base[1, :, :3], atol=1e-3)


def test_a_plan_that_snaps_back_after_a_detour_is_slowed_to_the_policys_speed() -> None:
    plan = straight_plan(y=0.2)  # clear of the post, but the robot was last sent 12 cm to its left
    anchor = np.array([0.3, 0.32, 0.2])
    out = project(plan, cylinder(), Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8, anchor=anchor)
    steps = np.linalg.norm(np.diff(out.actions[:, :3], axis=0), axis=1)
    assert steps.max() <= step_limit(plan[:, :3]) + 1e-6
    assert np.linalg.norm(out.actions[1, :3] - anchor) < 0.04  # no 12 cm jump in one control step


def test_a_plan_that_hovers_beside_an_obstacle_moves_straight_out_not_to_the_kept_side() -> None:
    """Pour holds the bowl over the pan and jitters there; a standing plate beside the pan came
    within the margin while the side kept from the transfer pointed elsewhere. The correction
    then pushed along that side and walked the whole plan 30 cm back over the plate (seen on a
    blocked-path scene). A plan that goes nowhere keeps no side: it moves away from the plate."""
    plate = np.stack(np.meshgrid(np.linspace(0.495, 0.586, 10), np.linspace(0.029, 0.061, 4), np.linspace(0.0, 0.2, 21),
                                 indexing="ij"), -1).reshape(-1, 3)
    n = 16
    plan = np.zeros((n, 10))
    plan[:, 0], plan[:, 2] = 0.51, 0.19
    plan[:, 1] = 0.11 + 0.03 * np.sin(np.arange(n) * 2.1)  # back and forth across 6 cm, toward and away from the plate
    plan[:, 3:9], plan[:, 9] = DOWN6, 1.0
    assert clearance(plan, plate)[1:].min() < 0.01
    out = project(plan, plate, Bodies(), margin=0.04, smooth=20.0, start=1, n_execute=8,
                  side=np.array([-1.0, 0.0, 0.0]), anchor=plan[0, :3])  # the transfer's side: toward -x
    moved = out.actions[:, :3] - plan[:, :3]
    assert clearance(out.actions, plate)[1:].min() >= 0.04 - 2e-3
    assert np.abs(moved[:, 0]).max() < 0.01, "the hovering plan was pushed along the kept side"
    assert moved[:, 1].max() > 0.02 and out.moved < 0.08  # away from the plate (+y), by about the intrusion
