"""Files a long run can trust: atomic writes and a lock on an output folder.

The one atomic writer of the project (``experiments``, ``benchmarks``, ``learners.rl_*`` and the
checkpoints of ``ratff train-rl`` use it). It lives in ``ratff_gym``, the package every other one
imports, because writing files is no learner's job and a module here may be imported from anywhere
without reversing the import direction (experiments -> learners -> ratff_gym); it needs nothing but the
standard library. Data goes to a temporary file in the target's folder, is flushed and fsynced,
gets the permissions an ordinary ``open(path, "w")`` would give (``0o666`` minus the umask, not
``mkstemp``'s ``0o600``) and is renamed over the target, so a reader (or a crash) sees either the old
file or the whole new one, never a part. :class:`OutputLock` keeps a second process from writing into
the same output folder at the same time.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["LOCK_NAME", "OutputInUseError", "OutputLock", "atomic_file", "atomic_path", "atomic_write_bytes",
           "atomic_write_text", "ordinary_file_mode"]

#: Name of the lock file an :class:`OutputLock` keeps in its folder.
LOCK_NAME = ".ratff.lock"


def ordinary_file_mode() -> int:
    """The mode a newly created ordinary file gets under the current umask (e.g. ``0o644`` for umask 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path next to ``path``; on a clean exit the file written there is fsynced, given an
    ordinary file's mode and renamed to ``path``; on an exception it is removed and ``path`` is untouched.

    For writers that want a file name (``fig.savefig(tmp)``).

    Parameters
    ----------
    path : str or os.PathLike
        The file to replace (its folder must exist).
    suffix : str
        Ending of the temporary name: keeps an extension a writer looks at (e.g. ``".png"``).

    Yields
    ------
    pathlib.Path
        The temporary file to write.
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        _fsync_file(tmp)
        os.chmod(tmp, ordinary_file_mode())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """An open file that replaces ``path`` atomically when the block ends.

    Parameters
    ----------
    path : str or os.PathLike
        The file to replace (its folder must exist).
    mode : str
        ``"w"`` (text) or ``"wb"`` (bytes).
    **open_kwargs
        Passed to ``open`` (e.g. ``encoding``).

    Yields
    ------
    file object
        The open temporary file.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_file mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode, **open_kwargs) as fh:
        yield fh
        fh.flush()


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, fsync, rename).

    Parameters
    ----------
    path : str or os.PathLike
        The file to replace (its folder must exist).
    text : str
        The whole new content (newlines written as given).
    encoding : str
        The text encoding.
    """
    with atomic_file(path, "w", encoding=encoding, newline="") as fh:
        fh.write(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file to replace (its folder must exist).
    data : bytes
        The whole new content.
    """
    with atomic_file(path, "wb") as fh:
        fh.write(data)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    """Make a rename durable (best effort: not every file system lets a folder be fsynced)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class OutputInUseError(FileExistsError):
    """Another process holds the lock on an output folder (a second writer is refused)."""


class OutputLock:
    """An exclusive, non-blocking lock on an output folder (``fcntl.flock`` on ``folder/.ratff.lock``).

    Use as a context manager around everything a run writes into ``folder``. A second process (or a
    second lock in the same process) that asks for it gets :class:`OutputInUseError` at once, naming the
    process that holds it. The kernel releases the lock when its holder exits, even by ``kill -9``, so a
    crashed run never leaves a stale lock. Where ``fcntl`` does not exist (Windows) the lock does nothing.

    Parameters
    ----------
    folder
        The output folder (created if needed).
    what
        How the refusal names the run, e.g. ``"sweep"`` or ``"train-rl"``.
    """

    def __init__(self, folder: str | os.PathLike, what: str = "run"):
        self.folder = Path(folder)
        self.what = what
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock or raise :class:`OutputInUseError`."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / LOCK_NAME
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            holder = path.read_text().strip() or "another process"
            raise OutputInUseError(f"{self.folder} is in use by another {self.what} ({holder}); wait for it to "
                                   "finish or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()}".encode())
        self._fd = fd

    def release(self) -> None:
        """Release the lock (the lock file stays; it is empty of meaning once nobody holds it)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None
