"""Checkpoints: a directory with ``model.safetensors`` (EMA weights) and ``config.json``.

``config.json`` holds ``format_version``, the :class:`PolicyConfig` (encoder, prediction
type, scheduler, U-Net preset, default guidance, task), the normaliser statistics and the
observation/action spec. Never pickle: weights go through safetensors only. Every load
failure raises :class:`CheckpointError` naming the file and the problem.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


from .config import PolicyConfig
from .diffusion import ACTION, OBS_KEY, STATE, DiffusionPolicyModel
from .normalizer import LinearNormalizer

FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, or does not match the model it describes."""


def save_checkpoint(model: DiffusionPolicyModel, directory: str | Path, *, fp16: bool = False,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write ``model`` into ``directory`` (created); returns the directory.

    Args:
        model: the model to save (pass the EMA copy when training).
        directory: target folder; existing files are replaced.
        fp16: store floating-point tensors as float16 (smaller shipped files).
        extra: more JSON-able metadata (training summary).
    """
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {}
    for name, value in model.state_dict().items():
        value = value.detach().cpu().contiguous()
        if fp16 and value.is_floating_point() and not name.endswith(("centre", "half_range")):
            value = value.half()
        tensors[name] = value
    cfg = model.config
    meta = {
        "format_version": FORMAT_VERSION,
        "config": cfg.to_dict(),
        "normalizers": {
            "action": model.action_normalizer.stats(),
            "state": model.state_normalizer.stats(),
            "points": model.points_normalizer.stats(),
        },
        "spec": {
            "obs": {OBS_KEY[cfg.obs_type]: _visual_shape(cfg), STATE: [cfg.n_obs_steps, cfg.state_dim]},
            ACTION: [cfg.horizon, cfg.action_dim],
            "action_layout": "position(3) rotation6d(6) gripper(1), absolute, world frame",
        },
        "encoder": cfg.encoder,
        "prediction_type": cfg.prediction_type,
        "scheduler": {"train": "ddpm", "beta_schedule": cfg.beta_schedule,
                      "num_train_timesteps": cfg.num_train_timesteps, "clip_sample": cfg.clip_sample},
        "guidance": cfg.guidance.to_dict(),
        "task": cfg.task,
        "weights_dtype": "float16" if fp16 else "float32",
        "extra": extra or {},
    }
    tmp_w, tmp_c = directory / (WEIGHTS_FILE + ".tmp"), directory / (CONFIG_FILE + ".tmp")
    save_file(tensors, str(tmp_w))
    tmp_c.write_text(json.dumps(meta, indent=2))
    tmp_w.replace(directory / WEIGHTS_FILE)
    tmp_c.replace(directory / CONFIG_FILE)
    return directory


def _visual_shape(cfg: PolicyConfig) -> list[int]:
    if cfg.obs_type == "rgb":
        return [cfg.n_obs_steps, *(cfg.render_size or cfg.image_size), 3]  # what the camera gives
    return [cfg.n_obs_steps, cfg.n_points, 3]


def _resolve(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        return path
    if path.name in (WEIGHTS_FILE, CONFIG_FILE):
        return path.parent
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist (give the folder holding {WEIGHTS_FILE} and {CONFIG_FILE})")
    raise CheckpointError(f"{path} is not a checkpoint: give the folder holding {WEIGHTS_FILE} and {CONFIG_FILE}")


def read_checkpoint_config(path: str | Path) -> dict[str, Any]:
    """The parsed ``config.json`` of the checkpoint at ``path`` (folder or one of its files)."""
    cfg_path = _resolve(path) / CONFIG_FILE
    if not cfg_path.is_file():
        raise CheckpointError(f"checkpoint config {cfg_path} is missing")
    try:
        meta = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"checkpoint config {cfg_path} is not valid JSON (truncated?): {exc}") from exc
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint config {cfg_path} has format_version {version!r}; this code reads {FORMAT_VERSION}")
    return meta


def load_model(path: str | Path) -> DiffusionPolicyModel:
    """Rebuild the :class:`DiffusionPolicyModel` saved at ``path``, in eval mode, float32."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    meta = read_checkpoint_config(path)
    directory = _resolve(path)
    cfg_path, w_path = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    try:
        config = PolicyConfig.from_dict(meta["config"])
        norms = {k: LinearNormalizer.from_stats(v) for k, v in meta["normalizers"].items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint config {cfg_path} is invalid: {exc}") from exc
    if not w_path.is_file():
        raise CheckpointError(f"checkpoint weights {w_path} are missing")
    try:
        tensors = load_file(str(w_path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"checkpoint weights {w_path} cannot be read (truncated or not safetensors): {exc}") from exc
    model = DiffusionPolicyModel(
        config, action_normalizer=norms["action"], state_normalizer=norms["state"], points_normalizer=norms["points"]
    )
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = sorted(k for k in set(expected) & set(tensors) if expected[k].shape != tensors[k].shape)
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"checkpoint weights {w_path} do not match the model in {cfg_path}: "
            f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
            f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}, "
            f"wrong shape {[(k, tuple(tensors[k].shape), tuple(expected[k].shape)) for k in wrong[:5]]}"
        )
    model.load_state_dict({k: v.to(expected[k].dtype) for k, v in tensors.items()})
    model.calibrated_rho = calibrated_rho(meta)
    return model.eval()


def calibrated_rho(meta: dict[str, Any]) -> dict[str, float]:
    """Per guidance mode, the rho calibrated for this checkpoint (``{}`` when never calibrated).

    ``lan-o3dp eval calibrate --write`` records it in ``config.json`` under
    ``guidance_calibration``; evaluation uses it for a mode given no ``--rho``.
    """
    table = (meta.get("guidance_calibration") or {}).get("rho") or {}
    return {str(k): float(v) for k, v in table.items()}


def write_guidance_calibration(path: str | Path, calibration: dict[str, Any]) -> Path:
    """Record ``calibration`` (with a ``rho`` table per mode) in the checkpoint's ``config.json``.

    The clean mode's rho, and the guidance settings the calibration ran with (its
    ``guidance`` mapping, e.g. ``q_star``), become the checkpoint's default guidance (what
    evaluation and the studio's guided side start from). The file is replaced atomically;
    the weights are untouched.
    """
    from .config import GuidanceParams

    directory = _resolve(path)
    meta = read_checkpoint_config(directory)
    meta["guidance_calibration"] = calibration
    guidance = dict(meta["config"]["guidance"], **calibration.get("guidance", {}))
    clean = calibration.get("rho", {}).get("clean")
    if clean is not None:
        guidance["rho"] = float(clean)
    meta["config"]["guidance"] = meta["guidance"] = GuidanceParams.from_dict(guidance).to_dict()
    tmp = directory / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2))
    tmp.replace(directory / CONFIG_FILE)
    return directory


def load_policy(path: str | Path, **policy_kwargs: Any) -> "Policy":
    """Load the checkpoint at ``path`` into a rollout :class:`~policy.wrapper.Policy`.

    Raises:
        CheckpointError: missing, truncated or mismatched files, with the file named.
    """
    from .wrapper import Policy

    return Policy(load_model(path), **policy_kwargs)
