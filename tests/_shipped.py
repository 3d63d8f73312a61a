"""The shipped checkpoints (studio/checkpoints/<task>/) and closed-loop episodes on them, for
tests/test_shipped_checkpoints.py and tests/test_shipped_avoidance.py: two files, so that
pytest-xdist can run their long rate tests on two workers at once."""

from __future__ import annotations

from studio.skills import CHECKPOINT_ROOT

SHIPPED = sorted(d.name for d in CHECKPOINT_ROOT.iterdir() if any(d.glob("*.safetensors"))) if CHECKPOINT_ROOT.is_dir() else []


def episodes(task: str, obstacle: str | None, modes: tuple[str, ...], seeds: range) -> list[list[dict]]:
    """Per seed, the records of each mode, all modes the sides of one closed loop."""
    from studio.evaluation import EvalSpec, default_checkpoint, run_episodes

    spec = EvalSpec(task=task, checkpoint=str(default_checkpoint(task)), obstacle=obstacle, modes=modes,
                    guidance=tuple({} for _ in modes))
    return run_episodes(spec, seeds)
