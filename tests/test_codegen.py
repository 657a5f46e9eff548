"""`idtool codegen`: the generated C against its reference, float32 and fixed point (host with
sanitizers, and an ATmega328P under simavr); float32 against the double-precision detectors and
fixed point against float32; robust inputs, the frame-level entry point, and a fuzz of it. Every
check runs on both shipped systems: the DC motor (single-output loops) and lane keeping (a
two-output plant filter, an LQG controller reading three signals)."""

from __future__ import annotations

import functools
import hashlib
import json
import re
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolchain.cli import main
from toolchain.codegen import build_config, measure, reference_ids, render
from toolchain.codegen import harness as ids_c
from toolchain.codegen.arith import FixedArith, coefficient, mul_raw, sat16
from toolchain.codegen.reference import STATUS_FILLING, STATUS_INVALID, STATUS_JUMP
from toolchain.codegen.render import FILES, c_float, float_key
from toolchain.codegen.scaling import as_decoded, encode, fixed_config
from toolchain.detectors.artifact import load_detectors, load_model, loop_data
from toolchain.detectors.detector import output_aligned
from toolchain.localize.montecarlo import SCENARIOS
from toolchain.resources import templates_dir
from toolchain.sim import sampled, scenario, simulate
from toolchain.system import load_system

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "generated"
TRACE_DURATION = 20.0  # s: attack from 6.7 s to 13.3 s, after the 5 s warm-up
F32 = np.float32
SYSTEMS = {"dc_motor": GEN, "lane_keeping": GEN / "lane_keeping"}  # system -> its committed pipeline output


@functools.lru_cache(maxsize=None)
def _config(system_name: str = "dc_motor"):
    system, base = load_system(system_name), SYSTEMS[system_name]
    return system, build_config(system, base / "calibration.json", base / "model.json", base / "localization.json")


@functools.lru_cache(maxsize=None)
def _trace(name: str, system_name: str = "dc_motor"):
    system, _ = _config(system_name)
    return sampled(simulate(system, scenario(name, TRACE_DURATION, system=system), TRACE_DURATION, 11))


def _values(log, numeric: str = "float", system_name: str = "dc_motor") -> np.ndarray:
    """The samples as the ECU receives them: float32, or int16 counts for --numeric fixed."""
    system, cfg = _config(system_name)
    values = log.samples[list(system.signals)].to_numpy(float)
    if numeric == "fixed":
        return encode(cfg, values)
    return values.astype(F32)


def _reference(values: np.ndarray, numeric: str = "float", system_name: str = "dc_motor"):
    _, cfg = _config(system_name)
    ref = reference_ids(cfg, numeric)
    return [ref.step(v) for v in values]


def _assert_same(c: ids_c.CResult, outs, what: str) -> None:
    flags = np.array([o.flags for o in outs])
    rows = np.array([o.row for o in outs])
    power = np.array([o.power for o in outs], F32 if isinstance(outs[0].power[0], np.floating) else np.int32)
    assert np.array_equal(c.flags, flags), f"{what}: flags differ at {np.flatnonzero(c.flags != flags)[:5]}"
    assert np.array_equal(c.row, rows), f"{what}: rows differ at {np.flatnonzero(c.row != rows)[:5]}"
    assert np.array_equal(c.status, [o.status for o in outs]), what
    assert np.array_equal(c.sample, [o.sample for o in outs]), what
    same_bits = c.power.view(np.uint32) == power.view(np.uint32)
    assert same_bits.all(), f"{what}: residual powers differ (not bit for bit) at {np.flatnonzero(~same_bits.all(axis=1))[:5]}"


NUMERICS = ("float", "fixed")


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """(system, numeric) -> directory of the generated C (rendered for AVR; the host build ignores
    __flash)."""
    out = {}
    for system_name in SYSTEMS:
        _, cfg = _config(system_name)
        for numeric in NUMERICS:
            d = tmp_path_factory.mktemp(f"ids_c_{system_name}_{numeric}")
            for name, content in render(cfg, "avr", numeric).items():
                (d / name).write_bytes(content)
            out[system_name, numeric] = d
    return out


@pytest.fixture(scope="module")
def hosts(sources):
    return {key: ids_c.build_host(src, src) for key, src in sources.items()}


@pytest.fixture(scope="module")
def avrs(sources):
    missing = ids_c.avr_tools_missing()
    if missing:
        pytest.skip(missing)
    return {key: ids_c.build_avr(src, src) for key, src in sources.items()}


@pytest.mark.parametrize("system_name", SYSTEMS)
def test_committed_c_is_what_codegen_renders(system_name):
    _, cfg = _config(system_name)
    for target, numeric, folder in (("avr", "float", "avr"), ("avr", "fixed", "avr-fixed")):
        for name, content in render(cfg, target, numeric).items():
            path = SYSTEMS[system_name] / folder / name
            assert path.read_bytes() == content, f"{path} is stale: run idtool pipeline"


def test_the_arithmetic_is_the_hand_written_runtime_not_generated():
    """ids_arith.h is written as it is (one file for every system and number system), and no
    rendered file defines an arithmetic function of its own."""
    shipped = (templates_dir() / "runtime" / "ids_arith.h").read_bytes()
    for system_name in SYSTEMS:
        _, cfg = _config(system_name)
        for numeric in NUMERICS:
            files = render(cfg, "avr", numeric)
            assert files["ids_arith.h"] == shipped
            for name in FILES:
                defined = re.findall(r"^static[^(=]*\b(ids_(?:sat|sub|neg|mul\w*|term\w*|wmul|square|padd|scale|abs|max|"
                                     r"half_sum|from_raw|finite))\(", files[name].decode(), re.M)
                assert not defined, f"{system_name} {numeric} {name} defines {defined}"


def test_the_context_signals_loop_runs_on_the_context_model():
    """The DC motor's current loop is the context model with a gain: the ECU filters only its
    correction (no B products, no residual of its own); lane keeping's indicator is a magnitude,
    so its torque loop keeps its own filter."""
    assert [lp.on_context for lp in _config("dc_motor")[1].loops] == [False, False, True, False]
    assert not any(lp.on_context for lp in _config("lane_keeping")[1].loops)


def test_fixed_point_judges_a_bus_value_beyond_its_unit_at_the_limit():
    """The DC motor's speed unit ends at 512 rad/s (twice the logs' 234); the DBC carries up to
    655.35. A spoofed 600 rad/s is judged, held at the limit, and raises the alarm the float build
    raises, instead of passing as a missing sample; 700 (beyond the DBC range) is invalid in both."""
    system, cfg = _config()
    speed = list(system.signals).index("speed")
    physical = _trace("nominal").samples[list(system.signals)].to_numpy(float)[:200]
    for value, invalid in ((600.0, False), (700.0, True)):
        spoofed = physical.copy()
        spoofed[150:155, speed] = value
        for numeric, values in (("float", spoofed.astype(F32)), ("fixed", encode(cfg, spoofed))):
            outs = _reference(values, numeric)[150 + cfg.lead:155 + cfg.lead]
            assert all(bool(o.status & STATUS_INVALID) == invalid for o in outs), (value, numeric)
            if not invalid:
                assert all(o.flags & 1 for o in outs), (value, numeric, [o.power for o in outs])


@given(st.floats(width=32, allow_nan=False))
def test_float_literals_read_back_bit_for_bit(x):
    text = c_float(x)
    assert text.endswith("f")
    if np.isfinite(x):
        assert F32(float(text[:-1])).tobytes() == F32(x).tobytes()


@settings(max_examples=300, deadline=None)
@given(st.floats(width=32, allow_nan=False), st.floats(width=32, allow_nan=False))
def test_a_float_keys_order_is_the_floats_order(a, b):
    """The range and jump checks compare float_key's int32 keys (ids_key in C): their order is
    the floats', -0 and +0 alike, infinities as the largest finite float as c_float writes them."""
    a, b = (float(np.clip(F32(x), -np.finfo(np.float32).max, np.finfo(np.float32).max)) for x in (a, b))
    assert np.sign(float_key(a) - float_key(b)) == np.sign(a - b)


def test_ids_key_in_c_is_float_key(tmp_path):
    """ids_arith.h's ids_key, compiled on the host, gives float_key's key for every bit pattern
    class: zeros, subnormals, normals of both signs, the largest."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    values = [0.0, -0.0, 1e-45, -1e-45, 1.17549435e-38, 1.0, -1.0, 0.68, -32.768, 3.4028235e38, -3.4028235e38]
    (tmp_path / "ids.h").write_text("#define IDS_NUMERIC_FLOAT 1\ntypedef float ids_value_t;\n")
    (tmp_path / "ids_arith.h").write_bytes((templates_dir() / "runtime" / "ids_arith.h").read_bytes())
    (tmp_path / "main.c").write_text('#include <stdio.h>\n#include "ids_arith.h"\nint main(void) {\n'
                                     + "".join(f'    printf("%ld\\n", (long)ids_key({v!r}f));\n' for v in values)
                                     + "    return 0;\n}\n")
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", str(tmp_path / "key"),
                    str(tmp_path / "main.c")], check=True, cwd=tmp_path)
    got = [int(x) for x in subprocess.run([str(tmp_path / "key")], capture_output=True, text=True).stdout.split()]
    assert got == [float_key(v) for v in values]


@pytest.mark.parametrize("system_name", SYSTEMS)
@pytest.mark.parametrize("numeric", NUMERICS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_host_build_matches_the_reference_bit_for_bit(name, numeric, system_name, hosts):
    """gcc -std=c99 -Wall -Wextra -Werror -pedantic -Wdouble-promotion -ffp-contract=off with
    ASan and UBSan: flags, rows, status and residual powers identical on every sample, in float32
    and in fixed point."""
    values = _values(_trace(name, system_name), numeric, system_name)
    outs = _reference(values, numeric, system_name)
    _assert_same(ids_c.run_host(hosts[system_name, numeric], ids_c.step_records(values),
                                len(_config(system_name)[1].loops)), outs, f"{system_name} {numeric} {name}")


@pytest.mark.parametrize("system_name", SYSTEMS)
@pytest.mark.parametrize("numeric", NUMERICS)
def test_avr_build_matches_the_reference_bit_for_bit(numeric, system_name, avrs):
    """avr-gcc -mmcu=atmega328p -Os (float is IEEE single there too) under simavr, every scenario."""
    _, cfg = _config(system_name)
    for name in SCENARIOS:
        values = _values(_trace(name, system_name), numeric, system_name)
        _assert_same(ids_c.run_avr(avrs[system_name, numeric], ids_c.step_records(values), len(cfg.loops)),
                     _reference(values, numeric, system_name), f"AVR {system_name} {numeric} {name}")


def test_avr_profile_accounts_for_every_cycle_of_the_steps(avrs, tmp_path):
    """The runner's count per program address covers the marked steps and nothing else: its sum
    is the steps' cycles (to the mark instructions themselves), and the float build's time falls
    in ids_step's functions and libgcc's soft-float routines."""
    _, cfg = _config("dc_motor")
    values = _values(_trace("S3"), "float")
    profile = tmp_path / "profile.txt"
    res = ids_c.run_avr(avrs["dc_motor", "float"], ids_c.step_records(values), len(cfg.loops), profile_file=profile)
    spent = ids_c.read_profile(profile)
    assert abs(sum(spent.values()) - int(res.cycles.sum())) <= 4 * len(res.cycles)
    by_function = measure.cycles_by_function(avrs["dc_motor", "float"].elf, spent, len(res.cycles))
    assert "ids_step" in by_function and "__mulsf3x" in by_function and "(before the first symbol)" not in by_function
    assert sum(by_function.values()) == pytest.approx(sum(spent.values()) / len(res.cycles))


@pytest.mark.parametrize("system_name", SYSTEMS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_float32_alarms_are_the_double_detectors_alarms(name, system_name):
    """float32 on the ECU against the calibrated double-precision detectors: the same alarm on every
    sample except where the double residual power lies within MARGIN of its threshold; up to the
    first implausible sample, where the ECU stops learning and the offline detector does not. No
    DC-motor trace has one; lane keeping's S8/S9 throw the vehicle out of its lane (the camera's
    lateral error then moves faster than any logged step), and the ECU flags it."""
    MARGIN = 1e-3
    system, cfg = _config(system_name)
    log = _trace(name, system_name)
    outs = _reference(_values(log, "float", system_name), "float", system_name)[cfg.lead:]
    model_data = load_model(SYSTEMS[system_name] / "model.json", system)
    detectors = load_detectors(SYSTEMS[system_name] / "calibration.json", system, model_data)
    implausible = [k for k, o in enumerate(outs) if o.status & (STATUS_JUMP | STATUS_INVALID)]
    assert not implausible or (system_name, name) in (("lane_keeping", "S8"), ("lane_keeping", "S9")), implausible[:5]
    if implausible:
        assert log.samples["true_attack"].iloc[implausible[0]] == 1  # the attack's doing
        outs = outs[: implausible[0]]
    wants, nears = {}, {}
    for lname, det in detectors.items():
        d = loop_data(system, det, log, model_data)
        z = det.residual_power(d.u[0], d.y[0], d.c[0])
        g = det.thresholds(d.c[0], len(z))
        near = np.abs(z - g) <= MARGIN * g
        if det.schedule.confirm_lead:  # an alarm the confirming copy decided is reported `late` samples on
            late = det.schedule.confirm_lead - det.schedule.lead
            z_late = det.confirming().residual_power(d.u[0], d.y[0], d.c[0])[: len(z) - late]
            near[late:] |= np.abs(z_late - g[: len(z_late)]) <= MARGIN * g[: len(z_late)]
        wants[lname], nears[lname] = det.alarms(d.u[0], d.y[0], d.c[0]), near
    wants, nears = output_aligned(detectors, wants), output_aligned(detectors, nears)  # as the ECU reports them
    for i, lname in enumerate(detectors):
        want, near = wants[lname][: len(outs)].copy(), nears[lname][: len(outs)]
        got = np.array([bool(o.flags >> i & 1) for o in outs])
        differ = np.flatnonzero(got != want)
        assert near[differ].all(), f"{name} {lname}: alarms differ at {differ[:5]}"


def _discrete_states(values, numeric: str, system_name: str):
    """Per output: the reference's outputs, each loop's copies' (power, threshold) (the output has
    the first copy's power) and the discrete decisions of a scheduled loop's copies (load context, cancelled,
    guard on, residual the load's way)."""
    _, cfg = _config(system_name)
    ref = reference_ids(cfg, numeric)
    scale = 65536.0 if numeric == "fixed" else 1.0
    outs, powers, states = [], [], []
    for v in values:
        outs.append(ref.step(v))
        copies = [[c for c in (st, confirm) if c is not None] for st, confirm in zip(ref.loops, ref.confirms)]
        powers.append([[(float(c.power) / scale, float(c.threshold) / scale) if c.power is not None else (0.0, 1.0)
                        for c in cs] for cs in copies])
        states.append([[(c.in_context, c.cancelled, c.since_saturated <= lp.schedule.saturation_guard, c.r_sign) for c in cs]
                       for lp, cs in zip(cfg.loops, copies)])
    return outs, powers, states


@pytest.mark.parametrize("system_name", SYSTEMS)
@pytest.mark.parametrize("name", SCENARIOS)
def test_fixed_point_alarms_are_the_float_alarms(name, system_name):
    """Fixed point against float32: the same alarm on every sample except where a float power (of
    either copy of a scheduled loop) lies within MARGIN of its threshold, or where the builds'
    load-context decisions differ (a context value within the fixed point's error of c0: the
    guard or the deferral then differs for a few samples); the same rows. Measured over the 14
    traces: DC motor (int16) 3 samples within 2.5 % (the controller residual's sigma is 15
    counts, so a power near the threshold moves by 2.7 % per count) and one load-context
    decision (S6: c = 0.098 in float, 0.091 in counts, c0 0.094) whose guard covers 4 alarmed
    samples; lane keeping (int32: its LQG replica's residual would be 2.5 int16 counts) 1 sample,
    within 0.44 %."""
    MARGIN = {"dc_motor": 0.03, "lane_keeping": 0.01}[system_name]
    MAX_STATE_EXPLAINED = 10  # alarmed samples a differing load-context decision may account for, per trace
    _, cfg = _config(system_name)
    log = _trace(name, system_name)
    fl, fl_powers, fl_states = _discrete_states(_values(log, "float", system_name), "float", system_name)
    fx, _, fx_states = _discrete_states(_values(log, "fixed", system_name), "fixed", system_name)
    explained = 0
    for k, (a, b) in enumerate(zip(fl, fx)):
        differ = (a.flags ^ b.flags) & ((1 << len(cfg.loops)) - 1)
        for i, lp in enumerate(cfg.loops):
            if differ >> i & 1:
                if any(abs(z - g) <= MARGIN * g for z, g in fl_powers[k][i]):
                    continue
                assert fl_states[k][i] != fx_states[k][i], (name, k, lp.name, a.power[i], b.power[i] / 65536)
                explained += 1
    assert explained <= MAX_STATE_EXPLAINED, (name, explained)
    assert [a.row for a in fl if a.row >= 0][:1] == [b.row for b in fx if b.row >= 0][:1]


@pytest.mark.parametrize("system_name, names", [("dc_motor", ("S2", "S5", "S10", "S12")),
                                                ("lane_keeping", ("S2", "S6", "S10", "S12"))])
def test_reference_localizes_the_first_alarm_as_the_table_does(system_name, names):
    """The online lookup (pattern over the window after the first alarm) gives the table's row."""
    import json
    loc = json.loads((SYSTEMS[system_name] / "localization.json").read_text())
    for name in names:
        outs = _reference(_values(_trace(name, system_name), "float", system_name), "float", system_name)
        rows = [o.row for o in outs if o.row >= 0]
        assert rows, f"{name} not localized"
        assert name in loc["rows"][rows[0]]["scenarios"], (name, loc["rows"][rows[0]])


def _decoded(log, system, numeric: str, cfg) -> np.ndarray:
    """The log's samples as the generated decoder makes them from the frames' raw fields, missing
    where a window had no frame of a signal (the reader marks what it holds)."""
    names = list(system.signals)
    values = log.samples[names].to_numpy(float)
    if log.missing is not None:
        values = np.where(log.missing[names].to_numpy(), np.nan, values)
    rows = [as_decoded(cfg, row, numeric) for row in values]
    if numeric == "fixed":
        return np.array(rows).astype(np.int16 if fixed_config(cfg).width == 16 else np.int32)
    return np.array(rows, dtype=F32)


@pytest.mark.parametrize("system_name", SYSTEMS)
@pytest.mark.parametrize("numeric", NUMERICS)
@pytest.mark.parametrize("name", ["S3", "S4", "S8"])
def test_frame_entry_point_samples_like_the_log_reader(name, numeric, system_name, hosts):
    """ids_on_frame over the bus log (masquerades duplicate frames) forms the samples
    frames_to_samples forms: the steps it runs equal the reference fed those samples."""
    system, cfg = _config(system_name)
    result = simulate(system, scenario(name, TRACE_DURATION, system=system), TRACE_DURATION, 11)
    log = sampled(result)
    frames = [(f.can_id, f.data, f.t_us) for f in result.frames]
    c = ids_c.run_host(hosts[system_name, numeric], ids_c.frame_records(frames), len(cfg.loops))
    new = np.flatnonzero(np.diff(np.concatenate([[0], c.steps])) > 0)
    assert (np.diff(np.concatenate([[0], c.steps]))[new] == 1).all()
    outs = _reference(_decoded(log, system, numeric, cfg), numeric, system_name)
    m = len(new)
    # the last window closes with no frame after it; a resampled signal steps a period later still
    assert m >= len(outs) - 1 - (1 if cfg.resampled else 0)
    sub = ids_c.CResult(c.flags[new], c.row[new], c.status[new] & 0x0F, c.sample[new], c.power[new], c.steps[new], c.cycles[new],
                         c.timing[new], c.pair[new])
    _assert_same(sub, outs[:m], f"frames {system_name} {numeric} {name}")
    if name == "S4":  # the attacker's duplicates are visible in the status
        assert (c.status[new] & 32).any()


corrupt = st.lists(st.tuples(st.integers(0, 399), st.integers(0, 7),
                             st.sampled_from([np.nan, np.inf, -np.inf, 1e9, -1e9, 700.0, 40.0])), max_size=12)


@settings(max_examples=12, deadline=None)
@given(changes=corrupt, numeric=st.sampled_from(NUMERICS), system_name=st.sampled_from(list(SYSTEMS)))
def test_corrupt_inputs_are_flagged_and_never_poison_the_state(hosts, changes, numeric, system_name):
    """NaN, infinities, out-of-range values and jumps: flagged, judged as the reference does, and
    the filter state stays finite (the powers after the corruption are finite)."""
    _, cfg = _config(system_name)
    values = _values(_trace("S3", system_name), numeric, system_name)[:400].copy()
    n, m = values.shape
    changes = list({(k % n, j % m): v for k, j, v in changes}.items())  # the last change of a value is what it becomes
    changes = [(k, j, v) for (k, j), v in changes]
    for k, j, v in changes:
        values[k, j] = encode(cfg, [[v if i == j else 0.0 for i in range(m)]])[0, j] if numeric == "fixed" else v
    outs = _reference(values, numeric, system_name)
    c = ids_c.run_host(hosts[system_name, numeric], ids_c.step_records(values), len(cfg.loops))
    _assert_same(c, outs, f"corrupt {system_name} {numeric}")
    if numeric == "float":
        assert np.isfinite(c.power).all()
    for k, j, v in changes:
        if not np.isfinite(v) or abs(v) > 1e6:
            k_out = k + cfg.lead
            if k_out < len(outs):
                assert outs[k_out].status & STATUS_INVALID or outs[k_out].status & STATUS_FILLING


@pytest.mark.parametrize("system_name", SYSTEMS)
def test_a_missing_value_coasts_only_the_loops_that_read_it(system_name):
    """One signal missing for a sample: each loop that reads it coasts (its state moves on its
    model alone), the others judge the sample as if nothing happened; before, any missing value
    made the whole sample missing and every loop coasted on stale inputs."""
    system, cfg = _config(system_name)
    values = _values(_trace("nominal", system_name), "float", system_name)[:300]

    def states(rows):  # each loop's filter state (and its power) after each sample
        ref = reference_ids(cfg, "float")
        out = []
        for v in rows:
            o = ref.step(v)
            out.append([(tuple(st.x), o.power[i]) for i, st in enumerate(ref.loops)])
        return out

    clean = states(values)
    for j, signal in enumerate(cfg.signals):
        broken = values.copy()
        broken[150, j] = np.nan
        hit = states(broken)
        for i, lp in enumerate(cfg.loops):
            same = all(a[i] == b[i] for a, b in zip(clean, hit))
            if cfg.signals_read(lp) >> j & 1:
                assert not same, f"{lp.name} reads {signal.name} but did not coast"
            else:
                assert same, f"{lp.name} does not read {signal.name} but changed"


@settings(max_examples=20, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from([0x110, 0x120, 0x130, 0x140, 0x7FF, 0, 0x1FFFFFFF, 0x111]),
                                 st.binary(max_size=8), st.integers(0, 2 ** 32 - 1)), max_size=300),
       t0=st.integers(0, 2 ** 32 - 1), numeric=st.sampled_from(NUMERICS), system_name=st.sampled_from(list(SYSTEMS)))
def test_fuzzed_frames_cause_no_undefined_behaviour(hosts, frames, t0, numeric, system_name):
    """Random ids, lengths, payloads and times (wrapping, going backwards) under ASan/UBSan."""
    records = ids_c.frame_records([(i, d, (t0 + t) & 0xFFFFFFFF) for i, d, t in frames])
    # a length above 8 is refused by the runtime, not read past the payload
    records += b"F" + struct.pack("<IB", 0x110, 200) + bytes(8) + struct.pack("<I", 5)
    c = ids_c.run_host(hosts[system_name, numeric], records, len(_config(system_name)[1].loops))
    assert len(c.flags) == len(frames) + 1
    if numeric == "float":
        assert np.isfinite(c.power).all()


def test_codegen_command_writes_reproducible_files_and_refuses_clearly(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["codegen", "--target", "host", "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ids.c", "ids.h", "ids_arith.h", "ids_config.h"]
    _, cfg = _config()
    assert (out / "ids.c").read_bytes() == render(cfg, "host")["ids.c"]
    assert main(["codegen", "--numeric", "fixed", "-o", str(tmp_path / "q")]) == 0
    assert (tmp_path / "q" / "ids.c").read_bytes() == (GEN / "avr-fixed" / "ids.c").read_bytes()
    assert main(["codegen", "--calibration", str(tmp_path / "none.json"), "-o", str(tmp_path / "f")]) == 2
    assert main(["codegen", "--localization", str(tmp_path / "none.json"), "-o", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("idtool: error: ") for e in err)
    assert not (tmp_path / "f").exists() and not (tmp_path / "g").exists()


@pytest.fixture(scope="module")
def other_calibration(tmp_path_factory):
    """A second configuration: at P = 1e-5 the speed loop is a plain steady-state filter (no gain
    schedule, no decision latency), which the templates must render as cleanly."""
    d = tmp_path_factory.mktemp("other_cal")
    assert main(["calibrate", "--pfa", "1e-5", "--model", str(GEN / "model.json"), "--impact-horizon", "0",
                 "-o", str(d / "calibration.json")]) == 0
    # the committed table, knowingly paired with it (codegen refuses a table of another calibration)
    loc = json.loads((GEN / "localization.json").read_text())
    loc["source"]["calibration_sha256"] = hashlib.sha256((d / "calibration.json").read_bytes()).hexdigest()
    (d / "localization.json").write_text(json.dumps(loc))
    return d / "calibration.json"


@pytest.mark.parametrize("numeric", NUMERICS)
def test_another_configuration_renders_compiles_and_matches_its_reference(other_calibration, numeric, tmp_path):
    system = load_system("dc_motor")
    cfg = build_config(system, other_calibration, GEN / "model.json", other_calibration.parent / "localization.json")
    assert cfg.lead == 0 and all(lp.kind != "scheduled" for lp in cfg.loops)
    for name, content in render(cfg, "avr", numeric).items():
        (tmp_path / name).write_bytes(content)
    exe = ids_c.build_host(tmp_path, tmp_path)
    for scen in ("S3", "S5"):
        values = _values(_trace(scen), numeric)
        ref = reference_ids(cfg, numeric)
        _assert_same(ids_c.run_host(exe, ids_c.step_records(values), len(cfg.loops)), [ref.step(v) for v in values],
                     f"other {numeric} {scen}")
    if ids_c.avr_tools_missing() is None:
        ids_c.build_avr(tmp_path, tmp_path)  # -Werror on the target too


@pytest.mark.parametrize("numeric, cpu", [("float", ["-mcpu=cortex-m4", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]),
                                          ("fixed", ["-mcpu=cortex-m0"])])
def test_cortex_m_build_compiles_warning_free(numeric, cpu, tmp_path):
    """--target cortex-m: the float build for an M4F, the fixed build for an M0 (no FPU)."""
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("arm-none-eabi-gcc not installed (make test installs gcc-arm-none-eabi as root)")
    _, cfg = _config()
    for name, content in render(cfg, "cortex-m", numeric).items():
        (tmp_path / name).write_bytes(content)
    subprocess.run(["arm-none-eabi-gcc", *cpu, "-mthumb", "-Os", "-std=c99", "-ffreestanding", "-Wall", "-Wextra", "-Werror",
                    "-pedantic", "-Wdouble-promotion", "-c", str(tmp_path / "ids.c"), "-o", str(tmp_path / "ids.o")],
                   check=True, capture_output=True, text=True)
    assert (tmp_path / "ids.o").stat().st_size > 0


@given(st.integers(-(2 ** 31), 2 ** 31 - 1), st.integers(-(2 ** 15), 2 ** 15 - 1), st.integers(0, 46))
def test_decoder_product_is_the_floor_of_the_exact_product(x, m, sh):
    """ids_from_raw's product (and its reference) is floor(x m / 2^sh), saturated to int32;
    within 2^(16-sh) of the limits it may saturate early (the C checks the high half alone)."""
    from toolchain.codegen.arith import INT32_MAX, INT32_MIN, sat32

    got = mul_raw(x, m, sh)
    exact = sat32((x * m) >> sh)
    if got != exact:
        assert sh < 16 and got in (INT32_MAX, INT32_MIN) and abs(exact - got) <= 2 ** (32 - sh)


@given(st.floats(-127.4, 127.4, allow_nan=False), st.integers(-(2 ** 15), 2 ** 15 - 1))
def test_fixed_point_product_is_the_rounded_product(c, x):
    """ids_mul (and its reference): c x to within half a count plus c's own rounding, saturated."""
    q = coefficient(c)
    got = FixedArith().mul(q, x)
    if q is None:
        assert abs(c * x) <= 0.5
        return
    k, m, sh = q
    exact = (k + m / 2.0 ** (16 + sh)) * x
    assert abs(got - sat16(round(exact))) <= 1
    error = abs((k + m / 2.0 ** (16 + sh)) - c)
    assert error <= (2.0 ** -17 if k else max(2.0 ** -14 * abs(c), 2.0 ** -32))  # 15 significant bits under 1/2
