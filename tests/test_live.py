"""`idtool detect`, `monitor` and `replay`: the IDS (the reference of the generated C) over logs
and on a python-can virtual bus."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import threading
import time

import numpy as np
import pytest

from toolchain.cli import build_parser, main
from toolchain.runtime import FrameSampler
from toolchain.sim import scenario, simulate
from toolchain.system import load_system

from .conftest import REPO


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """S8 (external controller attack, 10 s to 20 s) and nominal, 30 s each, as CSV and CAN log."""
    out = tmp_path_factory.mktemp("live")
    for name, seed in (("S8", 2), ("nominal", 3)):
        assert main(["simulate", "--scenario", name, "--duration", "30", "--seed", str(seed),
                     "-o", str(out / f"{name}.csv"), "-o", str(out / f"{name}.log")]) == 0
    return out


def _json_lines(capsys) -> list[dict]:
    return [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]


def test_detect_finds_and_localizes_the_external_controller_attack(logs, capsys):
    assert main(["detect", str(logs / "S8.log"), "--json"]) == 0
    lines = _json_lines(capsys)
    summary, events = lines[-1], lines[:-1]
    assert summary["alarm"] is True and summary["samples"] == 600
    assert 10.0 <= summary["first_alarm_t"] <= 10.0 + 3 * 0.05  # the attack starts at 10 s
    assert summary["localized"]["target"] == "controller" and "external" in summary["localized"]["class"]
    residual = [e for e in events if e["kind"] != "timing"]
    assert residual and all(e["residuals"] == ["r_controller"] for e in residual)
    timing = [e for e in events if e["kind"] == "timing"]  # the injected command frames themselves
    assert timing and timing[0]["residuals"] == ["timing:pwm:extra"] and timing[0]["target"] == "controller"
    assert summary["timing_alarms"] == len(timing)
    # the pattern alone is ambiguous (S8, S10, S12: external or internal); the injected frames say which
    assert residual[0]["attack"] == "controller/external (frame timing)"
    assert residual[0]["candidates"] == [["controller", "external"]]
    assert all(10.0 <= e["t"] <= 22.0 for e in events)  # nothing outside the attack and its aftermath


def test_detect_is_quiet_on_nominal_logs_and_the_csv_agrees_with_the_can_log(logs, capsys):
    assert main(["detect", str(logs / "nominal.log"), "--json"]) == 0
    assert _json_lines(capsys)[-1]["alarm"] is False
    assert main(["detect", str(logs / "S8.csv"), "--json"]) == 0
    from_csv = _json_lines(capsys)[-1]
    assert main(["detect", str(logs / "S8.log"), "--json"]) == 0
    from_log = _json_lines(capsys)[-1]
    assert abs(from_csv["first_alarm_t"] - from_log["first_alarm_t"]) < 0.05 / 2
    # a CSV has no frames: the same residual alarms, without the timing ones
    assert from_csv["alarms"] == from_log["alarms"] - from_log["timing_alarms"] and from_csv["timing_alarms"] == 0
    assert from_csv["localized"]["target"] == from_log["localized"]["target"] == "controller"


def test_fixed_point_ids_detects_the_same(logs, capsys):
    assert main(["detect", str(logs / "S8.log"), "--json", "--numeric", "fixed"]) == 0
    fixed = _json_lines(capsys)[-1]
    assert main(["detect", str(logs / "S8.log"), "--json"]) == 0
    assert fixed == _json_lines(capsys)[-1]


def test_detect_and_codegen_run_from_an_empty_folder_on_the_committed_artifacts(logs, tmp_path, monkeypatch, capsys):
    """A gateway carries the artifacts, not the training logs: what the IDS needs of them (jump
    limits, fixed-point units) is in calibration.json's ids_ranges. The IDS built in a folder
    holding only the artifacts and the log it judges is the committed one, bit for bit."""
    artifacts = []
    for name in ("model", "calibration", "localization"):
        shutil.copy(REPO / "generated" / f"{name}.json", tmp_path / f"{name}.json")
        artifacts += [f"--{name}", f"{name}.json"]
    shutil.copy(logs / "S8.log", tmp_path / "S8.log")
    assert main(["detect", str(logs / "S8.log"), "--json", "--numeric", "fixed"]) == 0
    in_repo = _json_lines(capsys)
    monkeypatch.chdir(tmp_path)
    assert main(["detect", "S8.log", "--json", "--numeric", "fixed", *artifacts]) == 0
    assert _json_lines(capsys) == in_repo and in_repo[-1]["alarm"] is True
    assert main(["codegen", "--target", "avr", "--numeric", "fixed", *artifacts, "-o", "c"]) == 0
    for name in ("ids.c", "ids.h", "ids_config.h", "ids_arith.h"):
        body = (tmp_path / "c" / name).read_text().split("\n", 1)[1]  # past the header naming the inputs' paths
        assert body == (REPO / "generated" / "avr-fixed" / name).read_text().split("\n", 1)[1], name


def test_a_calibration_without_the_ids_ranges_is_refused_saying_to_calibrate_again(tmp_path, capsys):
    cal = json.loads((REPO / "generated" / "calibration.json").read_text())
    del cal["ids_ranges"]
    (tmp_path / "calibration.json").write_text(json.dumps(cal))
    assert main(["codegen", "--target", "host", "--calibration", str(tmp_path / "calibration.json"),
                 "--localization", "none", "-o", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "ids_ranges" in err and "calibrate` again" in err and "Traceback" not in err


def test_frame_sampler_forms_the_log_readers_samples():
    """The streaming sampler (what the ECU does) against frames_to_samples, masquerade included."""
    system = load_system("dc_motor")
    result = simulate(system, scenario("S4", 12.0), 12.0, 5)
    from toolchain.sim import sampled
    log = sampled(result)
    want = log.samples
    sampler = FrameSampler(system)
    got = []
    for f in result.frames:
        got += sampler.on_frame(f.can_id, f.data, f.t_us / 1e6)
    got += sampler.flush()
    got_t = np.array([s.t for s in got])
    got_v = np.array([[s.values[n] for n in system.signals] for s in got])
    t0 = want.index[0]
    k = np.array([s.index for s in got])
    assert not any(s.restart for s in got) and sampler.report()["missing_samples"] == 0
    assert k[0] == t0 and len(got) == len(want)
    names = list(system.signals)
    marked = np.where(log.missing[names].to_numpy(), np.nan, want[names].to_numpy())  # what the reader holds
    assert np.array_equal(got_v, marked, equal_nan=True)
    assert np.allclose(got_t - got_t[0], want["t"].to_numpy() - want["t"].iloc[0])


def test_monitor_detects_a_log_replayed_onto_a_virtual_bus(logs):
    """replay (as fast as possible, timestamps preserved) and monitor share a python-can virtual
    channel: the live IDS reports what detect reports on the log."""
    parser = build_parser()
    mon = parser.parse_args(["monitor", "--interface", "virtual", "--channel", "idtool-test", "--idle-timeout", "1.5",
                             "--json"])
    rep = parser.parse_args(["replay", str(logs / "S8.log"), "--interface", "virtual", "--channel", "idtool-test",
                             "--speed", "0"])
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        thread = threading.Thread(target=mon.run, args=(mon,))
        thread.start()
        time.sleep(0.5)  # the monitor's bus is open before the first frame is sent
        assert rep.run(rep) == 0
        thread.join(timeout=60)
    assert not thread.is_alive()
    lines = [json.loads(x) for x in out.getvalue().splitlines() if x.startswith("{")]
    summary = lines[-1]
    assert summary["alarm"] is True and summary["samples"] == 600
    assert summary["localized"]["target"] == "controller" and "external" in summary["localized"]["class"]
    assert 10.0 <= summary["first_alarm_t"] <= 10.15


def test_bad_input_is_one_line_and_exit_2(logs, tmp_path, capsys):
    other = tmp_path / "other.log"
    other.write_text("(0.000000) can0 7FF#0102\n(0.010000) can0 7FF#0102\n")
    assert main(["detect", str(other)]) == 2
    assert main(["detect", str(logs / "S8.log"), "--localization", str(tmp_path / "none.json")]) == 2
    assert main(["monitor", "--interface", "socketcan", "--channel", "no-such-can", "--duration", "0.1"]) == 2
    assert main(["replay", str(logs / "S8.log"), "--interface", "virtual", "--channel", "x", "--speed", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(e.startswith("idtool: error: ") for e in err), err
    assert "idtool localize" in err[1]


def test_the_decode_cache_stays_bounded_under_a_flood_of_payloads():
    """A flood of random payloads on a monitored id grew the cache without bound (365,644
    entries, RSS 191 -> 318 MB in 90 s); it holds DECODE_CACHE_SIZE now."""
    import random

    from toolchain.can_codec import DECODE_CACHE_SIZE, SignalCodec
    codec = SignalCodec(load_system("dc_motor"))
    rng = random.Random(1)
    key = codec.signal_key("speed")
    for _ in range(3 * DECODE_CACHE_SIZE):
        codec.decode(key, rng.randbytes(2))
    assert len(codec._decode_cache) <= DECODE_CACHE_SIZE


def test_a_closed_bus_ends_monitor_with_its_error_and_summary(logs, monkeypatch, capsys):
    """CanOperationError used to escape with a traceback and no summary."""
    import can

    from toolchain.canlog import read_frames
    from toolchain.commands import monitor as monitor_command

    class ClosingBus(can.BusABC):
        def __init__(self, frames):
            super().__init__(channel="test")
            self.frames = iter(frames)

        def _recv_internal(self, timeout):
            try:
                t, key, data = next(self.frames)
            except StopIteration:
                raise can.CanOperationError("the bus went down") from None
            return can.Message(timestamp=t, arbitration_id=key, data=data), False

        def send(self, msg, timeout=None):
            pass

    table = read_frames(logs / "S8.log")
    frames = list(zip(table["t"].tolist(), table["can_id"].tolist(), table["data"].tolist()))
    monkeypatch.setattr(monitor_command, "open_bus", lambda *a, **k: ClosingBus(frames))
    assert main(["monitor", "--interface", "virtual", "--channel", "x"]) == 1
    out, err = capsys.readouterr()
    assert err.strip() == "idtool: error: --interface virtual channel 'x': the bus failed: the bus went down"
    assert "samples" in out.splitlines()[-1] and "Traceback" not in out + err
