"""What guidance does to one sampled trajectory: on one observation of a pour episode with
a bottle in the way, sample with every (scheduler, Q*, mode, rho) from the same noise and
record the trajectory's closest approach to C_ob and its largest jump between waypoints, with
and without guidance on the final denoising step.

    python experiments/guidance_probe.py --out docs/results/guidance_probe_pour.json

The observation is the one the unguided closed loop reaches after 40 control steps of
evaluation seed 2 (the bowl lifted, the bottle ahead).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--steps-before", type=int, default=40)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    import torch

    from policy import load_model
    from sim import Env, ObstacleRequest
    from studio.evaluation import default_checkpoint
    from studio.closed_loop import ClosedLoop, env_options

    torch.set_num_threads(1)
    ckpt = args.checkpoint or str(default_checkpoint("pour"))
    model = load_model(ckpt)
    env = Env("pour", **env_options(model.config))
    loop = ClosedLoop(model, [env], guidance=[model.config.guidance.replace(mode="none")], record_history=False)
    loop.reset(args.seed, obstacles=[ObstacleRequest.parse("bottle")], noise_seed=args.seed)
    for _ in range(args.steps_before):
        loop.step()
    inf = loop.infer()
    c_ob = inf.c_ob[0]
    hist = list(loop.sides[0].history)
    obs = {k: np.stack([h[k] for h in hist])[None] for k in hist[0]}
    rows = []
    for scheduler, steps in (("ddim", 16), ("ddpm", 100)):
        for q_star in (0.10, 0.20):
            for mode in ("none", "noisy", "clean"):
                for rho in ((0.0,) if mode == "none" else (0.003, 0.01, 0.03, 0.1)):
                    for last_step in ((True,) if mode == "none" else (True, False)):
                        g = model.config.guidance.replace(mode=mode, rho=rho, q_star=q_star, scheduler=scheduler,
                                                          steps=steps, last_step=last_step,
                                                          c_ob="once")  # the probe measures the one C_ob
                        a = model.sample(obs, guidance=g, c_ob=c_ob, seed=0).actions[0, :, :3]
                        rows.append({"scheduler": f"{scheduler}-{steps}", "q_star": q_star, "mode": mode, "rho": rho,
                                     "last_step": last_step,
                                     "min_distance": round(float(np.linalg.norm(a - c_ob, axis=-1).min()), 4),
                                     "max_jump": round(float(np.linalg.norm(np.diff(a, axis=0), axis=-1).max()), 4)})
                        print(rows[-1], flush=True)
    doc = {"checkpoint": ckpt, "prediction_type": model.config.prediction_type, "seed": args.seed, "steps_before": args.steps_before,
           "ee": [round(float(v), 4) for v in inf.ee_position[0]], "c_ob": [round(float(v), 4) for v in c_ob], "rows": rows}
    with open(args.out, "w") as fh:
        json.dump(doc, fh, indent=2)
    env.close()


if __name__ == "__main__":
    main()
