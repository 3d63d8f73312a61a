"""Tables (markdown on stdout) and plots (docs/results/*.png) from the experiments' JSON.

    python experiments/report.py > /tmp/tables.md          # every table, by section
    python experiments/report.py --write docs/results.md   # the template filled in
    python experiments/report.py --dir docs/results/epsilon   # the first round (epsilon prediction)

Reads whatever docs/results/ holds; a missing experiment is reported as missing.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"  # the default documents folder
MODES = ("none", "noisy", "clean")
TASKS = ("pour", "bottle_upright", "brush", "tape_to_drawer")
OBSTACLES = ("bottle", "box", "kettle", "phone", "laptop")


# Where the documents are read from and whether plots are drawn (set by configure()).
WHERE = {"results": RESULTS, "plots": True}


def configure(results: Path, plots: bool) -> None:
    """Read documents from ``results`` (and write plots there when ``plots``)."""
    WHERE.update(results=Path(results).resolve(), plots=bool(plots))


def save(fig, name: str) -> None:
    if WHERE["plots"]:
        fig.savefig(WHERE["results"] / name, dpi=110)


def load(name: str) -> dict | None:
    path = WHERE["results"] / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


# Experiment 1's columns: observation, its encoder, the evaluation document of task T.
REPRESENTATIONS = (("object-centric cloud", "MLP+residual, 256 pts", "{}_success"),
                   ("scene cloud (DP3)", "DP3 MLP, 512 pts", "{}_scene_success"),
                   ("RGB (DP)", "ResNet-18, 84x84 crop 76", "{}_rgb_success"))


def training_times() -> str:
    """Experiment 1's runs: epochs and wall-clock minutes of each observation type's run per task."""
    out: list[str] = []
    runs = (("object-centric", "train_{}_sample"), ("scene cloud (DP3)", "train_{}_scene"), ("RGB (DP), 84x84", "train_{}_rgb"))
    out.append("| task | epochs | " + " | ".join(f"{label}: minutes" for label, _ in runs) + " |\n|---|---|" + "---|" * len(runs))
    for task in TASKS:
        docs = [load(pattern.format(task)) for _, pattern in runs]
        epochs = next((str(d["epochs"]) for d in docs if d), "-")
        out.append(f"| {task} | {epochs} | " + " | ".join(f"{d['seconds'] / 60:.0f}" if d else "not run" for d in docs) + " |")
    return "\n".join(out)


def grouped_bars(groups: list[str], series: dict[str, list[float]], title: str, plot: str,
                 ylabel: str = "success (20 episodes)") -> None:
    """One bar per (group, series) pair, the series side by side within each group; saved as ``plot``."""
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    width = 0.8 / len(series)
    for j, (label, values) in enumerate(series.items()):
        bars = ax.bar([i + (j - (len(series) - 1) / 2) * width for i in range(len(groups))], values, width, label=label)
        # the rate over each bar, so that 0% reads apart from a run that was not made (no bar, no label)
        ax.bar_label(bars, labels=["" if v != v else f"{100 * v:.0f}" for v in values], fontsize=5, padding=1)
    ax.set_xticks(range(len(groups)), groups, fontsize=7)
    ax.set_ylim(0, 1.2)  # room above the bars for the legend
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper center", ncol=len(series))
    fig.tight_layout()
    save(fig, plot)
    plt.close(fig)


def success_table() -> str:
    out: list[str] = []
    head = " | ".join(f"{obs}: {enc}" for obs, enc, _ in REPRESENTATIONS)
    out.append(f"| task | episodes | {head} |\n|---|---|" + "---|" * len(REPRESENTATIONS))
    rates: dict[str, list[float]] = {obs: [] for obs, _, _ in REPRESENTATIONS}
    for task in TASKS:
        cells, episodes = [], "-"
        for obs, _, pattern in REPRESENTATIONS:
            doc = load(pattern.format(task)) if pattern else None
            if doc:
                episodes = str(doc["episodes"])
                rates[obs].append(doc["success_rate"])
            cells.append(pct(doc["success_rate"]) if doc else "not run")
        out.append(f"| {task} | {episodes} | " + " | ".join(cells) + " |")
    out.append("| **mean** | | " + " | ".join(
        (f"**{pct(sum(r) / len(r))}**" + ("" if len(r) == len(TASKS) else f" ({len(r)} of {len(TASKS)} tasks)")) if r else "-"
        for r in rates.values()) + " |")
    measured = {obs: [(load(p.format(t)) or {}).get("success_rate", float("nan")) for t in TASKS]  # no bar: not run
                for obs, _, p in REPRESENTATIONS if rates[obs]}
    if len(measured) > 1:
        grouped_bars(list(TASKS), measured, "observation type, same U-Net and budget", "representation.png")
    return "\n".join(out)


# Experiment 2 at one budget per task (each task's shipped epochs, lr 3e-4, seed 0; each row
# differs from the shipped run, the first, in one setting): labels, then per task the evaluation
# document and the training summary (the epsilon rows are the first round's runs/train/<task>).
MATCHED = (("MLP+residual", "sample", {t: (f"{t}_success", f"train_{t}_sample") for t in ("pour", "brush")}),
           ("DP3 MLP", "sample", {t: (f"{t}_dp3_mlp_success", f"train_{t}_dp3_mlp") for t in ("pour", "brush")}),
           ("PointNet", "sample", {t: (f"{t}_pointnet_success", f"train_{t}_pointnet") for t in ("pour", "brush")}),
           ("MLP+residual", "epsilon", {"pour": ("pour80_success", "train_pour80"),
                                        "brush": ("brush_epsilon_success", "train_brush_epsilon")}))
MATCHED_TASKS = ("pour", "brush")


def matched_table() -> str:
    out: list[str] = []
    if not load("pour80_success"):  # only the second round has the matched runs
        out.append("Not run in this round.")
        return "\n".join(out)
    out.append("| encoder | prediction | " + " | ".join(f"{t}: success | {t}: training (s), final loss" for t in MATCHED_TASKS)
          + " | mean |\n|---|---|" + "---|---|" * len(MATCHED_TASKS) + "---|")
    bars = []
    for enc, pred, docs in MATCHED:
        cells, rates = [], []
        for t in MATCHED_TASKS:
            name, train = docs[t]
            doc, run = load(name), load(train)
            cells.append(pct(doc["success_rate"]) if doc else "not run")
            cells.append(f"{run['seconds']:.0f}, {run['final_loss']:.4f}" if run else "-")
            if doc:
                rates.append(doc["success_rate"])
        mean = pct(sum(rates) / len(rates)) if len(rates) == len(MATCHED_TASKS) else "-"
        out.append(f"| {enc} | {pred} | " + " | ".join(cells) + f" | **{mean}** |")
        bars.append((f"{enc}, {pred}", [(load(docs[t][0]) or {}).get("success_rate") for t in MATCHED_TASKS]))
    grouped_bars([label.replace(", ", "\n") for label, _ in bars],
                 {t: [v[j] or 0.0 for _, v in bars] for j, t in enumerate(MATCHED_TASKS)},
                 "encoder and prediction type at one budget per task", "matched.png")
    return "\n".join(out)


def generalisation_table() -> str:
    out: list[str] = []
    rows = [("front camera (training view)", "success"), ("camera front_left", "success_camera_front_left"),
            ("camera front_right", "success_camera_front_right"), ("clutter (4 distractors)", "success_clutter"),
            ("similar (2 look-alikes)", "success_similar"), ("instance (other geometry)", "success_instance")]
    runs = (("object-centric", "pour"), ("scene cloud (DP3)", "pour_scene"), ("RGB (DP)", "pour_rgb"))
    out.append("| pour, condition | episodes | " + " | ".join(label for label, _ in runs) + " |\n|---|---|" + "---|" * len(runs))
    changed: list[list[float]] = [[] for _ in runs]
    for i, (label, name) in enumerate(rows):
        docs = [load(f"{run}_{name}") if run else None for _, run in runs]
        episodes = next((str(d["episodes"]) for d in docs if d), "-")
        out.append(f"| {label} | {episodes} | " + " | ".join(pct(d["success_rate"]) if d else "not run" for d in docs) + " |")
        for j, d in enumerate(docs):
            if d and i > 0:
                changed[j].append(d["success_rate"])
    out.append(f"| **mean of the {len(rows) - 1} changed conditions** | | " + " | ".join(
        f"**{pct(sum(c) / len(c))}**" if len(c) == len(rows) - 1 else "-" for c in changed) + " |")
    series = {label: [(load(f"{run}_{name}") or {}).get("success_rate", float("nan")) for _, name in rows]
              for (label, run), c in zip(runs, changed) if c}
    grouped_bars([label.replace(" (", "\n(").replace("camera ", "camera\n") for label, _ in rows], series,
                 "pour: training view and five changed conditions", "generalisation.png",
                 ylabel="success (20 / 10 episodes)")
    return "\n".join(out)


def avoidance_rows(prefix: str = "", suffix: str = "", tasks=("pour", "brush", "tape_to_drawer")) -> list[tuple[str, str, dict]]:
    rows = []
    for task in tasks:
        for o in OBSTACLES:
            doc = load(f"{task}_{prefix}avoid_{o}{suffix}")
            if doc:
                rows.append((task, o, {r["mode"]: r for r in doc["results"]}))
    return rows


def avoidance_table(rows: list[tuple[str, str, dict]], plot: str, title: str) -> str:
    out: list[str] = []
    out.append("| task | obstacle | mode | rho (m) | Q* (m) | success | collision-free | success and collision-free |\n"
          "|---|---|---|---|---|---|---|---|")
    for task, o, by_mode in rows:
        for m in MODES:
            r = by_mode.get(m)
            if r:
                rho = "" if m == "none" else f"{r['guidance']['rho']:g}"
                q = "" if m == "none" else f"{r['guidance']['q_star']:g}"
                out.append(f"| {task} | {o} | {m} | {rho} | {q} | {pct(r['success'])} | {pct(r['collision_free'])} | "
                      f"**{pct(r['success_and_collision_free'])}** |")
    if not rows:
        return "\n".join(out)
    for key in ("collision_free", "success_and_collision_free"):
        means = {m: sum(b[m][key] for _, _, b in rows if m in b) / len(rows) for m in MODES}
        out.append(f"| mean over {len(rows)} settings | | | | | | {key.replace('_', ' ')} | "
              + ", ".join(f"{m} {pct(means[m])}" for m in MODES) + " |")
    fig, axs = plt.subplots(1, 2, figsize=(max(8, 2.0 * len(rows)), 3.4), sharey=True)
    width = 0.27
    for ax, key in zip(axs, ("collision_free", "success_and_collision_free")):
        for j, m in enumerate(MODES):
            ax.bar([i + (j - 1) * width for i in range(len(rows))], [b[m][key] for _, _, b in rows], width, label=m)
        ax.set_xticks(range(len(rows)), [f"{t}\n{o}" for t, o, _ in rows], fontsize=7)
        ax.set_title(key.replace("_", " "), fontsize=9)
        ax.set_ylim(0, 1.05)
    axs[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save(fig, plot)
    plt.close(fig)
    return "\n".join(out)


def parts_table(prefix: str = "") -> str:
    """Which part of the robot touched the obstacle: control steps with a contact, summed over
    each setting's episodes (a step may count for two parts), per mode."""
    out: list[str] = []
    rows = []
    for task in ("pour", "brush", "tape_to_drawer"):
        for o in OBSTACLES:
            doc = load(f"{task}_{prefix}avoid_{o}")
            if doc and all("collision_parts" in r for ep in doc["per_episode"] for r in ep):
                rows.append((task, o, doc))
    if not rows:
        out.append("Not recorded in these documents (evaluations before collision parts were recorded).")
        return "\n".join(out)
    parts_of = list(rows[0][2]["per_episode"][0][0]["collision_parts"])  # sim.COLLISION_PARTS, as recorded
    out.append("| task | obstacle | mode | steps in contact | " + " | ".join(parts_of) + " |\n|---|---|---|---|"
          + "---|" * len(parts_of))
    for task, o, doc in rows:
        for m in MODES:
            eps = [r for ep in doc["per_episode"] for r in ep if r["mode"] == m]
            if not eps:
                continue
            parts = [sum(r["collision_parts"].get(k, 0) for r in eps) for k in parts_of]
            out.append(f"| {task} | {o} | {m} | {sum(r['collision_steps'] for r in eps)} | " + " | ".join(map(str, parts)) + " |")
    return "\n".join(out)


def rho_sweep() -> str:
    out: list[str] = []
    fig, ax = plt.subplots(figsize=(8, 3.6))
    found = False
    curves: dict[str, dict[float, float]] = {}  # one line per task, mode and Q*, over every grid run
    for name in ("pour_calibrate", "pour_calibrate_q020", "brush_calibrate", "brush_calibrate_wide",
                 "tape_to_drawer_calibrate", "tape_to_drawer_calibrate_wide",
                 "pour_carried_calibrate", "brush_carried_calibrate", "tape_to_drawer_carried_calibrate",
                 "pour_per_waypoint_calibrate", "brush_per_waypoint_calibrate", "tape_to_drawer_per_waypoint_calibrate"):
        doc = load(name)
        if not doc:
            continue
        found = True
        q = doc["guidance"].get("q_star", 0.1)
        cost = doc["guidance"].get("cost", "ee")
        per_wp = doc["guidance"].get("c_ob", "once") == "per_waypoint"
        task = doc["task"]
        out.append(f"\n`{name}`: {task}, Q* = {q:g} m, cost {cost}" + (", C_ob per waypoint" if per_wp else "") + f", calibration seeds {doc['seeds'][0]}..{doc['seeds'][-1]}, "
              f"obstacles {', '.join(doc['obstacles'])}; best rho {doc['rho']}. Cells: success and collision-free"
              + (" (success / collision-free)" if "rates" in doc else "") + "\n")
        out.append("| rho (m) | " + " | ".join(m for m in doc["rho"]) + " |\n|---|" + "---|" * len(doc["rho"]))
        for r in doc["grid"]:
            cells = []
            for m in doc["rho"]:
                key = f"{m}@{r:g}"
                cell = pct(doc["score"][key])
                if "rates" in doc:
                    cell += f" ({pct(doc['rates'][key]['success'])} / {pct(doc['rates'][key]['collision_free'])})"
                cells.append(cell)
            out.append(f"| {r:g} | " + " | ".join(cells) + " |")
        for m in doc["rho"]:
            if "rates" in doc:
                variant = ", carried" if cost == "carried" else (", per waypoint" if per_wp else "")
                curves.setdefault(f"{task} {m}, Q*={q:g}{variant}", {}).update(
                    {r: doc["rates"][f"{m}@{r:g}"]["collision_free"] for r in doc["grid"]})
    colours = plt.get_cmap("tab20").colors
    for k, (label, points) in enumerate(curves.items()):
        grid = sorted(points)
        ax.plot(grid, [points[r] for r in grid], marker="o", label=label, color=colours[k % len(colours)],
                linestyle="--" if label.endswith("carried") else (":" if label.endswith("per waypoint") else "-"))
    if found:
        ax.set_xscale("log")
        ax.set_xlabel("rho (m)")
        ax.set_ylabel("collision-free")
        ax.set_ylim(0, 1.05)
        ax.set_title("rho sweep on calibration seeds: collision-free rate", fontsize=9)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
        fig.tight_layout()
        save(fig, "rho_sweep.png")
    plt.close(fig)
    return "\n".join(out)


def q_sweep() -> str:
    """Rates against Q* at each task's one rho: run.py's q_sweep group and the calibrations at
    0.10 m (and pour's at 0.20 m), whose grids hold that rho."""
    out: list[str] = []
    from run import q_sweep_names  # the group's document names

    rows: dict[tuple[str, str, float], dict[float, dict]] = {}  # (task, mode, rho) -> Q* -> rates
    for task in ("pour", "brush", "tape_to_drawer"):
        base = load(f"{task}_calibrate")
        own = [doc for _, name in q_sweep_names(task) if (doc := load(name))]
        if not base or "rates" not in base or not own:
            continue  # the sweep did not run for this task
        rho = base["rho"]["clean"]  # the rho run.py's q_sweep used
        for doc in [base, *([load("pour_calibrate_q020")] if task == "pour" else []), *own]:
            guidance = (doc or {}).get("guidance", {})
            if not doc or "rates" not in doc or guidance.get("cost", "ee") != "ee" or rho not in doc["grid"]:
                continue
            for m in doc["rho"]:
                key = f"{m}@{rho:g}"
                rows.setdefault((task, m, rho), {})[guidance.get("q_star", 0.1)] = {
                    **doc["rates"][key], "success_and_collision_free": doc["score"][key]}
    if not rows:
        out.append("Not run (`python experiments/run.py q_sweep`).")
        return "\n".join(out)
    qs = sorted({q for v in rows.values() for q in v})
    out.append("Cells: success and collision-free (success / collision-free), calibration seeds 500-503.\n")
    out.append("| task | mode | rho (m) | " + " | ".join(f"Q* = {q:g} m" for q in qs) + " |\n|---|---|---|" + "---|" * len(qs))
    for (task, m, rho), v in rows.items():
        cells = [f"{pct(v[q]['success_and_collision_free'])} ({pct(v[q]['success'])} / {pct(v[q]['collision_free'])})"
                 if q in v else "-" for q in qs]
        out.append(f"| {task} | {m} | {rho:g} | " + " | ".join(cells) + " |")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    colours = plt.get_cmap("tab10").colors
    tasks = list(dict.fromkeys(task for task, _, _ in rows))  # one colour per task, the mode by line style
    for (task, m, rho), v in rows.items():
        grid = sorted(v)
        for ax, key in zip(axes, ("collision_free", "success_and_collision_free")):
            ax.plot(grid, [v[q][key] for q in grid], marker="o", color=colours[tasks.index(task) % len(colours)],
                    linestyle="-" if m == "clean" else "--", label=f"{task} {m}, rho={rho:g}")
    for ax, title in zip(axes, ("collision-free", "successful and collision-free")):
        ax.set_xlabel("Q* (m)")
        ax.set_title(title, fontsize=9)
        ax.set_ylim(0, 1.05)
    axes[1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.suptitle("Q* sweep on calibration seeds (one rho per task)", fontsize=9)
    fig.tight_layout()
    save(fig, "q_sweep.png")
    plt.close(fig)
    return "\n".join(out)


def brush_more_table() -> str:
    """The two costs on brush's 20 further evaluation scenes (seeds 10-29), and with seeds 0-9 added."""
    out: list[str] = []
    out.append("| obstacle | cost | rho (m) | scenes | unguided: success and collision-free | clean: success | clean: collision-free | "
          "clean: success and collision-free | over seeds 0-29 (clean) |\n|---|---|---|---|---|---|---|---|---|")
    for o in ("bottle", "kettle"):
        for prefix, cost in (("", "ee"), ("carried_", "carried")):
            doc, first = load(f"brush_{prefix}avoid_{o}_s10"), load(f"brush_{prefix}avoid_{o}")
            if not doc:
                continue
            by = {r["mode"]: r for r in doc["results"]}
            n = len(doc["seeds"])
            both = "-"
            if first:
                f = {r["mode"]: r for r in first["results"]}["clean"]
                hits = round(by["clean"]["success_and_collision_free"] * n + f["success_and_collision_free"] * len(first["seeds"]))
                both = f"{hits}/{n + len(first['seeds'])}"
            out.append(f"| {o} | {cost} | {by['clean']['guidance']['rho']:g} | {doc['seeds'][0]}-{doc['seeds'][-1]} | "
                  f"{pct(by['none']['success_and_collision_free'])} | {pct(by['clean']['success'])} | "
                  f"{pct(by['clean']['collision_free'])} | **{pct(by['clean']['success_and_collision_free'])}** | {both} |")
    return "\n".join(out)


def room_table() -> str:
    """experiments/task_room.py: the clearance the scripted demonstration itself keeps."""
    out: list[str] = []
    doc = load("task_room")
    if not doc:
        out.append("Not run (`python experiments/task_room.py --out docs/results/task_room.json`).")
        return "\n".join(out)
    qs = [f"{q:g}" for q in doc["q_stars"]]
    out.append(f"| task | obstacle | scenes | expert's path through the obstacle | clearance at the task's end, median (m) | "
          + " | ".join(f"end clearance < {q} m" for q in qs) + " |\n|---|---|---|---|---|" + "---|" * len(qs))
    for r in doc["rows"]:
        n = len(r["scenes"])
        out.append(f"| {r['task']} | {r['obstacle']} | {n} | {r['path_blocked']}/{n} | {r['median_final_clearance']:.3f} | "
              + " | ".join(f"{r['final_below'][q]}/{n}" for q in qs) + " |")
    total = sum(len(r["scenes"]) for r in doc["rows"])
    out.append(f"| all | | {total} | {sum(r['path_blocked'] for r in doc['rows'])}/{total} | | "
          + " | ".join(f"{sum(r['final_below'][q] for r in doc['rows'])}/{total}" for q in qs) + " |")
    return "\n".join(out)


def probe_table() -> str:
    """Closest approach of one sampled trajectory to C_ob (experiments/guidance_probe.py), for the
    shipped sample-prediction policy and the first round's epsilon one, DDIM-16, Q* = 0.20 m."""
    out: list[str] = []
    docs = {"sample": load("guidance_probe_pour"), "epsilon": load("epsilon/guidance_probe_pour")}
    if not all(docs.values()):
        return "\n".join(out)
    out.append("| prediction | mode | rho (m) | closest approach, with last step (m) | without (m) | largest jump with / without (m) |\n"
          "|---|---|---|---|---|---|")
    for pred, doc in docs.items():
        rows = [r for r in doc["rows"] if r["scheduler"] == "ddim-16" and r["q_star"] == 0.2]
        base = next(r for r in rows if r["mode"] == "none")
        out.append(f"| {pred} | none | | {base['min_distance']:.3f} | | {base['max_jump']:.3f} |")
        for mode in ("noisy", "clean"):
            for rho in sorted({r["rho"] for r in rows if r["mode"] == mode}):
                w = next(r for r in rows if r["mode"] == mode and r["rho"] == rho and r.get("last_step", True))
                wo = next((r for r in rows if r["mode"] == mode and r["rho"] == rho and r.get("last_step") is False), None)
                out.append(f"| {pred} | {mode} | {rho:g} | {w['min_distance']:.3f} | {wo['min_distance']:.3f} | "
                      f"{w['max_jump']:.3f} / {wo['max_jump']:.3f} |" if wo else f"| {pred} | {mode} | {rho:g} | {w['min_distance']:.3f} | - | - |")
    return "\n".join(out)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials (95% by default)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def rate_ci(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n} ({100 * lo:.0f}-{100 * hi:.0f}%)"


# Blocked-path scenes (issue 18): (policy label, document of task T and obstacle O).
BLOCKED_POLICIES = (("scripted demos (shipped)", "{t}_blocked_scripted_avoid_{o}"),
                    ("human-style demos", "{t}_human_blocked_avoid_{o}"),
                    ("human-style demos, clean at rho 0.3", "{t}_human_blocked_avoid_{o}_rho03"))
OPTIONAL = ("_rho03",)  # rows shown only where the document exists
BLOCKED_SETTINGS = (("pour", "bottle"), ("brush", "kettle"))


def blocked_table() -> str:
    """Per setting and policy, per mode: success, collision-free and both with Wilson 95%
    intervals; the paired count of scenes clean won and lost against unguided."""
    out: list[str] = []
    out.append("| task | obstacle | policy | mode | rho (m) | success | collision-free | success and collision-free | steps in contact |\n"
          "|---|---|---|---|---|---|---|---|---|")
    pairs = []
    for t, o in BLOCKED_SETTINGS:
        for label, pattern in BLOCKED_POLICIES:
            doc = load(pattern.format(t=t, o=o))
            if not doc:
                if not pattern.endswith(OPTIONAL):
                    out.append(f"| {t} | {o} | {label} | not run | | | | | |")
                continue
            eps = doc["per_episode"]
            n = len(eps)
            modes = [r["mode"] for r in eps[0]]
            for i, m in enumerate(modes):
                recs = [ep[i] for ep in eps]
                rho = "" if m == "none" else f"{doc['results'][i]['guidance']['rho']:g}"
                both = sum(r["success"] and r["collision_free"] for r in recs)
                out.append(f"| {t} | {o} | {label} | {m} | {rho} | {rate_ci(sum(r['success'] for r in recs), n)} | "
                      f"{rate_ci(sum(r['collision_free'] for r in recs), n)} | **{rate_ci(both, n)}** | "
                      f"{sum(r['collision_steps'] for r in recs)} |")
            if "clean" in modes and "none" in modes:
                ci, ni = modes.index("clean"), modes.index("none")
                good = [ep[ci]["success"] and ep[ci]["collision_free"] for ep in eps]
                base = [ep[ni]["success"] and ep[ni]["collision_free"] for ep in eps]
                pairs.append((t, o, label, sum(g and not b for g, b in zip(good, base)),
                              sum(b and not g for g, b in zip(good, base)), n))
    if pairs:
        out.append("\nPaired (the modes share every scene and every noise draw): scenes where clean guidance was "
              "successful and collision-free and the unguided side was not, and the reverse.\n")
        out.append("| task | obstacle | policy | clean only | unguided only | scenes |\n|---|---|---|---|---|---|")
        for t, o, label, won, lost, n in pairs:
            out.append(f"| {t} | {o} | {label} | {won} | {lost} | {n} |")
    return "\n".join(out)


def blocked_scenes_table() -> str:
    """Acceptance of the blocked-path rule on the evaluation documents: seeds tried from 40 on,
    accepted, and the rejections by reason; then the accepted seeds and their detours."""
    out: list[str] = []
    rows = []
    for t, o in BLOCKED_SETTINGS:
        doc = next((d for d in (load(p.format(t=t, o=o)) for _, p in BLOCKED_POLICIES) if d and "placement" in d), None)
        if doc and doc["placement"].get("rule") == "blocked":
            rows.append((t, o, doc["placement"]))
    if not rows:
        out.append("Not run yet.")
        return "\n".join(out)
    out.append("| task | obstacle | seeds tried | accepted | too close to a target | expert's path clear | no clean detour |"
          "\n|---|---|---|---|---|---|---|")
    for t, o, pl in rows:
        reasons = [r["reason"] for r in pl["rejected"]]
        close, clear, other = _rejections(reasons)
        out.append(f"| {t} | {o} | {pl['tried']} | {len(pl['accepted'])} ({pct(len(pl['accepted']) / pl['tried'])}) | "
              f"{close} | {clear} | {other} |")
    out.append("")
    for t, o, pl in rows:
        scenes = ", ".join(f"{a['seed']} ({a['detour']})" for a in pl["accepted"])
        out.append(f"- {t} / {o}, accepted seeds (the detour that cleared it): {scenes}")
    return "\n".join(out)


def spread_table() -> str:
    """`eval probe` of the shipped (scripted-demonstration) and the human-style policies."""
    out: list[str] = []
    out.append("| task | policy | spread over 16 noise seeds (mm) | push share after step 0 / 8 / 12 / 14 / 15 |\n|---|---|---|---|")
    for t in ("pour", "brush"):
        for label, name in (("scripted demos (shipped)", f"{t}_probe"), ("human-style demos", f"{t}_human_probe")):
            doc = load(name)
            if not doc:
                out.append(f"| {t} | {label} | not run | |")
                continue
            sv = doc["survival"]
            picks = [sv[i] for i in (0, 8, 12, 14, len(sv) - 1) if i < len(sv)]
            out.append(f"| {t} | {label} | {doc['spread_mm']:.2f} | " + " / ".join(f"{v:.3f}" for v in picks) + " |")
    return "\n".join(out)


def human_success_table() -> str:
    out: list[str] = []
    out.append("| task | scripted demos, 80 epochs | human-style demos | their epochs | shipped |\n|---|---|---|---|---|")
    # bottle_upright: 50 epochs on two threads (experiments/run.py ship_bottle_upright)
    for t, epochs, shipped in (("pour", 60, "scripted"), ("brush", 60, "scripted"), ("bottle_upright", 50, "human-style")):
        old, new = load(f"{t}_success"), load(f"{t}_human_success")
        cell = lambda d: rate_ci(round(d["success_rate"] * d["episodes"]), d["episodes"]) if d else "not run"  # noqa: E731
        out.append(f"| {t} | {cell(old)} | {cell(new)} | {epochs} | {shipped} |")
    return "\n".join(out)


def latency_table() -> str:
    out: list[str] = []
    doc = load("bench_policy")
    if not doc:
        return "\n".join(out)
    out.append(f"\n`lan-o3dp bench policy --threads {doc['threads']}`, preset {doc['model']['preset']} "
          f"({doc['model']['params'] / 1e6:.2f} M parameters), batch 1 unless noted, p50 ms:\n")
    out.append("| scheduler | mode | grad | batch | torch | onnx |\n|---|---|---|---|---|---|")
    rows: dict[tuple, dict] = {}
    for r in doc["results"]:
        if r.get("c_ob", "once") != "once" or r.get("cost", "ee") != "ee" or r.get("spinning"):
            continue  # per-waypoint, carried and spinning rows have their own tables
        rows.setdefault((r["scheduler"], r["steps"], r["mode"], r.get("grad", ""), r["batch"]), {})[r["backend"]] = r["ms_p50"]
    for (s, n, m, g, b), v in rows.items():
        out.append(f"| {s.upper()}-{n} | {m} | {g} | {b} | {v.get('torch', '-')} | {v.get('onnx', '-')} |")
    return "\n".join(out)


def c_ob_latency() -> str:
    """One C_ob against each waypoint's own, from one `bench policy` run (clean mode)."""
    out: list[str] = []
    doc = load("bench_policy_c_ob")
    if not doc:
        out.append("Not run (`lan-o3dp bench policy --schedulers ddim --json > docs/results/bench_policy_c_ob.json`).")
        return "\n".join(out)
    out.append(f"`lan-o3dp bench policy --threads {doc['threads']} --schedulers ddim`, clean mode, p50 ms "
          f"(per_waypoint / once in brackets):\n")
    out.append("| backend | scheduler | grad | batch | once | per_waypoint |\n|---|---|---|---|---|---|")
    ee = [r for r in doc["results"] if r.get("cost", "ee") == "ee" and not r.get("spinning")]  # as the table says
    once = {(r["backend"], r["steps"], r.get("grad"), r["batch"]): r["ms_p50"] for r in ee
            if r["mode"] == "clean" and r.get("c_ob", "once") == "once"}
    for r in ee:
        if r.get("c_ob") == "per_waypoint":
            base = once[(r["backend"], r["steps"], r.get("grad"), r["batch"])]
            out.append(f"| {r['backend']} | {r['scheduler'].upper()}-{r['steps']} | {r.get('grad')} | {r['batch']} | {base} | "
                  f"{r['ms_p50']} ({r['ms_p50'] / base:.2f}x) |")
    return "\n".join(out)


def spinning_latency() -> str:
    """ONNX Runtime's thread spinning off against on, each cost and C_ob, from one `bench policy` run."""
    out: list[str] = []
    doc = load("bench_policy_spinning")
    if not doc:
        out.append("Not run (`lan-o3dp bench policy --schedulers ddim --onnx-spinning off,on --json "
              "> docs/results/bench_policy_spinning.json`).")
        return "\n".join(out)
    out.append(f"`lan-o3dp bench policy --threads {doc['threads']} --schedulers ddim --onnx-spinning off,on`, p50 ms "
          f"(spinning on / off in brackets):\n")
    out.append("| scheduler | mode | grad | cost | C_ob | batch | torch | onnx, spinning off | onnx, spinning on |\n"
          "|---|---|---|---|---|---|---|---|---|")
    cells: dict[tuple, dict] = {}
    for r in doc["results"]:
        key = (f"{r['scheduler'].upper()}-{r['steps']}", r["mode"], r.get("grad", ""), r.get("cost", "ee"),
               r.get("c_ob", "once"), r["batch"])
        column = r["backend"] if r["backend"] == "torch" else ("on" if r.get("spinning") else "off")
        cells.setdefault(key, {})[column] = r["ms_p50"]
    for (sched, mode, grad, cost, point, batch), v in cells.items():
        on = f"{v['on']} ({v['on'] / v['off']:.2f}x)" if "on" in v and "off" in v else v.get("on", "-")
        out.append(f"| {sched} | {mode} | {grad} | {cost} | {point} | {batch} | {v.get('torch', '-')} | {v.get('off', '-')} | {on} |")
    return "\n".join(out)


def last_step_pairs() -> str:
    pairs = []
    for prefix, tasks, obstacles in (("", ("brush", "tape_to_drawer"), ("bottle", "kettle")), ("q020_", ("pour",), ("bottle", "kettle"))):
        with_last = {(t, o): b for t, o, b in avoidance_rows(prefix, "", tasks)}
        without = {(t, o): b for t, o, b in avoidance_rows(prefix, "_no_last_step", tasks)}
        for t in tasks:
            for o in obstacles:
                if (t, o) in with_last and (t, o) in without:
                    label = o + (" (Q* 0.2)" if prefix else "")
                    pairs += [(t, label, with_last[t, o]), (t, label + " w/o last", without[t, o])]
    return avoidance_table(pairs, "last_step.png", "with and without guidance on the final denoising step (same scenes, same rho)")


# The project mode (issue 19, beyond the paper): (task, obstacle) of the 30-scene documents.
PROJECT_SETTINGS = (("pour", "bottle"), ("brush", "kettle"), ("tape_to_drawer", "kettle"))
PROJECT_MORE = (("brush", "kettle_margin5"), ("tape_to_drawer", "kettle_slide_clear"), ("pour", "phone"), ("pour", "box"), ("pour", "kettle"),
                ("tape_to_drawer", "bottle"), ("pour", "mesh_cone"), ("pour", "mesh_l_bracket"), ("pour", "mesh_capsule"))
DEFAULT_MARGIN = 0.04  # GuidanceParams().margin, without importing torch into the report
NO_OBSTACLE_SUCCESS = {"pour": "pour_success", "brush": "brush_success", "tape_to_drawer": "tape_to_drawer_success"}


def _median(values: list[float]) -> float:
    v = sorted(values)
    return 0.5 * (v[(len(v) - 1) // 2] + v[len(v) // 2]) if v else float("nan")


def _contact_parts(recs: list[dict], key: str = "collision_parts") -> str:
    """Contact steps by part (or by phase: ``collision_phases``) summed over episode records,
    e.g. ``gripper 2, grasped 337``."""
    parts: dict[str, int] = {}
    for r in recs:
        for k, v in r[key].items():
            parts[k] = parts.get(k, 0) + v
    return ", ".join(f"{k} {v}" for k, v in parts.items() if v) or "none"


def _mode_records(doc: dict, mode: str) -> list[dict]:
    """One mode's episode records of an avoidance document (its sides share the scenes)."""
    i = [r["mode"] for r in doc["per_episode"][0]].index(mode)
    return [ep[i] for ep in doc["per_episode"]]


def _rejections(reasons: list[str]) -> tuple[int, int, int]:
    """Rejected blocked-path verdicts by reason: too close to a target at rest, the expert's path
    clear of the obstacle, no clean detour (the rest)."""
    close = sum("at rest" in r for r in reasons)
    clear = sum("does not touch" in r for r in reasons)
    return close, clear, len(reasons) - close - clear


def project_table() -> str:
    """Per setting and mode (sides of one batch, 30 scenes): success, collision-free and both with
    Wilson 95% intervals, contacts by part, the median of each episode's largest executed step;
    then the paired counts of project against each other mode."""
    out: list[str] = []
    out.append("| task | obstacle | scenes | mode | success | collision-free | success and collision-free | "
               "contact steps by part | largest step, median (cm) |\n|---|---|---|---|---|---|---|---|---|")
    pairs = []
    for t, o in PROJECT_SETTINGS + PROJECT_MORE:
        doc = load(f"{t}_project_avoid_{o}")
        if not doc:
            if (t, o) in PROJECT_SETTINGS:
                out.append(f"| {t} | {o} | | not run | | | | | |")
            continue
        eps = doc["per_episode"]
        n = len(eps)
        modes = [r["mode"] for r in eps[0]]
        rule = doc["placement"]["rule"]
        o = o if o.startswith("mesh_") else doc["obstacle"]
        for i, m in enumerate(modes):
            recs = [ep[i] for ep in eps]
            part_text = _contact_parts(recs)
            g = doc["results"][i]["guidance"]
            label = f"{m} (rho {g['rho']:g})" if m in ("noisy", "clean") else m
            if m == "project" and g.get("margin", DEFAULT_MARGIN) != DEFAULT_MARGIN:
                label = f"project (margin {100 * g['margin']:g} cm)"
            both = sum(r["success"] and r["collision_free"] for r in recs)
            out.append(f"| {t} | {o} | {n} {rule} | {label} | {rate_ci(sum(r['success'] for r in recs), n)} | "
                       f"{rate_ci(sum(r['collision_free'] for r in recs), n)} | **{rate_ci(both, n)}** | {part_text} | "
                       f"{100 * _median([r['max_step'] for r in recs]):.1f} |")
        if "project" in modes:
            pi = modes.index("project")
            good = [ep[pi]["success"] and ep[pi]["collision_free"] for ep in eps]
            for other in (m for m in modes if m != "project"):
                oi = modes.index(other)
                base = [ep[oi]["success"] and ep[oi]["collision_free"] for ep in eps]
                pairs.append((t, f"{o}, {rule}", other, sum(g and not b for g, b in zip(good, base)),
                              sum(b and not g for g, b in zip(good, base)), n))
    if pairs:
        out.append("\nPaired (the modes meet the same scenes): scenes where project was successful and collision-free "
                   "and the other mode was not, and the reverse.\n")
        out.append("| task | obstacle, scenes | against | project only | other only | scenes |\n|---|---|---|---|---|---|")
        for t, o, other, won, lost, n in pairs:
            out.append(f"| {t} | {o} | {other} | {won} | {lost} | {n} |")
    rows = []
    for t, o in PROJECT_SETTINGS + (("tape_to_drawer", "kettle_slide_clear"),):
        doc, base = load(f"{t}_project_avoid_{o}"), load(NO_OBSTACLE_SUCCESS[t])
        if doc and base and "project" in [r["mode"] for r in doc["results"]]:
            r = next(r for r in doc["results"] if r["mode"] == "project")
            rows.append(f"| {t} | {doc['obstacle']}, {doc['placement']['rule']} | {pct(base['success_rate'])} "
                        f"({base['episodes']} episodes) | {pct(r['success'])} | {100 * (r['success'] - base['success_rate']):+.0f} |")
    if rows:
        out.append("\nSuccess with the obstacle (project) against the same policy's success without one "
                   "(`<task>_success`, seeds 0-19):\n")
        out.append("| task | obstacle, scenes | no obstacle | project, with the obstacle | points |\n|---|---|---|---|---|")
        out += rows
    return "\n".join(out)


def project_shown_table() -> str:
    """Issue 19's own check: the kettle on seeds 40-49 (slide rule), unguided against project."""
    out = ["| task | mode | success | collision-free | success and collision-free | contact steps by part |",
           "|---|---|---|---|---|---|"]
    found = False
    for t, name, optional in (("tape_to_drawer", "tape_to_drawer_project_shown_kettle", False),
                              ("pour", "pour_project_shown_kettle", False),
                              ("pour, without the arm's spheres", "pour_project_shown_kettle_no_arm", True),
                              ("pour, its checkpoint now (no spheres, 5 cm margin)", "pour_project_shown_kettle_now", True)):
        doc = load(name)
        if not doc:
            if not optional:
                out.append(f"| {t} | not run | | | | |")
            continue
        found = True
        eps, n = doc["per_episode"], len(doc["per_episode"])
        for i, m in enumerate(r["mode"] for r in eps[0]):
            recs = [ep[i] for ep in eps]
            both = sum(r["success"] and r["collision_free"] for r in recs)
            out.append(f"| {t} | {m} | {rate_ci(sum(r['success'] for r in recs), n)} | "
                       f"{rate_ci(sum(r['collision_free'] for r in recs), n)} | **{rate_ci(both, n)}** | "
                       f"{_contact_parts(recs)} |")
    return "\n".join(out) if found else "Not run (`python experiments/run.py project_shown`)."


# The projection's hover rule (issue 19): project mode alone, the code before and after, one machine.
HOVER_SETTINGS = (("pour", "phone"), ("pour", "bottle"), ("brush", "kettle"))


def project_hover_table() -> str:
    """Before and after the hover rule on the same scenes: rates, contact steps, and the scenes
    only one of the two made successful and collision-free (paired)."""
    out = ["| task | obstacle | code | success | collision-free | success and collision-free | contact steps | "
           "paired: this one only |", "|---|---|---|---|---|---|---|---|"]
    found = False
    for t, o in HOVER_SETTINGS:
        docs = {c: load(f"project_hover/{c}_{t}_{o}") for c in ("old", "new")}
        if not all(docs.values()):
            out.append(f"| {t} | {o} | not run | | | | | |")
            continue
        found = True
        ok = {c: {ep[0]["seed"]: ep[0]["success"] and ep[0]["collision_free"] for ep in d["per_episode"]}
              for c, d in docs.items()}
        for c, label, other in (("old", "before", "new"), ("new", "after", "old")):
            recs = [ep[0] for ep in docs[c]["per_episode"]]
            n = len(recs)
            only = sum(v and not ok[other].get(seed, False) for seed, v in ok[c].items())
            out.append(f"| {t} | {o} | {label} | {sum(r['success'] for r in recs)}/{n} | "
                       f"{sum(r['collision_free'] for r in recs)}/{n} | **{rate_ci(sum(ok[c].values()), n)}** | "
                       f"{sum(r['collision_steps'] for r in recs)} | {only} |")
    return "\n".join(out) if found else "Not run (the commands above, before and after the rule)."


# The columns of a `bench policy` document's DDIM table: (heading, backend, the row's marks).
BENCH_COLUMNS = (("torch", "torch", {}), ("onnx (per step)", "onnx", {"spinning": True}),
                 ("onnx-loop", "onnx-loop", {"spinning": True}), ("openvino-loop", "openvino-loop", {}),
                 ("openvino-loop, bf16", "openvino-loop", {"precision": "bf16"}))
BENCH_MARKS = ("spinning", "precision", "intra_op_threads")


def bench_policy_table(name: str) -> str:
    """DDIM-16 rows of one `bench policy --json` document, the paper's cost and one C_ob: p50 ms
    per backend (at two threads, spinning on), the ratio to the per-step onnx backend in brackets,
    then what issue 22's targets read from the same run."""
    doc = load(name)
    if not doc:
        return f"Not run (`docs/results/{name}.json`)."
    rows = [r for r in doc["results"] if r["scheduler"] == "ddim" and r.get("cost", "ee") == "ee"
            and r.get("c_ob", "once") == "once"]

    def find(backend: str, marks: dict, mode: str, grad: str | None, batch: int, history: bool) -> dict | None:
        for r in rows:
            if (r["backend"], r["mode"], r.get("grad"), r["batch"], bool(r.get("history"))) != \
                    (backend, mode, grad, batch, history):
                continue
            if all(r.get(k) == marks.get(k, True if k == "spinning" and backend.startswith("onnx") else None)
                   for k in BENCH_MARKS):
                return r
        return None

    keys = []
    for r in rows:
        key = (r["mode"], r.get("grad"), r["batch"], bool(r.get("history")))
        if key not in keys:
            keys.append(key)
    head = " | ".join(c[0] for c in BENCH_COLUMNS)
    out = [f"| mode | grad | batch | history | {head} |", "|---|---|---|---|" + "---|" * len(BENCH_COLUMNS)]
    for mode, grad, batch, history in keys:
        base = find("onnx", {"spinning": True}, mode, grad, batch, history)
        cells = []
        for _, backend, marks in BENCH_COLUMNS:
            r = find(backend, marks, mode, grad, batch, history)
            if r is None:
                cells.append("")
            elif base is None or backend == "onnx" and not marks.get("precision"):
                cells.append(f"{r['ms_p50']}")
            else:
                cells.append(f"{r['ms_p50']} ({r['ms_p50'] / base['ms_p50']:.2f}x)")
        out.append(f"| {mode} | {grad or ''} | {batch} | {'yes' if history else ''} | {' | '.join(cells)} |")

    def best(mode: str, grad: str | None, batch: int) -> tuple[float, str] | None:
        found = [(r["ms_p50"], h) for h, b, m in BENCH_COLUMNS
                 if (r := find(b, m, mode, grad, batch, False)) is not None]
        return min(found) if found else None

    notes = []
    if (b1 := best("none", None, 1)) is not None:
        notes.append(f"DDIM-16 unguided at batch 1: {b1[0]} ms at best ({b1[1]}); target <= 15 ms")
    if (b2 := best("clean", "cheap", 2)) is not None:
        notes.append(f"the guided side-by-side batch (cheap gradient, batch 2): {b2[0]} ms at best ({b2[1]}); "
                     "target <= 25 ms")
    for backend, marks in (("torch", {}), ("onnx", {"spinning": True})):
        ex, un = find(backend, marks, "clean", "exact", 1, False), find(backend, marks, "none", None, 1, False)
        if ex and un:
            notes.append(f"the exact gradient at batch 1 with the {backend} backend: {ex['ms_p50'] / un['ms_p50']:.2f}x "
                         f"its unguided inference ({ex['ms_p50']} against {un['ms_p50']} ms); target <= 2x")
    if notes:
        out += ["", *[f"- {n}." for n in notes]]
    return "\n".join(out)


def bench_studio_capacity_table(name: str = "bench_studio_capacity") -> str:
    """One row per `bench studio` setting of tests/bench/test_bench_studio.py's capacity run."""
    doc = load(name)
    if not doc:
        return f"Not run (`docs/results/{name}.json`)."
    out = ["| page | speed | backend asked | backend run | real-time factor | control steps a second a side | "
           "inference ms | physics ms a step | render ms a step | scene updates the page got a second |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        speed = "real time (1)" if r["speed"] == 1 else "as fast as possible (0)"
        out.append(f"| {'open' if r['page'] else 'none'} | {speed} | {r['backend_asked']} | {r['backend']} | "
                   f"{r['real_time_factor']} | {r['control_steps_per_s_per_side']} | {r['inference_ms']:.0f} | "
                   f"{r['physics_ms_per_step']} | {r['render_ms_per_step']} | {r['page_updates_per_s'] or '-'} |")
    return "\n".join(out)


# experiments/run.py bf16's backends: (column, document suffix).
BF16_RUNS = (("f32, ONNX Runtime (onnx)", "f32"), ("f32, OpenVINO (openvino-loop)", "f32_openvino"),
             ("bf16, OpenVINO (openvino-loop-bf16)", "bf16"))


def bf16_closed_loop_table() -> str:
    """experiments/run.py bf16: pour's closed loop on each backend, the same seeds; the project
    row counts successful and collision-free episodes, collision-free in brackets."""
    out = [f"| run | {' | '.join(c for c, _ in BF16_RUNS)} | episodes only f32 (onnx) / only bf16 completed | "
           "eval seconds, in the columns' order |", "|---|---|---|---|---|---|"]
    for label, stem, project in (("success without an obstacle", "pour_success", False),
                                 ("project mode, section 10's bottle scenes", "pour_project_bottle", True)):
        docs = [load(f"{stem}_{tag}") for _, tag in BF16_RUNS]
        if docs[0] is None or docs[2] is None:
            continue
        cells, kept = [], []
        for doc in docs:
            if doc is None:
                cells.append("not run")
                kept.append(None)
                continue
            eps = doc["per_episode"]
            ok = [_ok(e[0]) for e in eps] if project else [bool(e["success"]) for e in eps]
            free = f" (collision-free {sum(e[0]['collision_free'] for e in eps)})" if project else ""
            cells.append(f"{rate_ci(sum(ok), len(ok))}{free}")
            kept.append(ok)
        a, b = kept[0], kept[2]
        seconds = " / ".join("-" if d is None else f"{d['seconds']:.0f}" for d in docs)
        out.append(f"| {label}, {len(a)} episodes | {' | '.join(cells)} | {sum(x and not y for x, y in zip(a, b))} / "
                   f"{sum(y and not x for x, y in zip(a, b))} | {seconds} |")
    return "\n".join(out) if len(out) > 2 else "Not run (`python experiments/run.py bf16`)."


def bench_before_after_table(name: str) -> str:
    """A `bench studio` comparison of two commits (medians over the runs of each), one row a setting."""
    doc = load(name)
    if not doc:
        return f"Not run (`docs/results/{name}.json`)."
    out = ["| setting | real-time factor, before | after | ratio | inference ms, before | after | scene updates the "
           "page got a second, before | after | frames it drew a second, before | after |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for s in doc["summary"]:
        page = [s.get(f"page_{what}_per_s_{w}", "-") for what in ("updates", "frames_drawn") for w in ("before", "after")]
        out.append(f"| {s['setting']} | {s['real_time_factor_before']} | {s['real_time_factor_after']} | {s['ratio']}x | "
                   f"{s['inference_ms_before']:.0f} | {s['inference_ms_after']:.0f} | {' | '.join(map(str, page))} |")
    return "\n".join(out)


def page_frames_table(name: str = "page_frames") -> str:
    """Where the page's frame time goes in software WebGL (experiments/page_frames.py)."""
    doc = load(name)
    if not doc:
        return f"Not run (`docs/results/{name}.json`)."
    out = [f"`python experiments/page_frames.py --json docs/results/{name}.json`, {doc['date']}, headless Chromium at "
           f"{doc['viewport']['width']}x{doc['viewport']['height']}, environment map: {doc['environment_map']}:\n",
           "| case | frames the page drew a second | viser messages it got a second | control steps a second |",
           "|---|---|---|---|"]
    for r in doc["rows"]:
        steps = r.get("control_steps_per_s")
        out.append(f"| {r['case']} | {r['frames_per_s']} | {r['messages_per_s']} | {'-' if steps is None else steps} |")
    return "\n".join(out)


# The probe's documents: suffix, the label of its rows, the sides shown (the no-arm run meets the
# bottle run's scenes, where its unguided side and the expert recorded the same episodes).
HOLD_HEIGHT = (("bottle", "bottle", ("none", "project", "expert")), ("phone", "phone", ("none", "project", "expert")),
               ("bottle_no_arm", "bottle, project without the arm's spheres", ("project",)))


def hold_height_table() -> str:
    """How high the carried bowl travels on pour and what pushes the pan, by side and phase
    (experiments/hold_height.py)."""
    docs = []
    for suffix, label, sides in HOLD_HEIGHT:
        d = load(f"hold_height_pour_{suffix}")
        if d:
            d = dict(d, obstacle=label, summary=[r for r in d["summary"] if r["mode"] in sides])
            docs.append(d)
    if not docs:
        return "Not run (`docs/results/hold_height_pour_<obstacle>.json`)."
    cm = lambda v: "-" if v is None else f"{100 * v:.1f}"  # noqa: E731
    share = lambda v: "-" if v is None else f"{100 * v:.0f}%"  # noqa: E731
    kv = lambda m: ", ".join(f"{k} {v}" for k, v in m.items()) or "none"  # noqa: E731
    names = {"none": "unguided", "project": "project", "expert": "scripted expert, no obstacle"}
    out = [f"`{d['command']}` (the first {len(d['seeds'])} listed blocked-path scenes, seeds "
           f"{d['seeds'][0]}-{d['seeds'][-1]}, {d['seconds']:.0f} s)" for d in docs]
    out = [";\n".join(out) + (". Distances in cm and the share of plans the correction ran on are medians over the "
                                "episodes of each episode's median or share; the waypoints inside the margin are "
                                "summed over the episodes:\n"),
           "| obstacle | side | phase | episodes in it | bowl over its rest | hand over the bowl's rest | "
           "bowl below the hand | bowl to pan | sampled plan - hand | correction: height | in the table plane | "
           "plans it corrected | waypoints in the margin, by part |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        for r in d["summary"]:
            for phase in ("transfer", "arrival", "pouring"):
                f = r.get(phase)
                if f is None:
                    continue
                out.append(f"| {d['obstacle']} | {names.get(r['mode'], r['mode'])} | {phase} | {f['episodes']} | "
                           f"{cm(f['bowl'])} | {cm(f['hand'])} | {cm(f['grip'])} | {cm(f.get('to_pan'))} | {cm(f['plan_vs_hand'])} | "
                           f"{cm(f['correction'])} | {cm(f.get('correction_xy'))} | {share(f.get('corrected_share'))} | "
                           f"{kv(f.get('in_margin_by_part', {})) if r['mode'] == 'project' else '-'} |")
    out += ["\nWhat moves the pan: the pan first 1 cm from where it stood (the phase then, and what touched it in"
            " the three control steps up to it), and the control steps in which each kind of body touched it, summed"
            " over the episodes:\n",
            "| obstacle | side | success | pan pushed over 3 cm | pan pushed 1 cm | of those, failed | phase of the push "
            "| what touched it | steps touching the pan, by body |",
            "|---|---|---|---|---|---|---|---|---|"]
    for d in docs:
        for r in d["summary"]:
            fp = r["first_push"]
            touch: dict[str, int] = {}
            for e in d["per_episode"]:
                if e["mode"] == r["mode"]:
                    for k, v in e["pan_touch_steps"].items():
                        touch[k] = touch.get(k, 0) + v
            out.append(f"| {d['obstacle']} | {names.get(r['mode'], r['mode'])} | {r['success']}/{r['episodes']} | "
                       f"{r['pan_moved_over_3cm']} | {fp['episodes']} | {fp['failed']} | {kv(fp['phase'])} | "
                       f"{kv(fp['touching'])} | {kv(dict(sorted(touch.items(), key=lambda x: -x[1])))} |")
    return "\n".join(out)


def bench_eval_table(name: str) -> str:
    """Wall time of one `eval` command from a checkout of two commits, each run in the order listed."""
    doc = load(name)
    if not doc:
        return f"Not run (`docs/results/{name}.json`)."
    out = ["| run | commit | eval seconds | steps per scene (none, clean) |", "|---|---|---|---|"]
    for i, r in enumerate(doc["runs"], 1):
        commit = doc["before"] if r["which"] == "old" else doc["after"]
        out.append(f"| {i} | {commit} | {r['seconds']} | {', '.join(f'{a}/{b}' for a, b in r['steps'])} |")
    s = doc["summary"]
    out.append(f"\nMedians: {s['seconds_before']} s before, {s['seconds_after']} s after ({s['ratio']}x).")
    return "\n".join(out)


def _variants_table(doc: dict, title: str) -> list[str]:
    """One project_ablation.py document: a row per variant (they share scenes and noise)."""
    eps = doc["per_episode"]
    n = len(eps)
    out = [f"\n{title} (`{doc.get('command', '')}`):\n",
           "| variant | overrides | success | collision-free | success and collision-free | contact steps by part | "
           "largest step, median (cm) |\n|---|---|---|---|---|---|---|"]
    for i, row in enumerate(doc["results"]):
        recs = [ep[i] for ep in eps]
        over = ", ".join(f"{k}={v}" for k, v in row.get("overrides", {}).items() if k != "mode") or "defaults"
        both = sum(r["success"] and r["collision_free"] for r in recs)
        out.append(f"| {row['mode']} | {over} | {sum(r['success'] for r in recs)}/{n} | "
                   f"{sum(r['collision_free'] for r in recs)}/{n} | **{both}/{n}** | "
                   f"{_contact_parts(recs)} | "
                   f"{100 * _median([r['max_step'] for r in recs]):.1f} |")
    return out


def _paired_counts(doc: dict) -> tuple[int, int]:
    """Scenes where only the first variant, and only the second, was successful and collision-free."""
    ok = lambda r: r["success"] and r["collision_free"]  # noqa: E731
    eps = doc["per_episode"]
    return sum(ok(e[0]) and not ok(e[1]) for e in eps), sum(ok(e[1]) and not ok(e[0]) for e in eps)


def project_ablation_table() -> str:
    """Variants of the project mode as sides of one batch (experiments/project_ablation.py)."""
    out: list[str] = []
    for t, o, suffix, which in [(t, o, s, w) for t, o in PROJECT_SETTINGS
                                for s, w in (("ablation", "the first"), ("margin_fresh", "fresh: the"))]:
        doc = load(f"{t}_project_{suffix}")
        if doc:
            out += _variants_table(doc, f"{t} with the {o}, {which} {len(doc['per_episode'])} accepted scenes from "
                                        f"seed {doc['seeds'][0]}")
    return "\n".join(out) if out else "Not run (`python experiments/project_ablation.py ...`, commands in each document)."


PROJECT_ARM = (("pour", "bottle", "no_arm", "the first {n} listed scenes"),
               ("pour", "bottle", "no_arm_fresh", "fresh: the {n} accepted scenes after those"),
               ("pour", "phone", "no_arm", "the first {n} listed scenes"),
               ("brush", "kettle", "no_arm", "the first {n} listed scenes"))


def project_arm_table() -> str:
    """The project mode with and without the arm's link spheres (experiments/project_ablation.py)."""
    out: list[str] = []
    pairs = ["\nPaired (the two variants share every scene and noise draw): scenes where only one of them was "
             "successful and collision-free.\n",
             "| task | obstacle | scenes | with the arm only | without it only | scenes |", "|---|---|---|---|---|---|"]
    for task, obstacle, suffix, which in PROJECT_ARM:
        doc = load(f"{task}_{obstacle}_project_{suffix}")
        if not doc:
            continue
        n = len(doc["per_episode"])
        label = which.format(n=n)
        out += _variants_table(doc, f"{task} with the {obstacle}, {label} from seed {doc['seeds'][0]}")
        first, second = _paired_counts(doc)
        pairs.append(f"| {task} | {obstacle} | {label} | {first} | {second} | {n} |")
    return "\n".join(out + pairs) if out else "Not run (`docs/results/<task>_<obstacle>_project_no_arm*.json`)."


# Issue 18 item 5 (experiments/run.py paper_way): the paper's settings, its "Ours" (clean guidance,
# A_0|k) per setting, 5 trials each (w/o guidance: 0% everywhere), and its last-step ablation.
PAPER_WAY = (("pour", "bottle"), ("pour", "box"), ("pour", "kettle"), ("pour", "phone"), ("pour", "laptop"),
             ("brush", "bottle"), ("brush", "kettle"), ("tape_to_drawer", "bottle"), ("tape_to_drawer", "kettle"))
PAPER_CLEAN = {("pour", "bottle"): 100, ("pour", "box"): 60, ("pour", "kettle"): 80, ("pour", "phone"): 100,
               ("pour", "laptop"): 60, ("brush", "bottle"): 40, ("tape_to_drawer", "bottle"): 20}
# (task column, obstacle, document): another policy on the same scenes, shown below the shipped ones.
PAPER_WAY_OTHER_POLICIES = (("brush, human-style demos", "bottle", "brush_human_paper_avoid_bottle"),
                            ("brush, human-style demos", "kettle", "brush_human_paper_avoid_kettle"),
                            ("tape_to_drawer, human-style demos", "bottle", "tape_to_drawer_human_paper_avoid_bottle"),
                            ("tape_to_drawer, human-style demos", "kettle", "tape_to_drawer_human_paper_avoid_kettle"))
PAPER_NO_LAST = {"noisy": {"bottle": 0, "box": 0, "kettle": 0}, "clean": {"bottle": 100, "box": 60, "kettle": 80}}


def _ok(r: dict) -> bool:
    return bool(r["success"] and r["collision_free"])


def _phases(recs: list[dict]) -> str:
    return _contact_parts(recs, "collision_phases") if all("collision_phases" in r for r in recs) else "-"


def _clearance_cm(recs: list[dict]) -> str:
    values = [r["min_clearance"] for r in recs if r.get("min_clearance") is not None]
    return f"{100 * _median(values):.1f}" if values else "-"


def _spilled(recs: list[dict]) -> str:
    values = [r.get("spilled") for r in recs]
    if any(v is None for v in values):
        return "-"
    return f"{sum(v > 0 for v in values)} ({sum(values)})"


def paper_way_table() -> str:
    """Per setting, the four modes as sides of one loop: rates with Wilson intervals beside the
    paper's, contacts by part and phase, clearance, largest step and spills; then the paired
    counts, the last-step ablation and the averages the issue's targets are stated in."""
    head = ("| task | obstacle | scenes | mode | rho (m) | success | collision-free | success and collision-free | paper | "
            "contact steps by part | by phase | min clearance, median (cm) | largest step, median (cm) | "
            "episodes that spilled (spheres) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    out, pairs, clean_rates, none_free, missing = [head], [], [], [], []
    for t, o, name in [(t, o, f"{t}_paper_avoid_{o}") for t, o in PAPER_WAY] + list(PAPER_WAY_OTHER_POLICIES):
        doc = load(name)
        if not doc:
            if name.startswith(t):  # the shipped policies' settings; the others are shown where run
                missing.append(f"{t} / {o}")
            continue
        eps, n = doc["per_episode"], len(doc["per_episode"])
        modes = [r["mode"] for r in eps[0]]
        where = f"{n} {doc['placement']['rule'] if doc.get('placement') else 'slide'}"
        for i, m in enumerate(modes):
            recs = [ep[i] for ep in eps]
            g = doc["results"][i]["guidance"]
            rho = f"{g['rho']:g}" if m in ("noisy", "clean") else ""
            paper = {"none": "0%" if (t, o) in PAPER_CLEAN else "-",
                     "clean": f"{PAPER_CLEAN[t, o]}%" if (t, o) in PAPER_CLEAN else "-"}.get(m, "-")
            both = sum(_ok(r) for r in recs)
            if m == "clean" and (t, o) in PAPER_WAY:
                clean_rates.append(((t, o), both, n))
            if m == "none" and (t, o) in PAPER_WAY:
                none_free.append(((t, o), sum(r["collision_free"] for r in recs), n))
            out.append(f"| {t} | {o} | {where} | {m} | {rho} | {rate_ci(sum(r['success'] for r in recs), n)} | "
                       f"{rate_ci(sum(r['collision_free'] for r in recs), n)} | **{rate_ci(both, n)}** | {paper} | "
                       f"{_contact_parts(recs)} | {_phases(recs)} | {_clearance_cm(recs)} | "
                       f"{100 * _median([r['max_step'] for r in recs]):.1f} | {_spilled(recs) if t == 'pour' else '-'} |")
        for a, b in (("noisy", "none"), ("clean", "none"), ("project", "clean")):
            if a in modes and b in modes:
                ai, bi = modes.index(a), modes.index(b)
                pairs.append(f"| {t} | {o} | {a} against {b} | {sum(_ok(e[ai]) and not _ok(e[bi]) for e in eps)} | "
                             f"{sum(_ok(e[bi]) and not _ok(e[ai]) for e in eps)} | {n} |")
    if len(out) == 1:
        return "Not run (`python experiments/run.py paper_way`)."
    if missing:
        out.append(f"\nNo document (no accepted scene in the lists, or not run): {', '.join(missing)}.")
    out += ["\nPaired (the modes are sides of one loop: the same scenes, each side its own noise stream seeded by "
            "the scene): scenes where only the first, and only the second, was successful and collision-free.\n",
            "| task | obstacle | modes | first only | second only | scenes |", "|---|---|---|---|---|---|", *pairs]
    rows = []
    for o in PAPER_LAST_STEP_OBSTACLES:
        with_last, without = load(f"pour_paper_avoid_{o}"), load(f"pour_paper_avoid_{o}_no_last_step")
        if not (with_last and without):
            continue
        for m in ("noisy", "clean"):
            a, b = _mode_records(with_last, m), _mode_records(without, m)
            rows.append(f"| {o} | {m} | {rate_ci(sum(map(_ok, a)), len(a))} | **{rate_ci(sum(map(_ok, b)), len(b))}** | "
                        f"{rate_ci(sum(r['collision_free'] for r in b), len(b))} | {PAPER_NO_LAST[m][o]}% | "
                        f"{sum(r['collision_steps'] for r in a)} / {sum(r['collision_steps'] for r in b)} |")
    if rows:
        out += ["\nThe last step's guidance on pour (the same scenes and rho, noisy = the paper's A_k, clean = A_0|k), "
                "successful and collision-free:\n",
                "| obstacle | mode | with the last step | without it | collision-free without it | paper, without it | "
                "contact steps with / without |", "|---|---|---|---|---|---|---|", *rows]
    if clean_rates:
        mean = sum(k / n for _, k, n in clean_rates) / len(clean_rates)
        worst = min(clean_rates, key=lambda x: x[1] / x[2])
        paper_mean = sum(PAPER_CLEAN.values()) / len(PAPER_CLEAN)
        out.append(f"\nClean guidance, successful and collision-free, averaged over the {len(clean_rates)} settings run: "
                   f"**{pct(mean)}** (target 80%, the paper {paper_mean:.1f}% over its seven); lowest "
                   f"{worst[0][0]} / {worst[0][1]} {worst[1]}/{worst[2]} (target: none below 50%). Unguided collision-free "
                   f"(target at most 20% each): " + ", ".join(f"{t} / {o} {k}/{n}" for (t, o), k, n in none_free) + ".")
    return "\n".join(out)


PAPER_LAST_STEP_OBSTACLES = ("bottle", "box", "kettle")
# pour's project mode at the 4 cm default and at 5 cm: section 10's box scenes, then the accepted
# scenes after each setting's 30 (fresh). (document, title)
PAPER_WAY_MARGIN = (("pour_box_project_ablation", "pour with the box, the 30 scenes of the table above"),
                    ("pour_box_project_margin_fresh", "pour with the box, fresh: the {n} listed scenes after those"),
                    ("pour_bottle_project_margin_fresh2", "pour with the bottle, fresh: the {n} accepted scenes from seed 116"),
                    ("pour_phone_project_margin_fresh", "pour with the phone, fresh: the {n} listed scenes after its 30"),
                    ("pour_kettle_project_margin_fresh", "pour with the kettle, fresh: the {n} listed scenes after its 30"))


def project_now_table() -> str:
    """Pour's project mode as its checkpoint runs now on section 10's scenes, and issue 19's
    collision-free average over the eight settings with those rows in place of pour's."""
    out = ["| obstacle | scenes | success | collision-free | success and collision-free | contact steps by part | "
           "largest step, median (cm) |", "|---|---|---|---|---|---|---|"]
    free: dict[tuple[str, str], tuple[int, int, int]] = {}
    for t, o in PAPER_WAY:
        doc = load(f"{t}_paper_avoid_{o}")
        if doc and "project" in [r["mode"] for r in doc["per_episode"][0]]:
            recs = _mode_records(doc, "project")
            free[t, o] = (sum(_ok(r) for r in recs), sum(r["collision_free"] for r in recs), len(recs))
    found = False
    for o in ("bottle", "box", "kettle", "phone"):
        doc = load(f"pour_project_now_{o}")
        if not doc:
            continue
        found = True
        recs = [e[0] for e in doc["per_episode"]]
        n, both = len(recs), sum(_ok(r) for r in recs)
        free["pour", o] = (both, sum(r["collision_free"] for r in recs), n)
        out.append(f"| {o} | {n} blocked | {rate_ci(sum(r['success'] for r in recs), n)} | "
                   f"{rate_ci(sum(r['collision_free'] for r in recs), n)} | **{rate_ci(both, n)}** | {_contact_parts(recs)} | "
                   f"{100 * _median([r['max_step'] for r in recs]):.1f} |")
    if not found:
        return "Not run (`python experiments/run.py project_now`)."
    k, cf, n = (sum(v[i] for v in free.values()) for i in range(3))
    out.append(f"\nWith these rows in place of section 10's pour rows, project over the {len(free)} settings: successful "
               f"and collision-free {k} of {n} ({pct(k / n)}), collision-free {cf} of {n} ({pct(cf / n)}).")
    return "\n".join(out)


def paper_way_margin_table() -> str:
    out: list[str] = []
    for name, title in PAPER_WAY_MARGIN:
        doc = load(name)
        if doc:
            out += _variants_table(doc, title.format(n=len(doc["per_episode"])))
    return "\n".join(out) if out else "Not run (`python experiments/project_ablation.py ...`, commands in each document)."
BLOCKED_LISTS_DIR = Path(__file__).resolve().parents[1] / "sim" / "data" / "blocked"


def blocked_lists_table() -> str:
    """The listed verdicts of the blocked-path rule (sim/data/blocked/): per task and obstacle the
    seeds checked, the accepted share and the rejections by reason."""
    out = ["| task | obstacle | seeds checked | accepted | too close to a target at rest | expert's path clear | "
           "no clean detour |", "|---|---|---|---|---|---|---|"]
    for path in sorted(BLOCKED_LISTS_DIR.glob("*.json")):
        doc = json.loads(path.read_text())
        scenes = doc["scenes"]
        reasons = [v["reason"] or "" for v in scenes if not v["accepted"]]
        close, clear, other = _rejections(reasons)
        seeds = [v["seed"] for v in scenes]
        ok = len(doc["accepted"])
        out.append(f"| {doc['task']} | {doc['obstacle']} | {len(scenes)} ({min(seeds)}-{max(seeds)}) | {ok} ({pct(ok / len(scenes))}) | "
                   f"{close} | {clear} | {other} |")
    return "\n".join(out)


# Template marker -> what fills it (docs/results.md is experiments/results_template.md filled in).
SECTIONS = {
    "rgb_budget": training_times,
    "success": success_table,
    "matched": matched_table,
    "generalisation": generalisation_table,
    "avoidance": lambda: avoidance_table(avoidance_rows(), "avoidance.png",
                                         "calibrated rho, Q* = 0.10 m; 10 evaluation episodes per setting"),
    "avoidance_q020": lambda: avoidance_table(avoidance_rows("q020_", "", ("pour",)), "avoidance_q020.png",
                                              "pour, Q* = 0.20 m, rho from pour_calibrate_q020; 10 episodes per setting"),
    "parts": parts_table,
    "room": room_table,
    "avoidance_carried": lambda: avoidance_table(avoidance_rows("carried_"), "avoidance_carried.png",
                                                 "carried-object cost, Q* = 0.10 m, rho from each task's carried "
                                                 "calibration; 10 episodes per setting"),
    "parts_carried": lambda: parts_table("carried_"),
    "avoidance_per_waypoint": lambda: avoidance_table(avoidance_rows("per_waypoint_"), "avoidance_per_waypoint.png",
                                                      "C_ob per waypoint, Q* = 0.10 m, rho from each task's own "
                                                      "calibration; 10 episodes per setting"),
    "brush_more": brush_more_table,
    "last_step": last_step_pairs,
    "probe": probe_table,
    "rho_sweep": rho_sweep,
    "q_sweep": q_sweep,
    "blocked": blocked_table,
    "blocked_scenes": blocked_scenes_table,
    "spread": spread_table,
    "human_success": human_success_table,
    "latency": latency_table,
    "c_ob_latency": c_ob_latency,
    "spinning_latency": spinning_latency,
    "project": project_table,
    "project_ablation": project_ablation_table,
    "project_shown": project_shown_table,
    "project_hover": project_hover_table,
    "bench_no_viewer": lambda: bench_before_after_table("bench_studio_no_viewer"),
    "bench_page_meshes": lambda: bench_before_after_table("bench_studio_page_meshes"),
    "bench_eval_bodies": lambda: bench_eval_table("bench_eval_bodies"),
    "page_frames": page_frames_table,
    "hold_height": hold_height_table,
    "project_arm": project_arm_table,
    "paper_way": paper_way_table,
    "blocked_lists": blocked_lists_table,
    "paper_way_margin": paper_way_margin_table,
    "project_now": project_now_table,
    "bench_environment_map": lambda: bench_before_after_table("bench_studio_environment_map"),
    "bench_policy_zen5": lambda: bench_policy_table("bench_policy_zen5"),
    "bench_studio_capacity": bench_studio_capacity_table,
    "bench_pacing": lambda: bench_before_after_table("bench_studio_pacing"),
    "bf16_closed_loop": bf16_closed_loop_table,
}


def render() -> dict[str, str]:
    """Every section's text, by template marker."""
    return {name: fill().strip("\n") for name, fill in SECTIONS.items()}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import re

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=RESULTS, help="folder of JSON documents; plots are written there too")
    ap.add_argument("--write", type=Path, default=None,
                    help="fill experiments/results_template.md's {{markers}} and write it here (docs/results.md)")
    ap.add_argument("--no-plots", action="store_true", help="tables only; leave the PNGs as they are")
    args = ap.parse_args(argv)
    configure(args.dir, not args.no_plots)
    out = render()
    if args.write:
        template = (Path(__file__).with_name("results_template.md")).read_text()
        args.write.write_text(re.sub(r"\{\{(\w+)\}\}", lambda m: out[m.group(1)], template))
    else:
        for name, text in out.items():
            print(f"## {name}\n\n{text}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
