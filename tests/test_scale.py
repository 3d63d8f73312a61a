"""Scale-out (docs/scale.md): `eval --engine ray` and `train` under `accelerate launch`.

The eval checkpoint is an untrained micro model fitted to two scripted reach_target episodes
(as tests/test_eval_cli.py makes it), capped at a few control steps per episode: what is
checked is that Ray's records equal a sequential run's, scene for scene and mode for mode,
that a killed actor's scene is retried, and that the local engine never imports Ray. The
training runs two CPU processes (gloo) on a two-episode store.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import policy
from tests._policy_data import make_episodes, reach_target_checkpoint, small_config

ROOT = Path(__file__).resolve().parents[1]
if importlib.util.find_spec("ray") is None or importlib.util.find_spec("accelerate") is None:
    pytest.skip("the scale extra is not installed (pip install -e '.[scale]')", allow_module_level=True)

# 3 scenes x 2 modes, each episode cut at STEPS control steps (two inferences).
SCENES = ("avoidance", "--task", "reach_target", "--obstacle", "box", "--at", "0.5,0.1", "--episodes", "3",
          "--modes", "none,clean", "--rho", "clean=0.03", "--max-steps", "12", "--json")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> str:
    return reach_target_checkpoint(tmp_path_factory.mktemp("ckpt"))


def _eval(*args: str) -> list[str]:
    return [sys.executable, "-m", "studio", "eval", *args]


def _doc(stdout: str) -> dict:
    doc = json.loads(stdout)  # exactly one JSON document: Ray's own lines went to stderr
    doc.pop("seconds")
    return doc


def _cli(argv: list[str], monkeypatch) -> tuple[int, str]:
    """``lan-o3dp ARGV`` in this process: its exit status and stdout."""
    import contextlib
    import io

    import torch

    from studio.cli import main

    monkeypatch.setattr(sys, "argv", ["lan-o3dp", *argv])  # the parser's JSON errors read it
    threads, out = torch.get_num_threads(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    finally:
        torch.set_num_threads(threads)  # an eval sets one thread for its episodes
    return code, out.getvalue()


def _forget(monkeypatch, package: str) -> None:
    """Drop ``package`` from sys.modules (restored after the test): an import re-adds it."""
    for name in [n for n in sys.modules if n == package or n.startswith(package + ".")]:
        monkeypatch.delitem(sys.modules, name)


@pytest.fixture(scope="module")
def sequential(checkpoint) -> dict:
    """The local engine's document (one process: this one), and whether it imported Ray."""
    with pytest.MonkeyPatch.context() as mp:
        _forget(mp, "ray")
        code, out = _cli(["eval", *SCENES, "--checkpoint", checkpoint], mp)
        imported = "ray" in sys.modules
    assert code == 0
    return {**_doc(out), "ray_imported": imported}


def test_local_engine_runs_without_ray_and_records_every_scene_and_mode(sequential):
    assert sequential["ray_imported"] is False
    assert [[r["seed"] for r in recs] for recs in sequential["per_episode"]] == [[0, 0], [1, 1], [2, 2]]
    assert [[r["mode"] for r in recs] for recs in sequential["per_episode"]] == [["none", "clean"]] * 3
    assert all(r["steps"] == 12 for recs in sequential["per_episode"] for r in recs)  # --max-steps


def _descendants(pid: int) -> list[int]:
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    found, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        children = [c for c, pp in parents.items() if pp == p]
        found += children
        frontier += children
    return found


def _running_scene(pid: int) -> int | None:
    """A Ray actor process of the command ``pid`` that is running a scene now (its title says so)."""
    for c in _descendants(pid):
        try:
            title = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")[0]
        except OSError:
            continue
        if title.startswith(b"ray::_SceneActor.run"):
            return c
    return None


@pytest.mark.slow
def test_ray_records_equal_a_sequential_run_with_a_killed_actors_scene_retried(checkpoint, sequential):
    """One Ray run on two actors: one actor is killed (SIGKILL) mid-scene, Ray restarts it and
    retries that scene, and the document still equals the sequential one, scene for scene."""
    proc = subprocess.Popen(_eval(*SCENES, "--checkpoint", checkpoint, "--engine", "ray", "--workers", "2"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    killed = niceness = None
    try:
        deadline = time.monotonic() + 240
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            victim = _running_scene(proc.pid)
            if victim is not None:
                try:
                    niceness = os.getpriority(os.PRIO_PROCESS, victim) - os.getpriority(os.PRIO_PROCESS, proc.pid)
                    os.kill(victim, signal.SIGKILL)  # a process this test started, by its id
                except ProcessLookupError:  # it ended between the look and the kill: find the next
                    pass
                else:
                    killed = victim
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no actor was seen running a scene"
    # Ray's default nice 15 starved the actors beside two busy processes (no end in 5 minutes).
    assert niceness == 0, f"the scene actors ran at nice +{niceness} against the command"
    assert proc.returncode == 0, stderr[-2000:]
    assert _doc(stdout) == {k: v for k, v in sequential.items() if k != "ray_imported"}  # stdout: one JSON document, though Ray reported the death
    assert "3/3" in stderr  # one progress bar over the command's scenes, on stderr


@pytest.mark.parametrize("args, message", [
    (("success", "--task", "reach_target", "--ray-address", "127.0.0.1:6379"), "--ray-address needs --engine ray"),
    (("calibrate", "--task", "reach_target", "--ray-address", "auto", "--engine", "local"), "--ray-address needs --engine ray"),
    (("probe", "--task", "reach_target", "--engine", "ray"), "eval probe runs in this process"),
    (("avoidance", "--task", "reach_target", "--obstacle", "box", "--engine", "spark"), "invalid choice: 'spark'"),
    (("success", "--task", "reach_target", "--engine", "ray", "--workers", "0"), "integer >= 1"),
])
def test_engine_flags_are_checked_with_a_clear_message(checkpoint, args, message, monkeypatch):
    code, out = _cli(["eval", *args, "--checkpoint", checkpoint, "--json"], monkeypatch)
    assert code == 2
    assert message in json.loads(out)["error"]


def test_experiments_pass_the_engine_to_every_eval_command_but_probe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("run", ROOT / "experiments" / "run.py")
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    cmds = [cmd for make in run.GROUPS.values() for _, cmd in make() if cmd.startswith("eval")]
    assert any(c.startswith("eval probe") for c in cmds) and any(c.startswith("eval calibrate") for c in cmds)
    for cmd in cmds:
        full = run.command_line(cmd, 4, "ray", "10.0.0.1:6379")
        assert full[-2:] == ["--workers", "4"] if cmd.startswith("eval probe") else full[-6:] == [
            "--workers", "4", "--engine", "ray", "--ray-address", "10.0.0.1:6379"]
    assert run.command_line("eval success --task pour --json")[1:] == ["eval", "success", "--task", "pour", "--json"]


@pytest.mark.slow
def test_training_on_two_processes_shares_windows_disjointly_and_writes_one_loadable_run(tmp_path, monkeypatch):
    store = tmp_path / "reach.zarr"
    code, _ = _cli(["demos", "collect", "--task", "reach_target", "--episodes", "2", "--out", str(store), "--seed", "3",
                    "--json", "--no-progress"], monkeypatch)
    assert code == 0
    run = tmp_path / "run"
    launch = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
              "--mixed_precision", "no", "--dynamo_backend", "no", "-m", "studio", "train", "--task", "reach_target",
              "--demos", str(store), "--out", str(run), "--epochs", "2", "--batch-size", "4", "--preset", "micro",
              "--threads", "1", "--json", "--no-progress"]
    out = subprocess.run(launch, capture_output=True, text=True, timeout=300, cwd=ROOT, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    assert out.returncode == 0, out.stderr[-3000:]
    doc = json.loads(out.stdout)  # only the main process reports
    assert doc["processes"] == 2 and np.isfinite(doc["final_loss"])
    assert len((run / "log.jsonl").read_text().splitlines()) == 2  # one line per epoch, one writer
    shares = json.loads((run / "shares.json").read_text())["shares"]
    assert sorted(s["rank"] for s in shares) == [0, 1]
    a, b = (set(s["windows"]) for s in shares)
    assert a and b and not a & b  # disjoint shares of the epoch's permutation
    windows = json.loads((run / "checkpoint" / "config.json").read_text())["extra"]["training"]
    assert windows["processes"] == 2 and len(a | b) == 2 * (windows["windows"] // 2)
    model = policy.load_policy(doc["checkpoint"], seed=0)
    assert model.config.task == "reach_target"


def test_one_process_training_does_not_import_accelerate(tmp_path, monkeypatch):
    _forget(monkeypatch, "accelerate")
    policy.train(make_episodes(2, 16), small_config(), tmp_path, epochs=1, batch_size=8, progress=False, threads=1)
    assert "accelerate" not in sys.modules
    assert not (tmp_path / "shares.json").exists()
    assert json.loads((tmp_path / "checkpoint" / "config.json").read_text())["extra"]["training"]["processes"] == 1


def test_a_process_group_teardown_that_hangs_is_left_behind_with_a_warning(capsys):
    from policy.train import _end_training

    class Acc:  # end_training as destroy_process_group sometimes behaves (pytorch/pytorch#75097)
        def __init__(self, hangs: bool, fails: bool = False) -> None:
            self.release, self.hangs, self.fails, self.ended = threading.Event(), hangs, fails, False

        def end_training(self) -> None:
            if self.hangs:
                self.release.wait()
            if self.fails:
                raise RuntimeError("the store is gone")
            self.ended = True

    quick = Acc(hangs=False)
    assert _end_training(quick, 5.0) and quick.ended
    assert capsys.readouterr().err == ""
    stuck = Acc(hangs=True)
    t0 = time.monotonic()
    assert not _end_training(stuck, 0.3)
    assert time.monotonic() - t0 < 5.0 and not stuck.ended
    err = capsys.readouterr().err
    assert "teardown did not end in 0.3 s" in err and "the run is complete" in err
    stuck.release.set()
    with pytest.raises(RuntimeError, match="the store is gone"):  # an error in the teardown still reaches the caller
        _end_training(Acc(hangs=False, fails=True), 5.0)
