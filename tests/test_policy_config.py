"""The guidance schema and the policy config: validation messages and JSON round trips."""

from __future__ import annotations

import json
import math

import pytest

from policy import GuidanceParams, PolicyConfig


def test_guidance_round_trips_through_json() -> None:
    g = GuidanceParams(mode="noisy", rho=0.3, q_star=0.12, xy_only=True, grad="cheap", scheduler="ddpm",
                       steps=100, clip=0.5, window=10, last_step=False, cost="carried")
    assert GuidanceParams.from_dict(json.loads(json.dumps(g.to_dict()))) == g


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"mode": "strong"}, "mode"),
        ({"rho": math.nan}, "rho"),
        ({"rho": -0.1}, "rho"),
        ({"q_star": -1.0}, "q_star"),
        ({"q_star": math.inf}, "q_star"),
        ({"grad": "approx"}, "grad"),
        ({"scheduler": "euler"}, "scheduler"),
        ({"steps": 0}, "steps"),
        ({"clip": 0.0}, "clip"),
        ({"window": 0}, "window"),
    ],
)
def test_guidance_rejects_bad_values_naming_the_field(changes: dict, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        GuidanceParams(**changes)


def test_guidance_from_dict_rejects_unknown_keys_and_accepts_ints() -> None:
    with pytest.raises(ValueError, match="unknown GuidanceParams field"):
        GuidanceParams.from_dict({"mode": "clean", "strength": 2})
    assert GuidanceParams.from_dict({"rho": 1, "q_star": 0}).rho == 1.0


def test_guidance_window_and_last_step_pick_the_guided_steps() -> None:
    g = GuidanceParams(mode="clean", rho=0.1, window=3, last_step=False)
    assert [g.guides_step(i, 10) for i in range(10)] == [False] * 7 + [True, True, False]
    assert not GuidanceParams(mode="clean", rho=0.0).guides_step(0, 10)
    assert not GuidanceParams(mode="none", rho=1.0).active


def test_policy_config_round_trips_and_validates() -> None:
    cfg = PolicyConfig(encoder="dp3_mlp", unet_preset="tiny", guidance=GuidanceParams(rho=0.5), task="pour")
    again = PolicyConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.down_dims == (32, 64, 128)
    with pytest.raises(ValueError, match="rgb"):
        PolicyConfig(obs_type="rgb", encoder="mlp_residual")
    with pytest.raises(ValueError, match="unet_preset"):
        PolicyConfig(unet_preset="huge")
    with pytest.raises(ValueError, match="n_action_steps"):
        PolicyConfig(n_action_steps=20)
