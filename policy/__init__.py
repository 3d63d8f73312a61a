"""Object-centric diffusion policy with cost-guided sampling (Lan-o3dp, Li, Feng et al.).

Works on arrays and tensors only (no simulator, no store files). Public API:

- :class:`PolicyConfig`, :class:`GuidanceParams`: configuration and the one guidance schema.
- :func:`train`: episodes (mappings of arrays) -> checkpoint folder, with log and loss plot.
- :func:`load_policy` -> :class:`Policy` (rollout wrapper: ``reset``, ``select_action``);
  :func:`load_model` -> :class:`DiffusionPolicyModel` (``compute_loss``, batched ``sample``
  with per-member guidance and :class:`SampleHistory`).
- :func:`closest_obstacle_point`, :func:`hinge_cost`: the paper's C_ob and cost D.
- :class:`OnnxDenoiser`: the faster CPU inference backend (ONNX Runtime).
"""

from .backends import BACKENDS, OnnxDenoiser, make_denoiser
from .checkpoint import (
    CheckpointError,
    calibrated_rho,
    load_model,
    load_policy,
    read_checkpoint_config,
    save_checkpoint,
    write_guidance_calibration,
)
from .config import GUIDANCE_MODES, UNET_PRESETS, GuidanceParams, PolicyConfig
from .dataset import WindowSampler
from .diffusion import (
    ACTION,
    IMAGE,
    POINTS,
    SCENE_POINTS,
    STATE,
    DiffusionPolicyModel,
    InferenceCancelled,
    SampleHistory,
    SampleResult,
)
from .guidance import closest_obstacle_point, hinge_cost
from .normalizer import LinearNormalizer
from .wrapper import Policy
from .train import build_model, train

__all__ = [
    "ACTION",
    "BACKENDS",
    "OnnxDenoiser",
    "make_denoiser",
    "CheckpointError",
    "DiffusionPolicyModel",
    "GUIDANCE_MODES",
    "GuidanceParams",
    "IMAGE",
    "InferenceCancelled",
    "LinearNormalizer",
    "POINTS",
    "Policy",
    "PolicyConfig",
    "SCENE_POINTS",
    "STATE",
    "SampleHistory",
    "SampleResult",
    "UNET_PRESETS",
    "WindowSampler",
    "build_model",
    "calibrated_rho",
    "closest_obstacle_point",
    "hinge_cost",
    "load_model",
    "load_policy",
    "read_checkpoint_config",
    "save_checkpoint",
    "train",
    "write_guidance_calibration",
]
