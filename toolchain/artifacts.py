"""Atomic output: every file a command writes appears whole, or not at all."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np


def display_path(path: str | Path) -> str:
    """How an artifact names an input file: relative to the working directory when inside it, so
    that the same command in another checkout writes the same bytes."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


class AtomicOutputs:
    """Collects files into temporaries beside their targets; `commit` renames them all in place.

    Usage::

        with AtomicOutputs() as out:
            out.write_bytes(path, data)
            writer(out.temp_path(other))   # for libraries that want a path
        # on success every target is replaced; on an exception none is touched
    """

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []

    def temp_path(self, target: str | Path) -> Path:
        target = Path(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
        os.close(fd)
        self._pending.append((Path(tmp), target))
        return Path(tmp)

    def write_bytes(self, target: str | Path, data: bytes) -> None:
        self.temp_path(target).write_bytes(data)

    def write_with(self, target: str | Path, writer: Callable[[Path], None]) -> None:
        writer(self.temp_path(target))

    def commit(self) -> None:
        umask = os.umask(0)
        os.umask(umask)
        for tmp, target in self._pending:
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
            os.replace(tmp, target)
        self._pending.clear()

    def discard(self) -> None:
        for tmp, _ in self._pending:
            tmp.unlink(missing_ok=True)
        self._pending.clear()

    def __enter__(self) -> "AtomicOutputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def json_ready(value):
    """JSON-ready: numpy scalars and arrays to Python, floats rounded to 12 significant digits
    (BLAS summation order must not leak into the artifact's bytes)."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return float(f"{v:.12g}") if np.isfinite(v) else (None if np.isnan(v) else v)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
