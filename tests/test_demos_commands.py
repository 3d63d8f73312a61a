"""`lan-o3dp demos collect|info|replay|delete` and `lan-o3dp train`, run as a user runs them.

Every command runs in a subprocess on the real simulator (``reach_target``: its scripted
episodes are about ten steps). One two-episode store is collected per module and copied
where a test changes it.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from demos.replay import replay
from demos.store import DemoStore

ROOT = Path(__file__).resolve().parents[1]
TASK = "reach_target"


def run_cli(*args: object, expect: int = 0) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", "studio", *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == expect, f"exit {proc.returncode}\nstdout: {proc.stdout}\nstderr: {proc.stderr[-2000:]}"
    return proc


@pytest.fixture
def cli_here(capsys, monkeypatch):
    """``run_cli`` in this process (tests/_cli.py), for answers that need no import of their own."""
    from tests._cli import run_here

    def run(*args: object, expect: int = 0):
        ran = run_here(capsys, monkeypatch, *map(str, args))
        assert ran.returncode == expect, f"exit {ran.returncode}\nstdout: {ran.stdout}\nstderr: {ran.stderr[-2000:]}"
        return ran

    return run


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "reach.zarr"
    doc = json.loads(run_cli("demos", "collect", "--task", TASK, "--episodes", 2, "--out", path,
                             "--seed", 3, "--json", "--no-progress").stdout)
    assert doc["kept"] == 2 and doc["kept_seeds"] == [3, 4] and doc["episodes"] == 2
    return path


def test_collect_stores_successful_scripted_episodes_and_info_reports_them(store_path: Path) -> None:
    info = json.loads(run_cli("demos", "info", store_path, "--json").stdout)
    assert info["path"] == str(store_path) and info["episodes"] == 2
    assert info["tasks"] == {TASK: 2} and info["sources"] == {"scripted": 2}
    steps = info["steps"]
    keys = info["keys"]
    assert keys["point_cloud"] == [steps, 256, 3] and keys["img"] == [steps, 120, 120, 3]
    assert keys["state"] == [steps, 10] and keys["action"] == [steps, 10] and keys["depth"] == [steps, 120, 120]
    assert keys["scene_point_cloud"][0] == steps and keys["sim_state"][0] == steps
    store = DemoStore.open(store_path)
    for index, seed in enumerate([3, 4]):
        episode = store.episode(index)
        record = episode.meta
        assert record["task"] == TASK and record["seed"] == seed and record["success"] is True
        assert record["instruction"] and record["targets"] and record["camera"]["name"] == "front"
        assert record["scene"]["task"] == TASK and record["control_hz"] == 10.0
        assert episode.data["point_count"].min() > 0  # the target was seen on every step
        # The cloud lies on the target: near the object's stored position.
        target = next(o for o in record["scene"]["objects"] if o["spec"]["name"] == record["targets"][0])
        centre = episode.data["point_cloud"][0][: episode.data["point_count"][0]].mean(axis=0)
        assert np.linalg.norm(centre[:2] - np.array(target["pose"][:2])) < 0.05
    assert store.episode(0).meta["scene"] != store.episode(1).meta["scene"]  # two variations


def test_replay_of_a_scripted_episode_succeeds_again(store_path: Path) -> None:
    doc = json.loads(run_cli("demos", "replay", store_path, "--episode", 1, "--json").stdout)
    assert doc["success"] is True and doc["episode"] == 1
    assert doc["steps"] == DemoStore.open(store_path).episode(1).length
    assert doc["max_position_error"] < 1e-3  # metres: the recording is reproduced


def test_replay_notices_an_episode_whose_actions_do_not_solve_the_task(store_path: Path, tmp_path: Path) -> None:
    """The success check can fail: freeze the arm at its first action and replay."""
    source = DemoStore.open(store_path).episode(0)
    frozen = dict(source.data)
    frozen["action"] = np.repeat(source.data["action"][:1], source.length, axis=0)
    with DemoStore.open(tmp_path / "frozen.zarr", "a") as store:
        store.append(frozen, {k: v for k, v in source.meta.items() if k != "length"})
    doc = json.loads(run_cli("demos", "replay", tmp_path / "frozen.zarr", "--episode", 0, "--json", expect=1).stdout)
    assert doc["success"] is False


def test_replay_re_renders_with_another_camera_and_point_count(store_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "front_left.zarr"
    doc = json.loads(run_cli("demos", "replay", store_path, "--episode", 0, "--render", "--camera", "front_left",
                             "--points", 64, "--out", out, "--json").stdout)
    assert doc["success"] is True and doc["camera"] == "front_left" and doc["written_to"] == 0
    original = DemoStore.open(store_path).episode(0)
    rendered = DemoStore.open(out).episode(0)
    assert rendered.data["point_cloud"].shape == (original.length, 64, 3)
    np.testing.assert_array_equal(rendered.data["action"], original.data["action"])
    assert rendered.meta["camera"]["name"] == "front_left"
    assert not np.array_equal(rendered.data["img"], original.data["img"])  # another view


def test_delete_keeps_the_other_episode_intact(cli_here, store_path: Path, tmp_path: Path) -> None:
    path = tmp_path / "copy.zarr"
    shutil.copytree(store_path, path)
    kept = DemoStore.open(path).episode(1)
    doc = json.loads(run_cli("demos", "delete", path, "--episode", 0, "--json").stdout)
    assert doc == {"path": str(path), "deleted": 0, "episodes": 1, "steps": kept.length}
    store = DemoStore.open(path)
    assert len(store) == 1
    after = store.episode(0)
    assert after.meta == kept.meta
    for key, value in kept.data.items():
        np.testing.assert_array_equal(after.data[key], value, err_msg=key)
    assert replay(store, 0).success
    err = json.loads(cli_here("demos", "delete", path, "--episode", 4, "--json", expect=2).stdout)
    assert str(path) in err["error"] and "no episode 4; the store has 1" in err["error"]


@pytest.mark.slow
def test_sigkill_of_demos_collect_keeps_its_completed_episodes(tmp_path: Path) -> None:
    path = tmp_path / "killed.zarr"
    proc = subprocess.Popen(
        [sys.executable, "-m", "studio", "demos", "collect", "--task", TASK, "--episodes", "50", "--out", str(path),
         "--no-progress", "--no-scene-cloud"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            time.sleep(0.2)
            try:
                if len(DemoStore.open(path)) >= 2:  # a reader works beside the writer
                    break
            except Exception:
                continue  # not created yet
        time.sleep(0.3)  # into the next episode
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with DemoStore.open(path, "a") as store:  # the kernel released the writer's lock
        assert 2 <= len(store) < 50
        assert [r["seed"] for r in store.records()] == list(range(len(store)))
        assert all(r["success"] for r in store.records())
        last = len(store) - 1
    assert replay(DemoStore.open(path), last).success


@pytest.mark.slow
def test_train_on_a_two_episode_store_writes_a_loadable_checkpoint(cli_here, store_path: Path, tmp_path: Path) -> None:
    from policy import load_policy

    run = tmp_path / "run"
    doc = json.loads(run_cli("train", "--task", TASK, "--demos", store_path, "--out", run, "--epochs", 1,
                             "--batch-size", 8, "--preset", "micro", "--threads", 1, "--json", "--no-progress").stdout)
    assert doc["episodes"] == 2 and np.isfinite(doc["final_loss"])
    assert (run / "loss.png").stat().st_size > 0
    assert len((run / "log.jsonl").read_text().splitlines()) == 1
    assert json.loads((run / "demos.json").read_text())["episodes"] == [0, 1]
    policy = load_policy(doc["checkpoint"], seed=0)
    assert policy.config.task == TASK and policy.config.n_points == 256
    assert policy.config.prediction_type == "sample"  # the CLI's default: the measured better one
    episode = DemoStore.open(store_path).episode(0)
    action = policy.select_action({"point_cloud": episode.data["point_cloud"][0], "state": episode.data["state"][0]})
    assert action.shape == (10,) and np.all(np.isfinite(action))
    err = json.loads(cli_here("train", "--task", "pour", "--demos", store_path, "--out", run, "--json", expect=2).stdout)
    assert "holds no episode of task 'pour'" in err["error"]


@pytest.mark.slow
def test_scene_baseline_trains_on_resampled_clouds_and_evaluates_at_their_size(cli_here, store_path: Path, tmp_path: Path) -> None:
    """The DP3 baseline's recipe: `--obs scene --points N` trains on N-point scene clouds, and
    `eval success` builds the workcell's scene cloud at the checkpoint's N."""
    run = tmp_path / "scene"
    doc = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--epochs", 1, "--obs", "scene",
                             "--encoder", "dp3_mlp", "--points", 128, "--batch-size", 8, "--preset", "micro",
                             "--threads", 1, "--json", "--no-progress").stdout)
    config = json.loads((Path(doc["checkpoint"]) / "config.json").read_text())["config"]
    assert config["obs_type"] == "scene" and config["n_points"] == 128 and config["encoder"] == "dp3_mlp"
    out = json.loads(cli_here("eval", "success", "--task", TASK, "--checkpoint", doc["checkpoint"], "--episodes", 1,
                             "--json").stdout)  # the closed loop refuses a cloud of another size
    assert out["episodes"] == 1 and out["per_episode"][0]["steps"] > 0
    assert json.loads((run / "demos.json").read_text())["points"] == 128
    for bad, why in ((0, "must be a positive number"), (99999, "cannot exceed the stored scene_point_cloud's")):
        err = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--obs", "scene",
                                 "--points", bad, "--json", expect=2).stdout)
        assert why in err["error"]
    err = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--obs", "rgb",
                             "--points", 64, "--json", expect=2).stdout)
    assert "--obs rgb trains on images" in err["error"]


@pytest.mark.slow
def test_rgb_baseline_trains_on_resized_images_and_evaluates_at_their_size(cli_here, store_path: Path, tmp_path: Path) -> None:
    """`--obs rgb --image-size S` trains on S x S images (crops of 90% a side, as diffusion_policy's
    84 -> 76); at inference the camera renders at the stored size and the policy filters the
    images down the same way, so evaluation sees what training saw."""
    run = tmp_path / "rgb"
    doc = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--epochs", 1, "--obs", "rgb",
                             "--image-size", 48, "--batch-size", 4, "--preset", "micro", "--threads", 1,
                             "--json", "--no-progress").stdout)
    config = json.loads((Path(doc["checkpoint"]) / "config.json").read_text())["config"]
    assert config["image_size"] == [48, 48] and config["crop_size"] == [43, 43] and config["encoder"] == "resnet18"
    assert config["render_size"] == [120, 120]  # the store's images
    out = json.loads(cli_here("eval", "success", "--task", TASK, "--checkpoint", doc["checkpoint"], "--episodes", 1,
                             "--json").stdout)
    assert out["episodes"] == 1 and out["per_episode"][0]["steps"] > 0
    assert json.loads((run / "demos.json").read_text())["image_size"] == 48
    err = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--image-size", 48,
                             "--json", expect=2).stdout)
    assert "needs --obs rgb" in err["error"]
    err = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--obs", "rgb",
                             "--image-size", 160, "--json", expect=2).stdout)
    assert "shrinks the stored 120x120 images; give at most 120, got 160" in err["error"]


def test_a_restarted_collection_resumes_at_the_next_new_seed(store_path: Path, tmp_path: Path) -> None:
    path = tmp_path / "resumed.zarr"
    shutil.copytree(store_path, path)  # seeds 3 and 4 are in it
    doc = json.loads(run_cli("demos", "collect", "--task", TASK, "--episodes", 2, "--out", path,
                             "--seed", 3, "--json", "--no-progress").stdout)
    assert doc["skipped_seeds"] == [3, 4] and doc["kept_seeds"][0] >= 5
    seeds = [r["seed"] for r in DemoStore.open(path).records()]
    assert len(seeds) == 4 and len(set(seeds)) == 4, seeds


@pytest.mark.parametrize("args, says", [
    (("--out", ""), "--out must name a store"),
    (("--out", "x.zarr", "--max-attempts", "-1"), "--max-attempts must be at least 1"),
])
def test_collect_refuses_an_empty_out_and_a_negative_attempt_budget(tmp_path: Path, args, says) -> None:
    proc = run_cli("demos", "collect", "--task", TASK, "--episodes", 1, *args, "--json", expect=2)
    assert says in json.loads(proc.stdout)["error"]
    assert not (ROOT / "x.zarr").exists()


@pytest.mark.parametrize("command", ["info", "collect"])
def test_a_file_name_over_the_os_limit_is_a_clear_error(cli_here, tmp_path: Path, command: str) -> None:
    path = tmp_path / ("d" * 300 + ".zarr")
    args = [path] if command == "info" else ["--task", TASK, "--episodes", 1, "--out", path, "--no-progress"]
    proc = cli_here("demos", command, *args, "--json", expect=2)
    assert "File name too long" in json.loads(proc.stdout)["error"] and "Traceback" not in proc.stderr


def test_a_failed_train_init_leaves_no_run_folder(cli_here, store_path: Path, tmp_path: Path) -> None:
    run = tmp_path / "never"
    err = json.loads(cli_here("train", "--task", TASK, "--demos", store_path, "--out", run, "--epochs", 1,
                             "--init", tmp_path / "no-such-checkpoint", "--json", expect=2).stdout)["error"]
    assert "no-such-checkpoint" in err and not run.exists()
