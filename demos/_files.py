"""The file layer under the demonstration store: every byte the store puts on disk passes here.

Four operations touch the disk, and nothing else in ``demos`` does:
:func:`write_file` (write a temporary sibling, optionally fsync, rename over the target: a
reader sees the old file or the new one, never a torn one), :func:`remove_file`,
:func:`remove_tree` and :func:`exchange_dirs` (Linux ``renameat2(RENAME_EXCHANGE)``: two
directories swap names in one atomic step). They are module-level functions looked up at
call time, so a test can wrap them to count writes and kill the writer after the i-th one.

:class:`FileStore` is zarr's ``LocalStore`` routed through these functions, with one addition
the commit protocol needs: :meth:`FileStore.holding` buffers the writes under a prefix and
releases them in a fixed order (data before metadata, deletions last), which lets the store
make one metadata write the commit point whatever order zarr itself writes in.

:class:`WriterLock` is the single-writer lock: ``flock`` on a file inside the store, which
the kernel releases when its holder dies (SIGKILL included).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import errno
import fcntl
import os
import shutil
import uuid
from pathlib import Path
from typing import Iterator

from zarr.abc.store import ByteRequest
from zarr.core.buffer import Buffer, BufferPrototype
from zarr.core.buffer.core import default_buffer_prototype
from zarr.storage import LocalStore

PARTIAL_SUFFIX = ".partial"  # temporary files; a crash can leave them, opening removes them
LOCK_NAME = ".lock"


def write_file(path: Path, data: bytes, *, durable: bool) -> None:
    """Atomically replace ``path`` with ``data`` (temporary sibling, fsync if durable, rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex[:12]}{PARTIAL_SUFFIX}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def remove_file(path: Path) -> None:
    """Remove one file; a missing file is not an error."""
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


def remove_tree(path: Path) -> None:
    """Remove a directory tree; a missing tree is not an error."""
    shutil.rmtree(path, ignore_errors=True)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange_dirs(a: Path, b: Path) -> None:
    """Swap the names of directories ``a`` and ``b`` in one atomic step (Linux renameat2).

    Raises:
        OSError: the kernel or the filesystem cannot exchange (then nothing changed).
    """
    libc = ctypes.CDLL(None, use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        raise OSError(errno.ENOSYS, "renameat2 is not available (needs Linux and glibc >= 2.28)")
    rc = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"cannot exchange {a} and {b}: {os.strerror(err)}")


def fsync_dir(path: Path) -> None:
    """Make the directory entries of ``path`` (renames, new files) durable."""
    with contextlib.suppress(FileNotFoundError):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _is_metadata(key: str) -> bool:
    return key.rsplit("/", 1)[-1].startswith(".")


class FileStore(LocalStore):
    """zarr ``LocalStore`` whose writes go through :func:`write_file` and can be held back.

    Writes that would not change a metadata file (zarr rewrites ``.zgroup`` often) and new
    empty ``.zattrs`` files are skipped, so each write that reaches the disk means something.
    """

    def __init__(self, root: Path | str, *, read_only: bool = False, durable: bool = True) -> None:
        super().__init__(root, read_only=read_only)
        self.durable = durable
        self._held: dict[str, bytes | None] | None = None
        self._held_prefix = ""
        self._touched_dirs: set[Path] = set()

    def with_read_only(self, read_only: bool = False) -> "FileStore":
        return type(self)(self.root, read_only=read_only, durable=self.durable)

    # Holding writes back to order a commit --------------------------------------------

    @contextlib.contextmanager
    def holding(self, prefix: str) -> Iterator[None]:
        """Buffer writes and deletions under ``prefix``; release them in commit order on exit.

        Order on release: data (chunk) writes, then metadata writes with ``.zarray`` last,
        then deletions. Growing an array thus writes its new chunk before the shape that
        makes it visible; shrinking writes the smaller shape before removing chunks. On an
        exception nothing held is written (as if the process had died).
        """
        if self._held is not None:
            raise RuntimeError("FileStore.holding is not re-entrant")
        self._held, self._held_prefix = {}, prefix
        try:
            yield
            held = self._held
        finally:
            self._held = None
        writes = [(k, v) for k, v in held.items() if v is not None]
        chunks = [(k, v) for k, v in writes if not _is_metadata(k)]
        metadata = sorted((kv for kv in writes if _is_metadata(kv[0])), key=lambda kv: kv[0].endswith(".zarray"))
        for key, value in chunks:
            self._put(key, value)
        if self.durable:
            self.sync_dirs()
        for key, value in metadata:
            self._put(key, value)
        if self.durable:
            self.sync_dirs()
        for key in (k for k, v in held.items() if v is None):
            remove_file(self.root / key)

    def _holds(self, key: str) -> bool:
        return self._held is not None and key.startswith(self._held_prefix)

    def sync_dirs(self) -> None:
        """fsync every directory a write touched since the last call."""
        for d in sorted(self._touched_dirs):
            fsync_dir(d)
        self._touched_dirs.clear()

    # The file operations ---------------------------------------------------------------

    def _put(self, key: str, data: bytes) -> None:
        path = self.root / key
        if _is_metadata(key):
            try:
                if path.read_bytes() == data:
                    return
            except FileNotFoundError:
                if key.endswith(".zattrs") and data.strip() == b"{}":
                    return  # no attributes: zarr format 2 needs no file for that
            except OSError:
                pass
        write_file(path, data, durable=self.durable)
        if self.durable:
            self._touched_dirs.add(path.parent)

    def _set_bytes(self, key: str, value: Buffer) -> bool:
        """Hold or return False (caller writes). Always checks writability first."""
        self._check_writable()
        if self._holds(key):
            assert self._held is not None
            self._held[key] = value.to_bytes()
            return True
        return False

    async def set(self, key: str, value: Buffer) -> None:
        if not self._is_open:
            await self._open()
        if not self._set_bytes(key, value):
            await asyncio.to_thread(self._put, key, value.to_bytes())

    def set_sync(self, key: str, value: Buffer) -> None:
        self._ensure_open_sync()
        if not self._set_bytes(key, value):
            self._put(key, value.to_bytes())

    async def set_if_not_exists(self, key: str, value: Buffer) -> None:
        if not await self.exists(key):
            await self.set(key, value)

    async def get(
        self,
        key: str,
        prototype: BufferPrototype | None = None,
        byte_range: ByteRequest | None = None,
    ) -> Buffer | None:
        if self._holds(key) and key in self._held:  # type: ignore[operator]
            return self._held_value(key, prototype, byte_range)
        return await super().get(key, prototype, byte_range)

    def get_sync(
        self,
        key: str,
        *,
        prototype: BufferPrototype | None = None,
        byte_range: ByteRequest | None = None,
    ) -> Buffer | None:
        if self._holds(key) and key in self._held:  # type: ignore[operator]
            return self._held_value(key, prototype, byte_range)
        return super().get_sync(key, prototype=prototype, byte_range=byte_range)

    def _held_value(
        self, key: str, prototype: BufferPrototype | None, byte_range: ByteRequest | None
    ) -> Buffer | None:
        assert self._held is not None
        value = self._held[key]
        if value is None:
            return None
        if byte_range is not None:
            raise NotImplementedError("byte-range reads of held keys")
        return (prototype or default_buffer_prototype()).buffer.from_bytes(value)

    async def exists(self, key: str) -> bool:
        if self._holds(key) and key in self._held:  # type: ignore[operator]
            return self._held[key] is not None  # type: ignore[index]
        return await super().exists(key)

    async def delete(self, key: str) -> None:
        self._check_writable()
        if self._holds(key):
            self._held[key] = None  # type: ignore[index]
            return
        path = self.root / key
        if path.is_dir():
            remove_tree(path)
        else:
            await asyncio.to_thread(remove_file, path)

    def delete_sync(self, key: str) -> None:
        self._check_writable()
        if self._holds(key):
            self._held[key] = None  # type: ignore[index]
            return
        path = self.root / key
        remove_tree(path) if path.is_dir() else remove_file(path)

    async def delete_dir(self, prefix: str) -> None:
        self._check_writable()
        if self._held is not None:
            raise RuntimeError("delete_dir while holding writes")
        path = self.root / prefix
        if path.is_dir():
            remove_tree(path)


class LockedError(Exception):
    """Another live process holds the lock; ``holder`` is its pid when it wrote one."""

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(str(path))
        self.path, self.holder = path, holder


class WriterLock:
    """An exclusive, non-blocking ``flock`` on ``directory/.lock``.

    The kernel drops the lock when the holding process dies, so a killed writer never
    leaves a stale lock behind. The holder's pid is written into the file for the message
    a second writer gets; it is informational only.
    """

    def __init__(self, directory: Path) -> None:
        self.path = directory / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`LockedError` at once."""
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise LockedError(self.path, holder) from None
            # The store directory may have been swapped (delete) while we waited: make sure
            # the file we locked is still the one at this path.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd

    def adopt(self, other: "WriterLock") -> None:
        """Take over ``other``'s held descriptor (after its directory was renamed here)."""
        self.release()
        self._fd, other._fd = other._fd, None

    def release(self) -> None:
        """Drop the lock (closing the descriptor releases the flock)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None


def is_locked(directory: Path) -> bool:
    """True when a live process holds ``directory/.lock``."""
    path = directory / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
