"""One module per `idtool` subcommand: argument parsing and printing only."""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["DEFAULT_LOCALIZATION", "add_localization_argument", "localization_of"]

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
