"""Where the shipped data live: the built-in systems (datasets/) and the jinja2 templates.

In a source checkout (the editable install `make demo` makes) they are the top-level folders;
in a wheel they are packaged as toolchain/_datasets and toolchain/_templates.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["builtin_systems", "datasets_dir", "templates_dir"]

_PACKAGE = Path(__file__).resolve().parent


def _shipped(top_level: str, packaged: str) -> Path:
    checkout = _PACKAGE.parent / top_level
    return checkout if checkout.is_dir() else _PACKAGE / packaged


def datasets_dir() -> Path:
    """Where the built-in systems are: datasets/ in a checkout, toolchain/_datasets in a wheel."""
    return _shipped("datasets", "_datasets")


def templates_dir() -> Path:
    """Where the C templates are: templates/ in a checkout, toolchain/_templates in a wheel."""
    return _shipped("templates", "_templates")


def builtin_systems() -> list[str]:
    """Names accepted by ``--system NAME``: folders of datasets/ holding a system.toml."""
    root = datasets_dir()
    if not root.is_dir():
        return []
    return sorted(p.parent.name for p in root.glob("*/system.toml"))
