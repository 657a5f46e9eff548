"""docs/reference/system-toml.md names every key the system description's parser reads: each
key read while the built-in systems, the real-log fixtures and their testbeds load (a user's name,
a signal's or a loop's, stands for itself), and each key named in a call of the parser's table
reader in its source."""

from __future__ import annotations

import ast
import re

import pytest

from tests.conftest import REPO
from toolchain import system as system_module
from toolchain.sim.lane_keeping import LaneKeepingProfile
from toolchain.sim.testbed import TestbedProfile, with_clocks
from toolchain.system import load_system

REFERENCE = REPO / "docs" / "reference" / "system-toml.md"
PARSERS = ("toolchain/system.py", "toolchain/sim/testbed.py", "toolchain/sim/lane_keeping.py")
READERS = ("get", "table", "names")  # TomlTable's readers
USER_NAMED = {"signals", "loops", "ecus", "injection", "clocks", "clock_profiles"}  # tables of names you choose


def _documented() -> set[str]:
    """The keys the reference names: `key`, and each part of a table's `[a.b.<name>]`."""
    text = REFERENCE.read_text()
    tables = {part for header in re.findall(r"`\[([A-Za-z0-9_.<>]+)\]`", text) for part in header.split(".")}
    return set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", text)) | tables


def _keys_read(monkeypatch) -> set[str]:
    """The dotted keys read while every built-in system and fixture loads, its testbed too."""
    read: set[str] = set()
    original = system_module.TomlTable.get

    def get(self, name, kind, default=...):
        read.add(self.key(name))
        return original(self, name, kind, default)

    monkeypatch.setattr(system_module.TomlTable, "get", get)
    for path in ["dc_motor", "lane_keeping", *sorted((REPO / "tests" / "fixtures" / "real").glob("*.toml"))]:
        system = load_system(path)
        if system.simulator:
            profile = LaneKeepingProfile if system.simulator.get("model") == "lane_keeping" else TestbedProfile
            for clocked in (system, *(with_clocks(system, name) for name in system.simulator.get("clock_profiles", {}))):
                profile.from_system(clocked)
    return read


def _leaf_keys(dotted: str) -> list[str]:
    """The parts of a dotted key a user reads in the reference: not the names the user chose."""
    parts, out, after_named = dotted.split("."), [], 0
    for part in parts:
        if after_named:
            after_named -= 1  # a user's name (or, under clock_profiles, a profile's then an ECU's)
            continue
        out.append(part)
        if part in USER_NAMED:
            after_named = 2 if part == "clock_profiles" else 1
    return out


def test_every_key_read_while_loading_is_in_the_reference(monkeypatch):
    read = _keys_read(monkeypatch)
    assert len(read) > 100  # the built-in systems and their testbeds read this many
    missing = sorted({p for key in read for p in _leaf_keys(key)} - _documented())
    assert not missing, missing


@pytest.mark.parametrize("source", PARSERS)
def test_every_key_the_parser_names_is_in_the_reference(source):
    named = {node.args[0].value for node in ast.walk(ast.parse((REPO / source).read_text()))
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in READERS
             and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)}
    assert named  # the parser still reads through TomlTable
    missing = sorted(named - _documented())
    assert not missing, missing


CLI_REFERENCE = REPO / "docs" / "reference" / "cli.md"


def test_the_cli_reference_names_every_command_and_option():
    """docs/reference/cli.md is each command's --help: a command, an option or a choice added to
    a parser and not to the page fails here."""
    import argparse

    from toolchain.cli import COMMANDS, build_parser

    text = CLI_REFERENCE.read_text()
    sub = next(a for a in build_parser(None)._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"idtool {name}" for name in COMMANDS if f"## `idtool {name}`" not in text]
    for name in COMMANDS:
        section = text.split(f"## `idtool {name}`", 1)[-1].split("\n## ", 1)[0]
        for action in (a for a in sub.choices[name]._actions if a.help != argparse.SUPPRESS):  # not the hidden
            missing += [f"{name} {s}" for s in action.option_strings if s not in section]
            missing += [f"{name} {s} choice {c}" for s in action.option_strings[:1] for c in (action.choices or [])
                        if str(c) not in section]
    assert not missing, missing
