"""The `idtool` console script: signals first, then the command line.

It installs the signal handling before anything heavy is imported (numpy, scipy, cvxpy and
python-control take seconds), so that Ctrl-C at any moment, the imports included, ends with
`idtool: interrupted` and exit status 130, as toolchain.cli.main reports it. SIGTERM is taken as
Ctrl-C: the same unwinding (temporary outputs removed, worker processes ended), not a kill.
"""

from __future__ import annotations

import ctypes
import signal
import sys

INTERRUPTED = 130  # 128 + SIGINT, what the shell reports for a command ended by Ctrl-C


def _terminate(signum, frame) -> None:
    raise KeyboardInterrupt


def main() -> int:
    """The console script: the signal handling, then toolchain.cli.main (imported here, so that
    an interrupt during its imports is handled too); the exit status."""
    signal.signal(signal.SIGTERM, _terminate)
    try:
        from .cli import main as cli_main
    except KeyboardInterrupt:
        print("idtool: interrupted", file=sys.stderr)
        _forget_interrupt()
        return INTERRUPTED
    status = cli_main()
    if status == INTERRUPTED:
        _forget_interrupt()
    return status


def _forget_interrupt() -> None:
    """Clear CPython's note of an unhandled KeyboardInterrupt, once idtool has handled it.
    CPython sets it when a KeyboardInterrupt ends code run through PyRun_* (which C extensions
    use while they import), and would then kill itself with SIGINT at exit: a status of -2 in
    place of 130. Running code through PyRun_* again clears it (documented C API, via ctypes)."""
    try:
        ctypes.pythonapi.PyRun_SimpleString(b"pass")
    except (AttributeError, OSError):  # no C API through ctypes here: the status may read as SIGINT's
        pass
