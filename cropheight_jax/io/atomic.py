"""Atomic file replacement and exclusive file locks: the one place for both.

A file the project writes is first written under a temporary name beside its
final path and renamed onto it (:func:`os.replace`, atomic on POSIX) only when
complete, so a reader never sees half a file and a failure leaves the old one as
it was. Writers that share a file (ingests into one season file, runs into one
output directory) take an ``flock`` on a lock file (:class:`FileLock`), which the
operating system releases if the process dies.

Used by :mod:`cropheight_jax.io.results` (every run output), ingest and
``cropheight assign-plots`` (season files) and :mod:`cropheight_jax.synth.field`.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import tempfile
from typing import Callable, Iterator

from cropheight_jax.errors import CropHeightError, OutputError

#: errno values of ``flock`` on a file system without locks (NFS without lockd, ...)
NO_LOCKS = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS)


def default_mode() -> int:
    """The mode a plain ``open()`` gives a new file: ``0o666`` less the umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def fsync_path(path: str, *, strict: bool = False) -> None:
    """Flushes a file's (or a directory's) data to the disk.

    Args:
      path: a file or a directory (a directory's fsync makes a rename in it durable).
      strict: raise the ``OSError`` of a failed open or fsync (else ignore it).
    """
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        if strict:
            raise


def new_temp(final: str, *, suffix: str = ".tmp", prefix: str | None = None) -> str:
    """Creates an empty temporary file (mode 0600) beside ``final``.

    Args:
      final: the path the temporary will be renamed onto.
      suffix: end of the temporary's name.
      prefix: start of its name (default ``.<basename of final>.``: hidden, and
        named after what it becomes).

    Returns:
      The temporary's path, in ``final``'s directory (same file system, so the
      rename is atomic).

    Raises:
      OSError: the directory is missing or not writable.
    """
    d = os.path.dirname(os.path.abspath(final)) or "."
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(final)}." if prefix is None
                               else prefix, suffix=suffix, dir=d)
    os.close(fd)
    return tmp


def remove_quietly(path: str) -> None:
    """Removes ``path`` if it is there; never raises."""
    with contextlib.suppress(OSError):
        os.remove(path)


@contextlib.contextmanager
def temp_beside(final: str, *, suffix: str = ".tmp", prefix: str | None = None
                ) -> Iterator[str]:
    """Yields a new temporary file beside ``final`` (:func:`new_temp`) and removes it
    on exit unless it was renamed away (by :func:`replace_into`) meanwhile.

    Args:
      final: the path the temporary is meant for.
      suffix, prefix: as :func:`new_temp`.

    Returns:
      A context manager yielding the temporary's path.
    """
    tmp = new_temp(final, suffix=suffix, prefix=prefix)
    try:
        yield tmp
    finally:
        remove_quietly(tmp)


def replace_into(tmp: str, final: str, *, exclusive: bool = False) -> None:
    """Renames the complete temporary file ``tmp`` onto ``final`` atomically.

    Args:
      tmp: the temporary, in ``final``'s directory.
      final: the destination; replaced if it exists, unless ``exclusive``.
      exclusive: never clobber a ``final`` that exists (hard link, then the
        temporary unlinked; a plain rename where links are unsupported and
        ``final`` is still absent).

    Raises:
      FileExistsError: ``exclusive`` and ``final`` exists.
      OSError: the rename failed.
    """
    if not exclusive:
        os.replace(tmp, final)
        return
    try:
        os.link(tmp, final)
        os.unlink(tmp)
    except FileExistsError:
        raise
    except OSError:
        if os.path.exists(final):
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), final) from None
        os.replace(tmp, final)


@contextlib.contextmanager
def atomic_path(final: str, *, suffix: str = "") -> Iterator[str]:
    """Yields a temporary path beside ``final``; renames it to ``final`` on success.

    The file is fsynced before the rename and given the usual mode
    (:func:`default_mode`); on error the temporary is removed and an existing
    ``final`` stays untouched.

    Args:
      final: the output file.
      suffix: appended to the temporary's name after ``.tmp`` (e.g. ``.npz`` for
        writers that insist on an extension).

    Returns:
      A context manager yielding the temporary's path; write the whole file there.

    Raises:
      OutputError: the directory or the file cannot be written (one line naming it).
    """
    d = os.path.dirname(os.path.abspath(final)) or "."
    try:
        tmp = new_temp(final, suffix=".tmp" + suffix)
    except OSError as e:
        raise OutputError(f"cannot write here: {e.strerror}", file=d) from None
    try:
        yield tmp
        fsync_path(tmp, strict=True)
        os.chmod(tmp, default_mode())  # mkstemp makes 0600; outputs get the usual mode
        replace_into(tmp, final)
    except OSError as e:
        remove_quietly(tmp)
        raise OutputError(f"cannot write output: {e.strerror or e}", file=final) from None
    except BaseException:
        remove_quietly(tmp)
        raise


def write_bytes_atomic(final: str, data: bytes) -> None:
    """Writes ``data`` as the whole of ``final``, atomically (:func:`atomic_path`)."""
    with atomic_path(final) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


class FileLock:
    """An exclusive ``flock`` on a lock file, held inside a ``with`` block.

    The operating system releases it when the process dies, so a killed holder
    never leaves a stale lock. Examples::

        # ingest: queue behind another writer, the lock file removed afterwards
        with FileLock(".field.h5.ingest-lock", remove=True, unlocked_ok=True,
                      on_wait=lambda: log("waiting ...")):
            ...
        # a run's output directory: refuse if it is held, record the holder's pid
        with FileLock(os.path.join(out, ".lock"), wait=False, write_pid=True, mode=0o666,
                      busy=lambda: OutputError("another run is writing ...", file=out),
                      open_error=lambda e: OutputError(f"cannot lock ...: {e.strerror}",
                                                       file=out)):
            ...

    Args:
      path: the lock file (created if missing).
      wait: block until the lock is free (else raise ``busy()`` at once).
      on_wait: called once before blocking (e.g. to say what it waits for).
      busy: with ``wait=False``, makes the exception raised when the lock is held
        (default :class:`OutputError` naming ``path``).
      open_error: makes the exception raised when the lock file cannot be opened,
        from the ``OSError`` (default ``CropHeightError("cannot create the lock
        file: ...")`` naming ``path``).
      lock_error: makes the exception for any other failure of ``flock``, from the
        ``OSError`` (default: the ``OSError`` itself).
      unlocked_ok: on a file system without locks (:data:`NO_LOCKS`) go on unlocked
        (else that is a ``lock_error``).
      remove: remove the lock file on exit. A waiter that then finds its lock
        file unlinked locks the new one, so none runs beside another.
      write_pid: write this process's id into the lock file while it is held.
      mode: permission bits of a new lock file (less the umask).
    """

    def __init__(self, path: str | os.PathLike, *, wait: bool = True,
                 on_wait: Callable[[], None] | None = None,
                 busy: Callable[[], BaseException] | None = None,
                 open_error: Callable[[OSError], BaseException] | None = None,
                 lock_error: Callable[[OSError], BaseException] | None = None,
                 unlocked_ok: bool = False, remove: bool = False, write_pid: bool = False,
                 mode: int = 0o644):
        self.path = os.fspath(path)
        self.wait, self.on_wait, self.busy = wait, on_wait, busy
        self.open_error, self.lock_error = open_error, lock_error
        self.unlocked_ok, self.remove, self.write_pid, self.mode = \
            unlocked_ok, remove, write_pid, mode
        self.fd: int | None = None
        self._waited = False

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now (False inside a block that went on
        unlocked, see ``unlocked_ok``)."""
        return self.fd is not None

    def _open(self) -> int:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT, self.mode)
        except OSError as e:
            if self.open_error is None:
                raise CropHeightError(f"cannot create the lock file: {e.strerror}",
                                      file=self.path) from None
            raise self.open_error(e) from None

    def _lock(self, fd: int) -> bool:
        """Takes the lock on ``fd``; False where the file system has no locks."""
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if not self.wait:
                    raise (self.busy() if self.busy is not None else OutputError(
                        "held by another process", file=self.path)) from None
                if self.on_wait is not None and not self._waited:
                    self.on_wait()               # once, however often the lock file changes
                    self._waited = True
                fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as e:
            os.close(fd)
            if self.unlocked_ok and e.errno in NO_LOCKS:
                return False
            if self.lock_error is None:
                raise
            raise self.lock_error(e) from None
        except BaseException:
            os.close(fd)
            raise
        return True

    def __enter__(self) -> "FileLock":
        self._waited = False
        while True:
            fd = self._open()
            if not self._lock(fd):
                self.fd = None                   # file system without locks: go on unlocked
                return self
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self.fd = fd
                break
            os.close(fd)  # the holder removed it meanwhile: lock the new one
        if self.write_pid:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return self

    def __exit__(self, *exc) -> None:
        if self.fd is not None:
            if self.remove:
                with contextlib.suppress(OSError):
                    os.unlink(self.path)
            os.close(self.fd)
            self.fd = None


def output_lock(out_dir: str) -> FileLock:
    """The lock of a run's output directory, as :the season run (:func:`cropheight_jax.engine.run.process_season`)
    takes it: ``OUT/.lock``, refused at once while another run holds it, the holder's
    pid written into it, the file kept.

    Args:
      out_dir: the output directory (must exist).

    Returns:
      A :class:`FileLock` to hold in a ``with`` block; entering raises
      :class:`OutputError` (one line naming ``out_dir``) when the lock is held or
      cannot be taken.
    """
    def cannot(e: OSError) -> OutputError:
        return OutputError(f"cannot lock the output directory: {e.strerror}", file=out_dir)
    return FileLock(os.path.join(out_dir, ".lock"), wait=False, write_pid=True, mode=0o666,
                    busy=lambda: OutputError("another run is writing into this output "
                                             "directory (lock held); wait for it or choose "
                                             "another --out", file=out_dir),
                    open_error=cannot, lock_error=cannot)


__all__ = ["FileLock", "atomic_path", "default_mode", "fsync_path", "new_temp",
           "output_lock", "remove_quietly", "replace_into", "temp_beside", "write_bytes_atomic"]
