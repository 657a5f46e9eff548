"""The hostile-input corpus: inputs an attacker or a careless user would give, each with the
outcome it must have (a one-line refusal naming the place, or a stated handling), in Python and in
the generated C. Every case here failed before the fix it stands for."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from toolchain.cli import main
from toolchain.codegen.render import STATE_MEMBERS, c_comment

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "generated"
DC = REPO / "datasets" / "dc_motor"
HOSTILE_NAME = 'dc_motor */ int ids_injected_symbol; /*'


def _fail(argv: list[str], capsys) -> str:
    """The one line an `idtool` refusal prints (exit status 2, no traceback)."""
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert err.startswith("idtool: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def _system_copy(tmp_path: Path, replace: dict[str, str] | None = None, name: str | None = None) -> Path:
    """The DC motor's description beside a copy of its DBC and logs, with texts replaced."""
    for f in DC.iterdir():
        if f.suffix in (".dbc", ".csv", ".log"):
            shutil.copy(f, tmp_path / f.name)
    text = (DC / "system.toml").read_text()
    if name is not None:
        text = text.replace('name = "dc_motor"', f"name = {json.dumps(name)}")
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "system.toml"
    path.write_text(text)
    return path


def _artifacts_of(tmp_path: Path, system_name: str) -> dict[str, Path]:
    """The committed DC-motor artifacts, relabelled as another system's (as a user's own would be)."""
    out = {}
    for what in ("calibration", "model", "localization"):
        data = json.loads((GEN / f"{what}.json").read_text())
        data["system"] = system_name
        if what == "calibration":
            for role in ("nominal", "load"):
                for entry in data["source"][role]:
                    entry["path"] = str(REPO / entry["path"])
        path = tmp_path / f"{what}.json"
        path.write_text(json.dumps(data))
        out[what] = path
    return out


# --- nothing from the user's files reaches the C unchecked ---------------------------------

@pytest.mark.parametrize("key, bad", [
    ("[signals.speed]", "[signals.\"speed; int x\"]"),
    ("[signals.speed]", "[signals.\"sp eed\"]"),
    ("[signals.speed]", "[signals.int]"),
    ("[signals.speed]", "[signals.9speed]"),
    ("[signals.speed]", "[signals.SETPOINT]"),
    ("[loops.speed]", "[loops.\"speed*/\"]"),
    ("[loops.speed]", "[loops.while]"),
])
def test_names_that_become_c_identifiers_are_checked_at_load(tmp_path, capsys, key, bad):
    path = _system_copy(tmp_path, {key: bad})
    err = _fail(["decode", str(tmp_path / "nominal.log"), "--system", str(path), "-o", str(tmp_path / "x.csv")], capsys)
    table = "signals" if "signals" in key else "loops"
    assert f"system.toml:{table}." in err, err
    assert not (tmp_path / "x.csv").exists()


def test_c_comment_text_cannot_close_the_comment():
    for text in ("a */ b", "*/*/", "/*/", "a *\\\n/ b", "??/", "é*/", "x\n*/\r", "*" + "\x00" + "/"):
        safe = c_comment(text)
        assert "*/" not in safe and "/*" not in safe and "\\" not in safe and "?" not in safe, (text, safe)
        assert all(32 <= ord(ch) < 127 for ch in safe)


def _symbols(obj: Path) -> set[str]:
    out = subprocess.run(["nm", "--defined-only", str(obj)], check=True, capture_output=True, text=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


@pytest.mark.parametrize("numeric", ["float", "fixed"])
def test_a_hostile_system_name_and_paths_give_c_that_defines_only_ids_symbols(tmp_path, capsys, numeric):
    """The system's name and the input paths go into the banner; a row's label into a comment."""
    evil_dir = tmp_path / "a */ int ids_path_symbol; /* b"
    evil_dir.mkdir(parents=True)
    path = _system_copy(evil_dir, name=HOSTILE_NAME)
    art = _artifacts_of(evil_dir, HOSTILE_NAME)
    loc = json.loads(art["localization"].read_text())
    loc["rows"][0]["attack"] = "x */ int ids_label_symbol; /*"
    art["localization"].write_text(json.dumps(loc))
    out = tmp_path / "c"
    assert main(["codegen", "--system", str(path), "--target", "host", "--numeric", numeric, "-o", str(out),
                 *[a for k, v in art.items() for a in (f"--{k}", str(v))]]) == 0, capsys.readouterr().err
    for name in ("ids.c", "ids.h", "ids_config.h"):
        text = (out / name).read_text()
        # every comment closes where the template closes it: stripping comments leaves no stray text
        stripped = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        assert "ids_injected_symbol" not in stripped and "ids_path_symbol" not in stripped \
            and "ids_label_symbol" not in stripped, name
    obj = tmp_path / "ids.o"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", str(out / "ids.c"),
                    f"-I{out}", "-o", str(obj)], check=True, capture_output=True, text=True)
    symbols = _symbols(obj)
    assert symbols and all(s.startswith("ids_") for s in symbols), sorted(symbols)


def test_the_state_members_list_is_the_headers(tmp_path):
    """STATE_MEMBERS (the names no loop may take) is every member of the rendered ids_state_t."""
    header = (GEN / "avr" / "ids.h").read_text()
    body = header.split("typedef struct {", )[-1].split("} ids_state_t;")[0]
    members = set()
    for statement in re.sub(r"/\*.*?\*/", "", body, flags=re.S).split(";"):
        words = statement.split(None, 1)
        if len(words) == 2:  # "type a, b[N]"
            members |= {re.sub(r"\[.*", "", d).strip() for d in words[1].split(",")}
    loops = {"speed", "controller", "current", "armature", "speed_confirm"}
    assert members - loops == STATE_MEMBERS, sorted((members - loops) ^ STATE_MEMBERS)


def test_a_loop_named_as_a_runtime_member_is_refused_by_codegen(tmp_path, capsys):
    path = _system_copy(tmp_path, {"[loops.armature]": "[loops.steps]"})
    art = _artifacts_of(tmp_path, "dc_motor")
    for what in ("calibration", "model"):
        data = json.loads(art[what].read_text())
        key = "detectors" if what == "calibration" else "models"
        data[key]["steps"] = data[key].pop("armature")
        art[what].write_text(json.dumps(data))
    loc = json.loads(art["localization"].read_text())
    loc["signals"] = [s.replace("r_armature", "r_steps") for s in loc["signals"]]
    art["localization"].write_text(json.dumps(loc))
    err = _fail(["codegen", "--system", str(path), "--target", "host", "-o", str(tmp_path / "c"),
                 *[a for k, v in art.items() for a in (f"--{k}", str(v))]], capsys)
    assert "'steps'" in err and "rename the loop" in err, err
    assert not (tmp_path / "c").exists()
