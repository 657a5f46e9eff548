"""One definition of a benchmark figure, for every bench script: what was measured, our value,
the anchor's in the same run, the goal and whether it was met; and the machine's load around it.

Each script writes docs/measurements/<bench>.json with `write`; `bench/measurements.py` (the
last step of `make bench`) gathers them into docs/measurements.md, and `bench/check.py` lists
the figures that miss their goals.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from machine import Load, load_note

OUT = Path(__file__).resolve().parents[1] / "docs" / "measurements"


@dataclass
class Figure:
    """One measured figure: `ours` in `unit`, beside the anchor's (text: its value and what it
    is), against `goal` (text) with `met` (None: a figure without a goal, shown for context)."""

    name: str
    ours: float
    unit: str
    anchor: str = ""
    goal: str = ""
    met: bool | None = None


def at_most(name: str, ours: float, limit: float, unit: str, anchor: str = "") -> Figure:
    return Figure(name, ours, unit, anchor, f"<= {limit:g} {unit}".strip(), bool(ours <= limit))


def at_least(name: str, ours: float, limit: float, unit: str, anchor: str = "") -> Figure:
    return Figure(name, ours, unit, anchor, f">= {limit:g} {unit}".strip(), bool(ours >= limit))


def write(bench: str, title: str, figures: list[Figure], before: Load, after: Load) -> Path:
    """docs/measurements/<bench>.json: the figures of one bench run and the machine's load."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{bench}.json"
    script = " ".join([f"bench/{Path(sys.argv[0]).name}", *sys.argv[1:]])
    data = {"bench": bench, "title": title, "script": script, "machine": load_note(before, after),
            "probe_s": [before.probe_s, after.probe_s], "figures": [asdict(f) for f in figures]}
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def read_all() -> list[dict]:
    """Every bench's last figures, by bench name."""
    return [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
