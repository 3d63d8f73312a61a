"""The ONNX Runtime backend gives the same samples as eager torch (within float tolerance)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policy import GuidanceParams, build_model
from policy.backends import OnnxDenoiser, make_denoiser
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
