"""The machine's load around a benchmark, in one definition for every bench script."""

from __future__ import annotations

import os

# A run is "quiet" when nothing else ran: the 1-minute load average below 0.5 before it, and after
# it below 0.5 plus the one core the benchmark itself keeps busy.
QUIET_BEFORE, OWN_LOAD = 0.5, 1.0


def load() -> float:
    return os.getloadavg()[0]


def load_note(before: float, after: float) -> str:
    """'quiet' or 'loaded', with the load averages it was told from."""
    quiet = before < QUIET_BEFORE and after < QUIET_BEFORE + OWN_LOAD
    return f"{'quiet' if quiet else 'loaded'}: load average {before:.2f} before, {after:.2f} after, {os.cpu_count()} cores"
