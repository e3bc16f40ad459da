"""Claiming a run folder: unique default names, refusal of used folders, a lock (issue 14).

- :func:`new_run_dir` creates ``<root>/<scenario>-<UTC time to the ms>`` with an atomic
  ``mkdir`` (a suffix ``-2``, ``-3``... when a concurrent run took that name first), so runs
  started in the same millisecond still get folders of their own.
- :func:`claim_run_dir` makes a folder the run's own: it must be (or become) a folder, it is
  locked (``flock`` on ``<out>/.lock``, held until :meth:`RunClaim.release` or the process
  dies), and an existing non-empty folder is refused unless ``force``, which empties it, so
  nothing of an earlier run survives beside the new one.

Every failure is a :class:`RunFolderError` whose message is one line naming the folder.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
import time
from pathlib import Path

from zenoh_teleop.common.config.errors import ConfigError

LOCK_NAME = ".lock"


class RunFolderError(ConfigError):
    """The run folder cannot be used; the message is one line."""


def new_run_dir(scenario_name: str, root: Path = Path("runs")) -> Path:
    """Create and return a fresh, empty ``root/<scenario_name>-<YYYYmmdd-HHMMSS-mmm>``."""
    now = time.time()
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(now)) + f"-{int(now * 1000) % 1000:03d}"
    base = root / f"{scenario_name}-{stamp}"
    _mkdirs(root, "runs directory")
    for n in range(1, 1000):
        path = base if n == 1 else base.with_name(f"{base.name}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunFolderError(_why(path, exc)) from None
    raise RunFolderError(f"{base}: 999 folders of that name already exist")


class RunClaim:
    """The lock on a claimed run folder (an open file descriptor with an ``flock``)."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> RunClaim:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


def claim_run_dir(out: Path, force: bool = False) -> RunClaim:
    """Create (if needed), lock and check ``out``; with ``force`` empty it first."""
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {out}: exists and is not a folder")
    _mkdirs(out, "--out")
    lock = out / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise RunFolderError(_why(out, exc, "--out")) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise RunFolderError(f"--out {out}: in use by another run (locked)") from None
    claim = RunClaim(out, fd)
    try:
        _empty_or_refuse(out, force)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except BaseException:
        claim.release()
        raise
    return claim


def _empty_or_refuse(out: Path, force: bool) -> None:
    left = sorted(p.name for p in out.iterdir() if p.name != LOCK_NAME)
    if not left:
        return
    if not force:
        shown = ", ".join(left[:3]) + (", ..." if len(left) > 3 else "")
        raise RunFolderError(
            f"--out {out}: not empty ({shown}); choose another folder or pass --force "
            "to delete its contents"
        )
    for name in left:
        path = out / name
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        except OSError as exc:
            raise RunFolderError(_why(path, exc, "--force: cannot delete")) from None


def _mkdirs(path: Path, what: str) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(_why(path, exc, what)) from None


def _why(path: Path, exc: OSError, what: str = "") -> str:
    """One line for an OSError on ``path``."""
    reasons = {
        errno.EROFS: "read-only file system",
        errno.EACCES: "permission denied",
        errno.EPERM: "permission denied",
        errno.ENOTDIR: "a part of the path is a file, not a folder",
        errno.EEXIST: "exists and is not a folder",
        errno.ENOSPC: "no space left on the device",
        errno.ENAMETOOLONG: "name too long",
    }
    reason = reasons.get(exc.errno or 0, exc.strerror or str(exc))
    prefix = f"{what} " if what else ""
    return f"{prefix}{path}: {reason}"


def remove_quietly(path: Path) -> None:
    """Delete a file if it is there (a temp file after a failed write)."""
    with contextlib.suppress(OSError):
        path.unlink()
