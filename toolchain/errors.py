"""The one error type users see: bad input, reported as a single line, exit status 2."""

from __future__ import annotations

from pathlib import Path

__all__ = ["InputError", "NumericalError"]


class InputError(Exception):
    """Bad input: a file, the place in it (line, column, key) and what is wrong.

    The CLI prints ``idtool: error: <file>:<place>: <problem>`` and exits with status 2.
    """

    exit_status = 2

    def __init__(self, source: str | Path | None, problem: str, place: str | int | None = None):
        self.source = None if source is None else str(source)
        self.place = None if place is None else str(place)
        self.problem = problem
        super().__init__(self.line())

    def __reduce__(self):
        """Rebuilt from its three parts: an error raised in a worker process reaches the parent
        whole (the default pickling passes only the message, which __init__ cannot take)."""
        return type(self), (self.source, self.problem, self.place)

    def line(self) -> str:
        """The one-line message: `<file>:<place>: <problem>`."""
        parts = [p for p in (self.source, self.place) if p]
        where = ":".join(parts)
        return f"{where}: {self.problem}" if where else self.problem


class NumericalError(InputError):
    """The data cannot support the computation asked for (no excitation, unstable model, ...).

    Reported like bad input: the data are what is wrong, and no result is papered over.
    """
