"""Durable outputs: atomic file writes, temporary directories a later run can recognise and clean, and clear
errors for an output that cannot be written (a full disk, a read-only file system, a path under a regular file).

Every temporary file or directory is a hidden sibling of its target named ``.<target>.tmp-<pid>-<random>``
(``.<target>.old-<pid>-<random>`` for the previous output while it is being replaced): the pid tells a later run
whether the process that made it is still alive. A temporary of a dead process (``kill -9``, power loss) is removed
by the next run writing the same target (:func:`clean_stale`); an ``.old-`` one whose target is missing is the
previous good output, caught between its two renames, and is put back instead.

A full disk is an exception (``OSError`` with errno ENOSPC, EFBIG or EDQUOT) because nothing here writes through a
memory map: a store into a mapped page of a sparse file that the disk cannot back is a SIGBUS, not an error.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
from pathlib import Path

__all__ = [
    "write_bytes",
    "write_text",
    "atomic_path",
    "make_temp_dir",
    "old_name",
    "clean_stale",
    "fsync_dir",
    "check_writable_dir",
    "ensure_dir",
    "write_error",
    "is_ours",
    "NO_SPACE",
]

#: errno values that mean "the disk (or a quota, or RLIMIT_FSIZE) cannot take more bytes"
NO_SPACE = tuple(e for e in (errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", None)) if e is not None)

_TEMP = re.compile(r"^\.(?P<target>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)-[0-9a-f]{8}(?P<suffix>\.[^.]*)?$")


def _temp_name(target: str, kind: str = "tmp", suffix: str = "") -> str:
    return f".{target}.{kind}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"


def is_ours(name: str) -> "tuple[str, str, int] | None":
    """(target, kind, pid) when ``name`` is a temporary name made here (kind "tmp" or "old"), else None."""
    m = _TEMP.match(name)
    return (m["target"], m["kind"], int(m["pid"])) if m else None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # it exists (another user's), or we cannot tell: leave it
    return True


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def clean_stale(parent, target: str, remove_old=None) -> list:
    """Removes the temporaries of ``parent/target`` left by dead processes and puts back a previous output caught
    between two renames (``target`` missing, an ``.old-`` sibling of a dead process present). Returns the names
    acted on. Temporaries of live processes (another run writing the same target now) are left alone.
    ``remove_old(path)`` deletes an ``.old-`` directory that is not put back (default: all of it)."""
    parent = Path(parent)
    done = []
    try:
        entries = sorted(parent.iterdir())
    except OSError:
        return done
    for p in entries:
        info = is_ours(p.name)
        if info is None or info[0] != target or _alive(info[2]):
            continue
        if info[1] == "old" and not (parent / target).exists() and not (parent / target).is_symlink():
            with contextlib.suppress(OSError):
                os.rename(p, parent / target)
                done.append(p.name)
                continue
        (remove_old if info[1] == "old" and remove_old is not None else _remove)(p)
        done.append(p.name)
    return done


def fsync_dir(path) -> None:
    """fsync a directory (after a rename into it), where the platform allows it."""
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_error(exc: OSError, what: str, path) -> OSError:
    """A clear OSError for ``exc`` raised while writing ``what`` to ``path`` (the same errno and class)."""
    code = exc.errno
    if code == errno.ENOSPC or code == getattr(errno, "EDQUOT", -1):
        text = f"no space left on device while writing {what}"
    elif code == errno.EFBIG:
        text = f"file size limit exceeded while writing {what} (disk full or RLIMIT_FSIZE)"
    elif code == errno.EROFS:
        text = f"read-only file system: cannot write {what}"
    elif code in (errno.EACCES, errno.EPERM):
        text = f"permission denied: cannot write {what}"
    elif code == errno.ENOTDIR:
        text = f"a part of the path is a regular file, not a directory: cannot write {what}"
    else:
        text = f"cannot write {what}: {exc.strerror or exc}"
    cls = type(exc) if isinstance(exc, OSError) and type(exc) is not OSError else OSError
    try:
        return cls(code, text, str(path))
    except TypeError:
        return OSError(code, text, str(path))


def check_writable_dir(path, what: str = "the output") -> None:
    """Raises a clear OSError unless ``path`` is, or could be created as, a writable directory (without creating
    anything): a part of it that is a regular file (ENOTDIR), a read-only file system (EROFS), no write
    permission (EACCES)."""
    path = Path(os.path.abspath(os.fspath(path)))
    probe = path
    while not probe.exists():
        if probe.is_symlink():  # a dangling link: mkdir would fail
            raise NotADirectoryError(errno.ENOTDIR, f"{what}: a dangling symbolic link is in the way", str(probe))
        probe = probe.parent
    if not probe.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{what}: {probe} is a regular file, not a directory", str(path))
    try:
        ro = bool(os.statvfs(probe).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        ro = False
    if ro:
        raise OSError(errno.EROFS, f"{what}: read-only file system", str(path))
    if not os.access(probe, os.W_OK | os.X_OK):
        raise PermissionError(errno.EACCES, f"{what}: no permission to write into {probe}", str(path))


def ensure_dir(path, what: str = "the output directory") -> Path:
    """``path`` created (with its parents) as a directory, or a clear OSError naming it."""
    path = Path(os.fspath(path))
    check_writable_dir(path, what)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise NotADirectoryError(errno.ENOTDIR, f"{what} exists and is not a directory", str(path)) from None
    except OSError as exc:
        raise write_error(exc, what, path) from None
    return path


@contextlib.contextmanager
def atomic_path(path, what: "str | None" = None):
    """A temporary path beside ``path`` (same suffix, so writers that pick the format from it still can) for a
    writer that takes a file name; on success it is fsynced and renamed over ``path``, on any failure removed
    (and an OSError from the write made clear). The previous ``path`` stays intact until the rename."""
    path = Path(os.fspath(path))
    what = what or str(path)
    clean_stale(path.parent, path.name)
    tmp = path.with_name(_temp_name(path.name, suffix=path.suffix))
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _remove(tmp)
        raise write_error(exc, what, path) from None
    except BaseException:
        _remove(tmp)
        raise
    fsync_dir(path.parent)


def write_bytes(path, data, what: "str | None" = None) -> None:
    """Writes ``data`` (bytes-like) to ``path`` atomically: temporary sibling, fsync, rename, fsync of the
    directory. A reader sees the old file or the new one, never a part; a failure leaves no temporary behind."""
    with atomic_path(path, what) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()


def write_text(path, text: str, what: "str | None" = None) -> None:
    """:func:`write_bytes` of ``text`` in UTF-8."""
    write_bytes(path, text.encode("utf-8"), what)


def make_temp_dir(parent, target: str, what: "str | None" = None) -> Path:
    """A fresh, empty temporary directory ``parent/.<target>.tmp-<pid>-<random>``, to be renamed into place when
    complete (or removed on failure) by the caller; the next run's :func:`clean_stale` removes it if this process
    dies first."""
    parent = Path(os.fspath(parent))
    tmp = parent / _temp_name(target)
    try:
        tmp.mkdir()
    except OSError as exc:
        raise write_error(exc, what or f"a temporary directory in {parent}", tmp) from None
    return tmp


def old_name(parent, target: str) -> Path:
    """Where to move the previous output while the new one is renamed into place."""
    return Path(os.fspath(parent)) / _temp_name(target, "old")
