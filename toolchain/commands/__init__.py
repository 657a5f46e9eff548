"""One module per `idtool` subcommand: argument parsing and printing only."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

__all__ = ["DEFAULT_LOCALIZATION", "add_localization_argument", "count", "localization_of", "real"]

DEFAULT_LOCALIZATION = "generated/localization.json"


def add_localization_argument(p) -> None:
    """--localization FILE|none, shared by the commands that run or build the IDS."""
    p.add_argument("--localization", metavar="FILE|none",
                   help=f"the localization table (default: {DEFAULT_LOCALIZATION} where it exists); 'none': "
                        "detection only, each alarm reported with its residuals, not localized")


def localization_of(args) -> Path | None:
    """The localization the user named, the default one where it exists, or None (detection
    only; said on stderr when it is the default's absence that decided it)."""
    if args.localization is None:
        if Path(DEFAULT_LOCALIZATION).is_file():
            return Path(DEFAULT_LOCALIZATION)
        print(f"idtool: note: no localization ({DEFAULT_LOCALIZATION} absent): detection only, alarms not localized",
              file=sys.stderr)
        return None
    return None if args.localization.lower() == "none" else Path(args.localization)


def real(low: float | None = None, high: float | None = None, above: bool = False):
    """An argparse type: a finite number in [low, high] (low excluded with `above`); nan, inf and
    anything outside are refused by argparse in one line (exit status 2)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r}: a finite number is needed")
        if low is not None and (value <= low if above else value < low):
            raise argparse.ArgumentTypeError(f"{text!r}: must be {'above' if above else 'at least'} {low:g}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{text!r}: must be at most {high:g}")
        return value
    return parse


def count(low: int = 0, high: int = 2**63 - 1):
    """An argparse type: a whole number in [low, high]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text!r}: must be from {low} to {high}")
        return value
    return parse
