"""Real attacks end to end, on systems and logs nobody here made: `make bench` (or
`.venv/bin/python bench/real_attacks.py`). Needs ../shared/datasets/real; without it, says so
and writes nothing.

Each case runs `idtool pipeline` on the benign logs, then the IDS (as `detect` runs it, frame by
frame) over the attacks:
- the motec car (speed against its wheel speeds), trained on its first 60 s and judged on the
  last 30 s, held out, with offline attacks on SPEED and one wheel speed (toolchain.tamper:
  bias, freeze, ramp, a replay of 8 s before);
- the real STM32 motor, its speed biased by +10 % from 2.01 s (its only open-loop log: trained
  and judged on it);
- the CrySyS car's labelled masquerade (0x410's speed pinned at 37.89 km/h, 12.09-17.99 s),
  trained on its benign drive;
- the J1939 truck's labelled TSC1 torque injections (14.98-24.40 s), trained on its normal log.

Per case: the time from the attack's first frame to the first alarm, the false alarms per hour
on the benign parts (their length said: short logs bound the rate only loosely), and the
smallest bias on the monitored output the IDS detects within 10 samples in 95 % of attacks
started across a benign log (toolchain.tamper.smallest_detected), in the signal's units and as
a share of its spread there.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from figures import Figure, at_most, write
from machine import load

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.calibrate.thresholds import clopper_pearson_upper  # noqa: E402
from toolchain.can_codec import frame_key  # noqa: E402
from toolchain.canlog import read_frames, write_frames  # noqa: E402
from toolchain.cli import main as idtool  # noqa: E402
from toolchain.runtime import IdsRuntime, frame_events, log_events  # noqa: E402
from toolchain.system import load_system  # noqa: E402
from toolchain.tamper import OfflineAttack, first_alarm_after, smallest_detected, tamper  # noqa: E402

REAL = REPO.parent / "shared" / "datasets" / "real"
FIXTURES = REPO / "tests" / "fixtures" / "real"
WITHIN = 10  # samples: an attack counts as detected when its first alarm comes this soon
AFTERMATH = 2.0  # s after an attack's end whose alarms belong to it (the plant and filter settle)


def _pipeline(system_path: str, identify: list[Path], nominal: list[Path], pfa: float, out: Path) -> str:
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = idtool(["pipeline", "--system", str(system_path), "--identify-logs", *map(str, identify),
                       "--nominal", *map(str, nominal), "--pfa", f"{pfa:g}", "--out", str(out)])
    if code != 0:
        raise SystemExit(f"pipeline failed on {system_path}: {printed.getvalue()[-2000:]}")
    return printed.getvalue()


def _ids(system, out: Path):
    return lambda: IdsRuntime(system, out / "calibration.json", out / "model.json", None)


def _write(frames, path: Path) -> Path:
    write_frames([(int(round(t * 1e6)), frame_key(int(i), bool(e)), d)
                  for t, i, e, d in zip(frames["t"], frames["can_id"], frames["extended"], frames["data"])], path, ".log")
    return path


def _slice(frames, t0: float, t1: float):
    start = float(frames["t"].iloc[0])
    keep = (frames["t"] >= start + t0) & (frames["t"] < start + t1)
    return frames[keep].reset_index(drop=True)


def _false_alarms(events, t_start: float, duration: float, attacks: list[tuple[float, float]]) -> tuple[int, float]:
    """(alarms, hours) on the benign parts: outside each attack and its aftermath."""
    outside = [e for e in events if not any(a <= e.t - t_start < b + AFTERMATH for a, b in attacks)]
    benign = duration - sum(min(b + AFTERMATH, duration) - a for a, b in attacks)
    return len(outside), benign / 3600


def _threshold_line(out: Path, loop: str) -> tuple[float, str]:
    det = json.loads((out / "calibration.json").read_text())["detectors"][loop]
    chi2 = det["report"]["threshold"]["chi2_isf"]
    g = det["threshold"]["g"]
    regime = det["report"].get("regime", {})
    text = f"g = {g:.4g} ({g / chi2:.3g} x the Gaussian)"
    if regime.get("adopted"):
        text += f"; regime: {regime['rule']}"
    return g / chi2, text


def motec(work: Path, figures: list[Figure]) -> None:
    system_path = FIXTURES / "motec_car.toml"
    system = load_system(system_path)
    frames = read_frames(REAL / "can" / "motec" / "can_sample.log")
    train_id, train, test = (_write(_slice(frames, a, b), work / f"motec_{n}.log")
                             for n, a, b in (("id", 0, 30), ("nominal", 0, 60), ("test", 60, 1e9)))
    out = work / "motec"
    _pipeline(str(system_path), [train_id], [train], 1e-6, out)
    ratio, text = _threshold_line(out, "speed")
    print(f"motec car (speed against 4 wheel speeds), P = 1e-6: {text}")
    held = read_frames(test)
    t0, duration = float(held["t"].iloc[0]), float(held["t"].iloc[-1] - held["t"].iloc[0])
    make = _ids(system, out)
    alarms, hours = _false_alarms(frame_events(make(), held), t0, duration, [])
    figures.append(Figure(f"motec: false alarms on the held-out {duration:.0f} s (per hour; 95 % bound "
                          f"{clopper_pearson_upper(alarms, int(duration / system.sample_time)):.2g} per sample)",
                          alarms / hours, "per hour"))
    print(f"  held-out {duration:.0f} s: {alarms} false alarms")
    for signal in ("speed", "ws_fl"):
        for kind, magnitude in (("bias", 0.5), ("freeze", 0.0), ("ramp", 0.2), ("replay", 8.0)):
            attack = OfflineAttack(signal, kind, 10.0, 20.0, magnitude)
            attacked, changed = tamper(system, held, attack)
            first_frame = float(held["t"][changed].min()) if changed.any() else t0 + attack.start
            first = first_alarm_after(frame_events(make(), attacked), t0 + attack.start)
            delay = None if first is None or first > t0 + attack.end + AFTERMATH else round(first - first_frame, 3)
            label = attack.label("m/s")
            print(f"  {label:38s} first alarm {'never' if delay is None else f'{delay:.3f} s after its first frame'}")
            figures.append(Figure(f"motec: {label} (10 s), s from its first frame to the first alarm "
                                  "(-1: none within the attack)", -1.0 if delay is None else delay, "s"))
        found = smallest_detected(system, make, held, signal, [2.0 + 3 * k for k in range(9)], 2.0, WITHIN)
        _smallest(figures, "motec", signal, found, "m/s")


def _smallest(figures: list[Figure], case: str, signal: str, found: dict, unit: str) -> None:
    if found["magnitude"] is None:
        print(f"  smallest bias on {signal} detected within {WITHIN} samples: none up to {found['tried_up_to']:.4g} {unit}")
        figures.append(Figure(f"{case}: smallest bias on {signal} detected within {WITHIN} samples in 95 % of "
                              f"{found['runs']} attacks: none within its range", -1.0, unit))
        return
    print(f"  smallest bias on {signal} detected within {WITHIN} samples in 95 % of {found['runs']} attacks: "
          f"{found['magnitude']:.4g} {unit} ({found['share_of_spread']:.1%} of its spread in the log)")
    figures.append(Figure(f"{case}: smallest bias on {signal} detected within {WITHIN} samples in 95 % of "
                          f"{found['runs']} attacks ({found['share_of_spread']:.1%} of its spread in the log)",
                          found["magnitude"], unit))


def stm32(work: Path, figures: list[Figure]) -> None:
    log = REAL / "dc-motor-stm32" / "random_input_rsp.csv"
    system = load_system("stm32_motor")
    out = work / "stm32"
    _pipeline("stm32_motor", [log], [log], 1e-3, out)
    print(f"STM32 motor (voltage -> speed), P = 1e-3, trained and judged on its one 4 s log: "
          f"{_threshold_line(out, 'speed')[1]}")
    rows = log.read_text().splitlines()
    biased = [rows[0]]
    for row in rows[1:]:
        t, v, w = (x.strip() for x in row.split(","))
        biased.append(", ".join([t, v, f"{float(w) * 1.1:f}" if float(t) >= 2.01 - 1e-9 else w]))
    (work / "stm32_biased.csv").write_text("\n".join(biased) + "\n")
    quiet = list(log_events(_ids(system, out)(), log))
    events = list(log_events(_ids(system, out)(), work / "stm32_biased.csv"))
    first = first_alarm_after(events, 2.01)
    before = [e for e in events if e.t < 2.01 - 1e-9]
    print(f"  unbiased: {len(quiet)} alarms; +10 % from 2.01 s: first alarm at "
          f"{'never' if first is None else f'{first:.3f} s'}, {len(before)} before it")
    figures += [at_most("stm32: alarms on the unbiased log", len(quiet), 0, "alarms"),
                at_most("stm32: +10 % speed bias from 2.01 s, samples to the first alarm",
                        np.inf if first is None else round((first - 2.01) / system.sample_time, 6), 2, "samples")]


def _trained(work: Path, name: str, benign: Path, pfa: float, loop: str, what: str):
    """(system, artifacts folder) of a committed real system's pipeline on its benign log."""
    system_path = FIXTURES / f"{name}.toml"
    out = work / name
    _pipeline(str(system_path), [benign], [benign], pfa, out)
    print(f"{what}: {_threshold_line(out, loop)[1]}")
    return load_system(system_path), out


def crysys(work: Path, figures: list[Figure]) -> None:
    folder = REAL / "can" / "crysys"
    benign = folder / "S-1-1-benign.log"
    system, out = _trained(work, "crysys_car", benign, 1e-3, "speed",
                           "CrySyS car (speed against engine speed), P = 1e-3, trained on its benign 30 s")
    lines, labelled = [], []
    for line in (folder / "S-1-1-malicious-CONST-msg-mod-0x410.log").read_text().splitlines():
        fields = line.split()
        lines.append(" ".join(fields[:3]))  # the two label columns are the truth, not the log
        if fields[3] != "False" or fields[4] != "False":
            labelled.append(float(fields[0].strip("()")))
    clean = work / "crysys_malicious.log"
    clean.write_text("\n".join(lines) + "\n")
    start, end = min(labelled), max(labelled)
    _labelled_case(figures, "crysys", system, out, clean, f"0x410 speed pinned at 37.89 km/h, {start:.2f}-{end:.2f} s",
                   (start, end), float(lines[-1].split()[0].strip("()")), benign, "speed", "km/h")


def _labelled_case(figures, case: str, system, out: Path, attacked: Path, what: str, window: tuple[float, float],
                   duration: float, benign: Path, signal: str, unit: str) -> None:
    """A labelled real attack: detect over its log, then the smallest bias on `signal` detected
    across the benign log."""
    start, end = window
    _labelled(figures, case, what, list(log_events(_ids(system, out)(), attacked)), start, end, duration,
              system.sample_time)
    found = smallest_detected(system, _ids(system, out), read_frames(benign), signal,
                              [3.0 + 3 * k for k in range(8)], 2.0, WITHIN)
    _smallest(figures, case, signal, found, unit)


def _labelled(figures, case, what, events, start, end, duration, period) -> None:
    first = first_alarm_after(events, start)
    delay = None if first is None or first > end + AFTERMATH else round(first - start, 3)
    alarms, hours = _false_alarms(events, 0.0, duration, [(start, end)])
    when = "never" if delay is None else f"{delay:.3f} s ({delay / period:.1f} samples) after its first frame"
    print(f"  {what}: first alarm {when}; {alarms} alarms on the {hours * 3600:.0f} s outside it")
    figures += [Figure(f"{case}: {what}, s from its first frame to the first alarm (-1: none)",
                       -1.0 if delay is None else delay, "s"),
                Figure(f"{case}: false alarms on the {hours * 3600:.0f} s outside the attack, per hour", alarms / hours,
                       "per hour")]


def j1939(work: Path, figures: list[Figure]) -> None:
    folder = REAL / "can" / "j1939"
    normal = folder / "normal.log"
    system, out = _trained(work, "j1939_truck", normal, 1e-4, "torque", "J1939 truck (actual engine torque against "
                           "the driver's demand), P = 1e-4, trained on its normal 30 s")
    labels = pd.read_csv(folder / "labeled_TSC1.csv", usecols=["timestamp", "label"])
    injected = labels["timestamp"][labels["label"] != "normal"]
    _labelled_case(figures, "j1939", system, out, folder / "tsc1.log",
                   f"{len(injected)} injected TSC1 torque commands, {injected.min():.2f}-{injected.max():.2f} s",
                   (float(injected.min()), float(injected.max())), float(labels["timestamp"].iloc[-1]), normal, "torque", "%")


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    if not REAL.is_dir():
        print(f"real attacks: {REAL} is not here; nothing measured, nothing written")
        return
    before = load()
    started = time.perf_counter()
    figures: list[Figure] = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in (motec, stm32, crysys, j1939):
            case(Path(tmp), figures)
    elapsed = time.perf_counter() - started
    print(f"\n4 cases in {elapsed:.0f} s")
    figures.append(Figure("whole bench", elapsed, "s"))
    write("real_attacks", "Real attacks on systems nobody here made", figures, before, load())


if __name__ == "__main__":
    main()
