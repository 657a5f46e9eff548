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
    """The one line an `idtool` refusal prints (exit status 2, no traceback; argparse's own
    refusals exit through SystemExit)."""
    try:
        status = main(argv)
    except SystemExit as stop:
        status = stop.code
    assert status == 2, argv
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
    return _rechained(out)


def _rechained(art: dict[str, Path]) -> dict[str, Path]:
    """Each artifact's record of the one it was made from, made true again after an edit."""
    import hashlib
    sha = {what: lambda w=what: hashlib.sha256(art[w].read_bytes()).hexdigest() for what in art}
    for what, key, of in (("calibration", "model_sha256", "model"), ("localization", "model_sha256", "model"),
                          ("localization", "calibration_sha256", "calibration")):
        data = json.loads(art[what].read_text())
        data["source"][key] = sha[of]()
        art[what].write_text(json.dumps(data))
    return art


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


@pytest.mark.parametrize("value", ["1e-9", "0.0", "-0.05", "1e6", "0.0500005"])
def test_an_absurd_sample_time_is_refused_at_load(tmp_path, capsys, value):
    """1e-9 s used to make a decode allocate 74 GiB."""
    path = _system_copy(tmp_path, {"sample_time = 0.05": f"sample_time = {value}"})
    err = _fail(["decode", str(tmp_path / "nominal.log"), "--system", str(path), "-o", str(tmp_path / "x.csv")], capsys)
    assert "system.toml:sample_time:" in err, err


def test_a_three_digit_id_above_7ff_is_read_as_loggers_write_it_and_skipped_as_unknown(tmp_path):
    """can0 FFF#0000000000000000 in a real car's log: python-can and can-utils read a standard id
    0xFFF. So does every reader here (the fast candump -L path, line by line, and decode), and as
    no DBC message has it, it is skipped and counted like any unknown id."""
    from toolchain.canlog import read_frames
    from toolchain.logs import read_log
    from toolchain.system import load_system
    lines = (DC / "nominal.log").read_text().splitlines()
    def after(i):  # a time just after line i's
        return f"({float(lines[i].split(')')[0][1:]) + 1e-4:.6f})"
    odd = lines[:5] + [f"{after(4)} can0 FFF#0000000000000000"] + lines[5:40] + [f"{after(39)} can0 810#00"] + lines[40:]
    plain = read_log(DC / "nominal.log", load_system("dc_motor"))
    for name, text in (("fast", odd), ("by line", odd[:3] + [""] + odd[3:])):  # a blank line: the line reader
        path = tmp_path / "fff.log"
        path.write_text("\n".join(text) + "\n")
        frames = read_frames(path)
        assert sorted(int(k) for k in frames["can_id"] if k > 0x7FF) == [0x810, 0xFFF], name
        assert not frames["extended"].any(), name
        log = read_log(path, load_system("dc_motor"))
        assert log.skipped.get("unknown id") == 2 and sorted(log.unknown_ids) == [0x810, 0xFFF], name
        assert log.samples.equals(plain.samples), name


@pytest.mark.parametrize("edit, problem", [
    (lambda lines: lines[:5] + ["(nan) can0 110#0000"] + lines[6:], "line 6: timestamp nan"),
    (lambda lines: lines[:5] + ["(1e308) can0 110#0000"] + lines[6:], "line 6: timestamp 1e+308"),
    (lambda lines: lines[:5] + ["(inf) can0 110#0000"] + lines[6:], "line 6: timestamp inf"),
    (lambda lines: lines[:5] + ["(1000000000.0) can0 110#0000"] + lines[6:], "line 7: time goes back"),
    (lambda lines: lines[:5] + ["(0.25) can0 110#10270"] + lines[6:], "line 6: payload '10270' has an odd number of hex digits"),
    (lambda lines: lines[:5] + ["(0.25) can0 000000110#0000"] + lines[6:], "line 6: CAN id '000000110' has 9 hex digits"),
    (lambda lines: lines[:5] + ["(0.25) can0 9FFFFFFF#0000"] + lines[6:], "line 6: CAN id 9FFFFFFF is beyond 29 bits"),
    (lambda lines: lines[:300] + [lines[300].replace("(", "(-", 1)] + lines[301:], "line 301: time goes back"),
])
def test_hostile_candump_lines_are_refused_by_line(tmp_path, capsys, edit, problem):
    lines = (DC / "nominal.log").read_text().splitlines()
    path = tmp_path / "bad.log"
    path.write_text("\n".join(edit(lines)) + "\n")
    err = _fail(["decode", str(path), "-o", str(tmp_path / "x.csv")], capsys)
    assert problem in err, err
    assert not (tmp_path / "x.csv").exists()


def test_error_remote_and_extended_frames_are_skipped_and_counted(tmp_path, capsys):
    """An error frame used to be read as data id 0x4, an extended 0x00000110 as the speed."""
    from toolchain.canlog import read_frames
    lines = (DC / "nominal.log").read_text().splitlines()
    extra = ["(0.0952) can0 20000004#0004000000000000", "(0.0953) can0 110#R", "(0.0954) can0 00000110#FFFF"]
    path = tmp_path / "mixed.log"
    path.write_text("\n".join(lines[:8] + extra + lines[8:]) + "\n")
    frames = read_frames(path)
    assert frames.attrs["skipped"] == {"error frames": 1, "remote frames": 1}
    assert frames["extended"].sum() == 1
    assert main(["decode", str(path), "-o", str(tmp_path / "x.csv")]) == 0
    ours = (tmp_path / "x.csv").read_text()
    assert main(["decode", str(DC / "nominal.log"), "-o", str(tmp_path / "y.csv")]) == 0
    assert ours == (tmp_path / "y.csv").read_text()  # the extended frame's 0xFFFF never became a speed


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
    _rechained(art)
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
    assert main(["codegen", "--target", "host", "-o", str(tmp_path)]) == 0
    header = (tmp_path / "ids.h").read_text()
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
        if what == "calibration":
            loops = data["ids_ranges"]["states"]["loops"]
            loops["steps"] = loops.pop("armature")
        art[what].write_text(json.dumps(data))
    loc = json.loads(art["localization"].read_text())
    loc["signals"] = [s.replace("r_armature", "r_steps") for s in loc["signals"]]
    art["localization"].write_text(json.dumps(loc))
    _rechained(art)
    err = _fail(["codegen", "--system", str(path), "--target", "host", "-o", str(tmp_path / "c"),
                 *[a for k, v in art.items() for a in (f"--{k}", str(v))]], capsys)
    assert "'steps'" in err and "rename the loop" in err, err
    assert not (tmp_path / "c").exists()


# --- bus timing, ids and payloads: Python detect is the C, frame for frame ---------------

def _nominal_frames(seconds: float = 20.0) -> list[tuple[int, bytes, int]]:
    from toolchain.canlog import read_frames
    frames = read_frames(DC / "nominal.log")
    frames = frames[frames["t"] < seconds]
    return [(int(k), bytes(d), int(round(t * 1e6))) for k, d, t in zip(frames["can_id"], frames["data"], frames["t"])]


def _shifted(frames, at: float, by_us: int, only: int | None = None, count: int | None = None):
    """Frames from `at` s on moved by `by_us` (all of them, or `count` frames of id `only`)."""
    out, moved = [], 0
    for key, data, t in frames:
        if t >= at * 1e6 and (only is None or key == only) and (count is None or moved < count):
            t, moved = t + by_us, moved + 1
        out.append((key, data, t))
    return out


def _drop(frames, start: float, stop: float, only: int | None = None):
    return [f for f in frames if not (start * 1e6 <= f[2] < stop * 1e6 and (only is None or f[0] == only))]


def _every_nth_dropped(frames, key: int, n: int):
    seen, out = 0, []
    for f in frames:
        if f[0] == key:
            seen += 1
            if seen % n == 0:
                continue
        out.append(f)
    return out


SPEED, PWM = 0x110, 0x120
FRAME_CASES = {
    # time: every jump resynchronizes within a period; bounded work (one frame, at most a gap of steps)
    "one frame 1e6 s ahead": lambda f: _shifted(f, 10.0, 10 ** 12, only=PWM, count=1),
    "one anchor frame 1e6 s ahead": lambda f: _shifted(f, 10.0, 10 ** 12, only=SPEED, count=1),
    "clock back 10 s": lambda f: _shifted(f, 10.0, -10 * 10 ** 6),
    "clock reset to 0": lambda f: _shifted(f, 10.0, -10 * 10 ** 6 - 136),
    "jump of 2^31 us": lambda f: _shifted(f, 10.0, 2 ** 31),
    "30-minute jump": lambda f: _shifted(f, 10.0, 1800 * 10 ** 6),
    "epoch time": lambda f: [(k, d, t + 1_734_000_000 * 10 ** 6) for k, d, t in f],
    # losses: a missing anchor frame is a missing sample (coasted); a longer gap restarts
    "one second lost": lambda f: _drop(f, 9.0, 10.0),
    "every 20th speed frame lost": lambda f: _every_nth_dropped(f, SPEED, 20),
    "speed frames lost for 0.09 s": lambda f: _drop(f, 9.0, 9.09, only=SPEED),
    # ids and payloads that are no DBC message: ignored and counted, never taken for the sensor's
    "extended 0x00000110 with the speed's payload": lambda f: [(k | (2 ** 31 if k == SPEED and i % 7 == 0 else 0), d, t)
                                                               for i, (k, d, t) in enumerate(f)],
    "200-byte payload on 0x110": lambda f: [(k, d + bytes(198) if k == SPEED and i % 11 == 0 else d, t)
                                            for i, (k, d, t) in enumerate(f)],
    "short payload on 0x110": lambda f: [(k, d[:1] if k == SPEED and i % 13 == 0 else d, t) for i, (k, d, t) in enumerate(f)],
    "error frames (SocketCAN flag)": lambda f: [x for fr in f for x in ([fr, (0x20000004, bytes(8), fr[2])]
                                                                        if fr[0] == PWM else [fr])],
    "CAN FD frame on a classic id": lambda f: [(k, d, t, k == SPEED and i % 17 == 0) for i, (k, d, t) in enumerate(f)],
}


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    from toolchain.codegen import harness as ids_c
    out = {}
    for numeric in ("float", "fixed"):
        src = tmp_path_factory.mktemp(f"host-{numeric}")
        assert main(["codegen", "--target", "host", "--numeric", numeric, "-o", str(src)]) == 0
        out[numeric] = ids_c.build_host(src, src)
    return out


def _python_outputs(frames, numeric: str):
    """Per frame: (steps so far, the last step's output) of FrameSampler + the reference."""
    from toolchain.runtime import FrameSampler, IdsRuntime
    from toolchain.system import load_system
    system = load_system("dc_motor")
    ids = IdsRuntime(system, GEN / "calibration.json", GEN / "model.json", GEN / "localization.json", numeric)
    sampler = FrameSampler(system)
    steps, out = 0, []
    for frame in frames:
        key, data, t_us = frame[:3]
        fd = len(frame) > 3 and frame[3]
        for sample in sampler.on_frame(key, data, t_us / 1e6, fd):
            ids.feed_sample(sample)
            steps += 1
        out.append((steps, ids.last_output if steps else None))
    return out, sampler


@pytest.mark.parametrize("numeric", ["float", "fixed"])
@pytest.mark.parametrize("case", list(FRAME_CASES))
def test_hostile_frames_python_detect_is_the_c(case, numeric, hosts):
    import numpy as np

    from toolchain.codegen import harness as ids_c
    frames = FRAME_CASES[case](_nominal_frames())
    c = ids_c.run_host(hosts[numeric], ids_c.frame_records(frames), 4)
    py, sampler = _python_outputs(frames, numeric)
    assert len(c.steps) == len(py)
    assert np.array_equal(c.steps, [s for s, _ in py]), f"{case}: the samples differ"
    stepped = [i for i in range(len(py)) if py[i][1] is not None and (i == 0 or py[i][0] != py[i - 1][0])]
    assert stepped
    for name, got, want in (("flags", c.flags, [py[i][1].flags for i in stepped]),
                            ("row", c.row, [py[i][1].row for i in stepped]),
                            ("sample", c.sample, [py[i][1].sample for i in stepped]),
                            ("status", c.status & 0x0F, [py[i][1].status for i in stepped])):
        got = np.asarray(got)[stepped]
        assert np.array_equal(got, want), f"{case} {numeric}: {name} differ at {np.flatnonzero(got != want)[:5]}"
    powers = np.array([py[i][1].power for i in stepped], np.float32 if numeric == "float" else np.int32)
    assert (c.power[stepped].view(np.uint32) == powers.view(np.uint32)).all(), f"{case}: powers differ"
    # a nominal log stays quiet through all of it: no alarm after the warm-up, whatever the bus did
    assert not (np.asarray(c.flags)[stepped] & 0x0F).any(), f"{case}: an alarm on a nominal log"
    report = sampler.report()
    if "lost" in case and "second" not in case:
        assert report["missing_samples"] > 0 and report["restarts"] == 0, report
    if any(w in case for w in ("jump", "clock", "second lost", "anchor frame 1e6")):
        assert report["restarts"] >= 1, report
    if any(w in case for w in ("extended", "payload", "FD")):
        assert report["frames_ignored"], report


def test_detect_reports_what_the_bus_did_and_ends_on_a_far_future_frame(tmp_path, capsys):
    """One frame 1e6 s ahead in a candump log used to make detect close every empty period up to it."""
    lines = (DC / "nominal.log").read_text().splitlines()
    lines[2000] = "(1000010.000000) can0 110#0000"  # an anchor frame: restarts there, and again after
    path = tmp_path / "far.log"
    path.write_text("\n".join(lines) + "\n")
    assert main(["detect", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["alarm"] is False and summary["restarts"] == 2, summary


def test_an_input_error_crosses_a_process_boundary_whole():
    """A worker's InputError used to break localize's process pool (BrokenProcessPool)."""
    import pickle

    from toolchain.errors import InputError, NumericalError
    for cls in (InputError, NumericalError):
        err = pickle.loads(pickle.dumps(cls("log.csv", "no excitation", "line 3")))
        assert type(err) is cls and err.line() == "log.csv:line 3: no excitation"


def test_numerical_errors_raised_with_no_source_are_one_line(monkeypatch):
    """Two call sites built NumericalError with the message alone: a TypeError traceback instead."""
    import numpy as np

    from toolchain.detectors.kalman import step_signature
    from toolchain.errors import NumericalError
    from toolchain.sim import plant
    from toolchain.sim.testbed import TestbedProfile
    from toolchain.system import load_system

    class Deaf:  # a filter whose residual no input reaches
        dof = 1
        A, B, C, D = np.eye(1) * 0.5, np.zeros((1, 1)), np.ones((1, 1)), np.zeros((1, 1))
        Sigma = np.ones((1, 1))

        def residuals(self, u, y):
            return np.zeros_like(y)

    with pytest.raises(NumericalError, match="^input 0 does not reach the residual"):
        step_signature(Deaf(), 0, 10)
    monkeypatch.setattr(plant, "MAX_MODAL_CONDITION", 0.0)  # any plant now counts as ill-conditioned
    params = TestbedProfile.from_system(load_system("dc_motor")).motor
    with pytest.raises(NumericalError, match="^the motor parameters give a plant whose modes"):
        plant.modal_form(params)


# --- filesystem faults: one line, nothing left behind ----------------------------------------

def _tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_an_output_under_a_file_is_one_line_and_leaves_nothing(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    before = _tree(tmp_path)
    err = _fail(["codegen", "-o", str(tmp_path / "afile" / "c")], capsys)
    assert "cannot write" in err and "afile" in err
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("fault", ["ENOSPC", "EROFS"])
def test_a_full_or_read_only_disk_mid_codegen_leaves_no_file_and_no_folder(tmp_path, capsys, monkeypatch, fault):
    """codegen used to leave an empty folder, and an OSError traceback, when a write failed."""
    import errno
    import os
    real_write = Path.write_bytes
    calls = []

    def failing_write(self, data):
        calls.append(self)
        if len(calls) == 2:  # the second of the three files
            raise OSError(getattr(errno, fault), os.strerror(getattr(errno, fault)), str(self))
        return real_write(self, data)

    monkeypatch.setattr(Path, "write_bytes", failing_write)
    err = _fail(["codegen", "-o", str(tmp_path / "new" / "avr")], capsys)
    assert os.strerror(getattr(errno, fault)) in err
    assert _tree(tmp_path) == []


def test_a_failing_rename_leaves_no_temporary(tmp_path, capsys, monkeypatch):
    import os

    def no_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", no_replace)
    out = tmp_path / "n.csv"
    err = _fail(["simulate", "--scenario", "nominal", "--duration", "2", "-o", str(out)], capsys)
    assert "No space left on device" in err and str(out) in err
    assert _tree(tmp_path) == []


def test_detect_into_a_closed_pipe_ends_quietly(tmp_path):
    """`idtool detect LOG | head -1` used to end with a BrokenPipeError traceback."""
    import sys
    log = tmp_path / "s3.csv"
    assert main(["simulate", "--scenario", "S3", "-o", str(log)]) == 0
    proc = subprocess.run(f"{sys.executable} -m toolchain detect {log} | head -1", shell=True, cwd=REPO,
                          capture_output=True, text=True, executable="/bin/bash")
    assert proc.stdout.count("\n") == 1 and "alarm" in proc.stdout, proc.stdout
    assert proc.stderr == "", proc.stderr


# --- hand-edited or mixed artifacts: refused on read, naming the artifact and the key -----------

def _set(path: list, value):
    def edit(data):
        for key in path[:-1]:
            data = data[key]
        if value is KeyError:
            del data[path[-1]]
        else:
            data[path[-1]] = value
    return edit


ARTIFACT_EDITS = {
    "controller threshold -1": ("calibration", _set(["detectors", "controller", "threshold", "g"], -1.0),
                                "detectors.controller.threshold.g", "must be > 0"),
    "controller threshold 0": ("calibration", _set(["detectors", "controller", "threshold", "g"], 0.0),
                               "detectors.controller.threshold.g", "must be > 0"),
    "threshold 1e300": ("calibration", _set(["detectors", "speed", "threshold", "g"], 1e300),
                        "detectors.speed.threshold.g", "must be > 0 and <= "),
    "adaptive threshold negative at c0": ("calibration", _set(["detectors", "current", "threshold", "b"], -1e6),
                                          "detectors.current.threshold.b", "must be positive"),
    "unstable A in the calibration": ("calibration", _set(["detectors", "speed", "A"], [[1.5, 0.0], [0.0, 0.5]]),
                                      "detectors.speed.A", "is not the model's A"),
    "unstable A in the model": ("model", _set(["models", "speed", "A"], [[1.5, 0.0], [0.0, 0.5]]),
                                "detectors.speed.A", "model.json changed since calibrate", "calibration"),
    "unstable context model": ("model", _set(["models", "current", "A"], [[1.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]]),
                               "models.current.A", "the context model must be stable"),
    "unstable filter": ("calibration", _set(["detectors", "controller", "K"], [[-40.0]]),
                        "detectors.controller.K", "is not P C' Sigma^-1"),
    "NaN in Sigma_inv": ("calibration", _set(["detectors", "speed", "Sigma_inv"], [[float("nan")]]),
                         "detectors.speed.Sigma_inv", "not finite"),
    "NaN in the model's A": ("model", _set(["models", "speed", "A"], [[float("nan"), 0.0], [0.0, 0.5]]),
                             "models.speed.A", "not finite"),
    "K of the wrong shape": ("calibration", _set(["detectors", "speed", "K"], [[0.1, 0.2, 0.3]]),
                             "detectors.speed.K", "expected shape 2 x 1"),
    "window 1e6": ("calibration", _set(["detectors", "armature", "window"], 1000000),
                   "detectors.armature.window", "must be 1 to 255"),
    "hold beyond the ECU's age counter": ("calibration", _set(["detectors", "speed", "estimation", "schedule", "hold"],
                                                              70000),
                                          "detectors.speed.estimation.schedule.hold", "must be 0 to 65534"),
    "a missing key": ("calibration", _set(["detectors", "speed", "K"], KeyError), "detectors.speed.K", "missing"),
    "a list for an object": ("calibration", _set(["detectors", "speed", "threshold"], [23.9]),
                             "detectors.speed.threshold", "expected an object, got a list"),
    "models as a list": ("model", _set(["models"], []), "models", "expected an object, got a list"),
    "a pattern of the wrong length": ("localization", _set(["rows", 0, "pattern"], [1, 0]), "rows[0].pattern",
                                      "must be 5 bits"),
    "40000 rows": ("localization", lambda d: d.__setitem__("rows", d["rows"] * 5000), "rows", "at most 32767"),
    "pfa 0": ("calibration", _set(["pfa"], 0.0), "pfa", "must be > 0"),
}


@pytest.mark.parametrize("case", list(ARTIFACT_EDITS))
def test_a_hand_edited_artifact_is_refused_naming_the_key(case, tmp_path, capsys):
    what, edit, place, problem, *named = ARTIFACT_EDITS[case]
    art = _artifacts_of(tmp_path, "dc_motor")
    data = json.loads(art[what].read_text())
    edit(data)
    art[what].write_text(json.dumps(data))
    _rechained(art)  # the hashes agree: the schema itself must catch the edit
    err = _fail(["codegen", "-o", str(tmp_path / "c"), *[a for k, v in art.items() for a in (f"--{k}", str(v))]],
                capsys)
    assert f"{(named or [what])[0]}.json:{place}: " in err and problem in err, err
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("stale, made_from, key", [("calibration", "model", "source.model_sha256"),
                                                   ("localization", "calibration", "source.calibration_sha256")])
def test_an_artifact_of_another_run_is_refused(stale, made_from, key, tmp_path, capsys):
    art = _artifacts_of(tmp_path, "dc_motor")
    data = json.loads(art[made_from].read_text())
    data["idtool_version"] = "another run"
    art[made_from].write_text(json.dumps(data))
    err = _fail(["codegen", "-o", str(tmp_path / "c"), *[a for k, v in art.items() for a in (f"--{k}", str(v))]],
                capsys)
    assert f"{stale}.json:{key}: " in err and f"made from another {made_from}.json" in err, err


def test_a_source_log_edited_after_calibrate_is_refused_where_it_is_read(tmp_path, capsys):
    """It used to change the C (the jump limit 104 -> 792 rpm) under the same banner hashes. The
    C now comes from the artifacts alone (ids_ranges), so the edit cannot reach it; a stage that
    reads the log again (assess: the context in it) refuses it."""
    art = _artifacts_of(tmp_path, "dc_motor")
    log = tmp_path / "nominal.csv"
    shutil.copy(DC / "nominal.csv", log)
    with log.open("a") as f:
        f.write(f"{10 ** 6}," + ",".join(["0"] * (len(log.read_text().splitlines()[0].split(",")) - 1)) + "\n")
    cal = json.loads(art["calibration"].read_text())
    cal["source"]["nominal"][0]["path"] = str(log)
    art["calibration"].write_text(json.dumps(cal))
    _rechained(art)
    assert main(["codegen", "-o", str(tmp_path / "c"), *[a for k, v in art.items() for a in (f"--{k}", str(v))]]) == 0
    config = (tmp_path / "c" / "ids_config.h").read_text()
    assert config.split("\n", 1)[1] == (REPO / "generated" / "avr" / "ids_config.h").read_text().split("\n", 1)[1]
    err = _fail(["assess", "--calibration", str(art["calibration"]), "--model", str(art["model"]),
                 "-o", str(tmp_path / "assessment.json")], capsys)
    assert "calibration.json:source.nominal[0].sha256: " in err and "changed since calibrate" in err, err


def test_more_rows_than_an_int8_localize_right_in_python_and_c(tmp_path):
    """154 rows: out.row was an int8_t, so row 136 came out as -120."""
    import numpy as np

    from toolchain.codegen import harness as ids_c
    art = _artifacts_of(tmp_path, "dc_motor")
    loc = json.loads(art["localization"].read_text())
    real = loc["rows"] + loc["fallback_rows"]
    taken = {tuple(r["pattern"]) for r in real}
    others = [[(b >> i) & 1 for i in range(5)] for b in range(32) if tuple((b >> i) & 1 for i in range(5)) not in taken]
    filler = [dict(real[0], pattern=others[i % len(others)], attack=f"filler {i}") for i in range(136)]
    loc["rows"] = filler + loc["rows"]
    loc["fallback_rows"] = loc["fallback_rows"] + filler[:154 - len(loc["rows"]) - len(loc["fallback_rows"])]
    art["localization"].write_text(json.dumps(loc))
    _rechained(art)
    out = tmp_path / "c"
    assert main(["codegen", "--target", "host", "-o", str(out), *[a for k, v in art.items() for a in (f"--{k}", str(v))]]) == 0
    assert "typedef int16_t ids_row_t;" in (out / "ids.h").read_text()
    exe = ids_c.build_host(out, out)
    from toolchain.runtime import IdsRuntime
    from toolchain.sim import sampled, scenario, simulate
    from toolchain.system import load_system
    system = load_system("dc_motor")
    run = sampled(simulate(system, scenario("S3", 20.0, system=system), 20.0, 3))
    ids = IdsRuntime(system, art["calibration"], art["model"], art["localization"], "float")
    values = run.samples[list(system.signals)].to_numpy(float).astype(np.float32)
    py_rows = [ids.ref.step(v).row for v in values]
    c = ids_c.run_host(exe, ids_c.step_records(values), 4)
    assert list(c.row) == py_rows
    assert max(py_rows) >= 136, sorted(set(py_rows))


# --- bombs and endless lines: every reader bounds what it holds (toolchain/bounded.py) ---------

def _compressed(path: Path, head: bytes, block: bytes, times: int) -> Path:
    """`head`, then `block` `times` times, compressed by the path's suffix."""
    import bz2
    import gzip
    import lzma
    opener = {".gz": gzip.open, ".bz2": bz2.open, ".xz": lzma.open}[path.suffix]
    with opener(path, "wb") as fh:
        fh.write(head)
        for _ in range(times):
            fh.write(block)
    return path


_HEAD = (DC / "nominal.log").read_bytes()[:20_000].rsplit(b"\n", 1)[0] + b"\n"  # valid lines in front
_FRAME = (DC / "nominal.log").read_bytes().split(b"\n", 1)[0] + b"\n"
BOMBS = {  # name: (file, head, block, times, what the refusal says); each just past its bound (the bench: 2 GiB)
    "NUL bytes without a newline, gzipped": ("nul.log.gz", b"", b"\0" * (1 << 20), 4, "a line longer than"),
    "valid lines, then NUL bytes": ("head.log.gz", _HEAD, b"\0" * (1 << 20), 4, "a line longer than"),
    "gigabytes of newlines, gzipped": ("nl.log.gz", b"", b"\n" * (1 << 20), 2, "blank lines in a row"),
    "newlines in an ASC, gzipped": ("nl.asc.gz", b"", b"\n" * (1 << 20), 2, "blank lines in a row"),
    "newlines in a CSV, bzip2": ("nl.csv.bz2", b"", b"\n" * (1 << 20), 2, "blank lines in a row"),
    "NUL bytes, xz": ("nul.log.xz", b"", b"\0" * (1 << 20), 4, "a line longer than"),
    "one frame repeated, gzipped": ("same.log.gz", b"", _FRAME * 20_000, 12, "decompression bomb"),
}


@pytest.mark.parametrize(("case", "command"), [(case, command) for case in BOMBS for command in ("decode", "detect", "init")
                                               if not (command == "init" and ".csv" in BOMBS[case][0])])  # init: CAN logs
def test_a_bomb_is_refused_in_one_line_by_every_reader(case, command, tmp_path, capsys):
    name, head, block, times, says = BOMBS[case]
    bomb = _compressed(tmp_path / name, head, block, times)
    argv = {"decode": ["decode", str(bomb), "-o", str(tmp_path / "out.csv")],
            "detect": ["detect", str(bomb)],
            "init": ["init", "--dbc", str(DC / "dc_motor.dbc"), str(bomb), "-o", str(tmp_path / "d.toml")]}[command]
    err = _fail(argv, capsys)
    assert says in err and str(bomb) in err, err
    assert not (tmp_path / "out.csv").exists() and not (tmp_path / "d.toml").exists()


def test_an_endless_line_and_a_directory_are_refused_by_name(tmp_path, capsys):
    endless = tmp_path / "endless.log"
    endless.write_bytes(_HEAD + b"x" * (3 << 20))
    assert "a line longer than" in _fail(["decode", str(endless)], capsys)
    folder = tmp_path / "folder.log"
    folder.mkdir()
    for argv in (["decode", str(folder)], ["detect", str(folder)], ["identify", str(folder), "-o", str(tmp_path / "m.json")]):
        assert "is a directory, not a log file" in _fail(argv, capsys), argv


def test_a_corrupt_compressed_asc_says_what_the_decompressor_said(tmp_path, capsys):
    bad = tmp_path / "bad.asc.gz"
    bad.write_bytes(b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03" + b"\xff" * 64)
    err = _fail(["decode", str(bad)], capsys)
    assert "cannot decompress: " in err and not err.endswith("cannot decompress:"), err


# --- concurrent runs: an output folder is one run's at a time (artifacts.folder_lock) -----------

def test_a_second_run_into_a_folder_in_use_is_refused_naming_the_holder(tmp_path, capsys):
    import subprocess
    import sys
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from toolchain.artifacts import folder_lock\n"
                               f"with folder_lock({str(out)!r}):\n    print('held', flush=True); sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout.readline().strip() == "held"
        for argv in (["calibrate", "--pfa", "1e-6", "-o", str(out / "calibration.json")], ["codegen", "-o", str(out / "avr")],
                     ["pipeline", "--out", str(out)]):
            err = _fail(argv, capsys)
            assert f"{out}: in use by pid {holder.pid}" in err, err
        assert sorted(p.name for p in out.iterdir()) == [".idtool.lock"]  # nothing of the refused runs
    finally:
        holder.communicate("")
    assert not out.joinpath(".idtool.lock").exists() and holder.returncode == 0
    assert main(["codegen", "-o", str(out / "avr")]) == 0  # free again
    assert not out.joinpath(".idtool.lock").exists()


# --- arguments: finite, in range, sized against memory, and never a quiet no-op ---------------

_ATTACK_FILE = "point,signal,t_s,offset\nsensor_output,speed,0,0.5\nsensor_output,speed,0.05,0.5\n"


@pytest.mark.parametrize(("args", "says"), [
    (["--duration", "1e9"], "beyond half the memory free"),
    (["--duration", "nan"], "a finite number is needed"),
    (["--duration", "inf"], "a finite number is needed"),
    (["--duration", "-5"], "must be above 0"),
    (["--magnitude", "nan"], "a finite number is needed"),
    (["--seed", "-1"], "must be from 0"),
    (["--attack-window", "40", "50"], "outside the run"),
    (["--attack-window", "20", "10"], "the stop must come after the start"),
    (["--attack-start", "nan", "--attack-file", "ATTACK"], "a finite number is needed"),
    (["--attack-start", "-100", "--attack-file", "ATTACK"], "must be at least 0"),
    (["--attack-start", "1e300", "--attack-file", "ATTACK"], "outside the run"),
    (["--attack-file", "LATIN1"], "not UTF-8 text"),
])
def test_simulate_refuses_an_argument_that_cannot_give_what_it_asks(args, says, tmp_path, capsys):
    (tmp_path / "attack.csv").write_text(_ATTACK_FILE)
    (tmp_path / "latin1.csv").write_bytes(_ATTACK_FILE.replace("0.5", "0,5\xe9").encode("latin-1"))
    args = [{"ATTACK": str(tmp_path / "attack.csv"), "LATIN1": str(tmp_path / "latin1.csv")}.get(a, a) for a in args]
    err = _fail(["simulate", "--scenario", "S2", *args, "-o", str(tmp_path / "run.csv")], capsys)
    assert says in err, err
    assert not (tmp_path / "run.csv").exists()


@pytest.mark.parametrize(("argv", "says"), [
    (["localize", "--runs", "0"], "--runs"), (["localize", "--jobs", "0"], "--jobs"),
    (["calibrate", "--pfa", "nan"], "a finite number"), (["calibrate", "--pfa", "0"], "must be above 0"),
    (["pipeline", "--pfa", "2"], "must be at most 0.5"), (["assess", "--horizon", "inf"], "a finite number"),
    (["replay", "x.log", "--speed", "-1"], "must be at least 0"),
])
def test_every_numeric_argument_is_checked_before_anything_runs(argv, says, capsys):
    assert says in _fail(argv, capsys)


def test_a_loop_that_reads_its_own_output_is_refused_by_name(tmp_path, capsys):
    path = _system_copy(tmp_path, {'[loops.speed]\nkind = "plant"\ninputs = ["pwm"]':
                                   '[loops.speed]\nkind = "plant"\ninputs = ["pwm", "speed"]'})
    err = _fail(["check", "--system", str(path)], capsys)
    assert "loop 'speed' reads its own output 'speed'" in err, err


def test_a_detector_whose_dof_is_not_its_outputs_is_refused(tmp_path, capsys):
    data = json.loads((GEN / "calibration.json").read_text())
    data["detectors"]["speed"]["dof"] = 0
    bad = tmp_path / "calibration.json"
    bad.write_text(json.dumps(data))
    err = _fail(["codegen", "--calibration", str(bad), "-o", str(tmp_path / "c")], capsys)
    assert "dof" in err and "degrees of freedom" in err, err


def test_a_zlib_bomb_inside_a_blf_container_is_refused(tmp_path, capsys):
    """A BLF's log containers are zlib streams of their own: one that inflates to 256 MiB."""
    import zlib

    import can
    from can.io import blf
    path = tmp_path / "bomb.blf"
    with can.BLFWriter(str(path)) as writer:
        for k in range(20):
            writer.on_message_received(can.Message(timestamp=k * 0.05, arbitration_id=0x110, data=bytes(8),
                                                   is_extended_id=False))
    packed = zlib.compress(bytes(256 << 20), 9)
    body = blf.LOG_CONTAINER_STRUCT.pack(blf.ZLIB_DEFLATE, 256 << 20) + packed
    size = blf.OBJ_HEADER_BASE_STRUCT.size + len(body)
    with open(path, "ab") as fh:
        fh.write(blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", blf.OBJ_HEADER_BASE_STRUCT.size, 1, size, blf.LOG_CONTAINER)
                 + body + bytes(size % 4))
    err = _fail(["decode", str(path), "-o", str(tmp_path / "out.csv")], capsys)
    assert "zlib bomb" in err and str(path) in err, err
