"""The demonstration store: one zarr directory of episodes that nothing completed leaves.

Layout (zarr format 2, numcodecs Blosc; diffusion_policy's and DP3's ``ReplayBuffer`` read it
unchanged)::

    PATH.zarr/
      .zattrs                 {"lan_o3dp": {"format": "lan-o3dp/demos", "format_version": 1}}
      data/<key>              (T, ...) every episode's steps concatenated over time:
                              point_cloud (T, N, 3), state (T, Ds), action (T, Da),
                              img (T, H, W, 3) uint8, depth (T, H, W), sim_state (T, S), ...
      meta/episode_ends       (E,) int64, cumulative; the ONLY item under meta/
      episodes/.zattrs        {"records": [one JSON object per episode]}: task, instruction,
                              targets, obstacles, seed, source, camera, scene, ... and "length"
      .lock                   the writer lock (flock), empty when nobody writes

Commit protocol (docs/store.md says the same at more length). Appending episode ``n`` of
``L`` steps to a store whose committed view is ``n`` episodes and ``T`` rows:

1. every ``data/<key>``: grow its shape to ``T + L`` and write rows ``T .. T+L``; each file
   write is a temporary file renamed over its target, so a chunk that also holds committed
   rows is replaced whole, never torn;
2. ``episodes/.zattrs``: the record list with ``n + 1`` entries;
3. ``meta/episode_ends/<chunk>``: the new end ``T + L`` at index ``n``, beyond the array's
   current shape ``n`` and so invisible;
4. **commit**: ``meta/episode_ends/.zarray`` with shape ``n + 1``, one rename.

The committed view is what ``meta/episode_ends/.zarray`` says: ``E`` episodes and
``T = episode_ends[-1]`` rows. A writer killed before step 4 leaves data arrays longer than
``T`` and records beyond ``E``; readers slice them off (so ``len(data/*) == episode_ends[-1]``
in every view this module hands out), and the next writer to open the store truncates them
on disk, deletes ``*.partial`` temporaries and then writes. With ``durable=True`` every file is
fsynced before its rename and the touched directories before and after the commit.

Deleting the last episode commits first (``episode_ends/.zarray`` with shape ``E - 1``) and
then truncates like a recovery. Deleting any other episode writes a complete copy without
it beside the store (``.NAME.rewrite-*``) and commits by swapping the two directories with
``renameat2(RENAME_EXCHANGE)``; a leftover sibling is removed by the next writer.

One writer at a time: a writer holds ``flock`` on ``.lock``; a second gets
:class:`StoreLockedError`; the kernel drops the lock when its holder dies. Readers take no
lock.
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Literal, Mapping

import numcodecs
import numpy as np
import zarr

from demos import _files
from demos._files import FileStore, LockedError, WriterLock

FORMAT = "lan-o3dp/demos"
FORMAT_VERSION = 1
ROOT_ATTR = "lan_o3dp"

# Groups and arrays of the layout.
DATA = "data"
META = "meta"
EPISODES = "episodes"
EPISODE_ENDS = "episode_ends"
RECORDS = "records"

# Data keys (diffusion_policy / DP3 names where they have one).
POINT_CLOUD = "point_cloud"  # (T, N, 3) object-centric cloud, world frame
POINT_COUNT = "point_count"  # (T,) real points in point_cloud (the rest repeat them)
SCENE_POINT_CLOUD = "scene_point_cloud"  # (T, M, 3) cropped scene cloud (DP3 baseline)
STATE = "state"  # (T, Ds)
ACTION = "action"  # (T, Da)
IMG = "img"  # (T, H, W, 3) uint8
DEPTH = "depth"  # (T, H, W) float32 metres
SIM_STATE = "sim_state"  # (T, S) raw simulator state before each step's action

# diffusion_policy's default compressor (ReplayBuffer.resolve_compressor("default")).
COMPRESSOR = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
_TARGET_CHUNK_BYTES = 2_000_000
_ENDS_CHUNK = 1024
Mode = Literal["r", "r+", "a"]


class StoreError(Exception):
    """The store at ``path`` cannot be used; the message names the path and the problem."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


class StoreLockedError(StoreError):
    """Another live process is writing the store."""


@dataclass
class Episode:
    """One stored episode: its arrays (each ``(L, ...)``) and its JSON record."""

    index: int
    data: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        """Number of steps ``L``."""
        return int(next(iter(self.data.values())).shape[0]) if self.data else 0


def _chunk_rows(row_shape: tuple[int, ...], dtype: np.dtype) -> int:
    row_bytes = max(1, int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return int(max(1, min(_TARGET_CHUNK_BYTES // row_bytes, 1 << 16)))


def _numpy_default(value: Any) -> Any:
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def _check_json(path: Path, meta: Mapping[str, Any]) -> dict[str, Any]:
    """A plain-JSON copy of ``meta`` (numpy scalars and arrays become numbers and lists)."""
    try:
        return json.loads(json.dumps(dict(meta), allow_nan=False, default=_numpy_default))
    except (TypeError, ValueError) as exc:
        bad = [k for k, v in meta.items() if not _json_ok(v)]
        raise StoreError(
            path, f"episode metadata must be plain JSON; {', '.join(map(repr, bad)) or 'a value'} is not ({exc})"
        ) from None


def _json_ok(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False, default=_numpy_default)
        return True
    except (TypeError, ValueError):
        return False


class DemoStore:
    """A demonstration store, opened for reading (``mode="r"``) or as its one writer.

    Use :meth:`open`; a writer is a context manager that releases the lock on exit.
    """

    def __init__(self, path: Path, zstore: FileStore, lock: WriterLock | None) -> None:
        self.path = path
        self._zs = zstore
        self._lock = lock
        self._root = zarr.open_group(store=zstore, mode="r" if lock is None else "r+", zarr_format=2)
        self._ends, self._records = _validate(path, self._root)
        self.recovered: str | None = None  # what opening discarded (a half-written tail)
        self._dirty = False  # a write of this process failed midway: repair before the next

    # Opening --------------------------------------------------------------------------

    @classmethod
    def open(cls, path: Path | str, mode: Mode = "r", *, durable: bool = True) -> "DemoStore":
        """Open a store.

        Args:
            path: the store's directory (``.zarr`` by convention).
            mode: ``"r"`` read the committed view, no lock; ``"r+"`` write an existing store;
                ``"a"`` write, creating the store if it does not exist.
            durable: fsync files and directories so a power cut loses no committed episode.

        Raises:
            StoreError: the path holds no store, a foreign or corrupted one.
            StoreLockedError: another live process is writing it.
        """
        if mode not in ("r", "r+", "a"):
            raise ValueError(f"mode must be 'r', 'r+' or 'a', got {mode!r}")
        path = Path(path).expanduser().absolute()
        kind = _classify(path)
        if kind in ("missing", "empty") and mode == "a":
            return cls._create(path, durable=durable)
        if kind != "store":
            raise StoreError(path, _KIND_PROBLEMS[kind])
        if mode == "r":
            return _wrap_zarr(path, lambda: cls(path, FileStore(path, read_only=True, durable=durable), None))
        lock = WriterLock(path)
        try:
            lock.acquire()
        except LockedError as exc:
            raise StoreLockedError(
                path, f"another process (pid {exc.holder}) is writing this store; wait for it to finish"
            ) from None
        except OSError as exc:
            raise StoreError(path, f"cannot take the writer lock {lock.path}: {exc.strerror or exc}") from None
        try:
            store = _wrap_zarr(path, lambda: cls(path, FileStore(path, durable=durable), lock))
            store._remove_stale_siblings()
            store.recovered = store._recover()
        except BaseException:
            lock.release()
            raise
        return store

    @classmethod
    def _create(cls, path: Path, *, durable: bool) -> "DemoStore":
        """Build an empty store beside ``path`` and rename it into place (atomic creation)."""
        tmp = path.parent / f".{path.name}.new-{uuid.uuid4().hex[:12]}"
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.mkdir()
        except OSError as exc:
            raise StoreError(path, f"cannot create a store here: {exc.strerror or exc}") from None
        lock = WriterLock(tmp)
        lock.acquire()
        try:
            _initialize(tmp, durable=durable)
            os.rename(tmp, path)  # replaces an empty directory; fails on a non-empty one
        except BaseException as exc:
            lock.release()
            _files.remove_tree(tmp)
            if not isinstance(exc, OSError):
                raise
            if _classify(path) == "store":  # another process created it meanwhile
                return cls.open(path, "r+", durable=durable)
            raise StoreError(path, f"cannot create a store here: {exc.strerror or exc}") from None
        if durable:
            _files.fsync_dir(path.parent)
        lock.path = path / _files.LOCK_NAME
        return cls(path, FileStore(path, durable=durable), lock)

    def close(self) -> None:
        """Release the writer lock (a reader has none)."""
        if self._lock is not None:
            self._lock.release()

    def __enter__(self) -> "DemoStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # The committed view ---------------------------------------------------------------

    @property
    def writable(self) -> bool:
        return self._lock is not None and self._lock.held

    @property
    def episode_ends(self) -> np.ndarray:
        """(E,) int64 cumulative ends of the committed episodes."""
        return self._ends.copy()

    def __len__(self) -> int:
        return len(self._ends)

    @property
    def n_steps(self) -> int:
        """Rows in the committed view, ``episode_ends[-1]`` (0 when empty)."""
        return int(self._ends[-1]) if len(self._ends) else 0

    @property
    def keys(self) -> dict[str, list[int]]:
        """Data key → committed shape ``[T, ...]``."""
        return {name: [self.n_steps, *arr.shape[1:]] for name, arr in sorted(self._data().arrays())}

    def records(self) -> list[dict[str, Any]]:
        """The committed episodes' JSON records (copies)."""
        return [dict(r) for r in self._records[: len(self)]]

    def _index(self, index: int) -> int:
        n = len(self)
        if not -n <= index < n:
            have = f"the store has {n} (0..{n - 1})" if n else "the store is empty"
            raise StoreError(self.path, f"no episode {index}; {have}")
        return index % n

    def bounds(self, index: int) -> tuple[int, int]:
        """Rows ``[start, end)`` of episode ``index``."""
        i = self._index(index)
        return (int(self._ends[i - 1]) if i else 0), int(self._ends[i])

    def episode(self, index: int, *, keys: list[str] | None = None) -> Episode:
        """Read episode ``index`` (negative counts from the end); ``keys`` limits the arrays."""
        i = self._index(index)
        start, end = self.bounds(i)
        data: dict[str, np.ndarray] = {}
        for name, arr in sorted(self._data().arrays()):
            if keys is None or name in keys:
                data[name] = _wrap_zarr(self.path, lambda a=arr: a[start:end], f"{DATA}/{name}")
        return Episode(i, data, dict(self._records[i]))

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def info(self) -> dict[str, Any]:
        """Summary: path, episodes, steps, tasks and sources (counts), keys and shapes."""
        tasks: dict[str, int] = {}
        sources: dict[str, int] = {}
        for r in self.records():
            tasks[str(r.get("task", "unknown"))] = tasks.get(str(r.get("task", "unknown")), 0) + 1
            sources[str(r.get("source", "unknown"))] = sources.get(str(r.get("source", "unknown")), 0) + 1
        return {
            "path": str(self.path),
            "episodes": len(self),
            "steps": self.n_steps,
            "tasks": tasks,
            "sources": sources,
            "keys": self.keys,
            "uncommitted_rows": self.uncommitted_rows(),
        }

    def uncommitted_rows(self) -> dict[str, int]:
        """Rows past ``episode_ends[-1]`` per data key: a write killed before it committed
        (SIGKILL, power loss). Peers' readers refuse such a store until ``demos repair``
        (or the next writer) cuts them."""
        t = self.n_steps
        return {name: int(arr.shape[0] - t) for name, arr in self._data().arrays() if arr.shape[0] > t}

    def repair(self) -> str | None:
        """Cut an uncommitted tail (writable stores); returns what was discarded, or None."""
        self._check_writable()
        note = self._recover()
        self._dirty = False
        return note

    def _data(self) -> zarr.Group:
        return self._root[DATA]  # type: ignore[return-value]

    # Writing --------------------------------------------------------------------------

    def _check_writable(self) -> None:
        if not self.writable:
            raise StoreError(self.path, "opened read-only; open it with mode='a' to write")

    def append(self, data: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> int:
        """Append one episode atomically and return its index.

        Args:
            data: key → ``(L, ...)`` array, ``L >= 1`` the same for all; must include
                ``action``; once the store has an episode, the same keys, trailing shapes
                and (castable) dtypes as the stored ones.
            meta: the episode's JSON record (task, instruction, seed, source, ...).
        """
        self._check_writable()
        arrays = self._check_episode(data)
        record = _check_json(self.path, meta)
        record["length"] = int(next(iter(arrays.values())).shape[0])
        with self._writing("append an episode"):
            return self._append(arrays, record)

    def _append(self, arrays: dict[str, np.ndarray], record: dict[str, Any]) -> int:
        n, t = len(self), self.n_steps
        group = self._data()
        if n == 0:
            for name, value in arrays.items():
                group.create_array(
                    name,
                    shape=(0, *value.shape[1:]),
                    chunks=(_chunk_rows(value.shape[1:], value.dtype), *value.shape[1:]),
                    dtype=value.dtype,
                    compressors=COMPRESSOR,
                )
        # 1. data rows
        for name, value in arrays.items():
            arr = group[name]
            arr.append(value)  # type: ignore[union-attr]
        # 2. the record
        records = [*self._records[:n], record]
        self._root[EPISODES].attrs[RECORDS] = records
        # 3 + 4. the new end, then the shape that commits it
        ends_arr = self._root[META][EPISODE_ENDS]
        with self._zs.holding(f"{META}/{EPISODE_ENDS}/"):
            ends_arr.resize((n + 1,))  # type: ignore[union-attr]
            ends_arr[n] = t + record["length"]  # type: ignore[index]
        self._ends = np.append(self._ends, np.int64(t + record["length"]))
        self._records = records
        return n

    @contextlib.contextmanager
    def _writing(self, what: str) -> Iterator[None]:
        """Repair a tail an earlier failed write left; turn disk errors into a StoreError."""
        if self._dirty:
            self._recover()
            self._dirty = False
        try:
            yield
        except OSError as exc:
            self._repair_after_failure()
            raise StoreError(self.path, f"could not {what} ({exc.strerror or exc}); nothing was committed") from None
        except BaseException:
            self._repair_after_failure()
            raise

    def _repair_after_failure(self) -> None:
        """Cut a failed write's tail at once, so peers' readers (diffusion_policy's ReplayBuffer
        asserts every data array is as long as ``episode_ends[-1]``) open the store meanwhile.
        Cutting writes only metadata, which succeeds where a full disk or a file-size limit
        stopped the chunks; if even that fails, the next write repairs it."""
        self._dirty = True
        try:
            # The committed view from disk, not memory: the failure may have come after the
            # commit (while syncing directories), and then the episode is kept, not cut.
            self._root = zarr.open_group(store=self._zs, mode="r+", zarr_format=2)
            self._ends, self._records = _validate(self.path, self._root)
            self._recover()
            self._dirty = False
        except Exception:
            pass

    def _check_episode(self, data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not data:
            raise StoreError(self.path, "an episode needs at least the 'action' array; got none")
        arrays = {str(k): np.asarray(v) for k, v in data.items()}
        for name in arrays:
            if not name or "/" in name or name.startswith("."):
                raise StoreError(self.path, f"bad data key {name!r}: use a plain name like 'point_cloud'")
        if ACTION not in arrays:
            raise StoreError(self.path, f"an episode needs an 'action' array; got {sorted(arrays)}")
        for name, value in arrays.items():
            if value.dtype.kind not in "biuf":
                raise StoreError(self.path, f"{name} has dtype {value.dtype}; store numbers (bool, int, float) only")
        lengths = {name: (v.shape[0] if v.ndim else None) for name, v in arrays.items()}
        if len(set(lengths.values())) != 1 or None in lengths.values() or lengths[ACTION] == 0:
            raise StoreError(self.path, f"every array needs the same number of steps L >= 1; got {lengths}")
        if len(self) == 0:
            return arrays
        stored = dict(self._data().arrays())
        if set(stored) != set(arrays):
            raise StoreError(
                self.path,
                f"episode keys {sorted(arrays)} differ from the store's {sorted(stored)}; "
                "every episode of a store has the same arrays",
            )
        for name, value in arrays.items():
            arr = stored[name]
            if tuple(value.shape[1:]) != tuple(arr.shape[1:]):
                raise StoreError(
                    self.path,
                    f"{name} has per-step shape {tuple(value.shape[1:])}; the store holds {tuple(arr.shape[1:])}",
                )
            if value.dtype != arr.dtype:
                if not np.can_cast(value.dtype, arr.dtype, casting="same_kind"):
                    raise StoreError(self.path, f"{name} has dtype {value.dtype}; the store holds {arr.dtype}")
                arrays[name] = value.astype(arr.dtype)
        return arrays

    def delete(self, index: int) -> int:
        """Remove episode ``index`` atomically (the store shows it or not, never half); return its index."""
        self._check_writable()
        i = self._index(index)
        n = len(self)
        with self._writing(f"delete episode {i}"):
            if i == n - 1:
                ends_arr = self._root[META][EPISODE_ENDS]
                with self._zs.holding(f"{META}/{EPISODE_ENDS}/"):
                    ends_arr.resize((n - 1,))  # type: ignore[union-attr]
                self._ends = self._ends[: n - 1]
                self._recover()
            else:
                self._rewrite_without(i)
        return i

    def _rewrite_without(self, index: int) -> None:
        tmp = self.path.parent / f".{self.path.name}.rewrite-{uuid.uuid4().hex[:12]}"
        tmp.mkdir()
        new_lock = WriterLock(tmp)
        new_lock.acquire()
        try:
            _initialize(tmp, durable=self._zs.durable)
            new = DemoStore(tmp, FileStore(tmp, durable=self._zs.durable), new_lock)
            new._fill_from(self, [j for j in range(len(self)) if j != index])
            if self._zs.durable:
                new._zs.sync_dirs()
                _files.fsync_dir(tmp)
            _files.exchange_dirs(tmp, self.path)  # the commit
        except OSError as exc:
            new_lock.release()
            _files.remove_tree(tmp)
            raise StoreError(self.path, f"could not delete episode {index} atomically: {exc}") from None
        except BaseException:
            new_lock.release()
            raise
        if self._zs.durable:
            _files.fsync_dir(self.path.parent)
        assert self._lock is not None
        new_lock.path = self.path / _files.LOCK_NAME
        self._lock.adopt(new_lock)  # drop the old directory's lock, keep the new one
        _files.remove_tree(tmp)  # now the old version
        self._zs = FileStore(self.path, durable=self._zs.durable)
        self._root = zarr.open_group(store=self._zs, mode="r+", zarr_format=2)
        self._ends, self._records = _validate(self.path, self._root)

    def _fill_from(self, source: "DemoStore", indices: list[int]) -> None:
        """Write ``source``'s episodes ``indices`` into this empty store, chunk by chunk."""
        ranges = [source.bounds(j) for j in indices]
        total = sum(e - s for s, e in ranges)
        for name, src in sorted(source._data().arrays()):
            dst = self._data().create_array(
                name, shape=(total, *src.shape[1:]), chunks=src.chunks, dtype=src.dtype, compressors=src.compressors
            )
            for row, block in _blocks(src, ranges, src.chunks[0]):
                dst[row : row + len(block)] = block
        records = [source._records[j] for j in indices]
        self._root[EPISODES].attrs[RECORDS] = records
        ends = np.cumsum([e - s for s, e in ranges], dtype=np.int64)
        ends_arr = self._root[META][EPISODE_ENDS]
        with self._zs.holding(f"{META}/{EPISODE_ENDS}/"):
            ends_arr.resize((len(ends),))  # type: ignore[union-attr]
            if len(ends):
                ends_arr[:] = ends  # type: ignore[index]
        self._ends, self._records = ends, records

    # Recovery -------------------------------------------------------------------------

    def _recover(self) -> str | None:
        """Bring the files in line with the committed view; say what was discarded."""
        notes: list[str] = []
        for p in self.path.rglob(f"*{_files.PARTIAL_SUFFIX}"):
            _files.remove_file(p)
        t = self.n_steps
        group = self._data()
        if len(self) == 0:
            for name, arr in list(group.arrays()):
                if arr.shape[0]:
                    notes.append(f"{arr.shape[0]} uncommitted rows")
                del group[name]  # the first episode fixes the key set anew
        else:
            for name, arr in list(group.arrays()):
                if arr.shape[0] > t:
                    notes.append(f"{arr.shape[0] - t} uncommitted rows of {DATA}/{name}")
                    arr.resize((t, *arr.shape[1:]))
        if len(self._records) > len(self):
            notes.append(f"{len(self._records) - len(self)} uncommitted episode record(s)")
            self._records = self._records[: len(self)]
            self._root[EPISODES].attrs[RECORDS] = self._records
        return "; ".join(dict.fromkeys(notes)) or None

    def _remove_stale_siblings(self) -> None:
        for pattern in (f".{self.path.name}.rewrite-*", f".{self.path.name}.new-*"):
            for p in self.path.parent.glob(pattern):
                if p.is_dir() and not _files.is_locked(p):
                    _files.remove_tree(p)


def _blocks(src: zarr.Array, ranges: list[tuple[int, int]], size: int) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(output row, rows)`` blocks of ``size`` rows gathered from ``src``'s ``ranges``."""
    pending: list[np.ndarray] = []
    count, row = 0, 0
    for start, end in ranges:
        while start < end:
            take = min(end - start, size - count)
            pending.append(src[start : start + take])
            count, start = count + take, start + take
            if count == size:
                yield row, np.concatenate(pending)
                row, pending, count = row + size, [], 0
    if pending:
        yield row, np.concatenate(pending)


# Layout checks -----------------------------------------------------------------------

_KIND_PROBLEMS = {
    "missing": "no demonstration store here; create one with `lan-o3dp demos collect --out PATH`",
    "file": "is a file, not a zarr directory store",
    "empty": "is an empty directory, not a demonstration store",
    "zarr3": "is a zarr format 3 store; demonstration stores are zarr format 2 (what diffusion_policy reads)",
    "foreign": "is not a zarr store (no .zgroup file at its top level)",
}


def _classify(path: Path) -> str:
    if not path.exists():
        return "missing"
    if not path.is_dir():
        return "file"
    if not any(path.iterdir()):
        return "empty"
    if (path / "zarr.json").exists():
        return "zarr3"
    if not (path / ".zgroup").exists():
        return "foreign"
    return "store"


def _wrap_zarr(path: Path, fn: Any, what: str | None = None) -> Any:
    """Run ``fn``; turn a zarr / JSON / codec failure into a :class:`StoreError` naming the path."""
    try:
        return fn()
    except (StoreError, LockedError):
        raise
    except Exception as exc:  # zarr raises many types for damaged files
        where = f" ({what})" if what else ""
        raise StoreError(path, f"damaged store{where}: {type(exc).__name__}: {exc}") from None


def _initialize(directory: Path, *, durable: bool) -> None:
    """Write an empty store's skeleton into ``directory``."""
    root = zarr.open_group(
        store=FileStore(directory, durable=durable),
        mode="w",
        zarr_format=2,
        attributes={ROOT_ATTR: {"format": FORMAT, "format_version": FORMAT_VERSION}},
    )
    root.create_group(DATA)
    root.create_group(EPISODES, attributes={RECORDS: []})
    root.create_group(META).create_array(
        EPISODE_ENDS, shape=(0,), chunks=(_ENDS_CHUNK,), dtype="int64", compressors=None
    )


def _validate(path: Path, root: zarr.Group) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Check the layout; return the committed ends and the record list (may be longer)."""
    marker = root.attrs.get(ROOT_ATTR)
    if not isinstance(marker, dict) or marker.get("format") != FORMAT:
        if DATA in root and META in root:
            raise StoreError(
                path,
                "is a diffusion_policy-style replay buffer without Lan-o3dp episode records "
                f"(no '{ROOT_ATTR}' root attribute); only stores made by `lan-o3dp demos` can be used",
            )
        raise StoreError(path, f"is a zarr store but not a demonstration store (no '{ROOT_ATTR}' root attribute)")
    version = marker.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise StoreError(path, f"has format_version {version!r}; this version reads up to {FORMAT_VERSION}")
    for name in (DATA, META, EPISODES):
        if not isinstance(root.get(name), zarr.Group):
            raise StoreError(path, f"damaged store: group '{name}/' is missing")
    meta_items = sorted(root[META].keys())  # type: ignore[union-attr]
    if meta_items != [EPISODE_ENDS]:
        raise StoreError(
            path, f"meta/ must hold only episode_ends (diffusion_policy reads every item there); found {meta_items}"
        )
    ends_arr = root[META][EPISODE_ENDS]  # type: ignore[index]
    if not isinstance(ends_arr, zarr.Array) or ends_arr.ndim != 1 or ends_arr.dtype.kind not in "iu":
        raise StoreError(path, "damaged store: meta/episode_ends is not a 1-D integer array")
    ends = np.asarray(_wrap_zarr(path, lambda: ends_arr[:], "meta/episode_ends"), dtype=np.int64)
    if len(ends) and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise StoreError(path, f"damaged store: meta/episode_ends is not strictly increasing ({ends[:8].tolist()}...)")
    t = int(ends[-1]) if len(ends) else 0
    for name, member in root[DATA].members():  # type: ignore[union-attr]
        if not isinstance(member, zarr.Array):
            raise StoreError(path, f"damaged store: data/{name} is a group; data/ holds arrays only")
        if member.ndim == 0 or member.shape[0] < t:
            rows = member.shape[0] if member.ndim else 0
            raise StoreError(path, f"damaged store: data/{name} holds {rows} rows but the episodes end at {t}")
    records = root[EPISODES].attrs.get(RECORDS)  # type: ignore[union-attr]
    if not isinstance(records, list) or len(records) < len(ends):
        have = len(records) if isinstance(records, list) else "no"
        raise StoreError(path, f"damaged store: {have} episode records for {len(ends)} episodes")
    lengths = np.diff(np.concatenate([[0], ends]))
    for i, (record, length) in enumerate(zip(records, lengths)):
        if not isinstance(record, dict) or record.get("length") != int(length):
            raise StoreError(path, f"damaged store: episode {i}'s record does not match its {int(length)} steps")
    return ends, list(records)


def read_episodes(path: str | Path, task: str, visual: str) -> tuple[list[dict[str, Any]], list[int], dict[str, Any]]:
    """The store's episodes of ``task`` as arrays (``visual``, state, action) for training or a probe;
    also their indices in the store and the store's info.

    Raises:
        StoreError: no such store, no episode of ``task``, or ``visual`` is not stored; the
            message says what the store holds.
    """
    with DemoStore.open(path) as store:
        info = store.info()
        if visual not in info["keys"]:
            hint = " (collect without --no-scene-cloud)" if visual == "scene_point_cloud" else ""
            raise StoreError(store.path, f"has no data/{visual}{hint}; it has {sorted(info['keys'])}")
        indices = [i for i, r in enumerate(store.records()) if r.get("task") == task]
        if not indices:
            raise StoreError(store.path, f"holds no episode of task {task!r}; it holds {info['tasks'] or 'no episodes'}")
        episodes = [store.episode(i, keys=[visual, STATE, ACTION]).data for i in indices]
    return episodes, indices, info
