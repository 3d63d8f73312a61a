"""The experiment record (experiments/run.py) holds commands the CLI accepts, and the results
page (docs/results.md) is the template filled from the committed JSON documents."""

from __future__ import annotations

import importlib.util
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_recorded_command_parses_and_writes_its_own_document():
    from studio.cli import build_parser

    run = _load("run")
    parser = build_parser()
    names = []
    for group, make in run.GROUPS.items():
        for name, cmd in make():
            args = parser.parse_args(shlex.split(cmd))  # exits (SystemExit) on a bad flag
            assert args.json, f"{group}/{name}: the record is the command's --json document"
            names.append(name)
    duplicated = {n for n in names if names.count(n) > 1}
    # a name in two groups must be the same command (train_shipped repeats the task groups' training)
    for n in duplicated:
        cmds = {cmd for make in run.GROUPS.values() for name, cmd in make() if name == n}
        assert len(cmds) == 1, f"{n} names different commands: {cmds}"


def test_every_shipped_run_is_the_one_evaluated():
    run = _load("run")
    for task in ("pour", "brush", "tape_to_drawer"):
        meta = (ROOT / "studio" / "checkpoints" / task / "config.json").read_text()
        assert '"prediction_type": "sample"' in meta
        assert run.RUNS[task] == f"runs/train/{task}_sample"


@pytest.mark.skipif(not (ROOT / "docs" / "results" / "pour_success.json").exists(), reason="no results committed")
def test_results_page_is_the_template_filled_from_the_documents(tmp_path):
    out = tmp_path / "results.md"
    subprocess.run([sys.executable, str(ROOT / "experiments" / "report.py"), "--write", str(out), "--no-plots"], check=True,
                   cwd=tmp_path, capture_output=True)
    assert out.read_text() == (ROOT / "docs" / "results.md").read_text(), (
        "docs/results.md is stale: run `python experiments/report.py --write docs/results.md`")


def test_the_report_knows_the_schemas_default_margin() -> None:
    from policy import GuidanceParams

    assert _load("report").DEFAULT_MARGIN == GuidanceParams().margin
