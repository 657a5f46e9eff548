"""Real logs nobody here made (../shared/datasets/real): read them, or refuse them clearly.

Each test skips, with the path it looked for, where that folder is absent (a user's machine).
"""

from __future__ import annotations

import pytest

from tests.conftest import real_data
from toolchain.canlog import read_frames
from toolchain.errors import InputError
from toolchain.logs import read_log
from toolchain.system import load_system

MOTEC_SYSTEM = """
name = "motec_car"
sample_time = 0.02
dbc = "{dbc}"
[signals.speed]
can_id = 0xD1
dbc_signal = "SPEED"
[signals.throttle]
can_id = 0x140
dbc_signal = "THROTTLE"
[roles]
setpoint = "speed"
plant_inputs = ["throttle"]
plant_outputs = ["speed"]
[loops.plant]
kind = "plant"
inputs = ["throttle"]
outputs = ["speed"]
[ecus]
"""


def test_real_car_candump_log_decodes_onto_its_sample_grid(tmp_path):
    log_path = real_data("can", "motec", "can_sample.log")
    dbc = log_path.parent / "sample_can_spec.dbc"
    (tmp_path / "system.toml").write_text(MOTEC_SYSTEM.format(dbc=dbc))
    system = load_system(tmp_path / "system.toml")
    with pytest.raises(InputError, match="is not in sample_can_spec.dbc.*without --strict"):
        read_log(log_path, system, strict=True)
    log = read_log(log_path, system)
    assert log.skipped["unknown id"] > 0 and len(log.unknown_ids) > 1
    assert 4400 < len(log.samples) < 4600  # about 90 s at 20 ms
    assert log.samples.speed.between(0, 100).all()


def test_candump_t_style_text_is_read_through_cantools():
    frames = read_frames(real_data("can", "j1939", "normal.log"))
    assert len(frames) == 19957 and frames.t.iloc[-1] == pytest.approx(29.997509)
    assert frames.can_id.max() > 0x7FF  # extended J1939 ids


def test_benign_lower_case_log_with_trailing_blanks_is_read():
    frames = read_frames(real_data("can", "crysys", "S-1-1-benign.log"))
    assert len(frames) == 17935


def test_labelled_log_with_extra_columns_is_refused_at_its_first_line():
    path = real_data("can", "crysys", "S-1-1-malicious-CONST-msg-mod-0x410.log")
    with pytest.raises(InputError) as err:
        read_frames(path)
    assert err.value.place == "line 1" and "not a candump frame" in err.value.problem


def test_mf4_bus_log_of_two_channels_is_read_one_channel_at_a_time():
    path = real_data("can", "mf4", "css_2F6913DB.MF4")
    with pytest.raises(InputError, match="holds 2 channels .*--channel"):
        read_frames(path)
    per_channel = {c: read_frames(path, channel=c) for c in ("1", "2")}
    assert sum(len(f) for f in per_channel.values()) == 5588
    assert all(f.attrs["skipped"]["other channels"] == 5588 - len(f) for f in per_channel.values())


def test_real_motor_csv_with_a_console_banner_is_refused_clearly(system):
    path = real_data("dc-motor-stm32", "random_input_rsp.csv")
    with pytest.raises(InputError) as err:
        read_log(path, system)
    assert err.value.place == "line 1" and "missing column 't'" in err.value.problem


def test_real_motor_csv_reads_with_its_documented_column_mapping():
    path = real_data("dc-motor-stm32", "random_input_rsp.csv")
    log = read_log(path, load_system("stm32_motor"))
    assert len(log.samples) == 400
    assert log.samples.t.iloc[0] == pytest.approx(0.01)  # ".010000": the lost leading zero
    assert log.samples.voltage.between(10.0, 12.3).all()


def test_a_real_cars_bus_timing_is_sampled_alike_by_the_reader_and_the_ecus_sampler(tmp_path):
    """The motec car's own ECU clocks and jitter: the batch reader and FrameSampler (which the
    generated ids_on_frame matches frame for frame, tests/test_bus_timing.py) form the same
    samples, the same lost frames, from its 82,558 frames."""
    import numpy as np

    from toolchain.can_codec import frame_key
    from toolchain.runtime import FrameSampler
    log_path = real_data("can", "motec", "can_sample.log")
    (tmp_path / "system.toml").write_text(MOTEC_SYSTEM.format(dbc=log_path.parent / "sample_can_spec.dbc"))
    system = load_system(tmp_path / "system.toml")
    log = read_log(log_path, system)
    frames = read_frames(log_path)
    sampler = FrameSampler(system)
    samples = []
    for key, data, t, fd in zip([frame_key(int(i), bool(e)) for i, e in zip(frames["can_id"], frames["extended"])],
                                frames["data"], frames["t"], frames["fd"]):
        samples += sampler.on_frame(key, bytes(data), float(t), bool(fd))
    samples += sampler.flush()
    names = list(system.signals)
    ours = np.array([[s.values[n] for n in names] for s in samples])
    marked = np.where(log.missing[names].to_numpy(), np.nan, log.samples[names].to_numpy(float))
    n = len(marked)
    assert len(ours) in (n, n + 1) and sampler.report()["restarts"] == 0
    assert np.array_equal(ours[:n], marked, equal_nan=True)


def test_the_committed_real_car_excerpt_is_read_and_sampled_alike(tmp_path):
    """Always runs (tests/fixtures/real): 1.5 s of the motec car's log, epoch timestamps and about
    100 ids of which the system reads two; the others are skipped and counted."""
    from pathlib import Path

    import numpy as np

    from toolchain.can_codec import frame_key
    from toolchain.runtime import FrameSampler
    fixture = Path(__file__).parent / "fixtures" / "real"
    (tmp_path / "system.toml").write_text(MOTEC_SYSTEM.format(dbc=fixture / "sample_can_spec.dbc"))
    system = load_system(tmp_path / "system.toml")
    log = read_log(fixture / "motec_1s5.log", system)
    assert 70 <= len(log.samples) <= 76 and log.skipped["unknown id"] > 500 and len(log.unknown_ids) > 20
    assert log.t0 > 1.6e9  # epoch seconds
    frames = read_frames(fixture / "motec_1s5.log")
    sampler = FrameSampler(system)
    samples = [s for i, e, d, t in zip(frames["can_id"], frames["extended"], frames["data"], frames["t"])
               for s in sampler.on_frame(frame_key(int(i), bool(e)), bytes(d), float(t))] + sampler.flush()
    names = list(system.signals)
    ours = np.array([[s.values[n] for n in names] for s in samples])
    marked = np.where(log.missing[names].to_numpy(), np.nan, log.samples[names].to_numpy(float))
    assert np.array_equal(ours[:len(marked)], marked, equal_nan=True)
