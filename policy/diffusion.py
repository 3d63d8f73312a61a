"""The pure diffusion-policy model: loss, and guided sampling with history.

Chi et al.'s CNN diffusion policy, conditioned (FiLM) on ``[encoder(obs_t) ; state_t]``
over ``To`` steps, with the paper's cost guidance (Algorithms 1 and 2). One denoising step
of :meth:`DiffusionPolicyModel.sample`, for each batch member:

1. predict ``out = net(A_k, k, obs)`` (epsilon or clean sample);
2. estimate the clean trajectory ``A_0|k`` (clipped to ``±(1 + margin)`` when the scheduler
   clips, so the cost sees the same estimate the scheduler steps with);
3. step with the diffusers scheduler (DDPM or DDIM) -> ``A_{k-1}``; every member draws its
   initial noise and each ``z`` from its own generator, so members given the same seed
   share them exactly;
4. guide: ``A_{k-1} -= rho * g / s`` with ``g`` the world-frame gradient of the hinge cost
   ``D`` (on ``A_k`` for ``noisy``, on ``A_0|k`` for ``clean``) with respect to ``A_k``
   expressed in world units, ``s`` the normaliser's half-range (see docs/policy.md). With the
   ``carried`` cost, each waypoint's distance is that of its nearest held point, turned by
   the waypoint's own rotation on the same trajectory. With ``c_ob = "per_waypoint"``, each
   waypoint is measured against its own nearest obstacle point on that trajectory.

Shapes: ``points (B, To, N, 3)`` or ``img (B, To, H, W, 3)``, ``state (B, To, Ds)``,
``action (B, Ta, Da)``; everything passed in and returned is in world units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

from .config import GuidanceParams, PolicyConfig
from .encoders import area_resize, build_encoder
from .guidance import (CLOUD_POINTS, body_offsets, clip_per_waypoint, hinge_cost, hinge_cost_grad,
                       nearest_obstacle_points)
from .normalizer import LinearNormalizer
from .projection import Bodies, Projection, project
from .unet import ConditionalUnet1D

# Keys of observation and episode mappings.
POINTS = "point_cloud"
SCENE_POINTS = "scene_point_cloud"
IMAGE = "img"
STATE = "state"
ACTION = "action"

FUSED_LOOP = "fused_loop"  # SampleResult.extra: the whole loop ran as one backend call

OBS_KEY = {"points": POINTS, "scene": SCENE_POINTS, "rgb": IMAGE}

# A denoiser backend: (A_k (B, Ta, Da), timestep (B,), global_cond (B, G)) -> (B, Ta, Da).
Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
# A whole unguided denoising loop in one call (a backend's ``fused_loop(scheduler, steps)``):
# (A_T (B, Ta, Da), global_cond (B, G)) -> (A_0 (B, Ta, Da), A_k (K, B, Ta, Da) entering each step,
# A_0|k (K, B, Ta, Da) at each step), all normalised.
FusedLoop = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
# The arm's link spheres of one member's plan: (member, plan (Ta, Da) world) -> (Ta, S, 3) offsets of
# the sphere centres from each waypoint's grasp point (the caller's inverse kinematics), or None.
ArmSpheres = Callable[[int, np.ndarray], "np.ndarray | None"]


def make_scheduler(config: PolicyConfig, kind: str, steps: int, *, clip_range: float) -> DDPMScheduler | DDIMScheduler:
    """A diffusers scheduler of ``kind`` (ddpm|ddim) with ``steps`` inference steps already set."""
    common = dict(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        prediction_type=config.prediction_type,
        clip_sample=config.clip_sample,
        clip_sample_range=clip_range,
    )
    if kind == "ddpm":
        scheduler: DDPMScheduler | DDIMScheduler = DDPMScheduler(variance_type="fixed_small", **common)
    elif kind == "ddim":
        scheduler = DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **common)
    else:
        raise ValueError(f"scheduler must be 'ddpm' or 'ddim', got {kind!r}")
    if steps > config.num_train_timesteps:
        raise ValueError(f"steps must be <= num_train_timesteps={config.num_train_timesteps}, got {steps=}")
    scheduler.set_timesteps(steps)
    return scheduler


class InferenceCancelled(Exception):
    """Raised by :meth:`DiffusionPolicyModel.sample` when its ``cancel`` callback says so."""


@dataclass
class SampleHistory:
    """The denoising history of one :meth:`DiffusionPolicyModel.sample` call, world units.

    Attributes:
        timesteps: (K,) diffusion timestep of each denoising step, first to last.
        a_k: (K, B, Ta, Da) the trajectory entering each step.
        a0: (K, B, Ta, Da) the clean estimate A_0|k at each step.
        cost: (K, B) hinge cost D of A_0|k under each member's q_star (NaN without obstacle).
        guided: (K, B) whether the member was guided at that step.
        guidance: per member, the GuidanceParams used (as dicts).
        c_ob: (B, 3) the obstacle point used, or None.
    """

    timesteps: np.ndarray
    a_k: np.ndarray
    a0: np.ndarray
    cost: np.ndarray
    guided: np.ndarray
    guidance: list[dict[str, Any]]
    c_ob: np.ndarray | None

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (nested lists)."""
        return {
            "timesteps": self.timesteps.tolist(),
            "a_k": self.a_k.tolist(),
            "a0": self.a0.tolist(),
            "cost": [[None if np.isnan(c) else float(c) for c in row] for row in self.cost],
            "guided": self.guided.tolist(),
            "guidance": self.guidance,
            "c_ob": None if self.c_ob is None else self.c_ob.tolist(),
        }


@dataclass
class SampleResult:
    """What :meth:`DiffusionPolicyModel.sample` returns: ``actions (B, Ta, Da)`` in world units.

    ``sampled`` holds the plans as denoised, before a ``project`` member's correction (the same
    array as ``actions`` when no member projects); ``projection`` per member what the correction
    did (None for members that do not project, or see no obstacle). ``extra[FUSED_LOOP]``: whether
    the backend ran every denoising step in one call."""

    actions: np.ndarray
    history: SampleHistory | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    sampled: np.ndarray | None = None
    projection: list[Projection | None] = field(default_factory=list)


@dataclass
class _GraphRows:
    """The members guided by the exact gradient at one step (``rows``, indices into the batch):
    their inputs ``a_in`` and clean estimates ``x0``, joined by the torch network's graph."""

    rows: torch.Tensor
    a_in: torch.Tensor
    x0: torch.Tensor


@dataclass
class _Members:
    """The batch members' guidance of one :meth:`DiffusionPolicyModel.sample` call, as tensors.

    ``c_ob (B, 3)``, ``held (B, J, 3)`` (end-effector frame, zero rows for members that measure
    the hand alone) and ``cloud (B, K, 3)`` are None when no member needs them; the rest are
    ``(B,)`` per-member values and flags.
    """

    params: list[GuidanceParams]
    c_ob: torch.Tensor | None
    held: torch.Tensor | None
    cloud: torch.Tensor | None
    per_wp: torch.Tensor
    q_star: torch.Tensor
    xy_only: torch.Tensor
    rho: torch.Tensor
    clip: torch.Tensor
    clean: torch.Tensor
    noisy: torch.Tensor
    exact: torch.Tensor

    def body(self, rot6d: torch.Tensor) -> torch.Tensor | None:
        """The held points' world offsets on a trajectory with rotations ``rot6d (B, Ta, 6)``."""
        return None if self.held is None else body_offsets(rot6d, self.held)

    def c_ob_on(self, positions: torch.Tensor, body: torch.Tensor | None) -> torch.Tensor:
        """The ``C_ob`` the cost measures ``positions (B, Ta, 3)`` against (see :func:`_c_ob_on`)."""
        return _c_ob_on(positions, self.c_ob, self.cloud, self.per_wp, self.xy_only, body)


class DiffusionPolicyModel(nn.Module):
    """Encoder + FiLM U-Net + normalisers; ``compute_loss`` for training, ``sample`` for inference."""

    def __init__(
        self,
        config: PolicyConfig,
        *,
        action_normalizer: LinearNormalizer,
        state_normalizer: LinearNormalizer,
        points_normalizer: LinearNormalizer | None = None,
    ) -> None:
        super().__init__()
        if config.obs_type != "rgb" and points_normalizer is None:
            raise ValueError(f"obs_type {config.obs_type!r} needs a points_normalizer")
        self.config = config
        # Per guidance mode, the rho calibrated on obstacle scenes (set by load_model from the
        # checkpoint's guidance_calibration; empty for a model never calibrated).
        self.calibrated_rho: dict[str, float] = {}
        self.encoder = build_encoder(config)
        self.unet = ConditionalUnet1D(
            config.action_dim,
            config.global_cond_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
            step_embed_dim=config.step_embed_dim,
        )
        self.action_normalizer = action_normalizer
        self.state_normalizer = state_normalizer
        self.points_normalizer = points_normalizer if points_normalizer is not None else LinearNormalizer(
            torch.zeros(3), torch.ones(3)
        )
        self.train_scheduler = make_scheduler(
            config, "ddpm", config.num_train_timesteps, clip_range=action_normalizer.clip_range
        )
        self._schedulers: dict[tuple[str, int], DDPMScheduler | DDIMScheduler] = {}

    # ----- observation -----
    def encode_obs(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """FiLM conditioning ``(B, To * (F + Ds))`` from world-unit observations over ``To`` steps."""
        cfg = self.config
        key = OBS_KEY[cfg.obs_type]
        if key not in obs or STATE not in obs:
            raise KeyError(f"observation needs keys {key!r} and {STATE!r}, got {sorted(obs)}")
        visual = torch.as_tensor(np.asarray(obs[key]) if not torch.is_tensor(obs[key]) else obs[key])
        state = torch.as_tensor(obs[STATE], dtype=torch.float32)
        b, to = state.shape[:2]
        if to != cfg.n_obs_steps or visual.shape[:2] != (b, to):
            raise ValueError(
                f"observation must hold To={cfg.n_obs_steps} steps for every member: "
                f"got {key} {tuple(visual.shape)} and state {tuple(state.shape)}"
            )
        flat = visual.reshape(b * to, *visual.shape[2:])  # (B*To, N, 3) or (B*To, H, W, 3)
        if cfg.obs_type != "rgb":
            flat = self.points_normalizer.normalize(flat.float())
        elif tuple(flat.shape[1:3]) != tuple(cfg.image_size):
            if cfg.render_size is None or tuple(flat.shape[1:3]) != tuple(cfg.render_size):
                sizes = " or ".join(f"{h}x{w}" for h, w in filter(None, (cfg.image_size, cfg.render_size)))
                raise ValueError(f"this policy takes {sizes} (HxW) images, got {flat.shape[1]}x{flat.shape[2]}; "
                                 "studio.closed_loop.env_options(config) builds an env that renders them")
            if flat.dtype != torch.uint8:
                raise ValueError(f"images at render_size must be the camera's uint8 images, got {flat.dtype}")
            flat = area_resize(flat, cfg.image_size)  # as the training images were
        features = self.encoder(flat).reshape(b, to, -1)  # (B, To, F)
        state_n = self.state_normalizer.normalize(state)  # (B, To, Ds)
        return torch.cat([features, state_n], dim=-1).reshape(b, -1)

    # ----- training -----
    def compute_loss(self, batch: Mapping[str, Any]) -> torch.Tensor:
        """Denoising loss (MSE on epsilon or on the clean sample) for a batch with ``action (B, Ta, Da)``."""
        cond = self.encode_obs(batch)
        x0 = self.action_normalizer.normalize(torch.as_tensor(batch[ACTION], dtype=torch.float32))
        noise = torch.randn_like(x0)
        t = torch.randint(0, self.config.num_train_timesteps, (x0.shape[0],), device=x0.device)
        noisy = self.train_scheduler.add_noise(x0, noise, t)
        pred = self.unet(noisy, t, cond)
        target = noise if self.config.prediction_type == "epsilon" else x0
        return F.mse_loss(pred, target)

    # ----- sampling -----
    def scheduler(self, kind: str, steps: int) -> DDPMScheduler | DDIMScheduler:
        """The (cached) inference scheduler of ``kind`` with ``steps`` steps."""
        key = (kind, steps)
        if key not in self._schedulers:
            self._schedulers[key] = make_scheduler(
                self.config, kind, steps, clip_range=self.action_normalizer.clip_range
            )
        return self._schedulers[key]

    def clean_estimate(self, a_k: torch.Tensor, out: torch.Tensor, t: int) -> torch.Tensor:
        """``A_0|k`` (normalised) from the network output, clipped as the scheduler clips."""
        if self.config.prediction_type == "epsilon":
            abar = self.train_scheduler.alphas_cumprod[t]
            x0 = (a_k - (1 - abar).sqrt() * out) / abar.sqrt()
        else:
            x0 = out
        if self.config.clip_sample:
            r = self.action_normalizer.clip_range
            x0 = x0.clamp(-r, r)
        return x0

    def sample(
        self,
        obs: Mapping[str, Any],
        *,
        guidance: GuidanceParams | Sequence[GuidanceParams | None] | None = None,
        c_ob: np.ndarray | torch.Tensor | None = None,
        seed: int | Sequence[int] | None = None,
        return_history: bool = False,
        denoiser: Denoiser | None = None,
        cond: torch.Tensor | None = None,
        carried: np.ndarray | torch.Tensor | None = None,
        obstacle_cloud: np.ndarray | torch.Tensor | None = None,
        arm: ArmSpheres | None = None,
        sides: Sequence[np.ndarray | None] | None = None,
        anchors: np.ndarray | None = None,
        cancel: Callable[[], bool] | None = None,
    ) -> SampleResult:
        """Draw ``B`` action trajectories, each member with its own guidance.

        Args:
            obs: world-unit observation with ``To`` steps per member (see module docstring).
            guidance: one GuidanceParams for all members, or one per member (None = unguided).
                All members must share ``scheduler`` and ``steps``; the first member's are used.
                Default: the config's guidance with mode ``none``.
            c_ob: closest obstacle point, (3,) for all or (B, 3); needed when any member is guided.
            seed: one int (every member shares A_T and every z), one per member, or None (random).
            return_history: also return the :class:`SampleHistory`.
            denoiser: inference backend for steps that need no network gradient (default torch).
                One with a ``fused_loop(scheduler, steps)`` (:mod:`policy.backends`) runs the
                whole loop in one call when no member is guided during denoising.
            cond: precomputed conditioning from :meth:`encode_obs` (skips the encoder).
            carried: ``(B, J, 3)`` the held object's points in each member's end-effector frame
                (:func:`policy.guidance.carried_offsets`; pad with zeros; ``J = 0`` when nothing
                is held); required when a guided member's ``cost`` is ``carried``.
            obstacle_cloud: ``(B, K, 3)`` obstacle points per member (at most
                :data:`policy.guidance.CLOUD_POINTS`, :func:`policy.guidance.subsample_cloud`;
                pad by repeating a point); required when a guided member's ``c_ob`` is
                ``per_waypoint`` or whose mode is ``project``. ``c_ob`` stays the point shown and
                used by ``once`` members.
            arm: for ``project`` members with ``arm`` set, the arm's link spheres of a plan
                (:data:`ArmSpheres`); None checks the grasp point and the held object only.
            sides: per member, the detour side a ``project`` member kept from its last inference
                (:attr:`policy.projection.Projection.side`), or None.
            anchors: ``(B, 3)`` where each member's robot was last sent (the projection starts
                its correction there); None: the sampled plan's own first waypoint.
            cancel: asked before every denoising step; when it returns True the call raises
                :class:`InferenceCancelled` (a studio's reset or pause does not wait for a long
                inference).

        Returns:
            :class:`SampleResult` with ``actions (B, Ta, Da)`` in world units.
        """
        cfg = self.config
        if cond is None:
            with torch.no_grad():
                cond = self.encode_obs(obs)
        b = cond.shape[0]
        m = self._members(guidance, b, c_ob, carried, obstacle_cloud)
        scheduler = self.scheduler(m.params[0].scheduler, m.params[0].steps)
        gens = self._generators(seed, b)
        norm = self.action_normalizer
        net = denoiser if denoiser is not None else self.unet

        a_k = torch.cat([torch.randn((1, cfg.horizon, cfg.action_dim), generator=g) for g in gens])  # A_T
        timesteps = [int(t) for t in scheduler.timesteps]
        fused = self._fused_loop(denoiser, m, len(timesteps))
        if fused is not None:
            if cancel is not None and cancel():
                raise InferenceCancelled(f"cancelled before denoising step 0 of {len(timesteps)}")
            a_k, hist = self._denoise_fused(fused, a_k, cond, m, return_history)
        else:
            a_k, hist = self._denoise_steps(net, scheduler, timesteps, a_k, cond, m, gens, return_history, cancel)

        # 5. the project members' plans moved out of their margins
        actions = norm.unnormalize(a_k).numpy()
        sampled = actions
        projections: list[Projection | None] = [None] * b
        if any(p.projects for p in m.params) and m.cloud is not None:
            sampled = actions.copy()
            actions, projections = self._project(actions, m, arm, sides, anchors)
        history = None
        if return_history:
            a_ks, a0s, costs, guideds = (np.stack(x) for x in zip(*hist))
            history = SampleHistory(timesteps=np.asarray(timesteps), a_k=a_ks, a0=a0s, cost=costs, guided=guideds,
                                    guidance=[p.to_dict() for p in m.params],
                                    c_ob=None if m.c_ob is None else m.c_ob.numpy())
        return SampleResult(actions=actions, history=history, sampled=sampled, projection=projections,
                            extra={FUSED_LOOP: fused is not None})

    @staticmethod
    def _fused_loop(denoiser: Any, m: "_Members", n_steps: int) -> FusedLoop | None:
        """The backend's one-call loop when it has one and no member is guided at any step."""
        if denoiser is None or not hasattr(denoiser, "fused_loop"):
            return None
        if any(p.guides_step(i, n_steps) for p in m.params for i in range(n_steps)):
            return None
        return denoiser.fused_loop(m.params[0].scheduler, n_steps)

    def _denoise_fused(self, fused: FusedLoop, a_t: torch.Tensor, cond: torch.Tensor, m: "_Members",
                       return_history: bool) -> tuple[torch.Tensor, list[tuple[np.ndarray, ...]]]:
        """Every (unguided) step in one call: ``A_0`` and the history rows of :meth:`_denoise_steps`."""
        norm = self.action_normalizer
        a_0, a_ks, a0s = fused(a_t, cond.detach())
        hist: list[tuple[np.ndarray, ...]] = []
        if return_history:
            unguided = np.zeros(a_t.shape[0], dtype=bool)
            for a_k, x0 in zip(norm.unnormalize(a_ks), norm.unnormalize(a0s)):
                hist.append((a_k.numpy(), x0.numpy(), self._history_cost(m, x0), unguided))
        return a_0, hist

    @staticmethod
    def _history_cost(m: "_Members", x0_world: torch.Tensor,
                      on_clean: tuple[torch.Tensor | None, torch.Tensor] | None = None) -> np.ndarray:
        """``(B,)`` the hinge cost of the clean estimate, NaN without an obstacle."""
        if m.c_ob is None:
            return np.full(x0_world.shape[0], np.nan)
        if on_clean is None:
            body = m.body(x0_world[..., 3:9])
            on_clean = (body, m.c_ob_on(x0_world[..., :3], body))
        return hinge_cost(x0_world[..., :3], on_clean[1], m.q_star, m.xy_only, on_clean[0]).numpy()

    def _denoise_steps(self, net: Any, scheduler: Any, timesteps: list[int], a_k: torch.Tensor, cond: torch.Tensor,
                       m: "_Members", gens: list[torch.Generator], return_history: bool,
                       cancel: Callable[[], bool] | None) -> tuple[torch.Tensor, list[tuple[np.ndarray, ...]]]:
        """The loop one step at a time (guidance on the steps that need it): ``A_0`` and per step
        ``(A_k, A_0|k, cost, guided)`` in world units when ``return_history``."""
        b = a_k.shape[0]
        norm = self.action_normalizer
        hist: list[tuple[np.ndarray, ...]] = []
        for i, t in enumerate(timesteps):
            if cancel is not None and cancel():
                raise InferenceCancelled(f"cancelled before denoising step {i} of {len(timesteps)}")
            guided = torch.tensor([p.guides_step(i, len(timesteps)) for p in m.params])
            graph = guided & m.exact
            t_batch = torch.full((b,), t, dtype=torch.long)
            # 1. predict; the members guided by the exact gradient now through the torch network
            # with its graph, the others through the backend without one
            out, graph_rows = self._predict(net, a_k, t_batch, cond, graph, t)
            # the scheduler forms its own estimate: ours only feeds guidance and history
            x0 = self.clean_estimate(a_k, out, t) if bool(guided.any()) or return_history else None
            # 2. the clean estimate in world units, and what the cost measures on it (the held
            # points' world offsets and C_ob), once for the gradient and the history
            x0_world = norm.unnormalize(x0.detach()) if x0 is not None else None
            on_clean = None
            if m.c_ob is not None and (return_history or bool((guided & m.clean).any())):
                body = m.body(x0_world[..., 3:9])
                on_clean = (body, m.c_ob_on(x0_world[..., :3], body))
            # 3. scheduler step (each member's z from its own generator)
            with torch.no_grad():
                a_prev = scheduler.step(out.detach(), t, a_k.detach(), generator=gens).prev_sample
            # 4. guide: a world displacement of -rho * g per waypoint
            if bool(guided.any()):
                g = self._guidance_gradient(m, guided, a_k, x0, x0_world, graph_rows, t, on_clean)
                g = clip_per_waypoint(g, m.clip) * (m.rho * guided.to(g.dtype))[:, None, None]
                a_prev = a_prev - g / norm.half_range
            if return_history:
                cost = self._history_cost(m, x0_world, on_clean)
                hist.append((norm.unnormalize(a_k.detach()).numpy(), x0_world.numpy(), cost, guided.numpy()))
            a_k = a_prev.detach()
        return a_k, hist

    def _predict(self, net: Any, a_k: torch.Tensor, t_batch: torch.Tensor, cond: torch.Tensor, graph: torch.Tensor,
                 t: int) -> tuple[torch.Tensor, "_GraphRows | None"]:
        """The network's output for every member (detached), and for the members in ``graph``
        (those guided by the exact gradient at this step) their inputs and clean estimates with
        the torch network's graph. The others run ``net`` without one (torch when ``net`` spins):
        a member that needs no gradient does not widen the backward pass."""
        if not bool(graph.any()):
            with torch.no_grad():
                return net(a_k, t_batch, cond), None
        rows = graph.nonzero().squeeze(1)
        a_in = a_k[rows].detach().requires_grad_(True)
        with torch.enable_grad():
            out_rows = self.unet(a_in, t_batch[rows], cond[rows])
            x0 = self.clean_estimate(a_in, out_rows, t)
        if bool(graph.all()):
            return out_rows.detach(), _GraphRows(rows, a_in, x0)
        rest = (~graph).nonzero().squeeze(1)
        out = torch.empty_like(a_k)
        # A backend whose threads spin between calls holds the cores the torch backward needs
        # (docs/results.md section 7): the rest then runs torch too, without a graph.
        other = self.unet if getattr(net, "spinning", False) else net
        with torch.no_grad():
            out[rest] = other(a_k[rest], t_batch[rest], cond[rest])
        out[rows] = out_rows.detach()
        return out, _GraphRows(rows, a_in, x0)

    def _project(self, actions: np.ndarray, m: "_Members", arm: ArmSpheres | None, sides: Sequence[Any] | None,
                 anchors: np.ndarray | None) -> tuple[np.ndarray, list[Projection | None]]:
        """Each ``project`` member's plan moved out of its margin (:func:`policy.projection.project`)."""
        cfg = self.config
        out = actions.copy()
        found: list[Projection | None] = [None] * len(m.params)
        for i, p in enumerate(m.params):
            if not p.projects:
                continue
            pts = np.zeros((0, 3), np.float32) if m.held is None else m.held[i].numpy()
            pts = pts[np.abs(pts).sum(axis=1) > 0]  # the zero rows pad members that hold less
            spheres = arm(i, actions[i]) if (arm is not None and p.arm) else None
            found[i] = project(
                actions[i], m.cloud[i].numpy(), Bodies(held=pts, arm=spheres), margin=p.margin, smooth=p.smooth,
                start=cfg.n_obs_steps - 1, n_execute=p.execute or cfg.n_action_steps,
                side=None if sides is None else sides[i], hysteresis=p.hysteresis,
                anchor=None if anchors is None else anchors[i])
            out[i] = found[i].actions
        return out, found

    def _guidance_gradient(
        self,
        m: "_Members",
        guided: torch.Tensor,
        a_k: torch.Tensor,
        x0: torch.Tensor,
        x0_world: torch.Tensor,
        graph_rows: "_GraphRows | None",
        t: int,
        on_clean: tuple[torch.Tensor | None, torch.Tensor] | None,
    ) -> torch.Tensor:
        """``grad_{A_k} D`` in world units, ``(B, Ta, Da)``, for the members ``guided`` at this step.

        noisy: D on A_k itself (J = I). clean/cheap: D on A_0|k with the network's Jacobian
        skipped (1/sqrt(abar_k) for epsilon, identity for sample). clean/exact: autograd
        through the network (``graph_rows``: those members' inputs and clean estimates, with the
        graph of :meth:`_predict`); the world-frame gradient is
        ``s^-1 J^T s dD/da`` (s = half-range), kept on the position dimensions (the rotation and
        gripper ones stay zero in every mode). The held points are turned by each waypoint's own
        rotation on the trajectory the cost is measured on, and ``per_waypoint`` members take each
        waypoint's nearest obstacle point on that same trajectory. ``on_clean``: the held offsets
        and ``C_ob`` already found on ``A_0|k`` (needed when a clean member is guided).
        """
        norm = self.action_normalizer
        s = norm.half_range
        noisy, exact = guided & m.noisy, guided & m.exact
        cheap = guided & m.clean & ~m.exact
        g = torch.zeros_like(a_k)
        if bool(noisy.any()):
            a_world = norm.unnormalize(a_k.detach())
            body = m.body(a_world[..., 3:9])
            c = m.c_ob_on(a_world[..., :3], body)
            g_noisy = hinge_cost_grad(a_world[..., :3], c, m.q_star, m.xy_only, body)
            g[..., :3] = torch.where(noisy[:, None, None], g_noisy, g[..., :3])
        if bool((cheap | exact).any()):
            body, c = on_clean
            g_clean = hinge_cost_grad(x0_world[..., :3], c, m.q_star, m.xy_only, body)
            if bool(cheap.any()):
                factor = 1.0
                if self.config.prediction_type == "epsilon":
                    factor = 1.0 / float(self.train_scheduler.alphas_cumprod[t].sqrt())
                g[..., :3] = torch.where(cheap[:, None, None], g_clean * factor, g[..., :3])
            if bool(exact.any()):
                rows = graph_rows.rows
                v = torch.zeros_like(graph_rows.a_in)
                v[..., :3] = g_clean[rows] * s[:3]  # dD/dA_0|k, normalised
                (vjp,) = torch.autograd.grad(graph_rows.x0, graph_rows.a_in, grad_outputs=v)
                # Positions only: the cost is a distance in metres, and the step divides by s
                # again, so a rotation or gripper component would weigh 1/s^2 (650x a position
                # one for pour's narrowest rotation dimension) and turn the hand instead.
                g[rows, :, :3] = vjp[..., :3] / s[:3]
        return g

    def _members(self, guidance: Any, b: int, c_ob: Any, carried: Any, cloud: Any) -> "_Members":
        """Every member's guidance and inputs, checked and batched once per :meth:`sample` call."""
        params = self._member_guidance(guidance, b)
        per_wp_cloud, per_wp = self._member_cloud(cloud, b, params)
        flags = lambda f: torch.tensor([f(p) for p in params])  # noqa: E731
        return _Members(
            params=params, c_ob=self._member_c_ob(c_ob, b, params), held=self._member_carried(carried, b, params),
            cloud=per_wp_cloud, per_wp=per_wp, q_star=flags(lambda p: p.q_star), xy_only=flags(lambda p: p.xy_only),
            rho=flags(lambda p: p.rho), clip=flags(lambda p: p.clip if p.clip is not None else float("inf")),
            clean=flags(lambda p: p.mode == "clean"), noisy=flags(lambda p: p.mode == "noisy"),
            exact=flags(lambda p: p.mode == "clean" and p.grad == "exact"))

    # ----- helpers of sample -----
    def _member_guidance(self, guidance: Any, b: int) -> list[GuidanceParams]:
        default = self.config.guidance.replace(mode="none")
        if guidance is None:
            return [default] * b
        if isinstance(guidance, GuidanceParams):
            return [guidance] * b
        given = [p for p in guidance if p is not None]
        if given:  # unguided members (None) follow the guided members' scheduler and steps
            default = default.replace(scheduler=given[0].scheduler, steps=given[0].steps)
        params = [p if p is not None else default for p in guidance]
        if len(params) != b:
            raise ValueError(f"guidance holds {len(params)} members but the observation batch has {b}")
        first = params[0]
        for p in params:
            if (p.scheduler, p.steps) != (first.scheduler, first.steps):
                raise ValueError(
                    "all members of one sample batch share the scheduler and steps; got "
                    f"{first.scheduler}-{first.steps} and {p.scheduler}-{p.steps}"
                )
        return params

    @staticmethod
    def _member_c_ob(c_ob: Any, b: int, params: list[GuidanceParams]) -> torch.Tensor | None:
        if c_ob is None:
            if any(p.active and not p.projects for p in params):
                raise ValueError("guided sampling needs c_ob, the closest obstacle point (3,) or (B, 3)")
            return None
        c = torch.as_tensor(np.asarray(c_ob, dtype=np.float32))
        if c.shape == (3,):
            c = c.expand(b, 3)
        if c.shape != (b, 3) or not torch.isfinite(c).all():
            raise ValueError(f"c_ob must be finite with shape (3,) or ({b}, 3), got {tuple(c.shape)}")
        return c.contiguous()

    @staticmethod
    def _member_carried(carried: Any, b: int, params: list[GuidanceParams]) -> torch.Tensor | None:
        """``(B, J, 3)`` held points, zeroed for members whose cost is the end effector's alone."""
        use = torch.tensor([(p.cost == "carried" or p.projects) and p.active for p in params])
        if not bool(use.any()):
            return None
        if carried is None:
            if not any(p.cost == "carried" and p.active and not p.projects for p in params):
                return None  # a project member without held points checks the grasp point alone
            raise ValueError("guidance cost 'carried' needs the held object's points: carried=(B, J, 3) in the "
                             "end-effector frame (policy.guidance.carried_offsets), J = 0 when nothing is held")
        c = torch.as_tensor(np.asarray(carried, dtype=np.float32))
        if c.ndim != 3 or c.shape[0] != b or c.shape[2] != 3 or not torch.isfinite(c).all():
            raise ValueError(f"carried must be finite points with shape ({b}, J, 3), got {tuple(c.shape)}")
        return c * use.to(c.dtype)[:, None, None]

    @staticmethod
    def _member_cloud(cloud: Any, b: int, params: list[GuidanceParams]) -> tuple[torch.Tensor | None, torch.Tensor]:
        """``(B, K, 3)`` obstacle points (None when no guided member measures per waypoint or
        projects) and which members measure per waypoint."""
        per_wp = torch.tensor([p.c_ob == "per_waypoint" and p.active and not p.projects for p in params])
        if not bool(per_wp.any()) and not any(p.projects for p in params):
            return None, per_wp
        if cloud is None:
            if not bool(per_wp.any()):
                return None, per_wp  # project members with no obstacle keep the sampled plan
            raise ValueError("guidance c_ob 'per_waypoint' needs the obstacle points: obstacle_cloud=(B, K, 3), "
                             "at most policy.guidance.CLOUD_POINTS per member (policy.guidance.subsample_cloud)")
        c = torch.as_tensor(np.array(cloud, dtype=np.float32))
        if c.ndim != 3 or c.shape[0] != b or c.shape[1] < 1 or c.shape[2] != 3 or not torch.isfinite(c).all():
            raise ValueError(f"obstacle_cloud must be finite points with shape ({b}, K, 3), K >= 1, "
                             f"got {tuple(c.shape)}")
        if c.shape[1] > CLOUD_POINTS:  # the search is (B, Ta, held points, K): keep K bounded
            raise ValueError(f"obstacle_cloud holds {c.shape[1]} points a member; give at most {CLOUD_POINTS} "
                             "(policy.guidance.subsample_cloud)")
        return c, per_wp

    @staticmethod
    def _generators(seed: int | Sequence[int] | None, b: int) -> list[torch.Generator]:
        if seed is None:
            seeds = torch.randint(0, 2**62, (b,)).tolist()
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed)] * b
        else:
            seeds = [int(x) for x in seed]
            if len(seeds) != b:
                raise ValueError(f"seed holds {len(seeds)} values but the batch has {b} members")
        return [torch.Generator().manual_seed(x) for x in seeds]


def _c_ob_on(
    positions: torch.Tensor, c_ob: torch.Tensor, cloud: torch.Tensor | None, per_wp: torch.Tensor,
    xy_only: torch.Tensor, body: torch.Tensor | None,
) -> torch.Tensor:
    """The ``C_ob`` the cost measures ``positions (B, Ta, 3)`` against: ``c_ob (B, 3)``, or, when a
    cloud is given, ``(B, Ta, 3)`` with each ``per_wp`` member's waypoints at their own nearest
    obstacle point."""
    if cloud is None:
        return c_ob
    out = c_ob[:, None, :].expand_as(positions).clone()
    rows = per_wp.nonzero()[:, 0]  # search only for the members that measure per waypoint
    out[rows] = nearest_obstacle_points(positions[rows], cloud[rows], xy_only[rows],
                                        None if body is None else body[rows])
    return out
