"""docs/measurements.md from the figures the bench scripts wrote (docs/measurements/*.json):
the last step of `make bench`. Every figure the README and docs quote comes from here."""

from __future__ import annotations

from pathlib import Path

from figures import read_all

OUT = Path(__file__).resolve().parents[1] / "docs" / "measurements.md"
EXPECTED = ("identify", "localize", "codegen", "reader", "model_testbed")  # the benches with goals


def number(x: float) -> str:
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.3g}"


def main() -> None:
    runs = {r["bench"]: r for r in read_all()}
    lines = ["# Measurements", "",
             "Written by `make bench` (`bench/measurements.py`, from the figures each bench script wrote in",
             "`docs/measurements/*.json`); do not edit. Each table holds idtool's figure beside its anchor's,",
             "measured in the same run, and the goal; each run says whether the machine was quiet.",
             "`bench/check.py` lists the figures that miss their goals.", ""]
    missing = [b for b in EXPECTED if b not in runs]
    if missing:
        lines += [f"Not run: {', '.join(missing)}.", ""]
    for bench, run in runs.items():
        lines += [f"## {run['title']} (`{run.get('script', f'bench/{bench}.py')}`)", "", f"Machine {run['machine']}.", "",
                  "| figure | idtool | anchor, same run | goal | met |", "|---|---|---|---|---|"]
        for f in run["figures"]:
            met = "" if f["met"] is None else ("yes" if f["met"] else "**no**")
            lines.append(f"| {f['name']} | {number(f['ours'])} {f['unit']} | {f['anchor']} | {f['goal']} | {met} |")
        lines.append("")
    OUT.write_text("\n".join(lines).rstrip() + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
