"""The `idtool` command: one subcommand per pipeline stage, each a thin layer over a library call.

Bad input ends with one line on stderr, ``idtool: error: <file>:<place>: <problem>``, and exit
status 2; no traceback, nothing half-written.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import __version__
from .commands import (
    assess,
    calibrate,
    check,
    codegen,
    decode,
    detect,
    identify,
    init,
    localize,
    monitor,
    pipeline,
    replay,
    report,
    simulate,
)
from .entry import INTERRUPTED
from .errors import InputError

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS = (pipeline, init, check, simulate, decode, identify, calibrate, localize, assess, codegen, detect, monitor, replay,
            report)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: same one-line form, status 2
        self.exit(2, f"idtool: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="idtool", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"idtool {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit status (2: bad input, 130: interrupted, 141: the reader of stdout
    left). The console script is toolchain.entry.main, which takes SIGTERM as Ctrl-C first."""
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as stop:  # argparse's own one-line refusal (printed) is a status like ours
            if stop.code == 2:
                return 2
            raise
        return int(args.run(args) or 0)
    except InputError as exc:
        print(f"idtool: error: {exc.line()}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("idtool: interrupted", file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:  # `idtool detect ... | head -1`: the reader left, as for any Unix filter
        _silence_stdout()
        return 141  # 128 + SIGPIPE, what the shell reports for a filter the pipe ended


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that flushing at exit raises no second BrokenPipeError."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a real file (captured in tests)
        pass
    finally:
        os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
