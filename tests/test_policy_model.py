"""The diffusion policy: shapes, normaliser, windows, sampling contract, training, checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from policy import (
    CheckpointError,
    GuidanceParams,
    LinearNormalizer,
    PolicyConfig,
    WindowSampler,
    build_model,
    closest_obstacle_point,
    load_model,
    load_policy,
    save_checkpoint,
    train,
)
from policy.encoders import DP3Encoder, MLPResidualEncoder, PointNetEncoder, ResNet18Encoder
from policy.unet import ConditionalUnet1D

from tests._policy_data import N, make_episodes, obs_batch, small_config


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("encoder", [MLPResidualEncoder, DP3Encoder, PointNetEncoder])
def test_point_encoders_map_clouds_to_features(encoder) -> None:
    out = encoder(24)(torch.randn(5, N, 3))
    assert out.shape == (5, 24)
    # Permutation invariance: a cloud is a set.
    pts = torch.randn(1, N, 3)
    enc = encoder(8)
    assert torch.allclose(enc(pts), enc(pts[:, torch.randperm(N)]), atol=1e-5)


def test_resnet18_crops_randomly_in_training_and_centrally_in_eval() -> None:
    enc = ResNet18Encoder(16, crop_size=(32, 32))
    images = torch.randint(0, 255, (2, 40, 40, 3), dtype=torch.uint8)
    assert enc.eval()(images).shape == (2, 16)
    assert torch.equal(enc(images), enc(images))
    assert sum(p.numel() for p in enc.parameters()) > 11_000_000  # ResNet-18 size
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    enc.train()
    torch.manual_seed(0)
    crops = {tuple(enc.crop(images.permute(0, 3, 1, 2).float())[0, 0, 0, :3].tolist()) for _ in range(8)}
    assert len(crops) > 1


def test_unet_keeps_the_action_shape_for_every_preset_width() -> None:
    for dims in [(16, 32, 64), (32, 64, 128)]:
        net = ConditionalUnet1D(10, 20, down_dims=dims, step_embed_dim=32)
        out = net(torch.randn(3, 16, 10), torch.tensor([0, 50, 99]), torch.randn(3, 20))
        assert out.shape == (3, 16, 10)


def test_normalizer_round_trip_limits_and_margin() -> None:
    data = np.random.default_rng(0).uniform([-1, 0, 5], [3, 0.5, 5], (200, 3)).astype(np.float32)
    norm = LinearNormalizer.fit(data, margin=0.5)
    x = norm.normalize(torch.as_tensor(data))
    assert x.min(0).values[:2].tolist() == pytest.approx([-1, -1], abs=1e-5)
    assert x.max(0).values[:2].tolist() == pytest.approx([1, 1], abs=1e-5)
    assert torch.allclose(norm.unnormalize(x), torch.as_tensor(data), atol=1e-5)
    assert norm.clip_range == 1.5
    again = LinearNormalizer.from_stats(json.loads(json.dumps(norm.stats())))
    assert torch.allclose(again.normalize(torch.as_tensor(data)), x)


def test_window_sampler_pads_edges_like_diffusion_policy() -> None:
    ep = make_episodes(1, t=20)
    sampler = WindowSampler(ep, visual_key="point_cloud", n_obs_steps=2, horizon=16, n_action_steps=8)
    # starts from -(To-1) to T - Ta + Tx - 1
    assert len(sampler) == 20 - 16 + 8 + 1
    first = sampler.window(0)
    assert np.array_equal(first["action"][0], ep[0]["action"][0])
    assert np.array_equal(first["action"][1], ep[0]["action"][0])  # padded with the first step
    assert np.array_equal(first["state"][1], ep[0]["state"][0])
    last = sampler.window(len(sampler) - 1)
    assert np.array_equal(last["action"][-1], ep[0]["action"][-1])
    assert first["point_cloud"].shape == (2, N, 3)
    aug = WindowSampler(ep, visual_key="point_cloud", n_obs_steps=2, horizon=16, n_action_steps=8,
                        point_jitter=0.01, point_rot_z=0.2)
    moved = aug.window(3, np.random.default_rng(0))["point_cloud"]
    assert not np.allclose(moved, sampler.window(3)["point_cloud"])
    assert np.allclose(moved.mean(axis=(0, 1)), sampler.window(3)["point_cloud"].mean(axis=(0, 1)), atol=0.01)


def test_sample_shapes_history_and_world_units() -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    g = GuidanceParams(mode="clean", rho=0.05, q_star=10.0, scheduler="ddim", steps=8)
    res = model.sample(obs_batch(eps, 3), guidance=g, c_ob=np.zeros(3), seed=[1, 2, 3], return_history=True)
    assert res.actions.shape == (3, 16, 10)
    h = res.history
    assert h.a_k.shape == h.a0.shape == (8, 3, 16, 10)
    assert h.cost.shape == h.guided.shape == (8, 3) and h.guided.all()
    assert h.timesteps.tolist() == sorted(h.timesteps.tolist(), reverse=True)
    assert h.guidance[0]["rho"] == 0.05
    # A_T is unit Gaussian in normalised units; the history is unnormalised.
    a_t = model.action_normalizer.normalize(torch.as_tensor(h.a_k[0]))
    assert 0.5 < float(a_t.std()) < 1.5
    json.dumps(h.to_dict())


@pytest.mark.parametrize("scheduler, steps", [("ddpm", 20), ("ddim", 8)])
def test_guided_and_unguided_members_share_noise(scheduler: str, steps: int) -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    g = GuidanceParams(mode="clean", rho=0.05, q_star=10.0, scheduler=scheduler, steps=steps)
    obs = obs_batch(eps, 3)
    res = model.sample(obs, guidance=[g, g.replace(rho=0.0), None], c_ob=np.zeros(3), seed=7)
    # rho = 0 and "none" equal each other; the guided member moved away.
    assert np.allclose(res.actions[1], res.actions[2], atol=1e-4)
    assert np.abs(res.actions[0] - res.actions[1]).max() > 1e-2
    alone = model.sample(obs_batch(eps, 1), guidance=g.replace(mode="none"), seed=7)
    assert np.allclose(alone.actions[0], res.actions[1], atol=1e-4)
    with pytest.raises(ValueError, match="c_ob"):
        model.sample(obs, guidance=g, seed=1)
    with pytest.raises(ValueError, match="share the scheduler"):
        model.sample(obs_batch(eps, 2), guidance=[g, g.replace(steps=4)], c_ob=np.zeros(3))


def test_guidance_pushes_waypoints_away_from_the_obstacle() -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    obs = obs_batch(eps, 2)
    base = model.sample(obs, seed=3, guidance=GuidanceParams(mode="none", steps=8)).actions
    c_ob = base[0, 8, :3]  # right on the unguided trajectory
    for mode, grad in [("noisy", "exact"), ("clean", "exact"), ("clean", "cheap")]:
        g = GuidanceParams(mode=mode, grad=grad, rho=0.01, q_star=0.05, steps=8)
        guided = model.sample(obs, seed=3, guidance=g, c_ob=c_ob).actions
        before = np.linalg.norm(base[0, :, :3] - c_ob, axis=-1).min()
        after = np.linalg.norm(guided[0, :, :3] - c_ob, axis=-1).min()
        assert after > before + 0.005, (mode, grad, before, after)


@pytest.mark.parametrize("mode, grad", [("noisy", "exact"), ("clean", "exact"), ("clean", "cheap")])
def test_guidance_moves_positions_only(mode: str, grad: str) -> None:
    """Guided on the last step alone, the member differs from its unguided twin in x, y, z and
    nowhere else: the exact gradient once turned the hand (its rotation rows weighed 1/s^2)."""
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    base = model.sample(obs_batch(eps, 1), seed=4, guidance=GuidanceParams(mode="none", steps=8)).actions
    g = GuidanceParams(mode=mode, grad=grad, rho=0.05, q_star=10.0, steps=8, window=1)
    res = model.sample(obs_batch(eps, 2), guidance=[g, None], c_ob=base[0, 8, :3], seed=4).actions
    assert np.abs(res[0, :, :3] - res[1, :, :3]).max() > 1e-3, "guidance did not move the positions"
    assert np.allclose(res[0, :, 3:], res[1, :, 3:], atol=1e-6), np.abs(res[0, :, 3:] - res[1, :, 3:]).max()


def test_training_lowers_the_loss_and_writes_the_run(tmp_path: Path) -> None:
    eps = make_episodes()
    cfg = small_config(task="unit", prediction_type="sample")
    ckpt = train(eps, cfg, tmp_path, epochs=15, batch_size=16, seed=0, progress=False, lr=3e-3, warmup_steps=5)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert len(log) == 15
    assert np.mean([r["loss"] for r in log[-3:]]) < 0.6 * np.mean([r["loss"] for r in log[:2]])
    assert (tmp_path / "loss.png").stat().st_size > 1000
    meta = json.loads((ckpt / "config.json").read_text())
    assert meta["format_version"] == 1 and meta["task"] == "unit" and meta["prediction_type"] == "sample"
    assert set(meta["normalizers"]) == {"action", "state", "points"}


def test_checkpoint_reload_gives_identical_samples(tmp_path: Path) -> None:
    eps = make_episodes()
    model = build_model(eps, small_config(prediction_type="sample")).eval()
    save_checkpoint(model, tmp_path / "ck")
    again = load_model(tmp_path / "ck" / "model.safetensors")
    g = GuidanceParams(mode="clean", rho=0.02, q_star=10.0, steps=8)
    a = model.sample(obs_batch(eps), guidance=g, c_ob=np.zeros(3), seed=5).actions
    b = again.sample(obs_batch(eps), guidance=g, c_ob=np.zeros(3), seed=5).actions
    assert np.array_equal(a, b)
    assert again.config.prediction_type == "sample"


def test_fp16_checkpoint_is_smaller_and_close(tmp_path: Path) -> None:
    model = build_model(make_episodes(), small_config()).eval()
    save_checkpoint(model, tmp_path / "a")
    save_checkpoint(model, tmp_path / "b", fp16=True)
    size = lambda d: (tmp_path / d / "model.safetensors").stat().st_size  # noqa: E731
    assert size("b") < 0.6 * size("a")
    half = load_model(tmp_path / "b")
    assert torch.allclose(half.action_normalizer.half_range, model.action_normalizer.half_range)


def test_loading_broken_checkpoints_names_the_file_and_problem(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "nothing_here")
    model = build_model(make_episodes(), small_config()).eval()
    ck = save_checkpoint(model, tmp_path / "ck")
    weights = ck / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="model.safetensors.*truncated"):
        load_policy(ck)
    weights.write_bytes(data)
    meta = json.loads((ck / "config.json").read_text())
    meta["config"]["unet_preset"] = "tiny"
    (ck / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match"):
        load_policy(ck)
    (ck / "config.json").write_text('{"format_version": 1, "con')
    with pytest.raises(CheckpointError, match="config.json.*not valid JSON"):
        load_policy(ck)
    (ck / "config.json").unlink()
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_policy(ck)


def test_rollout_wrapper_queues_tx_actions_and_refreshes_c_ob(tmp_path: Path) -> None:
    eps = make_episodes()
    ck = save_checkpoint(build_model(eps, small_config()).eval(), tmp_path / "ck")
    policy = load_policy(ck, guidance=GuidanceParams(mode="clean", rho=0.01, steps=4), seed=0)
    policy.reset()
    obstacles = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    step = {"point_cloud": eps[0]["point_cloud"][0], "state": eps[0]["state"][0]}
    first = policy.select_action(step, obstacle_points=obstacles)
    assert first.shape == (10,)
    result = policy.last_result
    assert np.allclose(first, result.actions[0, 1])  # the step of the newest observation
    np.testing.assert_allclose(policy.last_c_ob, closest_obstacle_point(obstacles, step["state"][:3]))
    for _ in range(7):  # the rest of the queue: no new inference
        policy.select_action(step, obstacle_points=obstacles)
        assert policy.last_result is result
    far = dict(step, state=np.full(10, 5.0, dtype=np.float32))
    policy.select_action(far, obstacle_points=obstacles)
    assert policy.last_result is not result
    np.testing.assert_allclose(policy.last_c_ob, [5.0, 5.0, 5.0])
    with pytest.raises(KeyError, match="point_cloud"):
        policy.select_action({"state": step["state"]})


def test_closest_obstacle_point_brute_force_and_kdtree_agree() -> None:
    rng = np.random.default_rng(0)
    ee = np.array([0.1, 0.2, 0.3])
    small = rng.normal(size=(100, 3))
    big = np.concatenate([small, rng.normal(size=(5000, 3)) + 10])
    assert np.allclose(closest_obstacle_point(small, ee), closest_obstacle_point(big, ee))
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        closest_obstacle_point(np.zeros((0, 3)), ee)


@pytest.mark.parametrize("obs_type, encoder, key", [("scene", "dp3_mlp", "scene_point_cloud"),
                                                    ("rgb", "resnet18", "img")])
def test_baseline_observations_train_and_sample(tmp_path: Path, obs_type: str, encoder: str, key: str) -> None:
    eps = make_episodes(2, t=18, scene=obs_type == "scene", rgb=obs_type == "rgb")
    cfg = small_config(obs_type=obs_type, encoder=encoder, image_size=(40, 40), crop_size=(32, 32))
    ck = train(eps, cfg, tmp_path, epochs=1, batch_size=16, progress=False)
    model = load_model(ck)
    out = model.sample(obs_batch(eps, 1, key), guidance=GuidanceParams(mode="none", steps=2), seed=0)
    assert out.actions.shape == (1, 16, 10) and np.isfinite(out.actions).all()


def test_train_rejects_episodes_with_wrong_shapes(tmp_path: Path) -> None:
    eps = make_episodes(1)
    eps[0]["state"] = eps[0]["state"][:, :7]
    with pytest.raises(ValueError, match="episode 0 'state' must have shape"):
        train(eps, small_config(), tmp_path, epochs=1, progress=False)


def test_hinge_gradient_is_unit_inside_q_star_zero_outside_and_flat_in_z_when_xy_only() -> None:
    from policy.guidance import clip_per_waypoint, hinge_cost_grad

    pos = torch.tensor([[[0.03, 0.0, 0.04], [0.5, 0.0, 0.0]]])  # one waypoint inside Q* = 0.1, one far
    c_ob = torch.zeros(1, 3)
    g = hinge_cost_grad(pos, c_ob, torch.tensor([0.1]), torch.tensor([False]))
    assert torch.allclose(g[0, 0].norm(), torch.tensor(1.0)) and torch.equal(g[0, 1], torch.zeros(3))
    assert torch.allclose(g[0, 0], -pos[0, 0] / pos[0, 0].norm())  # descent moves away from C_ob
    g_xy = hinge_cost_grad(pos, c_ob, torch.tensor([0.1]), torch.tensor([True]))
    assert g_xy[0, 0, 2] == 0 and torch.allclose(g_xy[0, 0, :2], torch.tensor([-1.0, 0.0]))
    clipped = clip_per_waypoint(torch.tensor([[[3.0, 4.0], [0.3, 0.4]]]), torch.tensor([1.0]))
    assert torch.allclose(clipped.norm(dim=-1), torch.tensor([[1.0, 0.5]]))


def test_guidance_window_limits_which_steps_move_the_sample() -> None:
    eps = make_episodes()
    model = build_model(eps, small_config()).eval()
    g = GuidanceParams(mode="clean", grad="cheap", rho=0.01, q_star=10.0, steps=8, window=2)
    res = model.sample(obs_batch(eps, 2), guidance=[g, None], c_ob=np.zeros(3), seed=2, return_history=True)
    assert res.history.guided[:, 0].tolist() == [False] * 6 + [True, True]
    # Until the window opens the guided member's trajectory equals the unguided one.
    assert np.allclose(res.history.a_k[6, 0], res.history.a_k[6, 1], atol=1e-5)
    assert not np.allclose(res.actions[0], res.actions[1], atol=1e-3)


def test_a_training_run_cut_short_keeps_its_last_periodic_checkpoint(tmp_path: Path, monkeypatch) -> None:
    from policy import dataset

    eps = make_episodes()
    cfg = small_config(task="unit")
    steps_per_epoch = -(-len(dataset.WindowSampler(eps, visual_key="point_cloud", n_obs_steps=cfg.n_obs_steps,
                                                   horizon=cfg.horizon, n_action_steps=cfg.n_action_steps)) // 16)
    calls = {"n": 0}
    real_batch = dataset.WindowSampler.batch

    def batch_then_die(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 3 * steps_per_epoch:  # killed during the fourth epoch
            raise KeyboardInterrupt
        return real_batch(self, *args, **kwargs)

    monkeypatch.setattr(dataset.WindowSampler, "batch", batch_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(eps, cfg, tmp_path, epochs=6, batch_size=16, progress=False, checkpoint_every=2, fp16_weights=True)
    meta = json.loads((tmp_path / "checkpoint" / "config.json").read_text())
    assert meta["extra"]["training"]["epochs_done"] == 2 and meta["extra"]["training"]["epochs"] == 6
    assert meta["weights_dtype"] == "float16"
    model = load_model(tmp_path / "checkpoint")
    assert model.sample(obs_batch(eps), seed=0).actions.shape == (2, cfg.horizon, cfg.action_dim)


def test_a_continued_run_starts_from_the_checkpoint_and_checks_the_architecture(tmp_path: Path) -> None:
    eps = make_episodes()
    cfg = small_config(task="unit", prediction_type="sample")
    first = train(eps, cfg, tmp_path / "a", epochs=15, batch_size=16, seed=0, progress=False, lr=3e-3, warmup_steps=5)
    train(eps, cfg, tmp_path / "b", epochs=1, batch_size=16, seed=1, progress=False, lr=1e-9, init=first)
    fresh = train(eps, cfg, tmp_path / "c", epochs=1, batch_size=16, seed=1, progress=False, lr=1e-9)
    continued_loss = json.loads((tmp_path / "b" / "log.jsonl").read_text().splitlines()[0])["loss"]
    fresh_loss = json.loads((tmp_path / "c" / "log.jsonl").read_text().splitlines()[0])["loss"]
    assert continued_loss < 0.6 * fresh_loss
    meta = json.loads((tmp_path / "b" / "checkpoint" / "config.json").read_text())
    assert meta["extra"]["training"]["init"] == str(first)
    with pytest.raises(ValueError, match="cannot continue from .*prediction_type='sample'"):
        train(eps, small_config(task="unit", prediction_type="epsilon"), tmp_path / "d", epochs=1, progress=False, init=fresh)


def test_rgb_policy_filters_images_rendered_at_its_render_size_as_training_did() -> None:
    """A policy trained on shrunk images (`train --image-size`) takes the camera's full-size
    images and area-filters them itself: the features match those of images filtered the way
    the training images were, and any third size is refused with both sizes named."""
    from policy.encoders import area_resize

    cfg = small_config(obs_type="rgb", encoder="resnet18", image_size=(24, 24), crop_size=(20, 20),
                       render_size=(48, 48))
    model = build_model(make_episodes(1, t=18, rgb=True), cfg).eval()
    rng = np.random.default_rng(0)
    big = rng.integers(0, 256, size=(1, cfg.n_obs_steps, 48, 48, 3), dtype=np.uint8)
    state = np.zeros((1, cfg.n_obs_steps, cfg.state_dim), np.float32)
    small = area_resize(big[0], (24, 24)).numpy()[None]
    assert small.shape == (1, cfg.n_obs_steps, 24, 24, 3)
    assert np.array_equal(small[0, 0, 0, 0], big[0, 0, :2, :2].reshape(4, 3).mean(0).round().astype(np.uint8))
    with torch.no_grad():
        assert torch.equal(model.encode_obs({"img": big, "state": state}), model.encode_obs({"img": small, "state": state}))
        with pytest.raises(ValueError, match=r"takes 24x24 or 48x48 \(HxW\) images, got 36x36"):
            model.encode_obs({"img": big[:, :, :36, :36], "state": state})
        with pytest.raises(ValueError, match="uint8"):  # float images would be rounded to black
            model.encode_obs({"img": big.astype(np.float32) / 255, "state": state})
    assert PolicyConfig.from_dict(cfg.to_dict()).render_size == (48, 48)
    with pytest.raises(ValueError, match="render_size"):
        small_config(obs_type="rgb", encoder="resnet18", image_size=(24, 24), crop_size=(20, 20), render_size=(16, 16))
