"""A progress line on stderr, drawn only when stderr is a terminal (logs and CI stay clean)."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """A one-line progress counter on a terminal (nothing when the stream is not a tty)."""
    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.monotonic()
        self._last = 0.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        width = 30
        filled = int(width * done / max(total, 1))
        eta = (now - self.start) / done * (total - done) if done else 0.0
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}"
                          f"  {now - self.start:5.1f} s, {eta:4.0f} s left ")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
