"""A simulation in its own process (sim.remote.EnvProcess): the same scene, the same steps, and
clear errors; the closed loop steps such a side while it steps its own."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from policy import GuidanceParams, PolicyConfig
from sim.remote import EnvProcess
from studio.closed_loop import ClosedLoop
from studio.web.state import untrained_model

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SMALL = {"n_points": 64, "image_size": (64, 64)}
TINY = PolicyConfig(task="pour", unet_preset="micro", n_points=64, encoder_dim=16)


def _action(obs, dx: float) -> np.ndarray:
    return np.concatenate([obs.robot.ee_position + [dx, 0.0, -0.01], obs.robot.ee_rot6d, [0.0]])


def test_a_simulation_in_its_own_process_observes_and_steps_as_one_here() -> None:
    with sim.Env("pour", **SMALL) as here, EnvProcess.like(here) as there:
        a, b = here.reset(4, obstacles=["bottle"]), there.reset(4, obstacles=["bottle"])
        np.testing.assert_array_equal(a.points, b.points)
        assert there.instruction == here.instruction and there.dt == here.dt
        assert there.names_by_role("obstacle") == here.names_by_role("obstacle") == ["bottle"]
        for i in range(6):
            there.step_async(_action(b, 0.02))  # runs there while this process steps its own
            a, info_a = here.step(_action(a, 0.02))
            b, info_b = there.step_wait()
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.points, b.points)
        assert info_a.min_clearance == info_b.min_clearance
        for name in here.objects:  # the mirrored poses are this step's
            np.testing.assert_array_equal(here.object_pose(name)[0], there.object_pose(name)[0])
        assert there.collision_parts == here.collision_parts
        # edits reach the child and come back in the mirror
        there.move_object("bottle", (0.6, 0.2, 0.0))
        np.testing.assert_allclose(there.object_position("bottle")[:2], (0.6, 0.2), atol=1e-6)
        there.set_role("bottle", "distractor")
        assert there.names_by_role("obstacle") == [] and there.objects["bottle"].role == "distractor"


def test_errors_in_the_simulation_process_say_what_was_wrong() -> None:
    with pytest.raises(ValueError, match="n_points must be positive"):
        EnvProcess("pour", n_points=0)
    with pytest.raises(ValueError, match="without a display"):
        EnvProcess("pour", gui=True)
    with EnvProcess("pour", render=False) as env:
        env.reset(0)
        with pytest.raises(ValueError, match="action must have 10 values"):
            env.step(np.zeros(3))
        with pytest.raises(AttributeError, match="obs.robot"):
            env.robot  # noqa: B018 - a pybullet handle has no meaning here
        with pytest.raises(KeyError, match="no object named 'teapot'"):
            env.object_pose("teapot")
        with pytest.raises(ValueError, match="two non-zero, non-parallel columns"):
            env.step(np.zeros(10))
        obs = env.reset(0)
        env.step_async(_action(obs, 0.0))
        with pytest.raises(RuntimeError, match="still running"):
            env.reset(1)
        env.step_wait()
        env.reset(1)  # still serving after its errors
        env.step_async(_action(obs, 0.0))
        env._break()  # as an interrupted receive does: the answers can no longer be matched
        with pytest.raises(RuntimeError, match="is closed"):
            env.reset(1)
    with EnvProcess("pour", render=False) as env:
        env.reset(0)
        env._proc.kill()  # a child that dies says so at the next call
        env._proc.wait()
        with pytest.raises(RuntimeError, match="exited with code"):
            env.reset(2)


def test_the_closed_loop_runs_a_side_in_its_own_process_exactly_as_one_here() -> None:
    g = GuidanceParams(mode="clean", rho=0.05, q_star=0.5, steps=4)
    here = [sim.Env("pour", **SMALL) for _ in range(2)]
    mixed = [sim.Env("pour", **SMALL)]
    mixed.append(EnvProcess.like(mixed[0]))
    here[0].reset(0)
    model = untrained_model(TINY, here[0].robot.state().vector)
    loops = [ClosedLoop(model, envs, guidance=[g, g.replace(mode="none")], seed=3, backend="torch") for envs in (here, mixed)]
    try:
        for loop in loops:
            loop.reset(0, obstacles=["box"])
            loop.run(12)  # two inferences
        for i in range(2):
            np.testing.assert_array_equal(np.asarray(loops[0].sides[i].trail), np.asarray(loops[1].sides[i].trail))
            assert loops[0].sides[i].figures.to_dict() == loops[1].sides[i].figures.to_dict()
    finally:
        for env in here + mixed:
            env.close()


def test_the_studio_runs_its_unguided_side_in_its_own_process_and_edits_reach_it() -> None:
    from studio.web.state import StudioState

    state = StudioState("pour", env_factory=lambda task: sim.Env(task, **SMALL), policy_config=TINY, shipped=False,
                        side_processes=True)
    try:
        here, there = state.loop.envs
        assert isinstance(there, EnvProcess) and not isinstance(here, EnvProcess)
        for _ in range(3):
            state.step_once()
        a, b = state.loop.sides
        assert a.figures.step == b.figures.step == 3
        name = state.add_obstacle("bottle")
        np.testing.assert_allclose(there.object_position(name)[:2], here.object_position(name)[:2], atol=1e-9)
        state.move_object(name, np.array([0.62, 0.18, 0.0]))
        np.testing.assert_allclose(there.object_position(name)[:2], (0.62, 0.18), atol=1e-6)
        before = b.obs.points.copy()
        state.set_camera("front_left")
        np.testing.assert_array_equal(there.camera.world_T_camera, here.camera.world_T_camera)
        np.testing.assert_array_equal(a.obs.points, b.obs.points)  # both observe through the new camera
        assert not np.array_equal(before, b.obs.points)
        frame = state.frame.sides[1]
        assert name in frame.objects, "the scene shows what the other process holds"
        state.reset(2)
        np.testing.assert_array_equal(a.obs.points, b.obs.points)  # the same scene on both
        process = there._proc
        state.set_task("brush")  # the last task's simulation process exits
        assert process.wait(timeout=10) == 0
        assert isinstance(state.loop.envs[1], EnvProcess) and state.loop.envs[1].task.name == "brush"
        state.step_once()
        process = state.loop.envs[1]._proc
    finally:
        state.close()
    assert process.wait(timeout=10) == 0, "closing the studio's state ends its side process"


def test_a_side_that_fails_here_leaves_the_other_process_answered() -> None:
    g = GuidanceParams(mode="none", steps=2)
    envs = [sim.Env("pour", **SMALL)]
    envs.append(EnvProcess.like(envs[0]))
    envs[0].reset(0)
    loop = ClosedLoop(untrained_model(TINY, envs[0].robot.state().vector), envs, guidance=[g, g], seed=1, backend="torch")
    try:
        loop.reset(0)
        loop.step()
        loop.sides[0].queue[0] = np.zeros(10)  # a degenerate rotation: this side's step raises
        with pytest.raises(ValueError, match="non-parallel columns"):
            loop.step()
        loop.reset(3)  # the other side's step was collected: the loop goes on
        assert [f.step for f in loop.run(2)] == [2, 2]
        np.testing.assert_array_equal(loop.sides[0].obs.points, loop.sides[1].obs.points)
    finally:
        for env in envs:
            env.close()
