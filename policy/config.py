"""Configuration of the object-centric diffusion policy and of guided sampling.

Two dataclasses, LeRobot style: :class:`GuidanceParams` is the one guidance schema of
docs/design.md (API, GUI, CLI and checkpoint defaults share it) and :class:`PolicyConfig` holds
everything that shapes the model (observation type, encoder, U-Net preset, horizons,
scheduler). Both validate in ``__post_init__`` and round-trip through ``to_dict`` /
``from_dict`` (plain JSON types), which is how they travel in a checkpoint.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

# none: unguided; noisy: the cost on A_k (MPD, EDMP); clean: on A_0|k (the paper); project: the plan
# sampled unguided, then moved out of a clearance margin (beyond the paper, policy/projection.py).
GUIDANCE_MODES = ("none", "noisy", "clean", "project")
GRAD_KINDS = ("exact", "cheap")
SCHEDULERS = ("ddpm", "ddim")
# What the cost measures against C_ob: "ee", the end-effector's waypoints (the paper); "carried",
# also the points of the object the gripper holds, carried along each waypoint's pose.
COST_KINDS = ("ee", "carried")
# Which obstacle point each waypoint is measured against: "once", one C_ob per inference, the
# point nearest to the current end effector (the paper); "per_waypoint", every waypoint's own
# nearest point of the obstacle cloud, found again at each denoising step.
C_OB_KINDS = ("once", "per_waypoint")
OBS_TYPES = ("points", "scene", "rgb")
ENCODERS = ("mlp_residual", "dp3_mlp", "pointnet", "resnet18")
POINT_ENCODERS = ("mlp_residual", "dp3_mlp", "pointnet")
PREDICTION_TYPES = ("epsilon", "sample")

# U-Net presets: down_dims. "default" runs in real time on a 2-core CPU; the paper-sized
# ones are diffusion_policy's and DP3's, for GPUs.
UNET_PRESETS: dict[str, tuple[int, ...]] = {
    "micro": (16, 32, 64),  # the controlled guidance problem (trains in seconds)
    "tiny": (32, 64, 128),
    "default": (64, 128, 256),
    "dp": (256, 512, 1024),
    "dp3": (512, 1024, 2048),
}

STATE_DIM = 10  # end-effector position (3) + rotation 6-D (6) + gripper opening (1)
ACTION_DIM = 10  # absolute target position (3) + rotation 6-D (6) + gripper command (1)


def _bad_number(x: Any) -> bool:
    return not isinstance(x, (int, float)) or isinstance(x, bool) or math.isnan(x) or math.isinf(x)


def _check_known(cls: type, data: Mapping[str, Any]) -> None:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; known fields are {sorted(known)}")


def _spec(default: Any, kind: str, *, choices: tuple[str, ...] = (), optional: bool = False, unit: str = "",
          **bounds: float) -> Any:
    """A GuidanceParams field with its checks as metadata: ``kind`` (number, integer, flag or
    choice), the ``choices``, whether None is allowed, the unit, and bounds in JSON Schema's
    words (``ge``, ``gt``, ``le``). ``__post_init__`` checks from it and the studio's API derives
    its model and OpenAPI bounds from it, so the two cannot drift."""
    return field(default=default, metadata={"kind": kind, "choices": choices, "optional": optional, "unit": unit,
                                            "bounds": bounds})


def _range_words(bounds: Mapping[str, float]) -> str:
    lo = f"[{bounds['ge']:g}" if "ge" in bounds else f"({bounds['gt']:g}" if "gt" in bounds else ""
    hi = f"{bounds['le']:g}]" if "le" in bounds else ""
    if lo and hi:
        return f"in {lo}, {hi}"
    if lo:
        return (">= " if lo[0] == "[" else "> ") + lo[1:]
    return f"<= {hi[:-1]}" if hi else ""


def _field_problem(value: Any, meta: Mapping[str, Any]) -> str | None:
    """What ``value`` must be instead, for a field with the checks ``meta`` (None: it is fine)."""
    kind, bounds = meta["kind"], meta["bounds"]
    if value is None and meta["optional"]:
        return None
    if kind == "choice":
        return None if value in meta["choices"] else f"one of {meta['choices']}"
    if kind == "flag":
        return None if isinstance(value, bool) else "true or false"
    words = ["an integer" if kind == "integer" else "a finite number", _range_words(bounds)]
    if meta["unit"]:
        words.append(f"({meta['unit']})")
    what = " ".join(w for w in words if w) + (" or None" if meta["optional"] else "")
    if kind == "integer" and (not isinstance(value, int) or isinstance(value, bool)):
        return what
    if kind == "number" and _bad_number(value):
        return what
    inside = (value >= bounds.get("ge", -math.inf) and value > bounds.get("gt", -math.inf)
              and value <= bounds.get("le", math.inf))
    return None if inside else what


@dataclass(frozen=True)
class GuidanceParams:
    """Cost guidance of the sampler (paper Algorithms 1 and 2; docs/design.md's schema).

    The cost is ``D = sum_i relu(q_star - ||pos_i - C_ob||)`` over the trajectory's
    waypoint positions in world metres; the step moves each waypoint by ``rho`` metres
    per unit of world-frame gradient (see docs/policy.md). Each field carries its own checks
    (:func:`guidance_field_specs`), which the studio's API schema is derived from.
    """

    # Which trajectory the cost is evaluated on: none, the noisy A_k, or the clean A_0|k.
    mode: str = _spec("clean", "choice", choices=GUIDANCE_MODES)
    # Guidance scale in metres (world-frame displacement per unit gradient per step).
    # Default: the best DDIM-16 clean/cheap value on the controlled problem (docs/policy.md).
    rho: float = _spec(0.01, "number", unit="metres", ge=0.0)
    # Safety distance in metres: waypoints closer than this to C_ob are pushed away.
    q_star: float = _spec(0.10, "number", unit="metres", ge=0.0)
    # Measure distances in the table plane only (x, y), as in the paper's real-robot runs.
    xy_only: bool = _spec(False, "flag")
    # "exact": autograd through the network; "cheap": skip the network's Jacobian.
    grad: str = _spec("cheap", "choice", choices=GRAD_KINDS)
    # Sampler used at inference, and its number of denoising steps.
    scheduler: str = _spec("ddim", "choice", choices=SCHEDULERS)
    steps: int = _spec(16, "integer", ge=1, le=1000)
    # Per-waypoint gradient-norm clip (world units); None = no clipping.
    clip: float | None = _spec(None, "number", optional=True, gt=0.0)
    # Guide only the last `window` denoising steps; None = all steps.
    window: int | None = _spec(None, "integer", optional=True, ge=1)
    # Guide the final denoising step too (False = the paper's "w/o last step" ablation).
    last_step: bool = _spec(True, "flag")
    # "ee": distances from the end-effector's waypoints (the paper's cost); "carried": from the
    # end effector and the held object's cloud, moved rigidly with each waypoint's pose, so
    # Q* becomes a clearance from the object's surface instead of a radius around the grasp.
    cost: str = _spec("ee", "choice", choices=COST_KINDS)
    # "once": one C_ob per inference, nearest to the current end effector (the paper);
    # "per_waypoint": each waypoint's nearest obstacle point, so a trajectory that runs past
    # the far side of a large obstacle is pushed from the side it runs through.
    c_ob: str = _spec("once", "choice", choices=C_OB_KINDS)
    # Mode "project" (beyond the paper): metres every part that moves with the robot (grasp
    # point, held object, arm links) keeps from the obstacle's points after the correction.
    margin: float = _spec(0.04, "number", unit="metres", gt=0.0, le=0.3)
    # Smoothness beta of the correction's metric M = I + beta L^T L (0: waypoint by waypoint).
    smooth: float = _spec(20.0, "number", ge=0.0, le=1000.0)
    # Keep the detour side chosen at the first intrusion between inferences.
    hysteresis: bool = _spec(True, "flag")
    # Check the arm's links too (spheres through inverse kinematics of each waypoint).
    arm: bool = _spec(True, "flag")
    # Executed action steps while a correction is active; None = the policy's own.
    execute: int | None = _spec(None, "integer", optional=True, ge=1, le=64)
    # Measure each obstacle with the volume behind its visible surface (the camera sees only its
    # front), not its visible points alone. Off by default: on 16 blocked scenes it cost more
    # successes (wider detours that pour beside the pan) than the contacts it saved.
    fill: bool = _spec(False, "flag")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            problem = _field_problem(value, f.metadata)
            if problem is not None:
                raise ValueError(f"guidance {f.name} must be {problem}, got {f.name}={value!r}")

    @property
    def active(self) -> bool:
        """Whether this guidance changes anything at all."""
        return self.mode == "project" or (self.mode != "none" and self.rho > 0)

    @property
    def projects(self) -> bool:
        """Whether the sampled plan is corrected after denoising (mode ``project``)."""
        return self.mode == "project"

    def guides_step(self, index: int, n_steps: int) -> bool:
        """Whether denoising step ``index`` (0 = first, ``n_steps - 1`` = final) is guided."""
        if not self.active or self.projects:
            return False
        if index == n_steps - 1 and not self.last_step:
            return False
        return self.window is None or index >= n_steps - self.window

    def replace(self, **changes: Any) -> "GuidanceParams":
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "GuidanceParams":
        """Build from a mapping; missing keys take defaults, unknown keys are an error."""
        _check_known(cls, data)
        values = dict(data)
        for name, meta in guidance_field_specs().items():
            if meta["kind"] == "number" and isinstance(values.get(name), int) and not isinstance(values.get(name), bool):
                values[name] = float(values[name])
        return cls(**values)


def guidance_field_specs() -> dict[str, Mapping[str, Any]]:
    """Per GuidanceParams field, its checks: kind, choices, optional, unit and bounds."""
    return {f.name: f.metadata for f in dataclasses.fields(GuidanceParams)}


@dataclass
class PolicyConfig:
    """Everything that shapes the diffusion policy; travels in the checkpoint's JSON."""

    # Observation
    obs_type: str = "points"  # points: object-centric (B, To, N, 3); scene: DP3 scene cloud; rgb: images
    n_points: int = 256  # N (points and scene)
    image_size: tuple[int, int] = (120, 120)  # (H, W) of the images the encoder sees (before its crop)
    # (H, W) the camera renders at when that differs from image_size (`train --image-size`):
    # such images are area-filtered to image_size, as the stored ones were for training
    render_size: tuple[int, int] | None = None
    crop_size: tuple[int, int] = (108, 108)  # random crop in training, centre crop at inference
    state_dim: int = STATE_DIM
    # Encoder
    encoder: str = "mlp_residual"
    encoder_dim: int = 64  # feature size per observation step
    # Horizons: To observation steps, Ta predicted actions, Tx executed actions.
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    action_dim: int = ACTION_DIM
    # U-Net
    unet_preset: str = "default"
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    # Noise scheduler (diffusers)
    prediction_type: str = "epsilon"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True  # clip A_0|k to [-(1 + margin), 1 + margin]
    normalizer_margin: float = 0.5  # detour room beyond the demonstrations' range (fraction of half-range)
    # Augmentation (training only)
    point_jitter: float = 0.0  # metres, Gaussian std
    point_rot_z: float = 0.0  # radians, uniform +-
    # Defaults for inference
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    task: str = ""

    def __post_init__(self) -> None:
        if self.obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {self.obs_type=!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {self.encoder=!r}")
        if self.obs_type == "rgb" and self.encoder != "resnet18":
            raise ValueError(f"obs_type 'rgb' needs encoder 'resnet18', got {self.encoder=!r}")
        if self.obs_type != "rgb" and self.encoder not in POINT_ENCODERS:
            raise ValueError(f"obs_type {self.obs_type!r} needs one of {POINT_ENCODERS}, got {self.encoder=!r}")
        if self.unet_preset not in UNET_PRESETS:
            raise ValueError(f"unet_preset must be one of {sorted(UNET_PRESETS)}, got {self.unet_preset=!r}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(f"prediction_type must be one of {PREDICTION_TYPES}, got {self.prediction_type=!r}")
        if self.n_obs_steps < 1 or self.horizon < 1:
            raise ValueError(f"need n_obs_steps >= 1 and horizon >= 1, got {self.n_obs_steps=}, {self.horizon=}")
        if self.horizon % 4 != 0:
            raise ValueError(f"horizon must be a multiple of 4 (two U-Net downsamplings), got {self.horizon=}")
        if not 1 <= self.n_action_steps <= self.horizon - self.n_obs_steps + 1:
            raise ValueError(
                "need 1 <= n_action_steps <= horizon - n_obs_steps + 1, got "
                f"{self.n_action_steps=}, {self.horizon=}, {self.n_obs_steps=}"
            )
        if self.normalizer_margin < 0 or math.isnan(self.normalizer_margin):
            raise ValueError(f"normalizer_margin must be >= 0, got {self.normalizer_margin=}")
        if self.obs_type == "rgb" and any(c > s for c, s in zip(self.crop_size, self.image_size)):
            raise ValueError(f"crop_size must fit in image_size, got {self.crop_size=}, {self.image_size=}")
        if self.render_size is not None and (self.obs_type != "rgb" or any(
                r < s for r, s in zip(self.render_size, self.image_size))):
            raise ValueError("render_size is the camera's size before the area filter shrinks images to image_size: "
                             f"it needs obs_type 'rgb' and at least image_size, got {self.render_size=}, "
                             f"{self.image_size=}, {self.obs_type=!r}")
        if isinstance(self.guidance, Mapping):
            raise TypeError("guidance must be a GuidanceParams; use PolicyConfig.from_dict for mappings")

    @property
    def down_dims(self) -> tuple[int, ...]:
        """The U-Net's channel widths."""
        return UNET_PRESETS[self.unet_preset]

    @property
    def global_cond_dim(self) -> int:
        """Size of the FiLM conditioning vector: To * (encoder feature + state)."""
        return self.n_obs_steps * (self.encoder_dim + self.state_dim)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        data = dataclasses.asdict(self)
        data["image_size"] = list(self.image_size)
        data["crop_size"] = list(self.crop_size)
        data["render_size"] = None if self.render_size is None else list(self.render_size)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PolicyConfig":
        """Build from a mapping written by :meth:`to_dict`; unknown keys are an error."""
        _check_known(cls, data)
        values = dict(data)
        if "guidance" in values:
            values["guidance"] = GuidanceParams.from_dict(values["guidance"])
        for name in ("image_size", "crop_size", "render_size"):
            if name in values and not (name == "render_size" and values[name] is None):
                values[name] = tuple(values[name])
        return cls(**values)
