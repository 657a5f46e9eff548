"""A package's names, loaded from their modules on first use (PEP 562).

A package whose modules pull in heavy libraries (the simulators: scipy.signal, pandas) exports
its names this way, so that importing one light module of it (the scenarios' data, the
localization table's rows) does not load the others.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any, Callable

__all__ = ["lazy_names"]


def lazy_names(package: str, homes: dict[str, str]) -> Callable[[str], Any]:
    """The module ``__getattr__`` of `package`: each name of `homes` (name: its module, relative
    to the package) imported on first use, then kept in the package's namespace.

    A name may not be a submodule's too: importing the submodule would bind the package's name
    to it, in place of the lazy value (ValueError, when the package is imported)."""
    folder = Path(sys.modules[package].__file__).parent
    clash = sorted(n for n in homes if (folder / f"{n}.py").exists() or (folder / n / "__init__.py").exists())
    if clash:
        raise ValueError(f"{package}: {', '.join(clash)} name both a lazy value and a submodule")

    def __getattr__(name: str) -> Any:
        if name not in homes:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{homes[name]}"), name)
        setattr(sys.modules[package], name, value)  # the next access is a plain lookup
        return value
    return __getattr__
