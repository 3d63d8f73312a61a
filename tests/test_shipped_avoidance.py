"""The shipped policies' avoidance, as rates over several scenes with margins: with clean
guidance the brush policy clears the kettle more often than unguided, and the project mode keeps
clear of the bottle on blocked-path pour scenes that the unguided policy hits.

A closed-loop rollout is chaotic and float differences between CPUs change single episodes, so
no test here asserts one replay's outcome (tests/test_shipped_checkpoints.py says more).
"""

from __future__ import annotations

import pytest

from studio.skills import CHECKPOINT_ROOT, SKILLS
from tests._shipped import SHIPPED, episodes

# task -> the obstacle whose avoidance the rate test measures, or None where the shipped
# policy's guided and unguided sides do not differ by a margin that six scenes can show
# (docs/results.md section 4: pour 0-10 points; tape_to_drawer's kettle 5/10 against 8/10, and
# 3 of 6 each in a run on another load). brush with the kettle: 0/10 unguided, 6/10 clean.
AVOIDANCE = {
    "bottle_upright": None,  # the paper measures no avoidance on it; calibrated on the slide scenes only
    "pour": None,
    "brush": "kettle",
    "tape_to_drawer": None,
}
AVOIDANCE_SCENES = range(6)


def test_every_shipped_checkpoint_has_an_avoidance_entry_and_a_skill():
    assert set(SHIPPED) == set(AVOIDANCE), "add the new checkpoint's obstacle (or None) to AVOIDANCE"
    for task in SHIPPED:
        assert any(s.task == task and s.checkpoint == CHECKPOINT_ROOT / task for s in SKILLS.values())


@pytest.mark.slow
@pytest.mark.parametrize("task", [t for t in SHIPPED if AVOIDANCE.get(t)])
def test_clean_guidance_clears_the_obstacle_more_often(task):
    obstacle = AVOIDANCE[task]
    pairs = episodes(task, obstacle, ("none", "clean"), AVOIDANCE_SCENES)
    unguided = [p[0] for p in pairs]
    clean = [p[1] for p in pairs]
    assert sum(sum(r["collision_parts"].values()) for r in unguided) > 0, "contacts are not attributed to any part"
    free_unguided = sum(r["collision_free"] for r in unguided)
    free_clean = sum(r["collision_free"] for r in clean)
    touched_unguided = sum(r["collision_steps"] for r in unguided)
    touched_clean = sum(r["collision_steps"] for r in clean)
    summary = f"{task} with the {obstacle} over seeds {list(AVOIDANCE_SCENES)}: collision-free {free_unguided} unguided, {free_clean} clean; " \
              f"contact steps {touched_unguided} unguided, {touched_clean} clean"
    # With 0/10 and 6/10 measured, clean fails to beat unguided on six scenes with p ~ 0.004.
    assert free_clean > free_unguided, summary
    assert touched_clean < touched_unguided, summary


@pytest.mark.slow
def test_the_project_mode_clears_the_blocked_pour_scenes_that_unguided_hits():
    """Four listed blocked-path pour scenes (the bottle on the bowl's way): the unguided policy
    touches the bottle in each (the scenes are accepted only if the expert does), the project mode
    keeps clear. Measured on 30 such scenes (docs/results.md section 9, pour's checkpoint without
    the arm's spheres): project collision-free 30/30 and successful 26/30, unguided collision-free
    0/30; a correct build fails these bounds with p < 0.01."""
    from studio.evaluation import EvalSpec, blocked_spec, default_checkpoint, run_episodes

    spec = EvalSpec(task="pour", checkpoint=str(default_checkpoint("pour")), modes=("none", "project"),
                    guidance=({}, {}))
    spec, seeds, _ = blocked_spec(spec, "bottle", 40, 4)
    pairs = run_episodes(spec, seeds)
    unguided, project = [p[0] for p in pairs], [p[1] for p in pairs]
    summary = (f"seeds {seeds}: collision-free {sum(r['collision_free'] for r in unguided)} unguided, "
               f"{sum(r['collision_free'] for r in project)} project; project successes {sum(r['success'] for r in project)}")
    assert sum(r["collision_free"] for r in project) >= 3, summary
    assert sum(r["collision_free"] for r in project) > sum(r["collision_free"] for r in unguided), summary
    assert sum(r["success"] for r in project) >= 1, summary
