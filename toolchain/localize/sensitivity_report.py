"""localization.json's sensitivity (localize/sensitivity.py: the smallest attack of each scenario
the IDS detects) as the commands and the Markdown print it. Light on purpose: `idtool check` and
the pipeline's summary read the artifact without loading the simulators that produced it."""

from __future__ import annotations

__all__ = ["magnitude_text", "sensitivity_lines"]


def magnitude_text(kind: str, unit: str, magnitude: float) -> str:
    """A magnitude as the user reads it: a relative one in % of the value, an offset in units."""
    return f"{100 * magnitude:+.3g} %" if kind == "relative" else f"{magnitude:+.4g} {unit}".rstrip()


def _amount(entry: dict, magnitude: float) -> str:
    return f"{entry['signal']} {magnitude_text(entry['kind'], entry['unit'], magnitude)}"


def sensitivity_lines(found: dict[str, dict] | None) -> list[str]:
    """The sensitivity table as the pipeline prints it (localization.json's "sensitivity"), by
    the criterion recorded with it (within_samples, share_required)."""
    if not found:
        return ["what the IDS detects: not searched (localize --sensitivity-runs 0)"]
    first = next(iter(found.values()))
    runs, within, share_required = first["runs"], first["within_samples"], first["share_required"]
    lines = [f"what the IDS detects: the smallest attack detected within {within} samples in {share_required:.0%} of "
             f"{runs} runs"]
    for name, e in found.items():
        if e["minimum"] is None:
            table = (f"; table at {_amount(e, e['table_magnitude'])} ({e['table_from']})"
                     if e["table_magnitude"] is not None else "; not in the table")
            lines.append(f"  {name:4s} not detected in {share_required:.0%} at any magnitude: {e['why']}{table}")
            continue
        share = "" if e["kind"] == "relative" else f" ({e['share_of_range']:.1%} of its nominal spread)"
        below = "; below the minimum: not every run is detected" if e["table_magnitude"] < e["minimum"] else ""
        lines.append(f"  {name:4s} {_amount(e, e['minimum']) + share:48s} table at {_amount(e, e['table_magnitude'])} "
                     f"({e['table_from']}{below})")
    return lines
