"""How closely a trained policy's samples follow the demonstrations on training observations.

    python experiments/imitation_probe.py runs/train/pour_cont/checkpoint --out docs/results/imitation_probe_pour.json

For the first six demonstrations and windows starting at steps 1, 20, 40 and 50, sample once per
sampler (seed 0) and compare with the demonstrated actions: mean position error, the largest
jump between consecutive executed waypoints, and per window start the worst rotation error
(degrees) and gripper error over the executed steps.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--demos", default=None, help="store (default runs/demos/<task>.zarr)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    import torch

    from policy import GuidanceParams, load_model
    from sim.rotations import rot6d_to_matrix
    from demos import read_episodes

    torch.set_num_threads(1)
    model = load_model(args.checkpoint)
    cfg = model.config
    episodes, _, _ = read_episodes(args.demos or f"runs/demos/{cfg.task}.zarr", cfg.task, "point_cloud")

    def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r1, r2 = (np.stack([rot6d_to_matrix(x) for x in v]) for v in (a, b))
        return np.degrees(np.arccos(np.clip((np.einsum("nij,nij->n", r1, r2) - 1) / 2, -1, 1)))

    rows = []
    for scheduler, steps in (("ddim", 16), ("ddim", 32), ("ddpm", 100)):
        per_start: dict[int, list] = {}
        for e in episodes[:6]:
            for t in (1, 20, 40, 50):
                obs = {"point_cloud": e["point_cloud"][t - 1 : t + 1][None], "state": e["state"][t - 1 : t + 1][None]}
                g = GuidanceParams(mode="none", scheduler=scheduler, steps=steps)
                a = model.sample(obs, guidance=g, seed=0).actions[0]
                demo = e["action"][t - 1 : t - 1 + cfg.horizon]
                n, x = len(demo), min(len(demo), cfg.n_action_steps)
                per_start.setdefault(t, []).append((
                    np.linalg.norm(a[:n, :3] - demo[:, :3], axis=-1).mean(),
                    np.linalg.norm(np.diff(a[: cfg.n_action_steps, :3], axis=0), axis=-1).max(),
                    angle(a[:x, 3:9], demo[:x, 3:9]).max(), np.abs(a[:x, 9] - demo[:x, 9]).max()))
        allv = np.array([v for vs in per_start.values() for v in vs])
        rows.append({"sampler": f"{scheduler}-{steps}", "position_error_m": round(float(allv[:, 0].mean()), 4),
                     "max_jump_m": round(float(allv[:, 1].mean()), 4),
                     "per_window_start": {str(t): {"rotation_error_deg": round(float(np.mean([v[2] for v in vs])), 1),
                                                   "gripper_error": round(float(np.mean([v[3] for v in vs])), 2)}
                                          for t, vs in per_start.items()}})
        print(rows[-1], flush=True)
    demo_jump = np.mean([np.linalg.norm(np.diff(e["action"][t - 1 : t - 1 + cfg.n_action_steps, :3], axis=0), axis=-1).max()
                         for e in episodes[:6] for t in (1, 20, 40, 50)])
    with open(args.out, "w") as fh:
        json.dump({"checkpoint": args.checkpoint, "demo_max_jump_m": round(float(demo_jump), 4), "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
