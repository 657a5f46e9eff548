"""python-can and cantools, imported without python-can's MF4 support.

python-can imports asammdf (and through it pandas) when it is imported, whatever the log: 0.5 s
on every command that reads a DBC, since cantools imports python-can. Every module of idtool takes
the two libraries from here, with asammdf held back at that import; `mf4_reader` loads it for the
one format that needs it.
"""

from __future__ import annotations

import importlib.util
import sys

_HELD = "asammdf" not in sys.modules and "can" not in sys.modules
if _HELD:
    sys.modules["asammdf"] = None  # python-can's optional `import asammdf` fails, as if it were absent
try:
    import can
    import can.io.mf4 as _mf4
    import cantools
    from can.io import blf
finally:
    if _HELD:
        del sys.modules["asammdf"]

__all__ = ["blf", "can", "cantools", "mf4_reader"]


def mf4_reader():
    """python-can's MF4Reader with asammdf loaded (python-can's own error, naming the package to
    install, where it is absent)."""
    global _mf4
    if _mf4.asammdf is None and importlib.util.find_spec("asammdf") is not None:
        _mf4 = importlib.reload(_mf4)
    return _mf4.MF4Reader
