"""The studio's closed loop (studio.closed_loop.ClosedLoop): two sides in lockstep, one batched policy call."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from policy import GuidanceParams, PolicyConfig
from studio.closed_loop import ClosedLoop
from studio.web.state import untrained_model

TINY = PolicyConfig(task="pour", unet_preset="micro", n_points=64, encoder_dim=16)


def _loop(guidance: list[GuidanceParams]) -> ClosedLoop:
    envs = [sim.Env("pour", n_points=64, image_size=(64, 64)) for _ in guidance]
    envs[0].reset(0)
    model = untrained_model(TINY, envs[0].robot.state().vector)
    loop = ClosedLoop(model, envs, guidance=guidance, seed=3)
    loop.reset(0, obstacles=["box"])
    return loop


def test_guided_and_unguided_sides_run_headless_and_differ_by_guidance_alone() -> None:
    strong = GuidanceParams(mode="clean", rho=0.2, q_star=0.5, steps=4, grad="cheap")
    loop = _loop([strong, strong.replace(mode="none")])
    figures = loop.run(3)
    assert [f.step for f in figures] == [3, 3]
    inf = loop.last_inference
    assert inf is not None and loop.n_inferences == 1
    assert inf.c_ob is not None and inf.c_ob.shape == (2, 3)
    assert [g.mode for g in inf.guidance] == ["clean", "none"]
    hist = inf.result.history
    assert hist is not None and hist.a_k.shape[:2] == (4, 2)
    # Shared noise: both members start from the same A_T; guidance then pulls them apart.
    np.testing.assert_array_equal(hist.a_k[0, 0], hist.a_k[0, 1])
    assert not np.allclose(inf.result.actions[0], inf.result.actions[1])
    assert hist.guided[:, 0].all() and not hist.guided[:, 1].any()
    a, b = (s.obs.robot.ee_position for s in loop.sides)
    assert np.linalg.norm(a - b) > 1e-4, "the guided side must move differently"


def test_at_rho_zero_both_sides_are_identical() -> None:
    off = GuidanceParams(mode="clean", rho=0.0, q_star=0.5, steps=4)
    loop = _loop([off, off.replace(mode="none")])
    loop.run(9)  # crosses one re-planning (Tx = 8)
    assert loop.n_inferences == 2
    inf = loop.last_inference
    # Same A_T, same z, same observations: the members agree up to the float32 rounding of
    # the batched network on this CPU (rows of one batch may round differently, ~1e-7).
    np.testing.assert_allclose(inf.result.actions[0], inf.result.actions[1], atol=1e-5)
    a, b = loop.sides
    np.testing.assert_allclose(a.obs.robot.joint_positions, b.obs.robot.joint_positions, atol=1e-5)
    assert a.figures.to_dict() == b.figures.to_dict()


def test_guidance_change_takes_effect_at_the_next_inference_and_is_recorded() -> None:
    g = GuidanceParams(mode="clean", rho=0.01, steps=4)
    loop = _loop([g, g.replace(mode="none")])
    loop.step()
    loop.set_guidance(0, g.replace(rho=0.05, q_star=0.2))
    assert loop.last_inference.result.history.guidance[0]["rho"] == pytest.approx(0.01)
    loop.run(8)
    hist = loop.last_inference.result.history
    assert loop.n_inferences == 2
    assert hist.guidance[0]["rho"] == pytest.approx(0.05) and hist.guidance[0]["q_star"] == pytest.approx(0.2)


def test_sides_must_agree() -> None:
    envs = [sim.Env("pour", render=False)]
    model = untrained_model(TINY, np.zeros(10, np.float32))
    with pytest.raises(ValueError, match="one guidance per env"):
        ClosedLoop(model, envs, guidance=[GuidanceParams(), GuidanceParams()])


def test_the_loop_refuses_an_env_that_does_not_observe_what_the_model_needs() -> None:
    """A policy trained on 128-point clouds, or on the DP3 scene cloud, says how to build its env."""
    from dataclasses import replace

    from studio.closed_loop import env_options

    env = sim.Env("pour", render=False)  # 256-point object clouds, no scene cloud
    for config, why in ((replace(TINY, n_points=128), "n_points=128"),
                        (replace(TINY, obs_type="scene", encoder="dp3_mlp", n_points=1024), "scene_cloud=True")):
        model = untrained_model(config, np.zeros(10, np.float32))
        with pytest.raises(ValueError, match=why):
            ClosedLoop(model, [env], guidance=[GuidanceParams()])
        fitting = sim.Env("pour", **env_options(config))
        ClosedLoop(model, [fitting], guidance=[GuidanceParams()])  # the env it asks for is accepted
        fitting.close()
    env.close()


def test_an_rgb_policy_trained_on_shrunk_images_asks_for_an_env_at_its_render_size() -> None:
    """`train --image-size` records the camera's size; the loop wants an env rendering at it,
    in sim.Env's (width, height) order, and refuses one with the axes swapped."""
    from dataclasses import replace

    from studio.closed_loop import env_options

    config = replace(TINY, obs_type="rgb", encoder="resnet18", image_size=(24, 32), crop_size=(20, 28),
                     render_size=(48, 64))
    assert env_options(config)["image_size"] == (64, 48)
    model = untrained_model(config, np.zeros(10, np.float32))
    fitting = sim.Env("pour", **env_options(config))
    assert fitting.reset(0).rgb.shape == (48, 64, 3)  # (H, W, 3): what the policy filters to 24x32
    loop = ClosedLoop(model, [fitting], guidance=[GuidanceParams(mode="none", steps=2)], seed=0)
    loop.reset(0)
    assert loop.run(1)[0].step == 1  # the policy took the 48x64 images
    swapped = sim.Env("pour", render=True, image_size=(48, 64))
    with pytest.raises(ValueError, match=r"image_size=\(64, 48\).*\(width, height\)"):
        ClosedLoop(model, [swapped], guidance=[GuidanceParams()])
    fitting.close()
    swapped.close()


def test_a_side_runs_the_same_whatever_side_shares_its_batch() -> None:
    # A project side whose correction is always active runs 2 steps a plan and plans again; the
    # unguided side beside it must still run exactly as it does beside another unguided side.
    none = GuidanceParams(mode="none", steps=4)
    eager = GuidanceParams(mode="project", steps=4, margin=0.3, arm=False, execute=2)
    alone, beside = _loop([none, none]), _loop([none, eager])
    for _ in range(12):
        alone.step()
        beside.step()
    assert beside.n_inferences > alone.n_inferences  # the project side planned more often
    np.testing.assert_array_equal(np.asarray(alone.sides[0].trail), np.asarray(beside.sides[0].trail))
    assert alone.sides[0].figures.to_dict() == beside.sides[0].figures.to_dict()


def test_the_held_object_is_carried_in_the_hand_once_perception_loses_it() -> None:
    from scipy.spatial import cKDTree

    from sim import objects as lib
    from sim.rotations import quat_to_matrix

    env = sim.Env("pour", n_points=64)
    env.reset(3)
    model = untrained_model(TINY, env.robot.state().vector)
    loop = ClosedLoop(model, [env], guidance=[GuidanceParams(mode="project")])
    loop.reset(3, obstacles=["bottle"])
    side = loop.sides[0]
    expert = env.make_expert()
    lifted = 0
    while (action := expert.act(side.obs)) is not None and lifted < 6:
        side.obs, _ = env.step(action)
        loop._see_held(side)
        if env.robot.grasped_body is not None and side.obs.robot.ee_position[2] > 0.12:
            lifted += 1
    assert side.held_name == "bowl", "perception found the bowl in the hand"
    side.obs.object_counts["bowl"] = 0  # the camera loses it (the hand hides it)
    side.obs.object_points["bowl"][:] = 0.0
    name, pts = loop._held(side)
    assert name == "bowl" and len(pts) > 16
    pos, quat = env.object_pose("bowl")
    surface = np.asarray(lib.object_mesh(env.objects["bowl"].spec).sample(2000)) @ quat_to_matrix(quat).T + pos
    # the kept points lie on the bowl where it is now, and spread over it
    assert np.median(cKDTree(surface).query(pts)[0]) < 0.015
    assert np.quantile(cKDTree(pts).query(surface)[0], 0.9) < 0.04


def test_a_cancelled_inference_changes_nothing_and_the_loop_goes_on() -> None:
    from policy import InferenceCancelled

    g = GuidanceParams(mode="clean", rho=0.01, steps=4)
    loop, twin = _loop([g, g.replace(mode="none")]), _loop([g, g.replace(mode="none")])
    loop.cancel = lambda: True
    with pytest.raises(InferenceCancelled):
        loop.step()
    assert loop.control_step == 0 and loop.n_inferences == 0 and loop.needs_inference
    loop.cancel = None
    for _ in range(3):  # the loop goes on exactly as one that was never cancelled
        loop.step()
        twin.step()
    np.testing.assert_array_equal(np.asarray(loop.sides[0].trail), np.asarray(twin.sides[0].trail))


def test_a_reset_cancels_the_running_inference_instead_of_waiting_for_it() -> None:
    import threading

    from studio.web.state import StudioState

    state = StudioState("pour", env_factory=lambda task: sim.Env(task, n_points=64, image_size=(64, 64)),
                        policy_config=TINY, shipped=False)
    state.set_guidance(GuidanceParams(mode="clean", rho=0.01, steps=100, grad="exact", scheduler="ddpm"))
    entered = threading.Event()
    flag = state.loop.cancel

    def cancel() -> bool:  # the sampler asks before every denoising step
        entered.set()
        return flag()

    state.loop.cancel = cancel
    out: list = []
    worker = threading.Thread(target=lambda: out.append(state.step_once()))
    worker.start()
    assert entered.wait(60), "the inference did not start"
    state.reset(5)  # must cancel the 100-step inference in flight, then reset
    worker.join(60)
    assert out == [[]], "the step in flight should have been cancelled"
    assert state.seed == 5 and state.loop.control_step == 0 and state.loop.n_inferences == 0
    assert state.snapshot()["seed"] == 5
    for env in state.loop.envs:
        env.close()


def test_a_guidance_edit_never_waits_for_the_stepping_lock() -> None:
    import threading

    from studio.web.state import StudioState

    state = StudioState("pour", env_factory=lambda task: sim.Env(task, n_points=64, image_size=(64, 64)),
                        policy_config=TINY, shipped=False)
    held, release = threading.Event(), threading.Event()

    def hold_the_lock() -> None:  # as a long inference does
        with state.lock:
            held.set()
            release.wait(60)

    holder = threading.Thread(target=hold_the_lock)
    holder.start()
    assert held.wait(30)
    editor = threading.Thread(target=lambda: state.set_guidance(state.guidance.replace(rho=0.123)))
    editor.start()
    editor.join(30)
    try:
        assert not editor.is_alive(), "the guidance edit waited for the stepping lock"
        assert state.loop.sides[0].guidance.rho == pytest.approx(0.123)
        assert state.snapshot()["sides"][0]["guidance"]["rho"] == pytest.approx(0.123)
    finally:
        release.set()
        holder.join()
        for env in state.loop.envs:
            env.close()


def test_the_onnx_backend_runs_the_same_closed_loop_as_torch() -> None:
    g = GuidanceParams(mode="clean", rho=0.05, q_star=0.5, steps=4)
    envs = {b: [sim.Env("pour", n_points=64, image_size=(64, 64)) for _ in range(2)] for b in ("torch", "onnx")}
    envs["torch"][0].reset(0)
    model = untrained_model(TINY, envs["torch"][0].robot.state().vector)
    loops = {b: ClosedLoop(model, envs[b], guidance=[g, g.replace(mode="none")], seed=3, backend=b) for b in envs}
    assert loops["onnx"].backend == "onnx" and loops["torch"].backend == "torch"
    for loop in loops.values():
        loop.reset(0, obstacles=["box"])
        loop.run(9)  # two inferences
    a, b = (loops[k].last_inference.result.actions for k in ("torch", "onnx"))
    np.testing.assert_allclose(a, b, atol=1e-4)  # float tolerance: the same plans
    for i in range(2):
        np.testing.assert_allclose(np.asarray(loops["torch"].sides[i].trail), np.asarray(loops["onnx"].sides[i].trail),
                                   atol=1e-3)
    with pytest.raises(ValueError, match="backend must be"):
        ClosedLoop(model, envs["torch"], guidance=[g, g], backend="tensorrt")
