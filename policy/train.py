"""Training: AdamW, cosine schedule with warm-up, EMA of weights, seeded; log, plot, checkpoint.

Hyper-parameters follow diffusion_policy: AdamW (lr 1e-4, betas 0.95/0.999, weight decay
1e-6), cosine decay after a linear warm-up, EMA with decay ``1 - (1 + step)^-0.75``
capped at 0.9999. ``train`` writes into ``run_dir``: ``checkpoint/`` (EMA weights),
``log.jsonl`` (one line per epoch), ``loss.png`` and returns the checkpoint folder.

Under ``accelerate launch`` with several processes (DDP; ``WORLD_SIZE`` > 1) each process
takes a disjoint share of the same per-epoch permutation of the windows (``batch_size`` windows
per process and step), DDP averages the gradients, every process updates the EMA on the
synchronised weights, and only the main process writes the run folder; it adds
``shares.json`` (the windows each process trained on in epoch 0). One process, the default,
never imports accelerate.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import nn

from .checkpoint import save_checkpoint
from .config import PolicyConfig
from .dataset import Episode, WindowSampler, stack_key, validate_episodes
from .diffusion import ACTION, OBS_KEY, STATE, DiffusionPolicyModel
from .normalizer import LinearNormalizer


class EMA:
    """Exponential moving average of a model's weights (diffusion_policy's schedule)."""

    def __init__(self, model: nn.Module, *, power: float = 0.75, max_decay: float = 0.9999) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.max_decay, self.step = power, max_decay, 0

    def decay(self) -> float:
        """Current decay: ``1 - (1 + step)^-power``, clipped to ``[0, max_decay]``."""
        return float(min(max(1 - (1 + self.step) ** -self.power, 0.0), self.max_decay))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Blend ``model``'s parameters into the average (buffers are copied)."""
        d = self.decay()
        for ema_p, p in zip(self.model.parameters(), model.parameters()):
            ema_p.mul_(d).add_(p.detach(), alpha=1 - d)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        self.step += 1


def cosine_with_warmup(warmup: int, total: int) -> Callable[[int], float]:
    """Learning-rate factor: linear 0 -> 1 over ``warmup`` steps, then cosine 1 -> 0 at ``total``."""

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))

    return factor


def build_model(episodes: Sequence[Episode], config: PolicyConfig) -> DiffusionPolicyModel:
    """A fresh model whose normalisers are fitted to ``episodes``."""
    key = OBS_KEY[config.obs_type]
    points_norm = None
    if config.obs_type != "rgb":
        points_norm = LinearNormalizer.fit(stack_key(episodes, key))
    return DiffusionPolicyModel(
        config,
        action_normalizer=LinearNormalizer.fit(stack_key(episodes, ACTION), margin=config.normalizer_margin),
        state_normalizer=LinearNormalizer.fit(stack_key(episodes, STATE)),
        points_normalizer=points_norm,
    )


ARCHITECTURE = ("obs_type", "encoder", "unet_preset", "down_dims", "prediction_type", "n_points", "image_size",
                "n_obs_steps", "horizon", "encoder_dim", "state_dim", "action_dim")


def _init_model(init: str | Path, config: PolicyConfig) -> DiffusionPolicyModel:
    """The model of checkpoint ``init``, checked against ``config`` (a continued run)."""
    from .checkpoint import load_model

    model = load_model(init)
    old, new = model.config.to_dict(), config.to_dict()
    differ = [k for k in ARCHITECTURE if k in new and old.get(k) != new.get(k)]
    if differ:
        raise ValueError(f"cannot continue from {init}: its {', '.join(f'{k}={old.get(k)!r}' for k in differ)} "
                         f"differ from this run's {', '.join(f'{k}={new.get(k)!r}' for k in differ)}")
    # not architecture, but how this run's images were made: a checkpoint from before render_size
    # existed would otherwise evaluate on native low-resolution renders
    model.config = dataclasses.replace(model.config, render_size=config.render_size)
    return model


def process_rank() -> tuple[int, int]:
    """(rank, number of processes) of this training process: (0, 1) unless launched by
    ``accelerate launch`` / torchrun with several processes (read from their environment)."""
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


class _Loss(nn.Module):
    """The model's training loss as ``forward``, for DDP (which synchronises through forward)."""

    def __init__(self, model: DiffusionPolicyModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.model.compute_loss(batch)


def _plot_loss(log: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    ax.plot([r["epoch"] for r in log], [r["loss"] for r in log], marker=".")
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss (MSE)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def train(
    episodes: Sequence[Episode],
    config: PolicyConfig,
    run_dir: str | Path,
    *,
    epochs: int = 100,
    batch_size: int = 64,
    seed: int = 0,
    lr: float = 1e-4,
    warmup_steps: int = 500,
    weight_decay: float = 1e-6,
    fp16_weights: bool = False,
    progress: bool = True,
    threads: int | None = None,
    checkpoint_every: int = 0,
    init: str | Path | None = None,
) -> Path:
    """Train a diffusion policy on ``episodes`` and write the run into ``run_dir``.

    Args:
        episodes: mappings of arrays: ``point_cloud (T, N, 3)`` world-frame object cloud (or
            ``scene_point_cloud (T, M, 3)`` / ``img (T, H, W, 3)`` uint8 per ``config.obs_type``),
            ``state (T, 10)``, ``action (T, 10)``.
        config: model configuration (its ``task`` and ``guidance`` go into the checkpoint).
        run_dir: output folder (created).
        epochs: passes over all windows.
        batch_size: windows per optimiser step.
        seed: seeds numpy and torch (weights, noise, batches, augmentation).
        lr: peak learning rate of AdamW.
        warmup_steps: linear warm-up steps before the cosine decay.
        weight_decay: AdamW weight decay.
        fp16_weights: store the checkpoint's weights as float16.
        progress: show a tqdm bar with the loss.
        threads: torch CPU threads (None = leave as is).
        checkpoint_every: also write the EMA weights to ``run_dir / "checkpoint"`` every this
            many epochs (0 = only at the end), so a run cut short keeps its progress.
        init: start from this checkpoint's (EMA) weights and normalisers instead of a fresh
            model (a continued run: a new warm-up and cosine schedule over ``epochs``). Its
            architecture (obs type, encoder, U-Net, prediction type) must equal ``config``'s.

    Returns:
        The checkpoint folder (``run_dir / "checkpoint"``), loadable with ``load_policy``.
    """
    from tqdm import tqdm

    if epochs < 1 or batch_size < 1:
        raise ValueError(f"need epochs >= 1 and batch_size >= 1, got {epochs=}, {batch_size=}")
    key = OBS_KEY[config.obs_type]
    validate_episodes(episodes, key, config.state_dim, config.action_dim)
    if threads is not None:
        torch.set_num_threads(threads)
    _, world = process_rank()
    acc = None
    if world > 1:
        try:
            from accelerate import Accelerator
        except ImportError:
            raise ValueError(f"training on {world} processes (WORLD_SIZE) needs accelerate: pip install -e '.[scale]'") from None
        acc = Accelerator(cpu=not torch.cuda.is_available())  # no GPU: gloo over CPU processes
    rank, main = (acc.process_index, acc.is_main_process) if acc else (0, True)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)

    model = build_model(episodes, config) if init is None else _init_model(init, config)
    model.train()
    device = None
    if acc is not None:
        device = acc.device
        model.to(device)  # before the EMA's copy, so both live on this process's device
    sampler = WindowSampler(
        episodes, visual_key=key, n_obs_steps=config.n_obs_steps, horizon=config.horizon,
        n_action_steps=config.n_action_steps, point_jitter=config.point_jitter, point_rot_z=config.point_rot_z,
    )
    # Each process's share of an epoch's permutation (the tail of fewer than `world` windows is
    # left out, a different one each epoch), so every process takes the same number of steps.
    share = len(sampler) // world
    if world > 1 and share < 1:
        raise ValueError(f"{len(sampler)} training windows cannot be shared among {world} processes")
    steps_per_epoch = max(1, math.ceil(share / batch_size))
    total = epochs * steps_per_epoch
    optim = torch.optim.AdamW(model.parameters(), lr=lr, betas=(0.95, 0.999), weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, cosine_with_warmup(min(warmup_steps, total // 10), total))
    ema = EMA(model)
    augment = config.point_jitter > 0 or config.point_rot_z > 0
    loss_of: Callable[[dict[str, torch.Tensor]], torch.Tensor] = model.compute_loss
    aug_rng = rng  # one process: one stream for batches and augmentation, as always
    if acc is not None:
        loss_of = acc.prepare_model(_Loss(model))  # DDP: gradients averaged over the processes
        torch.manual_seed(seed + rank)  # weights are equal (DDP broadcasts rank 0's); noise differs
        aug_rng = np.random.default_rng([seed, rank])

    log: list[dict[str, Any]] = []
    log_path = run_dir / "log.jsonl"
    if main:
        log_path.write_text("")
    bar = tqdm(range(epochs), desc="train", disable=not progress or not main)
    t0 = time.perf_counter()
    seen: list[int] = []
    for epoch in bar:
        order = rng.permutation(len(sampler))[rank:share * world:world]
        losses = []
        for s in range(steps_per_epoch):
            windows = order[s * batch_size : (s + 1) * batch_size]
            if epoch == 0 and acc is not None:
                seen.extend(int(w) for w in windows)
            batch = sampler.batch(windows, aug_rng if augment else None)
            loss = loss_of({k: torch.as_tensor(v, device=device) for k, v in batch.items()})
            optim.zero_grad(set_to_none=True)
            loss.backward()
            optim.step()
            sched.step()
            ema.update(model)
            losses.append(loss.item())
        epoch_loss = float(np.mean(losses))
        if acc is not None:  # the log holds the mean over all processes' windows
            epoch_loss = float(acc.reduce(torch.tensor(epoch_loss, device=device), reduction="mean"))
            if epoch == 0:
                from accelerate.utils import gather_object

                shares = gather_object([{"rank": rank, "windows": seen}])
                if main:
                    (run_dir / "shares.json").write_text(json.dumps({"processes": world, "epoch": 0, "shares": shares}))
        record = {"epoch": epoch, "loss": epoch_loss, "lr": sched.get_last_lr()[0],
                  "ema_decay": ema.decay(), "seconds": round(time.perf_counter() - t0, 3)}
        log.append(record)
        if main:
            with log_path.open("a") as fh:
                fh.write(json.dumps(record) + "\n")
        bar.set_postfix(loss=f"{record['loss']:.4f}")
        if main and checkpoint_every and (epoch + 1) % checkpoint_every == 0 and epoch + 1 < epochs:
            summary = _summary(log, epochs, batch_size, seed, lr, len(sampler), len(episodes), world)
            save_checkpoint(ema.model, run_dir / "checkpoint", fp16=fp16_weights, extra={"training": summary})
            _plot_loss(log, run_dir / "loss.png")
    summary = _summary(log, epochs, batch_size, seed, lr, len(sampler), len(episodes), world)
    if init is not None:
        summary["init"] = str(init)
    out = run_dir / "checkpoint"
    if main:
        _plot_loss(log, run_dir / "loss.png")
        out = save_checkpoint(ema.model, out, fp16=fp16_weights, extra={"training": summary})
    if acc is not None:
        acc.wait_for_everyone()  # the checkpoint is complete when any process returns
        _end_training(acc, TEARDOWN_SECONDS)
    return out


# How long the process group's teardown may take before a process goes on without it.
TEARDOWN_SECONDS = 60.0


def _end_training(acc: Any, seconds: float) -> bool:
    """``acc.end_training()`` (the process group destroyed), given ``seconds``: True when it ended.

    PyTorch's ``destroy_process_group`` now and then never returns although every process reached
    it (pytorch/pytorch#75097, open); once a two-process run here printed its report and one
    process stayed. The run is complete by then (the barrier passed after the checkpoint), so a
    teardown that hangs is left behind with a warning, and the command ends its process without
    the interpreter's own teardown (:func:`studio.cli.train`)."""
    import sys
    import threading

    failed: list[BaseException] = []

    def end() -> None:
        try:
            acc.end_training()
        except BaseException as exc:  # raised in the caller, as without the thread
            failed.append(exc)

    thread = threading.Thread(target=end, name="end-training", daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        print(f"warning: the process group's teardown did not end in {seconds:g} s (pytorch/pytorch#75097); "
              "the run is complete and this process leaves it behind", file=sys.stderr, flush=True)
        return False
    if failed:
        raise failed[0]
    return True


def _summary(log: list[dict[str, Any]], epochs: int, batch_size: int, seed: int, lr: float,
             windows: int, episodes: int, processes: int = 1) -> dict[str, Any]:
    """The training record stored with a checkpoint (``epochs_done`` < ``epochs`` while running;
    ``batch_size`` is per process, ``processes`` of them)."""
    return {"epochs": epochs, "epochs_done": len(log), "batch_size": batch_size, "seed": seed, "lr": lr,
            "windows": windows, "episodes": episodes, "final_loss": log[-1]["loss"], "seconds": log[-1]["seconds"],
            "processes": processes}


__all__ = ["train", "build_model", "EMA", "cosine_with_warmup", "process_rank"]
