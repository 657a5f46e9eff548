"""Reading logs: CSV and CAN logs of one run give equal tables; bad input is refused cleanly."""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from toolchain.cli import main
from toolchain.errors import InputError
from toolchain.logs import read_log
from toolchain.sim import write_outputs

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def s4_files(tmp_path_factory, run):
    """One masquerade run written as CSV, candump -L and Vector ASC."""
    folder = tmp_path_factory.mktemp("s4")
    paths = [folder / "s4.csv", folder / "s4.log", folder / "s4.asc"]
    write_outputs(run("S4"), paths)
    return paths


def test_csv_and_can_logs_of_one_run_load_into_equal_tables(s4_files, system):
    csv, log, asc = (read_log(p, system, keep_frames=True) for p in s4_files)
    signals = ["t", "setpoint", "speed", "pwm", "current"]
    for can_log in (log, asc):
        pd.testing.assert_frame_equal(can_log.samples, csv.samples[signals])
        assert can_log.frames is not None and len(can_log.frames) > 4 * len(can_log.samples)
    assert (s4_files[0].parent / "dc_motor.dbc").read_bytes() == system.dbc_path.read_bytes()


def test_open_loop_logs_have_no_setpoint_and_say_so(tmp_path, run, system):
    paths = [tmp_path / "ol.csv", tmp_path / "ol.log"]
    write_outputs(run("openloop"), paths)
    need = ["speed", "pwm", "current"]
    a, b = read_log(paths[0], system, require=need), read_log(paths[1], system, require=need)
    pd.testing.assert_frame_equal(a.samples[["t"] + need], b.samples)
    with pytest.raises(InputError, match="missing column 'setpoint'"):
        read_log(paths[0], system)
    with pytest.raises(InputError, match="no frames of signal 'setpoint'"):
        read_log(paths[1], system)


def test_duplicated_frames_stay_in_the_frame_table(s4_files, system):
    log = read_log(s4_files[1], system, keep_frames=True)
    counts = log.frames_per_sample()
    assert counts.speed.max() == 11 and counts.speed.min() == 1
    assert len(log.frames) == counts.to_numpy().sum()


def _csv_lines(s4_files) -> list[str]:
    return s4_files[0].read_text().splitlines()


def _edit_csv(s4_files, tmp_path, edit) -> Path:
    lines = _csv_lines(s4_files)
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


def _cell(line: str, col: int, value: str) -> str:
    cells = line.split(",")
    cells[col] = value
    return ",".join(cells)


CSV_CASES = {
    "missing column": (lambda lines: [lines[0].replace("speed", "velocity", 1)] + lines[1:], "line 1", "missing column 'speed'"),
    "empty cell": (lambda lines: lines[:5] + [_cell(lines[5], 2, "")] + lines[6:], "line 6", "column 'speed': empty cell"),
    "NaN cell": (lambda lines: lines[:5] + [_cell(lines[5], 3, "nan")] + lines[6:], "line 6",
                 "column 'pwm': not a finite number"),
    "non-numeric": (lambda lines: lines[:7] + [_cell(lines[7], 4, "1.2A")] + lines[8:], "line 8", "not a finite number: '1.2A'"),
    "time backwards": (lambda lines: lines[:9] + [lines[10], lines[9]] + lines[11:], "line 11", "time goes backwards"),
    "duplicated time": (lambda lines: lines[:9] + [lines[9], lines[9]] + lines[10:], "line 11", "duplicated time"),
    "non-uniform": (lambda lines: lines[:20] + lines[22:], "line 21", "non-uniform sampling"),
    "truncated": (lambda lines: lines[:30] + [lines[30][: len(lines[30]) // 3]], "line 31", "truncated file?"),
    "truncated in a required column": (lambda lines: lines[:30] + [lines[30][:8]], "line 31", "truncated file?"),
    "header only": (lambda lines: lines[:1], "line 2", "no data rows"),
    "empty": (lambda lines: [], None, "empty file"),
}


@pytest.mark.parametrize("case", list(CSV_CASES))
def test_bad_csv_gives_one_line_status_2_and_writes_nothing(case, s4_files, tmp_path, capsys):
    edit, place, problem = CSV_CASES[case]
    path = _edit_csv(s4_files, tmp_path, edit)
    if case == "empty":
        path.write_text("")
    out = tmp_path / "out.csv"
    status = main(["decode", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith(f"idtool: error: {path}:")
    if place:
        assert f"{path}:{place}:" in err
    assert problem in err
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


def _edit_log(s4_files, tmp_path, edit) -> Path:
    lines = s4_files[1].read_text().splitlines()
    path = tmp_path / "bad.log"
    path.write_text("\n".join(edit(lines)) + ("\n" if lines else ""))
    return path


def UNKNOWN_ID(lines: list[str]) -> list[str]:
    return lines[:12] + [re.sub(r" [0-9A-F]{3}#", " 7AB#", lines[12])] + lines[13:]


LOG_CASES = {
    "short frame": (lambda lines: lines[:8] + [re.sub(r"#(..)..", r"#\1", lines[8])] + lines[9:], "does not decode"),
    "garbage line": (lambda lines: lines[:20] + ["this is not candump"] + lines[21:], "line 21: not a candump frame"),
    "truncated": (lambda lines: lines[:40] + [lines[40][:9]], "line 41: not a candump frame"),
    "empty": (lambda lines: [], "no CAN data frames"),
    "sampling gap": (lambda lines: [x for x in lines if not (" 110#" in x and x.startswith("(2."))],
                     "more than the 10 missing samples a log may have"),
}


@pytest.mark.parametrize("case", list(LOG_CASES))
def test_bad_can_log_gives_one_line_status_2_and_writes_nothing(case, s4_files, tmp_path, capsys):
    edit, problem = LOG_CASES[case]
    path = _edit_log(s4_files, tmp_path, edit)
    out = tmp_path / "out.csv"
    status = main(["decode", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and err.startswith(f"idtool: error: {path}:")
    assert problem in err
    assert not out.exists()


def test_unknown_ids_are_skipped_and_counted_unless_strict(s4_files, tmp_path, system, capsys):
    """A DBC of only the monitored messages is the normal case: other ids are skipped, counted."""
    path = _edit_log(s4_files, tmp_path, UNKNOWN_ID)
    with pytest.raises(InputError, match="0x7AB is not in .*without --strict"):
        read_log(path, system, strict=True)
    log = read_log(path, system)
    assert log.skipped == {"unknown id": 1} and log.unknown_ids == [0x7AB]
    assert main(["decode", str(path)]) == 0
    assert "skipped: 1 frames (unknown id: 1 ids, 0x7AB)" in capsys.readouterr().out
    assert 0x7AB not in set(read_log(path, system, keep_frames=True).frames.can_id)
    assert len(log.samples) == len(read_log(s4_files[1], system).samples)


def test_unknown_format_and_missing_file(tmp_path, system):
    with pytest.raises(InputError, match="unknown log format '.xlsx'"):
        read_log(tmp_path / "x.xlsx", system)
    with pytest.raises(InputError, match="no such file"):
        read_log(tmp_path / "x.csv", system)


@pytest.mark.parametrize("compression", [".gz", ".bz2", ".xz"])
def test_a_compressed_log_reads_as_its_content(compression, tmp_path, system):
    import bz2
    import gzip
    import lzma
    opener = {".gz": gzip.open, ".bz2": bz2.open, ".xz": lzma.open}[compression]
    plain = REPO / "datasets" / "dc_motor" / "nominal.log"
    packed = tmp_path / f"nominal.log{compression}"
    with opener(packed, "wb") as fh:
        fh.write(plain.read_bytes())
    ours, theirs = read_log(packed, system), read_log(plain, system)
    assert ours.samples.equals(theirs.samples)
    csv_packed = tmp_path / f"nominal.csv{compression}"
    with opener(csv_packed, "wb") as fh:
        fh.write((REPO / "datasets" / "dc_motor" / "nominal.csv").read_bytes())
    assert read_log(csv_packed, system).samples.equals(read_log(REPO / "datasets" / "dc_motor" / "nominal.csv",
                                                                  system).samples)


def test_a_corrupt_compressed_log_is_one_line(tmp_path, capsys):
    bad = tmp_path / "nominal.log.gz"
    bad.write_bytes(b"\x1f\x8b\x08\x00garbage")
    assert main(["decode", str(bad)]) == 2
    err = capsys.readouterr().err
    # the place is where in the content it failed, the reason the decompressor's own
    assert err.startswith(f"idtool: error: {bad}:byte 0 of its content: cannot decompress: Compressed file ended")
    assert err.count("\n") == 1


def test_a_log_of_two_channels_needs_channel(tmp_path, capsys, system):
    lines = (REPO / "datasets" / "dc_motor" / "nominal.log").read_text().splitlines()
    other = [line.replace(" can0 ", " can1 ").replace("#", "#", 1) for line in lines[:200]]
    path = tmp_path / "two.log"
    path.write_text("\n".join(sorted(lines + other, key=lambda x: float(x[1:x.index(")")]))) + "\n")
    assert main(["decode", str(path)]) == 2
    assert "holds 2 channels (can0, can1): choose the system's bus with --channel" in capsys.readouterr().err
    assert main(["decode", str(path), "--channel", "can2"]) == 2
    assert "no channel 'can2'" in capsys.readouterr().err
    log = read_log(path, system, channel="can0")
    assert log.samples.equals(read_log(REPO / "datasets" / "dc_motor" / "nominal.log", system).samples)
    assert log.skipped["other channels"] == 200


def test_identify_and_codegen_take_the_channel_of_a_two_channel_log(tmp_path, capsys):
    """identify reads the chosen channel; calibrate records it with each log, and the stages
    that read the calibration's logs again (localize, assess, the report) read them on it."""
    import hashlib
    import json

    from toolchain.detectors.artifact import calibration_logs
    lines = (REPO / "datasets" / "dc_motor" / "nominal.log").read_text().splitlines()
    noise = [line.replace(" can0 ", " can1 ") for line in lines[::3]]
    path = tmp_path / "two.log"
    path.write_text("\n".join(sorted(lines + noise, key=lambda x: float(x[1:x.index(")")]))) + "\n")
    assert main(["identify", str(path), "-o", str(tmp_path / "model.json")]) == 2
    assert "--channel" in capsys.readouterr().err
    assert main(["identify", str(path), "--channel", "can0", "-o", str(tmp_path / "model.json")]) == 0
    assert main(["identify", str(REPO / "datasets" / "dc_motor" / "nominal.log"), "-o", str(tmp_path / "ref.json")]) == 0
    ours, ref = (json.loads((tmp_path / f).read_text()) for f in ("model.json", "ref.json"))
    assert ours["models"] == ref["models"]
    cal = {"source": {"nominal": [{"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                                   "channel": "can0"}]}}
    assert calibration_logs(tmp_path / "calibration.json", cal, "the test")["nominal"] == [(path, "can0")]


# --- the bounds every reader holds (toolchain/bounded.py), at any place a read ends ------------

@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=st.lists(st.tuples(st.integers(0, 90), st.sampled_from([b"x", b" ", b"\r", b"\t"])), max_size=40),
       reads=st.lists(st.integers(1, 200), min_size=1), blank_limit=st.integers(2, 6))
def test_a_line_or_a_run_of_blank_lines_past_its_bound_is_refused_wherever_the_reads_end(
        tmp_path, monkeypatch, lines, reads, blank_limit):
    """Lines of these lengths and bytes (blank: empty or white space only), read in these
    sizes: refused exactly when a line is longer than the bound or more blank lines than the
    bound come in a row; else the content passes unchanged."""
    from toolchain import bounded
    monkeypatch.setattr(bounded, "MAX_LINE_BYTES", 64)
    monkeypatch.setattr(bounded, "MAX_BLANK_LINES", blank_limit)
    content = b"".join(byte * n + b"\n" for n, byte in lines)
    path = tmp_path / "lines.log"
    path.write_bytes(content)
    run, longest_run = 0, 0
    for n, byte in lines:
        run = run + 1 if n == 0 or byte != b"x" else 0
        longest_run = max(longest_run, run)
    refused = max((n for n, _ in lines), default=0) > 64 or longest_run > blank_limit
    got, k = b"", 0
    raw = bounded.BoundedLog(path, lines=True)  # its reads end where the sizes say (no buffer between)
    try:
        while True:
            buffer = bytearray(reads[k % len(reads)])
            n = raw.readinto(buffer)
            if not n:
                break
            got += bytes(buffer[:n])
            k += 1
    except InputError as exc:
        assert refused, (lines, exc)
        return
    finally:
        raw.close()
    assert not refused and got == content, lines
