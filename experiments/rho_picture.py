"""The paper's Figure 8 in our workcell: executed end-effector paths over one scene for
several rho (clean guidance), or for several Q* at one rho, top and side views, the
obstacle's bounding box drawn.

    python experiments/rho_picture.py --task pour --obstacle bottle --seed 0 \
        --rhos 0,0.003,0.01,0.03,0.1 --out docs/results/rho_paths_pour_bottle.png
    python experiments/rho_picture.py --task pour --obstacle bottle --seed 0 \
        --rhos 0.03 --q-stars 0,0.05,0.1,0.2 --out docs/results/q_paths_pour_bottle.png

Every rho is one side of the same batched closed loop: same scene, same noise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pybullet as p  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pour")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--obstacle", default="bottle")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rhos", default="0,0.003,0.01,0.03,0.1")
    ap.add_argument("--q-star", type=float, default=None, help="one Q* for every rho (default: the checkpoint's)")
    ap.add_argument("--q-stars", default=None, help="several Q* at the one rho of --rhos instead (0: unguided)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    try:
        rhos = [float(r) for r in args.rhos.split(",")]
        q_stars = None if args.q_stars is None else [float(v) for v in args.q_stars.split(",")]
    except ValueError:
        ap.error(f"--rhos and --q-stars take comma-separated numbers in metres, got {args.rhos!r} and {args.q_stars!r}")
    if q_stars is not None and (len(rhos) != 1 or rhos[0] <= 0 or args.q_star is not None or min(q_stars) < 0):
        ap.error("--q-stars takes Q* >= 0 (0: unguided), one positive rho in --rhos, and no --q-star")

    import torch

    from policy import load_model
    from sim import Env, ObstacleRequest
    from studio.evaluation import default_checkpoint
    from studio.closed_loop import ClosedLoop, env_options

    torch.set_num_threads(1)
    ckpt = args.checkpoint or str(default_checkpoint(args.task))
    model = load_model(ckpt)
    base = model.config.guidance
    if q_stars is not None:  # one rho, several Q*
        sides = [(f"Q*={q:g}", base.replace(mode="clean", rho=rhos[0], q_star=q)) if q > 0
                 else ("unguided", base.replace(mode="none", rho=0.0)) for q in q_stars]
        varied = f"Q*, rho={rhos[0]:g}"
    else:
        extra = {"q_star": args.q_star} if args.q_star is not None else {}
        sides = [(f"rho={r:g}" if r > 0 else "unguided", base.replace(mode="clean" if r > 0 else "none", rho=r, **extra))
                 for r in rhos]
        varied = "rho" + (f", Q*={args.q_star:g}" if args.q_star is not None else "")
    params = [g for _, g in sides]
    envs = [Env(args.task, **env_options(model.config)) for _ in sides]
    loop = ClosedLoop(model, envs, guidance=params, record_history=False)
    loop.reset(args.seed, obstacles=[ObstacleRequest.parse(args.obstacle)], noise_seed=args.seed)
    env = envs[0]
    body = next(o.body for o in env.objects.values() if o.role == "obstacle")
    lo, hi = (np.asarray(v) for v in p.getAABB(body, physicsClientId=env.cid))  # where it stood at the start
    figures = loop.run(envs[0].max_steps)

    fig, (top, side) = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (i, j), name in ((top, (0, 1), "top view (x, y)"), (side, (0, 2), "side view (x, z)")):
        ax.add_patch(plt.Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], color="0.6", alpha=0.5, label=args.obstacle))
        for (tag, _), s, f in zip(sides, loop.sides, figures):
            trail = np.asarray(s.trail)
            outcome = ("success" if f.success else "fail") + (", collision" if f.collisions else "")
            ax.plot(trail[:, i], trail[:, j], lw=1.5, label=f"{tag} ({outcome})")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)" if j == 1 else "z (m)")
    handles, labels = top.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=3)  # below the axes, clear of the paths
    fig.suptitle(f"{args.task}, seed {args.seed}: clean guidance over {varied}, executed end-effector paths")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    root = Path(__file__).resolve().parents[1]
    where = Path(ckpt).resolve()
    record = {"task": args.task, "checkpoint": str(where.relative_to(root)) if where.is_relative_to(root) else ckpt,
              "obstacle": args.obstacle, "seed": args.seed,
              "sides": [{"mode": g.mode, "rho": g.rho, "q_star": g.q_star, "success": bool(f.success),
                         "collision_steps": f.collisions,
                         "min_clearance": None if not np.isfinite(f.min_clearance) else round(float(f.min_clearance), 4)}
                        for (_, g), f in zip(sides, figures)]}
    Path(args.out).with_suffix(".json").write_text(json.dumps(record, indent=2))
    print(json.dumps(record))
    for e in envs:
        e.close()


if __name__ == "__main__":
    main()
