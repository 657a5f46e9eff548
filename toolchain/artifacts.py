"""Atomic output: every file a command writes appears whole, or not at all."""

from __future__ import annotations

import contextlib
import fcntl
import functools
import inspect
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError

__all__ = ["LOCK_NAME", "AtomicOutputs", "artifact_bytes", "display_path", "folder_lock", "holds_output_folder",
           "json_ready"]

LOCK_NAME = ".idtool.lock"  # in an output folder while a run writes there (folder_lock)
_HELD: dict[Path, int] = {}  # the folders this process holds, with how many holders (re-entrant)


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

    A filesystem fault (read-only, full, no permission) is a one-line `InputError` naming the
    file, and leaves nothing behind: no temporary, and no directory this object created.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []
        self._created: list[Path] = []  # directories made for the outputs, deepest last

    def temp_path(self, target: str | Path) -> Path:
        """A temporary file beside `target`, to be renamed onto it at commit (its folder made)."""
        target = Path(target)
        try:
            self._make_parents(target.parent)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
        except OSError as exc:
            raise _write_error(target, exc) from None
        os.close(fd)
        self._pending.append((Path(tmp), target))
        return Path(tmp)

    def _make_parents(self, folder: Path) -> None:
        missing = []
        while not folder.exists() and folder != folder.parent:
            missing.append(folder)
            folder = folder.parent
        for d in reversed(missing):
            d.mkdir()
            self._created.append(d)

    def write_bytes(self, target: str | Path, data: bytes) -> None:
        """Stages `data` for `target`; nothing appears until commit."""
        tmp = self.temp_path(target)
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise _write_error(Path(target), exc) from None

    def write_with(self, target: str | Path, writer: Callable[[Path], None]) -> None:
        """Stages what `writer` writes into a temporary path for `target` (a library that writes files itself)."""
        tmp = self.temp_path(target)
        try:
            writer(tmp)
        except OSError as exc:
            raise _write_error(Path(target), exc) from None

    def commit(self) -> None:
        """Renames every staged file onto its target, with the permissions a plain write would give."""
        umask = os.umask(0)
        os.umask(umask)
        for tmp, target in self._pending:
            try:
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
                os.replace(tmp, target)
            except OSError as exc:
                self.discard()
                raise _write_error(target, exc) from None
        self._pending.clear()
        self._created.clear()

    def discard(self) -> None:
        """Removes every staged file: a failed stage leaves nothing half-written."""
        for tmp, _ in self._pending:
            tmp.unlink(missing_ok=True)
        self._pending.clear()
        for d in reversed(self._created):
            try:
                d.rmdir()
            except OSError:  # not empty: something else wrote there meanwhile
                pass
        self._created.clear()

    def __enter__(self) -> "AtomicOutputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        self.discard()
        if issubclass(exc_type, OSError) and not isinstance(exc, BrokenPipeError):
            raise _write_error(Path(exc.filename) if exc.filename else None, exc) from None


def _write_error(target: Path | None, exc: OSError) -> InputError:
    return InputError(target, f"cannot write: {exc.strerror or exc}")


def artifact_bytes(data, allow_nan: bool = False) -> bytes:
    """An artifact's bytes: json_ready, one space of indent, a final newline. The one form every
    JSON artifact is written in, so that the same inputs give the same bytes."""
    return (json.dumps(json_ready(data), indent=1, allow_nan=allow_nan) + "\n").encode()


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


@contextlib.contextmanager
def folder_lock(folder: str | Path):
    """The output folder taken for a run's length: a second idtool run into it or into a folder
    inside it (another process) is refused in one line naming the holder, so that two runs never mix their artifacts or
    silently replace each other's. Re-entrant within a process (a pipeline's stages take the
    pipeline's folder again). The lock is an flock on LOCK_NAME, removed when the run ends; a run
    killed outright leaves the file but not the lock (the kernel releases it)."""
    folder = Path(folder).resolve()
    if _HELD.get(folder):
        _HELD[folder] += 1
        try:
            yield
        finally:
            _HELD[folder] -= 1
        return
    for above in folder.parents:  # a run into a folder holds its subfolders too (a pipeline's avr/)
        if above not in _HELD and (above / LOCK_NAME).is_file():
            _take(above / LOCK_NAME, claim=False).close()  # refused while its run goes on
    created = []
    probe = folder
    while not probe.exists() and probe != probe.parent:
        created.append(probe)
        probe = probe.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _write_error(folder, exc) from None
    path = folder / LOCK_NAME
    fh = _take(path)
    _HELD[folder] = 1
    try:
        yield
    finally:
        del _HELD[folder]
        with contextlib.suppress(OSError):
            path.unlink()
        fh.close()
        for d in created:  # the folders the lock made, left empty by a failed run
            with contextlib.suppress(OSError):
                d.rmdir()


def _take(path: Path, claim: bool = True):
    """The lock file, opened and flock-ed exclusively, its holder written in it (with `claim`);
    refused when another process holds it (a file replaced as we opened it is taken again)."""
    while True:
        try:
            fh = open(path, "a+", encoding="utf-8")
        except OSError as exc:
            raise _write_error(path, exc) from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip() or "another idtool run"
            fh.close()
            raise InputError(path.parent, f"in use by {holder}: wait for it to end, or write elsewhere "
                                          "(--out / -o)") from None
        try:
            same = os.fstat(fh.fileno()).st_ino == os.stat(path).st_ino
        except FileNotFoundError:  # its holder removed it as we opened it
            same = False
        if same:
            break
        fh.close()
    if not claim:
        return fh
    fh.seek(0)
    fh.truncate()
    command = "".join(ch if ch.isprintable() else "?" for ch in " ".join(sys.argv[1:]))
    fh.write(f"pid {os.getpid()} (idtool {command})"[:500] + "\n")
    fh.flush()
    return fh


def holds_output_folder(param: str, folder: bool = False):
    """A stage function decorated so that it holds the folder of its argument `param` (the
    folder itself with `folder`) for its whole run (folder_lock)."""
    def wrap(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def run(*args, **kwargs):
            target = Path(signature.bind(*args, **kwargs).arguments[param])
            with folder_lock(target if folder else target.parent):
                return fn(*args, **kwargs)
        return run
    return wrap
