"""Tables (markdown on stdout) and plots (docs/results/*.png) from the experiments' JSON.

    python experiments/report.py > /tmp/tables.md

Reads whatever docs/results/ holds; a missing experiment is reported as missing.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
MODES = ("none", "noisy", "clean")
TASKS = ("pour", "bottle_upright", "brush", "tape_to_drawer")
OBSTACLES = ("bottle", "box", "kettle", "phone", "laptop")


def load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def success_table() -> None:
    print("| task | episodes | success |\n|---|---|---|")
    for task in TASKS:
        doc = load(f"{task}_success")
        print(f"| {task} | {doc['episodes']} | {pct(doc['success_rate'])} |" if doc else f"| {task} | - | not run |")


def generalisation_table() -> None:
    rows = [("front camera (training view)", "pour_success"), ("camera front_left", "pour_success_camera_front_left"),
            ("camera front_right", "pour_success_camera_front_right"), ("clutter (4 distractors)", "pour_success_clutter"),
            ("similar (2 look-alikes)", "pour_success_similar"), ("instance (other geometry)", "pour_success_instance")]
    print("| pour, condition | episodes | success |\n|---|---|---|")
    for label, name in rows:
        doc = load(name)
        print(f"| {label} | {doc['episodes']} | {pct(doc['success_rate'])} |" if doc else f"| {label} | - | not run |")


def avoidance_rows(suffix: str = "") -> list[tuple[str, str, dict]]:
    rows = []
    for task in ("pour", "brush", "tape_to_drawer"):
        for o in OBSTACLES:
            doc = load(f"{task}_avoid_{o}{suffix}")
            if doc:
                rows.append((task, o, {r["mode"]: r for r in doc["results"]}))
    return rows


def avoidance_table(suffix: str = "", plot: str = "avoidance.png", title: str = "") -> None:
    rows = avoidance_rows(suffix)
    print("| task | obstacle | mode | rho (m) | success | collision-free | success and collision-free |\n|---|---|---|---|---|---|---|")
    for task, o, by_mode in rows:
        for m in MODES:
            r = by_mode.get(m)
            if r:
                rho = "" if m == "none" else f"{r['guidance']['rho']:g}"
                print(f"| {task} | {o} | {m} | {rho} | {pct(r['success'])} | {pct(r['collision_free'])} | "
                      f"**{pct(r['success_and_collision_free'])}** |")
    if rows:
        means = {m: sum(b[m]["success_and_collision_free"] for _, _, b in rows if m in b) / len(rows) for m in MODES}
        print(f"| mean over {len(rows)} settings | | | | | | none {pct(means['none'])}, noisy {pct(means['noisy'])}, "
              f"clean {pct(means['clean'])} |")
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(rows)), 3.2))
        width = 0.27
        for j, m in enumerate(MODES):
            ax.bar([i + (j - 1) * width for i in range(len(rows))],
                   [b[m]["success_and_collision_free"] for _, _, b in rows], width, label=m)
        ax.set_xticks(range(len(rows)), [f"{t}\n{o}" for t, o, _ in rows], fontsize=8)
        ax.set_ylabel("success and collision-free")
        ax.set_ylim(0, 1.05)
        ax.set_title(title or "obstacle avoidance, 20 evaluation episodes per setting")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(RESULTS / plot, dpi=110)
        plt.close(fig)


def rho_sweep() -> None:
    fig, ax = plt.subplots(figsize=(5, 3.2))
    found = False
    for task in ("pour", "brush", "tape_to_drawer"):
        doc = load(f"{task}_calibrate")
        if not doc:
            continue
        found = True
        print(f"\n{task}: calibration seeds {doc['seeds'][0]}..{doc['seeds'][-1]}, obstacles {', '.join(doc['obstacles'])}; "
              f"best rho {doc['rho']}\n")
        print("| rho (m) | " + " | ".join(m for m in doc["rho"]) + " |\n|---|" + "---|" * len(doc["rho"]))
        for r in doc["grid"]:
            print(f"| {r:g} | " + " | ".join(pct(doc["score"][f"{m}@{r:g}"]) for m in doc["rho"]) + " |")
        for m in doc["rho"]:
            ax.plot(doc["grid"], [doc["score"][f"{m}@{r:g}"] for r in doc["grid"]], marker="o", label=f"{task} {m}")
    if found:
        ax.set_xscale("log")
        ax.set_xlabel("rho (m)")
        ax.set_ylabel("success and collision-free")
        ax.set_ylim(0, 1.05)
        ax.set_title("rho sweep (calibration seeds)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(RESULTS / "rho_sweep.png", dpi=110)
    plt.close(fig)


def latency_table() -> None:
    doc = load("bench_policy")
    if not doc:
        return
    print(f"\n`lan-o3dp bench policy --threads {doc['threads']}`, preset {doc['model']['preset']} "
          f"({doc['model']['params'] / 1e6:.2f} M parameters), batch 1 unless noted, p50 ms:\n")
    print("| scheduler | mode | grad | batch | torch | onnx |\n|---|---|---|---|---|---|")
    rows: dict[tuple, dict] = {}
    for r in doc["results"]:
        rows.setdefault((r["scheduler"], r["steps"], r["mode"], r.get("grad", ""), r["batch"]), {})[r["backend"]] = r["ms_p50"]
    for (s, n, m, g, b), v in rows.items():
        print(f"| {s.upper()}-{n} | {m} | {g} | {b} | {v.get('torch', '-')} | {v.get('onnx', '-')} |")


if __name__ == "__main__":
    print("## success\n")
    success_table()
    print("\n## generalisation\n")
    generalisation_table()
    print("\n## avoidance\n")
    avoidance_table()
    print("\n## avoidance without the last step's guidance\n")
    avoidance_table("_no_last_step", "last_step.png", "without guidance on the final denoising step")
    print("\n## rho sweep")
    rho_sweep()
    print("\n## latency")
    latency_table()
