"""Long logs in bounded memory: the reader parses candump -L as arrays and decodes payloads as
64-bit words. Both must give what the line-by-line parser and cantools give, frame for frame,
on any line and any payload; and the samples must not depend on where the blocks end
(tests/test_bus_timing.py checks that on jittered, drifting and lossy logs)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import toolchain.canlog as canlog
from tests.conftest import REPO
from toolchain.can_codec import SignalCodec
from toolchain.canlog import CANDUMP_L, candump_frame, candump_l_columns, read_frames
from toolchain.cli import main
from toolchain.logs import read_log, stream_can_log
from toolchain.system import load_system

REPO_LOG = REPO / "datasets" / "dc_motor" / "nominal.log"
# Signals of every layout cantools knows: both byte orders, signed and not, odd starts and
# lengths, a field across the whole payload, scaled and offset.
DBC = """VERSION ""
BU_: A
BO_ 256 Mixed: 8 A
 SG_ le_u12 : 3|12@1+ (0.5,-10) [-10|2037.5] "" A
 SG_ le_s7 : 17|7@1- (1,0) [-64|63] "" A
 SG_ be_u16 : 39|16@0+ (0.01,0) [0|655.35] "" A
 SG_ be_s11 : 50|11@0- (0.25,3) [-253|259] "" A
BO_ 2147484000 Wide: 8 A
 SG_ be_s56 : 7|56@0- (1,0) [0|0] "" A
 SG_ le_u1 : 63|1@1+ (1,0) [0|1] "" A
"""
SYSTEM = """
name = "layouts"
sample_time = 0.01
dbc = "{dbc}"
[signals.le_u12]
can_id = 0x100
dbc_signal = "le_u12"
[signals.le_s7]
can_id = 0x100
dbc_signal = "le_s7"
[signals.be_u16]
can_id = 0x100
dbc_signal = "be_u16"
[signals.be_s11]
can_id = 0x100
dbc_signal = "be_s11"
[signals.be_s56]
can_id = 0x160
dbc_signal = "be_s56"
[signals.le_u1]
can_id = 0x160
dbc_signal = "le_u1"
[roles]
plant_inputs = ["le_u12"]
plant_outputs = ["be_u16"]
[loops.plant]
kind = "plant"
inputs = ["le_u12"]
outputs = ["be_u16"]
[ecus]
"""


@pytest.fixture(scope="module")
def codec(tmp_path_factory):
    folder = tmp_path_factory.mktemp("layouts")
    (folder / "layouts.dbc").write_text(DBC)
    (folder / "system.toml").write_text(SYSTEM.format(dbc=folder / "layouts.dbc"))
    return SignalCodec(load_system(folder / "system.toml"))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=40))
def test_payloads_decode_as_words_to_the_values_cantools_gives(codec, payloads):
    for key in (0x100, 0x80000160):
        payload = np.frombuffer(b"".join(payloads), np.uint8).reshape(-1, 8)
        got = codec.decode_frames(key, payload, np.full(len(payloads), 8), np.zeros(len(payloads), bool))
        for i, data in enumerate(payloads):
            for name, value in codec.decode(key, data).items():
                assert got[name][i] == value, (name, data.hex())


HEX = "0123456789abcdefABCDEF"
PLAIN = re.compile(r"\(\d+\.\d{6}\) can0 ([0-7][0-9A-Fa-f]{2}|[01][0-9A-Fa-f]{7})#([0-9A-Fa-f]{2}){0,8}( [RT])? *$")
lines = st.builds(
    lambda t, digits, channel, ident, data, flag, blanks: (
        f"({t:.{digits}f}) {channel} {ident}#{data}{flag}{' ' * blanks}"),
    st.floats(0, 2e9, allow_nan=False), st.sampled_from([6, 6, 6, 3]), st.sampled_from(["can0", "can0", "vcan12"]),
    st.one_of(st.text(HEX, min_size=3, max_size=3), st.text(HEX, min_size=8, max_size=8), st.text(HEX, min_size=1, max_size=9)),
    st.one_of(st.text(HEX, max_size=16).filter(lambda s: len(s) % 2 == 0), st.text(HEX + "R#x", max_size=18)),
    st.sampled_from(["", "", " R", " T", "  R"]), st.integers(0, 3))


plain_lines = st.builds(
    lambda t, ident, data, flag, blanks: f"({t:.6f}) can0 {ident}#{data}{flag}{' ' * blanks}",
    st.floats(0, 2e9, allow_nan=False),
    st.one_of(st.integers(0, 0x7FF).map(lambda i: f"{i:03X}"), st.integers(0, 0x1FFFFFFF).map(lambda i: f"{i:08x}")),
    st.binary(max_size=8).map(bytes.hex), st.sampled_from(["", " R", " T"]), st.integers(0, 6))


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.lists(lines, min_size=1, max_size=30), st.lists(plain_lines, min_size=1, max_size=30)))
def test_candump_lines_parse_as_arrays_as_line_by_line(chunk):
    """Where the array parser takes a chunk, every frame is the line parser's; it takes every
    chunk of plain lines; where it does not (anything else), the line parser reads or refuses."""
    text = ("\n".join(chunk) + "\n").encode()
    columns = candump_l_columns(text)
    if all(PLAIN.match(line) for line in chunk):
        assert columns is not None, chunk
    if columns is None:
        return
    t, key, payload, length, channel = columns
    for i, line in enumerate(chunk):
        m = CANDUMP_L.match(line)
        assert m is not None, line
        frame = candump_frame("x.log", m, i + 1, {"error frames": 0, "remote frames": 0})
        assert frame is not None, line
        want_t, want_key, want_fd, want_data, _, want_channel = frame
        assert (t[i], key[i], payload[i, :length[i]].tobytes(), channel) == (want_t, want_key, want_data, want_channel)
        assert not want_fd and not payload[i, length[i]:].any()


def test_a_log_read_in_chunks_of_lines_is_the_log(tmp_path):
    """Chunks of lines end anywhere; a chunk the array parser refuses (a blank line, a remote
    frame) is read line by line; the frames are the same, numbered by their lines."""
    lines = REPO_LOG.read_text().splitlines()[:3000]
    lines[1000] = ""
    lines[2000] = lines[2000].split("#")[0] + "#R"
    path = tmp_path / "mixed.log"
    path.write_text("\n".join(lines) + "\n")
    whole = read_frames(path)
    small = canlog.CHUNK_BYTES
    try:
        canlog.CHUNK_BYTES = 301
        chunked = read_frames(path)
    finally:
        canlog.CHUNK_BYTES = small
    assert whole.drop(columns="data").equals(chunked.drop(columns="data"))
    assert list(whole["data"]) == list(chunked["data"])
    assert len(whole) == 2998 and whole.attrs["skipped"] == {"remote frames": 1}
    assert whole["place"].iloc[1000] == "line 1002"


def test_decode_streams_what_read_log_reads(tmp_path, capsys):
    system = load_system("dc_motor")
    out = tmp_path / "samples.csv"
    assert main(["decode", str(REPO_LOG), "-o", str(out)]) == 0
    assert "2400 samples" in capsys.readouterr().out
    pieces = []
    got = stream_can_log(REPO_LOG, system, pieces.append, block_frames=333)
    whole = read_log(REPO_LOG, system)
    assert pd.concat(pieces).equals(whole.samples) and got.samples == len(whole.samples)
    assert out.read_text().splitlines()[0].startswith("t,") and len(out.read_text().splitlines()) == 2401

