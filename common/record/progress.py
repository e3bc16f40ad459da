"""A one-line progress bar with live status, for the terminal (stderr).

On a terminal it redraws one line; elsewhere (CI logs, pipes) it prints a line every 10 %
so logs stay short.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``update(done, total, status)`` redraws; ``close()`` ends the line."""

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1
        self._last_draw = 0.0
        self._started = time.monotonic()

    def update(self, done: float, total: float, status: str = "") -> None:
        frac = 0.0 if total <= 0 else min(1.0, max(0.0, done / total))
        elapsed = time.monotonic() - self._started
        left = elapsed * (1.0 - frac) / frac if frac > 0 else float("nan")
        eta = f"{left:5.0f} s left" if left == left else "   ?  s left"
        filled = round(frac * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        line = f"{self.label} [{bar}] {100 * frac:5.1f}% {eta} {status}"
        if self._tty:
            now = time.monotonic()
            if now - self._last_draw >= 0.1 or frac >= 1.0:
                self.stream.write("\r" + line[:200].ljust(100))
                self.stream.flush()
                self._last_draw = now
        else:
            decile = int(frac * 10)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(line + "\n")
                self.stream.flush()

    def close(self) -> None:
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()
