"""Writing run files when the disk may be full (issue 14).

:func:`write_text_atomic` writes ``path`` through a temp file and ``os.replace`` (a reader
never sees half a file) and removes the temp file when the write fails, so a full disk
leaves no ``*.tmp`` behind. :class:`DiskFull` is what a run raises when its folder's file
system is full; the CLI prints one line and exits with ``ExitCode.DISK_FULL`` (6).
"""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path
from typing import Any

LOW_SPACE_BYTES = 64 * 1024  # below this free, a run's writer failures are blamed on space


class DiskFull(OSError):
    """No space left where a run writes; ``where`` is the path, ``summary`` what was lost."""

    def __init__(self, where: Path, summary: dict[str, Any] | None = None, written: bool = False):
        super().__init__(errno.ENOSPC, "no space left on device", str(where))
        self.where = where
        self.summary = summary
        self.summary_written = written


def is_disk_full(exc: BaseException) -> bool:
    """True for ENOSPC and EDQUOT (quota) errors."""
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


def low_on_space(path: Path, limit: int = LOW_SPACE_BYTES) -> bool:
    """True when the file system holding ``path`` has fewer than ``limit`` bytes free."""
    try:
        st = os.statvfs(path)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < limit


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; on failure no temp file is left."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return path
