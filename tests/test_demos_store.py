"""The demonstration store: round trip, the diffusion_policy layout, crash safety, the lock.

The crash tests kill the writer after the i-th file operation of an append (and of both
kinds of delete) for every i, once by raising inside the file layer and once by
``os._exit`` in a forked child, then check that the store opens with every completed
episode intact and that the committed view satisfies ``len(data/*) == episode_ends[-1]``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import zarr

import demos._files as files
from demos.store import DemoStore, StoreError, StoreLockedError

ROOT = Path(__file__).resolve().parents[1]


def make_episode(k: int, length: int | None = None) -> dict[str, np.ndarray]:
    """Episode ``k``: every value derives from ``k`` so a mix-up between episodes shows."""
    rng = np.random.default_rng(k)
    length = length or 5 + 3 * k
    return {
        "action": np.full((length, 10), k + 1, np.float32) + np.arange(length, dtype=np.float32)[:, None],
        "state": rng.standard_normal((length, 10)).astype(np.float32),
        "point_cloud": rng.standard_normal((length, 16, 3)).astype(np.float32),
        "img": rng.integers(0, 255, (length, 8, 8, 3), dtype=np.uint8),
        "sim_state": rng.standard_normal((length, 7)),
    }


def make_meta(k: int) -> dict:
    return {"task": "pour" if k % 2 == 0 else "stack", "seed": k, "source": "scripted", "targets": ["bowl", "pan"]}


def assert_episode(store: DemoStore, index: int, k: int) -> None:
    """Stored episode ``index`` is exactly ``make_episode(k)`` with ``make_meta(k)``."""
    episode = store.episode(index)
    expected = make_episode(k)
    assert sorted(episode.data) == sorted(expected)
    for name, value in expected.items():
        np.testing.assert_array_equal(episode.data[name], value, err_msg=f"episode {index} {name}")
    assert episode.meta == {**make_meta(k), "length": len(expected["action"])}


def build(path: Path, ks: list[int], *, durable: bool = False) -> None:
    with DemoStore.open(path, "a", durable=durable) as store:
        for k in ks:
            store.append(make_episode(k), make_meta(k))


def disk_lengths(path: Path) -> tuple[list[int], dict[str, int]]:
    """What a plain zarr reader sees: episode_ends and every data array's length."""
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:].tolist()
    return ends, {name: arr.shape[0] for name, arr in root["data"].arrays()}


# Round trip and layout -------------------------------------------------------------------


def test_round_trip_keeps_arrays_records_and_order(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0, 1, 2], durable=True)
    store = DemoStore.open(path)
    assert len(store) == 3 and store.n_steps == 5 + 8 + 11
    for index in range(3):
        assert_episode(store, index, index)
    assert store.episode(-1).index == 2
    info = store.info()
    assert info["episodes"] == 3 and info["steps"] == 24
    assert info["tasks"] == {"pour": 2, "stack": 1} and info["sources"] == {"scripted": 3}
    assert info["keys"]["point_cloud"] == [24, 16, 3] and info["keys"]["img"] == [24, 8, 8, 3]
    assert not store.writable


def test_layout_reads_like_diffusion_policy_replay_buffer(tmp_path: Path) -> None:
    """Read it back with plain zarr as ReplayBuffer.copy_from_store (numpy backend) does."""
    path = tmp_path / "demos.zarr"
    build(path, [0, 1])
    assert (path / ".zgroup").exists() and not (path / "zarr.json").exists()
    src_root = zarr.open(str(path), mode="r")
    assert src_root.metadata.zarr_format == 2
    meta = {}
    for key, value in src_root["meta"].members():  # copy_from_store: .items(), .shape of each
        meta[key] = np.array(value) if len(value.shape) == 0 else value[:]
    assert list(meta) == ["episode_ends"]
    assert meta["episode_ends"].dtype == np.int64 and meta["episode_ends"].tolist() == [5, 13]
    data = {key: src_root["data"][key][:] for key in src_root["data"].keys()}
    assert set(data) == {"action", "state", "point_cloud", "img", "sim_state"}
    for key, value in data.items():  # ReplayBuffer.__init__'s assertion
        assert value.shape[0] == meta["episode_ends"][-1], key
    assert data["img"].dtype == np.uint8
    np.testing.assert_array_equal(data["action"][5:], make_episode(1)["action"])
    zarray = json.loads((path / "data" / "point_cloud" / ".zarray").read_text())
    assert zarray["zarr_format"] == 2 and zarray["compressor"]["id"] == "blosc"
    assert zarray["chunks"][1:] == [16, 3]  # chunked in time only


ZARR2_READER = textwrap.dedent(
    """
    import sys, numpy as np, zarr
    assert zarr.__version__.startswith("2."), zarr.__version__
    group = zarr.open(sys.argv[1], "r")                      # ReplayBuffer.copy_from_path
    src_root = zarr.group(group.store)                       # ReplayBuffer.copy_from_store
    meta = {k: (np.array(v) if len(v.shape) == 0 else v[:]) for k, v in src_root["meta"].items()}
    data = {k: src_root["data"][k][:] for k in src_root["data"].keys()}
    for key, value in data.items():                          # ReplayBuffer.__init__
        assert value[: meta["episode_ends"][-1]].shape[0] == meta["episode_ends"][-1], key
    print(zarr.__version__, meta["episode_ends"].tolist(), sorted(data), float(data["action"].sum()))
    """
)


@pytest.mark.skipif(not os.environ.get("LAN_O3DP_ZARR2"), reason="set LAN_O3DP_ZARR2 to a folder holding zarr 2")
def test_zarr2_reads_the_store_like_diffusion_policy(tmp_path: Path) -> None:
    """diffusion_policy pins zarr 2; zarr 2 is no dependency of ours, so this runs on request:

        pip install --no-deps --target /tmp/z2 zarr==2.18.3 numcodecs==0.15.1 asciitree fasteners deprecated wrapt
        LAN_O3DP_ZARR2=/tmp/z2 python -m pytest tests/test_demos_store.py -k zarr2
    """
    path = tmp_path / "demos.zarr"
    build(path, [0, 1, 2])
    env = {**os.environ, "PYTHONPATH": os.environ["LAN_O3DP_ZARR2"]}
    out = subprocess.run([sys.executable, "-c", ZARR2_READER, str(path)], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    expected_total = float(sum(make_episode(k)["action"].sum() for k in range(3)))
    assert out.stdout.startswith("2.") and "[5, 13, 24]" in out.stdout
    assert "['action', 'img', 'point_cloud', 'sim_state', 'state']" in out.stdout
    assert abs(float(out.stdout.split()[-1]) - expected_total) < 1e-3 * expected_total


# Bad input and bad stores ------------------------------------------------------------------


def test_episode_must_match_the_store(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    with DemoStore.open(path, "a", durable=False) as store:
        store.append(make_episode(0), make_meta(0))
        with pytest.raises(StoreError, match="differ from the store's"):
            store.append({k: v for k, v in make_episode(1).items() if k != "img"}, {})
        wide = make_episode(1)
        wide["point_cloud"] = np.zeros((len(wide["action"]), 32, 3), np.float32)
        with pytest.raises(StoreError, match=r"point_cloud has per-step shape \(32, 3\); the store holds \(16, 3\)"):
            store.append(wide, {})
        with pytest.raises(StoreError, match="same number of steps"):
            store.append({**make_episode(1), "action": np.zeros((2, 10), np.float32)}, {})
        with pytest.raises(StoreError, match="plain JSON; 'when' is not"):
            store.append(make_episode(1), {"when": object()})
        with pytest.raises(StoreError, match=r"no episode 5; the store has 1 \(0..0\)"):
            store.delete(5)
        assert len(store) == 1
    assert len(DemoStore.open(path)) == 1


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda p: None, "no demonstration store here"),
        (lambda p: p.write_text("hello"), "is a file, not a zarr directory store"),
        (lambda p: p.mkdir(), "is an empty directory"),
        (lambda p: (p.mkdir(), (p / "notes.txt").write_text("x")), "is not a zarr store"),
        (lambda p: zarr.open_group(str(p), mode="w"), "is a zarr format 3 store"),
        (lambda p: _dp_buffer(p), "diffusion_policy-style replay buffer without Lan-o3dp episode records"),
    ],
    ids=["missing", "file", "empty", "not-zarr", "zarr3", "foreign-buffer"],
)
def test_foreign_store_is_named_with_its_problem(tmp_path: Path, make: Callable, problem: str) -> None:
    path = tmp_path / "x.zarr"
    make(path)
    with pytest.raises(StoreError) as caught:
        DemoStore.open(path)
    assert str(path) in str(caught.value) and problem in str(caught.value)


def _dp_buffer(path: Path) -> None:
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    root.create_group("data").create_array("action", shape=(3, 2), dtype="f4")
    root.create_group("meta").create_array("episode_ends", shape=(1,), dtype="i8")[:] = [3]


@pytest.mark.parametrize(
    "damage, problem",
    [
        (lambda p: (p / "meta/episode_ends/.zarray").write_text("{not json"), "damaged store"),
        (lambda p: (p / "data/state/0.0").write_bytes(b"\x00garbage"), "damaged store (data/state)"),
        (lambda p: shutil.rmtree(p / "episodes"), "group 'episodes/' is missing"),
        (lambda p: zarr.open_group(str(p / "meta"), mode="r+", zarr_format=2).create_array("n", shape=(1,), dtype="i8"),
         "meta/ must hold only episode_ends"),
        (lambda p: _shrink(p / "data/action/.zarray", 3), "data/action holds 3 rows but the episodes end at 13"),
    ],
    ids=["bad-json", "bad-chunk", "no-records", "extra-meta", "short-data"],
)
def test_damaged_store_is_named_with_its_problem(tmp_path: Path, damage: Callable, problem: str) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0, 1])
    damage(path)
    with pytest.raises(StoreError) as caught:
        store = DemoStore.open(path)
        for index in range(len(store)):
            store.episode(index)
    assert str(path) in str(caught.value) and problem in str(caught.value)


def _shrink(zarray: Path, rows: int) -> None:
    meta = json.loads(zarray.read_text())
    meta["shape"][0] = rows
    zarray.write_text(json.dumps(meta))


# Delete ------------------------------------------------------------------------------------


@pytest.mark.parametrize("index, kept", [(1, [0, 2, 3]), (0, [1, 2, 3]), (-1, [0, 1, 2])])
def test_delete_keeps_the_others_intact(tmp_path: Path, index: int, kept: list[int]) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0, 1, 2, 3])
    with DemoStore.open(path, "r+", durable=False) as store:
        store.delete(index)
        store.append(make_episode(9), make_meta(9))  # the store stays writable after a swap
    store = DemoStore.open(path)
    for position, k in enumerate([*kept, 9]):
        assert_episode(store, position, k)
    ends, lengths = disk_lengths(path)
    assert set(lengths.values()) == {ends[-1]}
    assert not list(tmp_path.glob(".demos.zarr.*")), "no temporary sibling is left"


# Crash safety: fault injection at every file operation ------------------------------------


class Killed(BaseException):
    """The simulated death of the writer (BaseException: nothing may catch it)."""


def install_fault(monkeypatch: pytest.MonkeyPatch, allowed: int | None, die: Callable[[], None]) -> list[str]:
    """Count file operations; after ``allowed`` of them every further one calls ``die``."""
    log: list[str] = []
    for name in ("write_file", "remove_file", "remove_tree", "exchange_dirs"):
        original = getattr(files, name)

        def op(*args, _original=original, _name=name, **kwargs):
            if allowed is not None and len(log) >= allowed:
                die()
            log.append(f"{_name} {args[0]}")
            return _original(*args, **kwargs)

        monkeypatch.setattr(files, name, op)
    return log


def raise_killed() -> None:
    raise Killed


OPERATIONS = {
    # name: (episodes in the base store, the operation, episodes before, episodes after)
    "append": ([0, 1], lambda s: s.append(make_episode(2), make_meta(2)), [0, 1], [0, 1, 2]),
    "first-append": ([], lambda s: s.append(make_episode(0), make_meta(0)), [], [0]),
    "delete-last": ([0, 1, 2], lambda s: s.delete(2), [0, 1, 2], [0, 1]),
    "delete-middle": ([0, 1, 2], lambda s: s.delete(1), [0, 1, 2], [0, 2]),
}


def record_operations(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, op: Callable, base: Path) -> list[str]:
    trial = tmp_path / "count.zarr"
    shutil.copytree(base, trial)
    with monkeypatch.context() as m:
        log = install_fault(m, None, raise_killed)
        with DemoStore.open(trial, "r+", durable=False) as store:
            log.clear()
            op(store)
    shutil.rmtree(trial)
    return log


def check_after_crash(path: Path, expected: list[int]) -> None:
    """The committed view holds exactly ``expected``; a writer repairs and can go on."""
    reader = DemoStore.open(path)
    assert len(reader) == len(expected)
    for position, k in enumerate(expected):
        assert_episode(reader, position, k)
    with DemoStore.open(path, "a", durable=False) as writer:
        assert not list(path.parent.glob(f".{path.name}.*")), "the writer removes stale temporary siblings"
        ends, lengths = disk_lengths(path)
        assert set(lengths.values()) <= {ends[-1] if ends else 0}, (ends, lengths)  # repaired on disk
        assert not list(path.rglob("*.partial"))
        writer.append(make_episode(5), make_meta(5))
    assert_episode(DemoStore.open(path), len(expected), 5)


@pytest.mark.parametrize("operation", sorted(OPERATIONS))
def test_killed_after_every_file_write_loses_nothing_committed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, operation: str
) -> None:
    ks, op, before, after = OPERATIONS[operation]
    base = tmp_path / "base.zarr"
    build(base, ks)
    log = record_operations(tmp_path, monkeypatch, op, base)
    total = len(log)
    assert total >= 4
    seen_after = []
    for allowed in range(total + 1):
        path = tmp_path / f"crash{allowed}.zarr"
        shutil.copytree(base, path)
        with monkeypatch.context() as m:
            install_fault(m, allowed, raise_killed)
            with DemoStore.open(path, "r+", durable=False) as store:
                if allowed < total:
                    with pytest.raises(Killed):
                        op(store)
                else:
                    op(store)
        state = after if len(DemoStore.open(path)) == len(after) else before
        seen_after.append(state is after)
        check_after_crash(path, state)
        shutil.rmtree(path)
    # Exactly one write commits: the view changes once, at the operation the protocol names.
    if operation in ("append", "first-append"):
        commit = total  # the last write: meta/episode_ends/.zarray with the larger shape
    elif operation == "delete-last":
        commit = 1  # the first write: meta/episode_ends/.zarray with the smaller shape
    else:
        commit = 1 + next(i for i, entry in enumerate(log) if entry.startswith("exchange_dirs"))
    assert seen_after == [allowed >= commit for allowed in range(total + 1)]
    assert "episode_ends/.zarray" in log[commit - 1] or operation == "delete-middle"


def test_os_exit_after_every_file_write_loses_nothing_committed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same, with a real process death: a forked child ``os._exit``s inside the write."""
    ks, op, before, after = OPERATIONS["append"]
    base = tmp_path / "base.zarr"
    build(base, ks)
    total = len(record_operations(tmp_path, monkeypatch, op, base))
    for allowed in range(total + 1):
        path = tmp_path / f"exit{allowed}.zarr"
        shutil.copytree(base, path)
        pid = os.fork()
        if pid == 0:  # the child: die inside the file layer, never return to pytest
            try:
                install_fault(monkeypatch, allowed, lambda: os._exit(9))
                op(DemoStore.open(path, "r+", durable=False))
                os._exit(0)
            finally:
                os._exit(3)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == (0 if allowed == total else 9)
        check_after_crash(path, after if allowed == total else before)
        shutil.rmtree(path)


def test_a_disk_error_mid_append_commits_nothing_and_the_writer_can_go_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0])
    original = files.write_file
    calls = []

    def full_disk(target: Path, data: bytes, *, durable: bool) -> None:
        calls.append(target)
        if len(calls) == 4:  # inside the data rows of the append
            raise OSError(28, "No space left on device")
        original(target, data, durable=durable)

    with DemoStore.open(path, "r+", durable=False) as store:
        monkeypatch.setattr(files, "write_file", full_disk)
        with pytest.raises(StoreError, match="No space left on device.*nothing was committed"):
            store.append(make_episode(1), make_meta(1))
        assert len(store) == 1
        store.append(make_episode(2), make_meta(2))  # the same writer repairs and goes on
    store = DemoStore.open(path)
    assert len(store) == 2
    assert_episode(store, 0, 0)
    assert_episode(store, 1, 2)
    ends, lengths = disk_lengths(path)
    assert set(lengths.values()) == {ends[-1]}


# Real processes: SIGKILL and the lock -------------------------------------------------------

WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
    from test_demos_store import make_episode, make_meta
    from demos.store import DemoStore
    store = DemoStore.open({path!r}, "a")
    print("open", flush=True)
    if {hold}:
        time.sleep(60)
    for k in range(1000):
        store.append(make_episode(k % 7 + 10, 40), make_meta(k))
        print("committed", k, flush=True)
    """
)


def start_writer(path: Path, *, hold: bool) -> subprocess.Popen:
    code = WRITER.format(root=str(ROOT), tests=str(ROOT / "tests"), path=str(path), hold=hold)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "open"
    return proc


def test_sigkill_of_a_writing_process_keeps_every_committed_episode(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    proc = start_writer(path, hold=False)
    committed = []
    assert proc.stdout is not None
    while len(committed) < 4:
        committed.append(int(proc.stdout.readline().split()[1]))
    time.sleep(0.013)  # land somewhere inside a later append
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    committed += [int(line.split()[1]) for line in proc.stdout.read().splitlines()]
    with DemoStore.open(path, "a", durable=False) as store:  # the lock died with the writer
        assert len(store) in (len(committed), len(committed) + 1)  # printing lags the commit
        for k in range(len(store)):
            episode = store.episode(k)
            np.testing.assert_array_equal(episode.data["action"], make_episode(k % 7 + 10, 40)["action"])
            assert episode.meta["seed"] == k
        ends, lengths = disk_lengths(path)
        assert set(lengths.values()) == {ends[-1]}


def test_second_writer_is_refused_and_the_lock_dies_with_its_holder(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0])
    holder = start_writer(path, hold=True)
    try:
        with pytest.raises(StoreLockedError) as caught:
            DemoStore.open(path, "a")
        assert str(path) in str(caught.value) and f"pid {holder.pid}" in str(caught.value)
        assert_episode(DemoStore.open(path), 0, 0)  # readers are never blocked
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with DemoStore.open(path, "a") as store:
        assert store.writable and len(store) == 1


def test_a_write_cut_by_the_file_size_limit_leaves_a_store_every_reader_opens(tmp_path: Path) -> None:
    """`ulimit -f` makes a chunk write fail (Python ignores SIGXFSZ): the writer cuts its own
    tail at once, so data/* stays as long as episode_ends[-1] with no further command."""
    import resource

    path = tmp_path / "demos.zarr"
    build(path, [0, 1])
    limit = 64 * 1024  # bytes per file: the next appends outgrow a chunk file

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code = WRITER.format(root=str(ROOT), tests=str(ROOT / "tests"), path=str(path), hold=False)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, preexec_fn=cap, timeout=120)
    assert proc.returncode != 0 and "could not append" in proc.stderr, proc.stderr[-2000:]
    ends, lengths = disk_lengths(path)
    assert len(ends) >= 2 and set(lengths.values()) == {ends[-1]}, (ends[-1], lengths)
    assert DemoStore.open(path).info()["uncommitted_rows"] == {}


def test_info_names_a_killed_writers_tail_and_repair_cuts_it(tmp_path: Path) -> None:
    path = tmp_path / "demos.zarr"
    build(path, [0, 1])
    root = zarr.open_group(str(path), mode="r+", zarr_format=2)
    action = root["data/action"]
    action.resize((action.shape[0] + 5, *action.shape[1:]))  # what a SIGKILL between steps 1 and 4 leaves
    cli = [sys.executable, "-m", "studio", "demos"]
    info = subprocess.run([*cli, "info", str(path)], capture_output=True, text=True, timeout=120)
    assert info.returncode == 0 and "5 uncommitted rows" in info.stdout and "demos repair" in info.stdout, info.stdout
    fixed = subprocess.run([*cli, "repair", str(path), "--json"], capture_output=True, text=True, timeout=120)
    assert fixed.returncode == 0 and "uncommitted rows" in json.loads(fixed.stdout)["discarded"], fixed.stdout
    ends, lengths = disk_lengths(path)
    assert set(lengths.values()) == {ends[-1]} and len(DemoStore.open(path)) == 2
