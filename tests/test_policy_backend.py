"""The ONNX Runtime and OpenVINO backends give the same samples as eager torch (within float tolerance),
and the one-graph DDIM loop is taken exactly when no member is guided during denoising."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy import GuidanceParams, InferenceCancelled, build_model
from policy.backends import OnnxDenoiser, make_denoiser
from policy.diffusion import FUSED_LOOP
from tests._policy_data import make_episodes, obs_batch, small_config


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model_and_backend():
    model = build_model(make_episodes(), small_config()).eval()
    return model, OnnxDenoiser(model, threads=1)


def test_onnx_denoiser_matches_the_torch_network(model_and_backend) -> None:
    model, onnx = model_and_backend
    x = torch.randn(3, 16, 10)
    t = torch.tensor([0, 40, 99])
    cond = torch.randn(3, model.config.global_cond_dim)
    with torch.no_grad():
        ref = model.unet(x, t, cond)
    assert torch.allclose(onnx(x, t, cond), ref, atol=1e-4)


@pytest.mark.parametrize("mode, grad, scheduler, steps", [
    ("none", "exact", "ddim", 8), ("clean", "cheap", "ddim", 8), ("noisy", "exact", "ddpm", 20),
    ("clean", "exact", "ddim", 8),
])
def test_onnx_backend_gives_the_same_samples(model_and_backend, mode, grad, scheduler, steps) -> None:
    model, onnx = model_and_backend
    eps = make_episodes()
    g = GuidanceParams(mode=mode, grad=grad, rho=0.02, q_star=10.0, scheduler=scheduler, steps=steps)
    a = model.sample(obs_batch(eps), guidance=g, c_ob=np.zeros(3), seed=[4, 5]).actions
    b = model.sample(obs_batch(eps), guidance=g, c_ob=np.zeros(3), seed=[4, 5], denoiser=onnx).actions
    np.testing.assert_allclose(a, b, atol=1e-4)


def test_unknown_backend_is_refused(model_and_backend) -> None:
    with pytest.raises(ValueError, match="backend must be one of"):
        make_denoiser(model_and_backend[0], "tensorrt")


def test_spinning_is_a_session_setting_that_leaves_the_samples_alone(model_and_backend) -> None:
    model, spinning = model_and_backend  # the default
    quiet = make_denoiser(model, "onnx", threads=1, spinning=False)
    entry = "session.intra_op.allow_spinning"
    assert spinning.session.get_session_options().get_session_config_entry(entry) == "1"
    assert quiet.session.get_session_options().get_session_config_entry(entry) == "0"
    x, t, cond = torch.randn(2, 16, 10), torch.tensor([3, 70]), torch.randn(2, model.config.global_cond_dim)
    assert torch.allclose(quiet(x, t, cond), spinning(x, t, cond), atol=1e-6)


# ----- the whole DDIM loop as one graph -----

@pytest.fixture(scope="module")
def loop_backends(model_and_backend):
    model = model_and_backend[0]
    backends = {"onnx-loop": make_denoiser(model, "onnx-loop", threads=1)}
    try:
        backends["openvino-loop"] = make_denoiser(model, "openvino-loop", threads=1)
    except ImportError:
        pass
    return backends


def _sample(model, guidance, denoiser=None, steps=8, history=True):
    eps = make_episodes()
    c_ob = np.array([0.5, 0.0, 0.1])  # near the trajectory, so the history's costs are not all zero
    return model.sample(obs_batch(eps), guidance=guidance, c_ob=c_ob, seed=[4, 5], denoiser=denoiser,
                        return_history=history, obstacle_cloud=np.tile(c_ob, (2, 4, 1)))


@pytest.mark.parametrize("backend", ["onnx-loop", "openvino-loop"])
@pytest.mark.parametrize("guidance", ["none", "project+none", "rho0"])
def test_one_graph_loop_gives_the_per_step_torch_samples_and_history(model_and_backend, loop_backends,
                                                                     backend, guidance) -> None:
    if backend not in loop_backends:
        pytest.skip("openvino is not installed")
    model = model_and_backend[0]
    g = {"none": GuidanceParams(mode="none", steps=8),
         "project+none": [GuidanceParams(mode="project", steps=8), None],
         "rho0": GuidanceParams(mode="clean", rho=0.0, steps=8)}[guidance]  # rho 0 guides nothing
    ref = _sample(model, g)
    out = _sample(model, g, loop_backends[backend])
    assert out.extra[FUSED_LOOP] and not ref.extra[FUSED_LOOP]
    np.testing.assert_allclose(out.actions, ref.actions, atol=1e-4)
    np.testing.assert_allclose(out.sampled, ref.sampled, atol=1e-4)
    h, r = out.history, ref.history
    np.testing.assert_array_equal(h.timesteps, r.timesteps)
    for name in ("a_k", "a0", "cost"):
        np.testing.assert_allclose(getattr(h, name), getattr(r, name), atol=1e-4, err_msg=name)
    assert h.a_k.shape == (8, 2, 16, 10) and not h.guided.any() and np.isfinite(h.cost).all()


@pytest.mark.parametrize("mode, grad, window", [
    ("noisy", "exact", None), ("clean", "cheap", None), ("clean", "exact", None), ("clean", "cheap", 2),
])
def test_a_member_guided_during_denoising_keeps_the_per_step_path(model_and_backend, loop_backends,
                                                                  mode, grad, window) -> None:
    model = model_and_backend[0]
    g = [GuidanceParams(mode=mode, grad=grad, rho=0.02, q_star=10.0, steps=8, window=window), None]
    ref = _sample(model, g)
    out = _sample(model, g, loop_backends["onnx-loop"])
    assert not out.extra[FUSED_LOOP]
    assert out.history.guided[:, 0].sum() == (window or 8) and not out.history.guided[:, 1].any()
    np.testing.assert_allclose(out.actions, ref.actions, atol=1e-4)


@pytest.mark.parametrize("backend", ["torch", "onnx spinning", "onnx quiet"])
def test_an_exact_member_beside_an_unguided_one_samples_as_each_alone(model_and_backend, backend) -> None:
    """Only the exact-gradient member runs the torch network with a graph; its neighbour in the
    batch runs the backend (torch when the backend's threads spin). Each comes out as it would
    in a batch of its own."""
    model, onnx = model_and_backend
    denoiser = {"torch": None, "onnx spinning": onnx, "onnx quiet": OnnxDenoiser(model, threads=1, spinning=False)}[backend]
    assert denoiser is None or denoiser.spinning is (backend == "onnx spinning")
    eps = make_episodes()
    obs = obs_batch(eps)
    c_ob = np.array([0.5, 0.0, 0.1])
    exact = GuidanceParams(mode="clean", grad="exact", rho=0.02, q_star=10.0, steps=8)
    none = GuidanceParams(mode="none", steps=8)
    both = model.sample(obs, guidance=[exact, none], c_ob=c_ob, seed=[4, 5], denoiser=denoiser)
    for i, (g, seed) in enumerate(((exact, 4), (none, 5))):
        alone = model.sample({k: v[i:i + 1] for k, v in obs.items()}, guidance=g, c_ob=c_ob, seed=seed, denoiser=denoiser)
        np.testing.assert_allclose(both.actions[i], alone.actions[0], atol=1e-4)
    unguided = model.sample(obs, guidance=[none, none], c_ob=c_ob, seed=[4, 5], denoiser=denoiser)
    assert np.abs(both.actions[0] - unguided.actions[0]).max() > 1e-3  # the exact member was pushed
    np.testing.assert_allclose(both.actions[1], unguided.actions[1], atol=1e-4)


def test_ddpm_and_the_per_step_onnx_backend_keep_the_per_step_path(model_and_backend, loop_backends) -> None:
    model, per_step = model_and_backend
    ddpm = GuidanceParams(mode="none", scheduler="ddpm", steps=10)
    ref = _sample(model, ddpm)
    out = _sample(model, ddpm, loop_backends["onnx-loop"])
    assert not out.extra[FUSED_LOOP]
    np.testing.assert_allclose(out.actions, ref.actions, atol=1e-4)
    assert not _sample(model, GuidanceParams(mode="none", steps=8), per_step).extra[FUSED_LOOP]


def test_one_graph_loop_without_history_and_cancelled(model_and_backend, loop_backends) -> None:
    model = model_and_backend[0]
    g = GuidanceParams(mode="none", steps=8)
    out = _sample(model, g, loop_backends["onnx-loop"], history=False)
    assert out.history is None and out.extra[FUSED_LOOP]
    np.testing.assert_allclose(out.actions, _sample(model, g, history=False).actions, atol=1e-4)
    with pytest.raises(InferenceCancelled, match="step 0"):
        model.sample(obs_batch(make_episodes()), guidance=g, seed=1, denoiser=loop_backends["onnx-loop"],
                     cancel=lambda: True)


# ----- bf16 on the shipped policy -----

def test_bf16_plans_stay_within_millimetres_of_f32_on_the_shipped_pour_policy() -> None:
    """openvino-loop-bf16 against the f32 per-step backend: the same unguided DDIM-16 plans from
    real pour observations (three scenes, at rest and mid-reach; four noise seeds each) move by
    at most 5 mm per waypoint (measured on an AVX-512 BF16 CPU: 1.3 mm median, 2.1 mm worst over
    48 plans). On a CPU without bf16 OpenVINO runs f32 and the difference is ~0."""
    pytest.importorskip("openvino")
    from policy import load_model
    from policy.diffusion import POINTS, STATE
    from sim import Env
    from studio.skills import CHECKPOINT_ROOT

    if not (CHECKPOINT_ROOT / "pour" / "model.safetensors").exists():
        pytest.skip("no shipped pour checkpoint")
    model = load_model(CHECKPOINT_ROOT / "pour").eval()
    f32, bf16 = make_denoiser(model, "onnx", threads=1), make_denoiser(model, "openvino-loop-bf16", threads=1)
    g = GuidanceParams(mode="none", scheduler="ddim", steps=16)
    worst = []
    with Env(task="pour") as env:
        for scene in range(3):
            obs = env.reset(seed=scene)
            expert = env.make_expert()
            seen = [obs]
            for _ in range(20):
                obs, _info = env.step(expert.act(obs))
                seen.append(obs)
            for pair in (seen[:2], seen[-2:]):
                batch = {POINTS: np.stack([o.points for o in pair])[None].astype(np.float32),
                         STATE: np.stack([o.state for o in pair])[None].astype(np.float32)}
                for seed in range(4):
                    with torch.no_grad():
                        a = model.sample(batch, guidance=g, seed=seed, denoiser=f32).actions[0]
                        b = model.sample(batch, guidance=g, seed=seed, denoiser=bf16)
                    assert b.extra[FUSED_LOOP]
                    worst.append(float(np.abs(a[:, :3] - b.actions[0][:, :3]).max()))
    assert max(worst) <= 0.005, f"bf16 moved a waypoint by {1000 * max(worst):.2f} mm (bound 5 mm)"


def test_fastest_backend_times_each_candidate_that_builds(model_and_backend, monkeypatch) -> None:
    """The studio's auto: the faster f32 backend by a timed forward; one that does not import or
    whose runtime fails is left out, and with none left the torch network runs."""
    import policy.backends as backends

    model = model_and_backend[0]
    name, timings = backends.fastest_backend(model, batch=2, threads=1, repeats=3)
    assert name in timings and timings[name] == min(timings.values()) and "onnx-loop" in timings
    real = backends.make_denoiser

    def without_openvino(model, backend, **kw):
        if backend.startswith("openvino"):
            raise ImportError("no openvino here")
        return real(model, backend, **kw)

    def broken_openvino(model, backend, **kw):
        if backend.startswith("openvino"):
            raise RuntimeError("this CPU plugin cannot compile the graph")
        return real(model, backend, **kw)

    for replacement in (without_openvino, broken_openvino):
        monkeypatch.setattr(backends, "make_denoiser", replacement)
        assert backends.fastest_backend(model, batch=2, threads=1, repeats=3)[0] == "onnx-loop"
    assert backends.fastest_backend(model, batch=1, repeats=3, candidates=("openvino-loop",)) == ("torch", {})
