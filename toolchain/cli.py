"""The `idtool` command: one subcommand per pipeline stage, each a thin layer over a library call.

Bad input ends with one line on stderr, ``idtool: error: <file>:<place>: <problem>``, and exit
status 2; no traceback, nothing half-written.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__
from .entry import INTERRUPTED
from .errors import InputError

__all__ = ["COMMANDS", "build_parser", "main"]

# name: the line `idtool --help` shows. A command's module (toolchain.commands.<name>) and the
# library behind it are imported only when it runs, so that no command pays for another's
# libraries (python-control, cvxpy, matplotlib: seconds) and `idtool --help` loads none.
COMMANDS = {
    "pipeline": "identify -> calibrate -> localize -> codegen -> report, like a build tool",
    "init": "draft a system TOML from a DBC (and a CAN log of the bus)",
    "check": "validate a system TOML against its DBC and logs; say what each stage can do",
    "simulate": "simulate the networked testbed for a scenario",
    "decode": "decode and sample a log (CAN or CSV) into a signal table",
    "identify": "identify the plant, controller and context models from logs",
    "calibrate": "tune the Kalman filters and thresholds to a false-alarm target",
    "localize": "derive the attack localization table from Monte Carlo runs of S1-S13",
    "assess": "bound the deviation a stealthy attacker reaches at each attack point",
    "codegen": "generate the IDS ECU's C (ids_config.h, ids.h, ids.c)",
    "detect": "run the calibrated IDS over a CSV or CAN log and print its alarms",
    "monitor": "run the IDS live on a CAN bus (any python-can interface)",
    "replay": "play a CAN log onto a bus (any python-can interface)",
    "report": "write a self-contained HTML report (figures embedded) and its PNGs",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own usage errors: same one-line form, status 2
        self.exit(2, f"idtool: error: {message}\n")


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for `argv`: the arguments of the command it names (of every command when argv
    is None), the others by name and help line only."""
    parser = _Parser(prog="idtool", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"idtool {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    named = set(COMMANDS) if argv is None else {next((a for a in argv if not a.startswith("-")), None)}
    for name, summary in COMMANDS.items():
        if name in named:
            importlib.import_module(f"{__package__}.commands.{name}").add_parser(sub, summary)
        else:
            sub.add_parser(name, help=summary)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; the exit status (2: bad input, 130: interrupted, 141: the reader of stdout
    left). The console script is toolchain.entry.main, which takes SIGTERM as Ctrl-C first."""
    try:
        try:
            argv = sys.argv[1:] if argv is None else argv
            args = build_parser(argv).parse_args(argv)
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
