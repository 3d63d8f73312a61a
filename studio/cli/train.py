"""`lan-o3dp train`: read a demonstration store, train the policy, write the run folder.

    lan-o3dp train --task pick_and_lift --demos demos/pick.zarr --out runs/pick \
        [--epochs 100 --encoder mlp_residual --prediction sample --obs points --batch-size 64 --seed 0]

The store adapter lives here because ``policy`` knows nothing of files and ``demos``
nothing of the policy: the episodes of ``--task`` are read as arrays (the visual key of
``--obs``, ``state``, ``action``) and handed to :func:`policy.train`, which writes
``RUN_DIR/checkpoint`` (safetensors + JSON), ``log.jsonl`` and ``loss.png``. This command
adds ``RUN_DIR/demos.json``: which store and which episodes the run was trained on.

Under ``accelerate launch --num_processes N -m studio train ...`` (DDP on N GPUs or CPU
processes; docs/scale.md) every process trains and only the main one writes and prints.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from studio.cli import CliError, add_json_flag, emit

# --obs value -> the store's data key it trains on.
VISUAL_KEYS = {"points": "point_cloud", "scene": "scene_point_cloud", "rgb": "img"}


def read_episodes(path: str | Path, task: str, obs: str) -> tuple[list[dict[str, Any]], list[int], dict[str, Any]]:
    """:func:`demos.read_episodes` for ``--obs``, its errors as :class:`CliError`."""
    from demos import StoreError, read_episodes as read

    try:
        return read(path, task, VISUAL_KEYS[obs])
    except StoreError as exc:
        problem = exc.problem.replace("; it has", f" for --obs {obs}; it has") if "has no data/" in exc.problem else exc.problem
        raise CliError(f"{exc.path} {problem}") from None


def resample_clouds(episodes: list[dict[str, Any]], key: str, n: int) -> list[dict[str, Any]]:
    """Each step's cloud ``key`` farthest-point sampled down to ``n`` points (as the workcell
    samples its observations, so a policy trained on them sees the same kind of cloud at run time).

    Raises:
        CliError: ``n`` exceeds the stored cloud's size.
    """
    import numpy as np

    from sim.perception import farthest_point_sample

    stored = episodes[0][key].shape[1]
    if n > stored:
        raise CliError(f"--points cannot exceed the stored {key}'s {stored} points, got {n}")
    if n == stored:
        return episodes
    return [{**ep, key: np.stack([farthest_point_sample(np.asarray(c), n)[0] for c in ep[key]])} for ep in episodes]


def resize_images(episodes: list[dict[str, Any]], size: int) -> list[dict[str, Any]]:
    """Each episode's ``img (T, H, W, 3)`` uint8 resized to ``size x size`` with the area filter
    that the policy applies at inference (``policy.encoders.area_resize``)."""
    import numpy as np

    from policy.encoders import area_resize

    return [{**ep, "img": area_resize(np.asarray(ep["img"]), (size, size)).numpy()} for ep in episodes]


def _train(args: argparse.Namespace) -> int:
    if args.epochs < 1 or args.batch_size < 1:
        raise CliError(f"--epochs and --batch-size must be at least 1, got {args.epochs} and {args.batch_size}")
    if args.checkpoint_every < 0:
        raise CliError(f"--checkpoint-every must be 0 (off) or a number of epochs, got {args.checkpoint_every}")
    if args.threads is not None and args.threads < 1:
        raise CliError(f"--threads must be at least 1, got {args.threads}")
    if args.points is not None and args.obs == "rgb":
        raise CliError("--points resamples a point cloud; --obs rgb trains on images")
    if args.points is not None and args.points < 1:
        raise CliError(f"--points must be a positive number of points, got {args.points}")
    if args.image_size is not None and args.obs != "rgb":
        raise CliError("--image-size resizes images; it needs --obs rgb")
    if args.image_size is not None and not 16 <= args.image_size <= 512:
        raise CliError(f"--image-size must be 16..512 pixels, got {args.image_size}")
    episodes, indices, info = read_episodes(args.demos, args.task, args.obs)
    if args.points is not None:
        episodes = resample_clouds(episodes, VISUAL_KEYS[args.obs], args.points)
    if args.image_size is not None:
        stored_size = tuple(episodes[0]["img"].shape[1:3])
        if args.image_size > min(stored_size):
            raise CliError(f"--image-size shrinks the stored {stored_size[0]}x{stored_size[1]} images; "
                           f"give at most {min(stored_size)}, got {args.image_size}")
        episodes = resize_images(episodes, args.image_size)
    import policy  # torch: only once the store is known to be usable
    from policy.train import process_rank

    main = process_rank()[0] == 0
    visual = episodes[0][VISUAL_KEYS[args.obs]]
    shape: dict[str, Any] = {"n_points": visual.shape[1]}
    if args.obs == "rgb":  # random crops of 90% a side, as diffusion_policy's 84 -> 76 and 240 -> 216
        shape = {"image_size": tuple(visual.shape[1:3]), "crop_size": tuple(int(round(0.9 * d)) for d in visual.shape[1:3])}
        if args.image_size is not None and stored_size != shape["image_size"]:
            shape["render_size"] = stored_size  # the env renders at the stored size; the policy filters it down
    encoder = args.encoder or ("resnet18" if args.obs == "rgb" else "mlp_residual")
    try:
        config = policy.PolicyConfig(
            obs_type=args.obs, encoder=encoder, prediction_type=args.prediction, unet_preset=args.preset,
            task=args.task, **shape,
        )
    except ValueError as exc:
        raise CliError(str(exc)) from None
    run_dir = Path(args.out)
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    provenance = {"store": info["path"], "task": args.task, "episodes": indices,
                  "steps": int(sum(len(e["action"]) for e in episodes)), "obs": args.obs,
                  "points": args.points, "image_size": args.image_size}
    if main:
        (run_dir / "demos.json").write_text(json.dumps(provenance, indent=2))
    try:
        checkpoint = policy.train(
            episodes, config, run_dir, epochs=args.epochs, batch_size=args.batch_size, seed=args.seed,
            lr=args.lr, progress=not args.no_progress, threads=args.threads,
            checkpoint_every=args.checkpoint_every, fp16_weights=args.fp16, init=args.init,
        )
    except ValueError as exc:  # a bad --init checkpoint and the like: nothing was trained
        if created and main:
            shutil.rmtree(run_dir, ignore_errors=True)  # leave no half-made run folder behind
        raise CliError(str(exc)) from None
    if not main:
        _leave_if_several_processes()
        return 0  # the main process reports the run
    log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines() if line]
    doc = {
        "checkpoint": str(checkpoint),
        "run_dir": str(run_dir),
        "task": args.task,
        "episodes": len(episodes),
        "steps": provenance["steps"],
        "epochs": args.epochs,
        "final_loss": log[-1]["loss"] if log else None,
        "seconds": log[-1]["seconds"] if log else None,
        "processes": process_rank()[1],
    }
    emit(args, doc, f"trained {args.task} on {len(episodes)} episodes ({doc['steps']} steps), "
                    f"final loss {doc['final_loss']:.4f}; checkpoint: {checkpoint}")
    _leave_if_several_processes()
    return 0


def _leave_if_several_processes() -> None:
    """Under DDP, end this process here, without the interpreter's teardown: once, in the suite,
    a two-process run printed its report and one process never ended. The process group's own
    teardown may have been left behind hanging (:func:`policy.train`, pytorch/pytorch#75097),
    and the interpreter's would wait on it. The run is written and the report printed by now;
    the exit status is 0. One process returns as usual."""
    import os
    import sys

    from policy.train import process_rank

    if process_rank()[1] > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def register(commands: argparse._SubParsersAction, bench: argparse._SubParsersAction) -> None:
    """Add ``train`` to the top-level parser."""
    p = commands.add_parser("train", help="train a policy on a demonstration store")
    p.add_argument("--task", required=True, help="train on the store's episodes of this task")
    p.add_argument("--demos", required=True, help="demonstration store (PATH.zarr)")
    p.add_argument("--out", required=True, help="run folder: checkpoint/, log.jsonl, loss.png, demos.json")
    p.add_argument("--epochs", type=int, default=100, help="passes over all training windows")
    p.add_argument("--obs", choices=sorted(VISUAL_KEYS), default="points",
                   help="points: object-centric cloud; scene: DP3 scene cloud; rgb: images")
    p.add_argument("--points", type=int, default=None,
                   help="farthest-point sample each stored cloud down to this many points (default: as stored)")
    p.add_argument("--image-size", type=int, default=None,
                   help="shrink the stored images to this many pixels a side (area filter) before training; "
                        "at inference the env renders at the stored size and the policy applies the same "
                        "filter (default: as stored)")
    p.add_argument("--encoder", default=None,
                   help="mlp_residual (default for clouds), dp3_mlp, pointnet, resnet18 (rgb)")
    p.add_argument("--prediction", choices=("epsilon", "sample"), default="sample",
                   help="what the network predicts (default sample: 80%% on pour against epsilon's 20%% "
                        "at the same budget, docs/results.md)")
    p.add_argument("--preset", default="default", help="U-Net size: micro, tiny, default, dp, dp3")
    p.add_argument("--batch-size", type=int, default=64, help="windows per optimiser step")
    p.add_argument("--lr", type=float, default=1e-4, help="peak learning rate")
    p.add_argument("--seed", type=int, default=0, help="seeds weights, noise, batches and augmentation")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--checkpoint-every", type=int, default=10,
                   help="also write the checkpoint every this many epochs (0: only at the end)")
    p.add_argument("--init", default=None,
                   help="continue from this checkpoint's weights (same architecture; a new schedule over --epochs)")
    p.add_argument("--fp16", action="store_true", help="store the weights as float16 (half the size, for shipping)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_json_flag(p)
    p.set_defaults(handler=_train)
