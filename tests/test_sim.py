"""The simulated workcell: geometry, control, tasks, determinism, bad input, scene edits."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import trimesh

import sim
from sim.camera import make_camera
from sim.perception import farthest_point_sample
from sim.robot import Panda
from sim.episode import idle_policy, random_policy, run_episode
from sim.tasks._util import down_quat


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


# Camera and perception -------------------------------------------------------------------


@pytest.mark.parametrize("view", ["front", "front_left", "overhead"])
def test_backprojection_lands_on_known_geometry(client, view):
    half = 0.05
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=client)
    centre = np.array([0.55, 0.05, half])
    body = p.createMultiBody(0, col, vis, basePosition=centre.tolist(), physicsClientId=client)
    cam = make_camera(view, width=240, height=240)
    _, depth, seg = cam.render(client)
    pts = cam.backproject(depth, seg == body)
    assert len(pts) > 500
    # Distance of every point to the cube's surface: a few millimetres at most.
    q = np.abs(pts - centre) - half
    surface_dist = np.abs(np.max(q, axis=1))
    assert np.median(surface_dist) < 0.002
    assert surface_dist.max() < 0.006
    # And projection inverts back-projection, pixel for pixel.
    v, u = np.nonzero((seg == body) & (depth > 0))
    assert np.allclose(cam.project(pts), np.stack([u, v], 1), atol=0.01)


def test_farthest_point_sample_pads_and_counts():
    rng = np.random.default_rng(0)
    many = rng.normal(size=(1000, 3)).astype(np.float32)
    out, count = farthest_point_sample(many, 256)
    assert out.shape == (256, 3) and count == 256
    assert len(np.unique(out, axis=0)) == 256
    few = rng.normal(size=(30, 3)).astype(np.float32)
    out, count = farthest_point_sample(few, 256)
    assert out.shape == (256, 3) and count == 30
    assert len(np.unique(out, axis=0)) == 30  # every real point kept, the rest repeats
    out, count = farthest_point_sample(np.zeros((0, 3), np.float32), 64)
    assert out.shape == (64, 3) and count == 0


def test_object_cloud_has_n_points_and_reports_small_objects():
    env = sim.Env("pick_and_lift", n_points=128)
    obs = env.reset(0)
    assert obs.points.shape == (128, 3)
    # A 5 cm cube at 120x120 covers only tens of pixels: padded, and counted honestly.
    assert 0 < obs.points_count < 128
    assert len(np.unique(obs.points, axis=0)) == obs.points_count
    cube = env.object_position("cube")
    assert np.all(np.linalg.norm(obs.points - cube - [0, 0, 0.025], axis=1) < 0.05)
    # At a higher resolution the same cube fills the cloud with distinct points.
    env_hi = sim.Env("pick_and_lift", n_points=128, image_size=(480, 480))
    obs_hi = env_hi.reset(0)
    assert obs_hi.points_count == 128 and len(np.unique(obs_hi.points, axis=0)) == 128


def test_occluded_target_keeps_last_cloud_with_zero_count():
    env = sim.Env("pick_and_lift")
    obs = env.reset(0)
    before = obs.points.copy()
    cube = env.object_position("cube")
    # A large box between the camera and the cube hides it completely.
    from sim.objects import ObjectSpec

    cam = env.camera.world_T_camera[:3, 3]
    mid = cube + 0.3 * (cam - cube)
    env.add_object(ObjectSpec(name="wall", category="box", color="gray", size={"length": 0.05, "width": 0.4, "height": 0.4}, static=True), (mid[0], mid[1], mid[2] - 0.2))
    obs = env.observe()
    assert obs.object_counts["cube"] == 0 and obs.points_count == 0
    assert np.allclose(obs.points, before)


def test_hidden_obstacle_stays_in_the_guidance_cloud():
    from sim.objects import ObjectSpec

    env = sim.Env("reach_target")
    env.reset(0)
    name = env.add_obstacle("box", at=(0.55, -0.2))
    seen = env.observe().obstacle_points.copy()
    assert len(seen) > 0
    box = env.object_position(name)
    cam = env.camera.world_T_camera[:3, 3]
    mid = box + 0.3 * (cam - box)
    env.add_object(ObjectSpec(name="wall", category="box", color="gray", size={"length": 0.05, "width": 0.4, "height": 0.4}, static=True), (mid[0], mid[1], mid[2] - 0.2))
    obs = env.observe()
    assert obs.object_counts[name] == 0  # the camera cannot see it now
    assert np.array_equal(obs.obstacle_points, seen)  # guidance still can


def test_depth_noise_changes_depth_but_not_geometry_much():
    clean = sim.Env("pour").reset(0)
    noisy = sim.Env("pour", depth_noise=True).reset(0)
    valid = (clean.depth > 0) & (noisy.depth > 0)
    diff = np.abs(clean.depth[valid] - noisy.depth[valid])
    assert diff.mean() > 1e-4  # noise is there
    assert np.median(diff) < 0.01  # and D415-sized
    assert (noisy.depth == 0).sum() > (clean.depth == 0).sum()  # dropouts


# Robot -----------------------------------------------------------------------------------


def test_ik_reaches_reachable_targets_within_5mm(client):
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    robot = Panda(client)
    rng = np.random.default_rng(0)
    for _ in range(6):
        target = np.array([rng.uniform(0.35, 0.65), rng.uniform(-0.25, 0.25), rng.uniform(0.05, 0.35)])
        quat = down_quat(rng.uniform(-1.0, 1.0))
        for _ in range(30):  # 3 s of 10 Hz control, holding the target
            joints, residual = robot.solve_ik(target, quat)
            robot.command_joints(joints)
            for _ in range(24):
                p.stepSimulation(physicsClientId=client)
        reached, _ = robot.tcp_pose()
        assert residual < 0.005
        assert np.linalg.norm(reached - target) < 0.005, (target, reached)


def test_gripper_opening_is_measured(client):
    robot = Panda(client)
    assert robot.gripper_opening() == pytest.approx(0.08, abs=1e-3)
    robot.command_gripper(True)
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    assert robot.gripper_opening() < 0.005


# Tasks -------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", sim.task_names())
def test_expert_succeeds_and_baselines_fail(task):
    env = sim.Env(task, render=False)
    for seed in (0, 1):
        assert run_episode(env, seed).success, f"{task} expert failed on seed {seed}"
        assert not run_episode(env, seed, idle_policy).success, f"{task}: doing nothing succeeded (seed {seed})"
        assert not run_episode(env, seed, random_policy).success, f"{task}: a random walk succeeded (seed {seed})"


@pytest.mark.parametrize("task", sim.task_names())
def test_task_names_its_targets_and_words_an_instruction(task):
    env = sim.Env(task, render=False)
    env.reset(3)
    names = env.task.target_names(env)
    cats = [env.objects[n].spec.category for n in names]
    assert tuple(cats) == env.task.target_categories
    assert all(c in env.instruction for c in cats), (env.instruction, cats)


def test_similar_objects_are_named_by_colour_in_the_instruction():
    env = sim.Env("bottle_upright", render=False)
    env.reset(0, perturb="similar")
    bottles = [n for n, o in env.objects.items() if o.spec.category == "bottle"]
    assert len(bottles) == 3
    target = env.objects["bottle"].spec.color
    assert f"the {target} bottle" in env.instruction
    assert len({env.objects[b].spec.color for b in bottles}) == 3


def test_reset_is_deterministic():
    a, b = sim.Env("pour"), sim.Env("pour")
    oa, ob = a.reset(5, perturb="clutter"), b.reset(5, perturb="clutter")
    assert a.objects_json() == b.objects_json()
    assert np.array_equal(oa.points, ob.points) and np.array_equal(oa.rgb, ob.rgb)
    act = a.make_expert().act(oa)
    sa, _ = a.step(act)
    sb, _ = b.step(act)
    assert np.allclose(sa.state, sb.state) and np.array_equal(sa.points, sb.points)
    a.reset(6, perturb="clutter")  # another seed, another scene
    assert a.objects_json() != b.objects_json()


def test_raw_state_round_trip_replays_identically():
    """Restoring a mid-episode raw state and replaying the same actions reproduces the
    robot, the grasp and the bowl and pan within 2 mm. pybullet's contact cache is not
    part of the state, so the nine spheres rolling in the carried bowl diverge by
    centimetres (measured up to 2.5 cm): they are only required to stay in the bowl."""
    env = sim.Env("pour", render=False)
    obs = env.reset(2)
    expert = env.make_expert()
    for _ in range(25):
        obs, _ = env.step(expert.act(obs))
    saved = env.get_state()
    actions = []
    for _ in range(10):
        a = expert.act(obs)
        actions.append(a)
        obs, _ = env.step(a)
    after = env.get_state()
    positions = {n: env.object_position(n) for n in env.objects}
    env.set_state(saved)
    for a in actions:
        env.step(a)
    assert np.allclose(env.get_state()[:9], after[:9], atol=1e-3)  # robot joints
    assert env.robot.grasped_body == env.objects["bowl"].body
    for name, pos in positions.items():
        tol = 0.002 if name in ("bowl", "pan") else 0.06
        assert np.linalg.norm(env.object_position(name) - pos) < tol, name


def test_scene_description_rebuilds_the_scene():
    env = sim.Env("tape_to_drawer", render=False)
    env.reset(4, obstacles=["kettle"])
    desc = env.scene_description()
    other = sim.Env("tape_to_drawer", render=False)
    other.reset_from_scene(desc)
    assert other.objects_json() == env.objects_json()
    assert other.instruction == env.instruction
    desc["instruction"] = "put the tape in the drawer, mind the kettle"  # as recorded by a user
    assert other.reset_from_scene(desc) is not None and other.instruction == desc["instruction"]


# Bad input ---------------------------------------------------------------------------------


def test_bad_actions_raise_clear_errors():
    env = sim.Env("reach_target", render=False)
    env.reset(0)
    good = env.make_expert().act(None)
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.where(np.arange(10) == 2, np.nan, good))
    with pytest.raises(ValueError, match="NaN or infinity"):
        env.step(np.where(np.arange(10) == 0, np.inf, good))
    with pytest.raises(ValueError, match="10 values"):
        env.step(good[:7])
    far = good.copy()
    far[:3] = [3.0, 0.0, 0.2]
    _, info = env.step(far)
    assert info.clipped


def test_unknown_names_are_reported():
    with pytest.raises(ValueError, match="unknown task 'pours'.*pour"):
        sim.Env("pours")
    with pytest.raises(ValueError, match="unknown camera view"):
        sim.Env("pour", camera="side")
    env = sim.Env("pour", render=False)
    with pytest.raises(ValueError, match="unknown obstacle 'bucket'"):
        env.reset(0, obstacles=["bucket"])
    env.reset(0)
    with pytest.raises(KeyError, match="no object named 'kettle'; the scene has bowl, pan"):
        env.move_object("kettle", (0.5, 0, 0))


def test_object_off_the_table_ends_the_episode_with_a_reason():
    env = sim.Env("pick_and_lift", render=False)
    obs = env.reset(0)
    env.move_object("cube_2", (0.5, 0.0, -0.5))
    _, info = env.step(env.make_expert().act(obs))
    assert info.done and "cube_2 left the table" in info.reason


def test_spilled_content_is_lost_but_the_pour_goes_on():
    """A sphere rolling off the table is spilled, not the end: the task decides success."""
    from sim.tasks.pour import spheres_in

    env = sim.Env("pour", render=False)
    obs = env.reset(0)
    env.move_object("sphere_1", (0.5, 0.0, -0.5))
    expert = env.make_expert()
    obs, info = env.step(expert.act(obs))
    assert not info.done and info.reason is None
    assert env.lost_contents == ["sphere_1"]
    while not info.done:  # the expert still pours the other eight
        action = expert.act(obs)
        if action is None:
            break
        obs, info = env.step(action)
    assert env.lost_contents == ["sphere_1"] and env.object_position("sphere_1")[2] < -1.0
    assert spheres_in(env, "pan") >= 5 and env.task.success(env)


# Obstacles and scene editing ----------------------------------------------------------------


def test_mesh_file_obstacle_loads_moves_and_counts_collisions(tmp_path):
    path = tmp_path / "column.stl"
    trimesh.creation.cylinder(radius=0.04, height=0.6, sections=24).apply_translation([0, 0, 0.3]).export(path)
    env = sim.Env("reach_target")
    obs = env.reset(0)
    name = env.add_obstacle(str(path), at=(0.6, 0.3))
    obs = env.observe()
    assert obs.object_counts[name] > 0 and len(obs.obstacle_points) > 0
    assert np.linalg.norm(env.object_position(name)[:2] - [0.6, 0.3]) < 1e-3
    _, info = env.step(np.concatenate([obs.robot.ee_position, obs.robot.ee_rot6d, [0.0]]))
    assert not info.collision and info.min_clearance > 0.1
    # Move it mid-episode right onto the gripper's path: collisions and clearance follow.
    tcp = obs.robot.ee_position
    env.move_object(name, (tcp[0] + 0.12, tcp[1], 0.0))
    hit, clearance = set(), np.inf
    for k in range(15):
        target = tcp + [0.02 * (k + 1), 0, 0]
        _, info = env.step(np.concatenate([target, obs.robot.ee_rot6d, [0.0]]))
        hit |= set(info.colliding_obstacles)
        clearance = min(clearance, info.min_clearance)
    assert hit == {name} and clearance < 0.005
    assert env.collision_steps > 0
    # Nothing is grasped and the tall column meets the wrist (an arm link) first, above the hand.
    assert env.collision_parts["arm"] > 0 and env.collision_parts["grasped"] == 0
    assert env.collision_phases == {"reach": env.collision_steps, "carry": 0, "after": 0}  # nothing was ever held
    # Removing it clears the obstacle cloud.
    env.remove_object(name)
    assert len(env.observe().obstacle_points) == 0


@pytest.mark.parametrize("task, obstacle, part", [("pour", "kettle", "grasped"), ("tape_to_drawer", "bottle", "gripper")])
def test_collisions_say_which_part_touched_the_obstacle(task, obstacle, part):
    """The scripted expert meets an obstacle placed on its path (seed 0): pour's expert carries
    the bowl by its rim, so the bowl, not the hand, hits the kettle (why an end-effector cost
    needs a Q* of the bowl's reach); tape_to_drawer's fingers brush the bottle on the way."""
    from sim.episode import expert_policy

    env = sim.Env(task, render=False)
    obs = env.reset(0, obstacles=[obstacle])
    act, parts = expert_policy(env), set()
    for _ in range(env.max_steps):
        action = act(obs)
        if action is None:
            break
        obs, info = env.step(action)
        parts |= set(info.colliding_parts)
    counts = env.collision_parts
    assert parts == {part} and counts[part] == env.collision_steps > 0
    assert sum(counts.values()) == counts[part]
    if part == "grasped":  # the bowl touches only while it is carried
        assert env.collision_phases == {"reach": 0, "carry": env.collision_steps, "after": 0}
    assert sum(env.collision_phases.values()) == env.collision_steps
    env.reset(0)  # a new episode starts from zero
    assert env.collision_parts == dict.fromkeys(sim.COLLISION_PARTS, 0)
    assert env.collision_phases == dict.fromkeys(sim.COLLISION_PHASES, 0)
    env.close()


def test_pour_counts_the_spheres_outside_bowl_and_pan():
    env = sim.Env("pour", render=False)
    env.reset(0)
    assert env.task.spilled(env) == 0  # all in the bowl at rest
    sphere = env.names_by_role("content")[0]
    vessels = [env.object_position(v)[:2] for v in ("bowl", "pan")]
    spot = max(([x, y] for x in np.linspace(0.3, 0.7, 9) for y in np.linspace(-0.35, 0.35, 15)),
               key=lambda xy: min(np.hypot(*(np.subtract(xy, v))) for v in vessels))
    env.move_object(sphere, (*spot, 0.01))  # onto the table, away from both vessels
    assert env.task.spilled(env) == 1
    env.close()
    other = sim.Env("reach_target", render=False)
    other.reset(0)
    assert other.task.spilled(other) is None  # no contents, no count
    other.close()


def test_automatic_obstacle_sits_on_the_path_clear_of_targets():
    env = sim.Env("pour", render=False)
    for seed in range(4):
        env.reset(seed, obstacles=["kettle"])
        bowl, pan, kettle = (env.object_position(n)[:2] for n in ("bowl", "pan", "kettle"))
        mid = 0.5 * (bowl + pan)
        assert np.linalg.norm(kettle - mid) < 0.2
        for t in ("bowl", "pan"):
            near = p.getClosestPoints(env.objects["kettle"].body, env.objects[t].body, 0.029, physicsClientId=env.cid)
            assert not near, f"kettle within 3 cm of the {t} (seed {seed})"
    # On the path: the scripted expert, blind to it, hits it on most scenes.
    hits = [run_episode(env, seed, obstacles=["kettle"]).collision_steps > 0 for seed in range(4)]
    assert sum(hits) >= 2


def test_slide_clear_keeps_the_obstacle_off_the_robot_where_slide_does_not() -> None:
    """tape_to_drawer's transfer passes the pedestal: the slide rule leaves the kettle within
    3 cm of the robot in many scenes (touching in some, a contact no plan avoids); slide_clear
    keeps it 3 cm clear of the robot and the targets, or says there is no such place."""
    from sim import ObstacleRequest

    env = sim.Env("tape_to_drawer", render=False)
    near_robot, placed, refused = 0, 0, 0
    for seed in range(8):
        env.reset(seed, obstacles=[ObstacleRequest.parse("kettle")])
        p.performCollisionDetection(physicsClientId=env.cid)
        kettle = env.objects[env.names_by_role("obstacle")[0]].body
        near_robot += bool(p.getClosestPoints(kettle, env.robot.body, 0.029, physicsClientId=env.cid))
        try:
            env.reset(seed, obstacles=[ObstacleRequest.parse("kettle", clear_robot=True)])
        except ValueError as exc:
            assert "the targets and the robot" in str(exc)
            refused += 1
            continue
        placed += 1
        p.performCollisionDetection(physicsClientId=env.cid)
        kettle = env.objects[env.names_by_role("obstacle")[0]].body
        for body in [env.robot.body] + [env.objects[t].body for t in env.task.target_names(env)]:
            assert not p.getClosestPoints(kettle, body, 0.029, physicsClientId=env.cid), f"seed {seed}"
        assert env.scene_description()["obstacles"][0]["clear_robot"] is True
    env.close()
    assert near_robot >= 2 and placed >= 2, (near_robot, placed, refused)


def test_an_obstacle_against_the_fixed_base_is_counted_as_the_base_part() -> None:
    from sim import ObstacleRequest

    env = sim.Env("pour", render=False)
    obs = env.reset(0, obstacles=[ObstacleRequest.parse("box", (0.12, 0.0))])  # against the base, far from the arm
    hold = np.concatenate([obs.robot.ee_position, obs.robot.ee_rot6d, [0.0]])
    _, info = env.step(hold)
    assert info.colliding_parts == ["base"], "the robot's fixed base is its own part: no motion clears it"
    assert env.collision_parts["base"] == 1 and env.collision_parts["arm"] == 0
    env.close()
