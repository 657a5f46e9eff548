"""IDS ECU cost on an ATmega328P at 16 MHz: `make bench` (or `.venv/bin/python bench/codegen.py
[--system lane_keeping]`).

Per scenario trace: cycles per ids_step (min/median/max, from simavr, between GPIOR1 marks);
flash and static RAM of the IDS (avr-size of ids.o; ids_state_t's size), peak stack (RAM
painted before start-up); the float operations of one step as the lower bound, and where the
float build's cycles go, function by function (simavr's count per program address). Beside
them: the targets, the budget of one period, and the anchor, measured in the same run
on the same traces: a Kalman filter that propagates its covariance, 4 states, float32, written
as TinyEKF computes one (bench/anchors/kf4; TinyEKF itself is not packaged for this offline
machine, and its notes figure, 87 k cycles, is printed too).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from figures import Figure, at_most, write  # noqa: E402
from machine import load  # noqa: E402

from toolchain.codegen import build_config, render  # noqa: E402
from toolchain.codegen import harness as ids_c  # noqa: E402
from toolchain.codegen.measure import avr_cycles, avr_flash, avr_object  # noqa: E402
from toolchain.codegen.scaling import fixed_config  # noqa: E402
from toolchain.localize.montecarlo import SCENARIOS  # noqa: E402
from toolchain.sim import sampled, scenario, simulate  # noqa: E402
from toolchain.system import load_system  # noqa: E402

FLOAT_MUL, FLOAT_ADD = 135, 91  # avr-libc median cycles (notes)
SOFT_FLOAT = re.compile(r"^__(fp_|\w*sf)")  # libgcc/avr-libc float routines: __mulsf3, __addsf3x, __fp_round...


def _terms(*matrices) -> tuple[int, int]:
    """(multiplies, additions) of the unrolled sums over these matrices: a zero entry is no term,
    a +-1 entry a term without a multiply (toolchain/codegen/render.dot)."""
    mul = add = 0
    for M in matrices:
        a = np.atleast_2d(np.asarray(M, np.float32))
        for row in a:
            nz = row[row != 0]
            mul += int(np.count_nonzero(np.abs(nz) != 1))
            add += max(len(nz) - 1, 0)
    return mul, add


def float_ops(cfg) -> tuple[int, int]:
    """Multiplies and adds of one nominal-path step as generated (no saturation episode, no
    alarm): the floor float arithmetic sets, whatever the control code around it costs."""
    total = [0, 0]

    def count(mul, add):
        total[0] += mul
        total[1] += add

    if cfg.context is not None:
        c = cfg.context
        count(*_terms(c.A, c.B.T, c.C, c.D))
        count(0, c.A.shape[0] + 3)  # B u + A x per row, C x + D u, two subtractions
    for lp in cfg.loops:
        for _ in range(2 if lp.schedule.confirm_lead else 1):  # a confirming copy runs the whole loop again
            _loop_ops(lp, count)
    return total[0], total[1]


def _loop_ops(lp, count) -> None:
    """One loop's (or one copy's) multiplies and adds, passed to count(mul, add)."""
    for _ in range(2 if lp.kind == "scheduled" else 1):  # a scheduled loop's nominal fixed-B filter too
        if lp.on_context:  # the correction of the context model: no B or D, r = c - C d
            count(*_terms(lp.A, lp.C, lp.K.T))
            count(0, int(np.count_nonzero(lp.K)) + 1)
            continue
        count(*_terms(lp.A, lp.B, lp.C, lp.D, lp.K.T))
        count(0, lp.n + int(np.count_nonzero(lp.K)) + 3)  # row combines, K updates, residual
    if lp.whiten is None:
        count(2, 0)  # power (r r) s
    else:  # |W r|^2: W upper triangular
        count(*_terms(lp.whiten))
        count(lp.p, lp.p - 1)  # the squares and their sum
    if lp.input_form == "scaled":
        count(1 + lp.m, 1)
    if lp.threshold.adaptive:
        count(1, 1)


def time_update_cost(cfg, by_function: dict[str, float]) -> tuple[float, int]:
    """(own cycles, float operations) per step in the filters' time updates that the compiler
    kept as functions: pure arithmetic (x+ = B v + A x, unrolled), so their own cycles per
    operation are what compiled C spends moving operands and calling the soft-float routines,
    before any check or rule. Calls per step on the nominal path: a scheduled loop runs its
    filter and its nominal one (a function of its own where it has its own B), a confirming copy
    all of them again."""
    def per_call(A, B) -> int:  # each row x+_i = B_i v + A_i x, one unrolled sum
        return sum(_terms(np.hstack([np.asarray(B).reshape(len(A), -1), A])))

    cycles, ops = 0.0, 0
    for lp in cfg.loops:
        copies = 2 if lp.schedule.confirm_lead else 1
        B = np.zeros_like(lp.B) if lp.on_context else lp.B
        shared = lp.kind == "scheduled" and lp.B0 is None  # the nominal filter calls the same function
        functions = [(f"ids_{lp.name}_time_update", B, copies * (2 if shared else 1))]
        if lp.B0 is not None:
            functions.append((f"ids_{lp.name}_time_update_nominal", lp.B0, copies))
        for name, B_v, calls in functions:
            if name in by_function:  # else inlined where it is called
                cycles += by_function[name]
                ops += per_call(lp.A, B_v) * calls
    return cycles, ops


FRAME_SIDE = re.compile(r"^ids_(on_frame|close_period|note_around|interpolate|decode|restart|step_staged|stepped|timing_"
                        r"|field|value_)")


def flash_split(obj: Path) -> tuple[int, int]:
    """(bytes of CAN frame handling, bytes of the rest) in an ids.o: ids_on_frame and what only
    it calls (the decoder, the frame clock, the resampling), against the step and its loops.
    From the symbol table (avr-objdump -t), each (section, offset) once: identical functions the
    compiler folded into one share it."""
    frame = rest = 0
    counted = set()
    table = subprocess.run(["avr-objdump", "-t", str(obj)], check=True, capture_output=True, text=True).stdout
    for m in re.finditer(r"^([0-9a-f]+) \S.{6} (\.text|\.data|\.progmem\.data)\s+([0-9a-f]+) (\S+)$", table, re.M):
        offset, section, size, name = m.group(1), m.group(2), int(m.group(3), 16), m.group(4)
        if size == 0 or (section, offset) in counted:
            continue
        counted.add((section, offset))
        if FRAME_SIDE.match(name):
            frame += size
        else:
            rest += size
    return frame, rest


def measure(system, cfg, numeric: str, tmp: Path) -> dict:
    """Cycles per ids_step over every scenario trace, sizes and peak stack of one build."""
    src = tmp / numeric
    src.mkdir()
    for name, content in render(cfg, "avr", numeric).items():
        (src / name).write_bytes(content)
    result, why = avr_cycles(src, system, SCENARIOS, 30.0, 5, profile=numeric == "float")
    if result is None:
        raise SystemExit(f"bench/codegen.py: {why}")
    return {**result, "flash": avr_flash(src), "flash_split": flash_split(avr_object(src, src))}


ANCHOR = REPO / "bench" / "anchors" / "kf4"  # a covariance-propagating 4-state filter, TinyEKF's computation


def measure_anchor(system, tmp: Path) -> dict:
    """Cycles per step of the anchor on the same traces (it reads pwm and speed: DC motor only)."""
    build = ids_c.build_avr(ANCHOR, tmp)
    cycles = []
    for name in SCENARIOS:
        log = sampled(simulate(system, scenario(name, 30.0, system=system), 30.0, 5))
        values = log.samples[list(system.signals)].to_numpy(float).astype(np.float32)
        cycles.append(ids_c.run_avr(build, ids_c.step_records(values), 1).cycles)
    return {"cycles": np.concatenate(cycles), "flash": avr_flash(ANCHOR)}


def cortex_m_sizes(cfg) -> list[tuple[str, int]]:
    """Flash (.text) of --target cortex-m builds: float on an M4F, fixed on an M0 (no FPU)."""
    if shutil.which("arm-none-eabi-gcc") is None:
        return []
    out = []
    for numeric, cpu in (("float", ["-mcpu=cortex-m4", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]), ("fixed", ["-mcpu=cortex-m0"])):
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp)
            for name, content in render(cfg, "cortex-m", numeric).items():
                (src / name).write_bytes(content)
            subprocess.run(["arm-none-eabi-gcc", *cpu, "-mthumb", "-Os", "-std=c99", "-ffreestanding", "-c",
                            str(src / "ids.c"), "-o", str(src / "ids.o")], check=True)
            text = subprocess.run(["arm-none-eabi-size", str(src / "ids.o")], check=True, capture_output=True,
                                  text=True).stdout.splitlines()[1].split()
            out.append((f"cortex-m {numeric} ({cpu[0][6:]}, no cycles)", int(text[0]) + int(text[1])))
    return out


def main() -> int:
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("--system", default="dc_motor", choices=("dc_motor", "lane_keeping"))
    args = parser.parse_args()
    missing = ids_c.avr_tools_missing()
    if missing:
        print(f"bench/codegen.py: {missing}")
        return 1
    before = load()
    system = load_system(args.system)
    gen = REPO / "generated" / ("" if args.system == "dc_motor" else args.system)
    cfg = build_config(system, gen / "calibration.json", gen / "model.json", gen / "localization.json")
    with tempfile.TemporaryDirectory() as tmp:
        results = {numeric: measure(system, cfg, numeric, Path(tmp)) for numeric in ("float", "fixed")}
        anchor = measure_anchor(system, Path(tmp)) if system.name == "dc_motor" else None
    arm = cortex_m_sizes(cfg)
    mul, add = float_ops(cfg)
    bound = mul * FLOAT_MUL + add * FLOAT_ADD
    n = len(results["float"]["cycles"])
    print(f"{system.name}: ATmega328P @ 16 MHz, {n} ids_step calls over {len(SCENARIOS)} scenario traces; "
          f"{len(cfg.loops)} loops, {sum(lp.n for lp in cfg.loops)} filter states + {cfg.context.A.shape[0]} context states")
    print(f"{'':34s} {'cycles/step min':>15s} {'median':>8s} {'max':>8s} {'flash B':>8s} {'state B':>8s} {'stack B':>8s}")
    for numeric, r in results.items():
        c = r["cycles"]
        label = "idtool float32 (measured)" if numeric == "float" else f"idtool fixed, int{fixed_config(cfg).width} (measured)"
        print(f"{label:34s} {int(c.min()):15d} {int(np.median(c)):8d} {int(c.max()):8d} {r['flash']:8d} {r['state']:8d} "
              f"{r['stack']:8d}")
    print(f"{'float-op lower bound (float32)':34s} {bound:15d}   ({mul} mul x {FLOAT_MUL} + {add} add x {FLOAT_ADD})")
    print(f"{'first codegen target, float':34s} {5000:15d} {'':8s} {'':8s} {4096:8d} {128:8d}")
    print(f"{'first codegen target, fixed':34s} {2500:15d} {'':8s} {'':8s} {4096:8d} {128:8d}")
    for label, size in arm:
        print(f"{label:34s} {'':15s} {'':8s} {'':8s} {size:8d}")
    if anchor is not None:
        c = anchor["cycles"]
        print(f"{'anchor: covariance-propagating KF':34s} {int(c.min()):15d} {int(np.median(c)):8d} {int(c.max()):8d} "
              f"{anchor['flash']:8d}   (4 states, float32, measured)")
    print(f"{'TinyEKF 4 states (notes)':34s} {87000:15d}")
    by_function = results["float"]["by_function"]
    float_lib = sum(c for name, c in by_function.items() if SOFT_FLOAT.match(name))
    ids_code = sum(by_function.values()) - float_lib
    print(f"where a float32 step's cycles go (mean over every step, simavr's count per address): the soft-float "
          f"library {float_lib:,.0f} (the floor counts {bound:,}), the IDS's own code {ids_code:,.0f}:")
    for name, c in list(by_function.items())[:12]:
        print(f"  {name:32s} {c:8.0f}")
    # what 1.2x of the floor leaves the IDS's own code, per float operation, against what compiled
    # C spends per operation where it does nothing but arithmetic
    allowed = (1.2 * bound - float_lib) / (mul + add)
    tu_cycles, tu_ops = time_update_cost(cfg, by_function)
    per_op = tu_cycles / tu_ops if tu_ops else float("nan")
    print(f"own code per float operation: {allowed:.1f} cycles left at 1.2x the floor ({mul + add} operations); "
          f"{per_op:.1f} spent in the filters' time updates, which are pure arithmetic ({tu_cycles:,.0f} cycles, "
          f"{tu_ops} operations a step)")
    frame_b, step_b = results["float"]["flash_split"]
    print(f"flash, float build: {frame_b:,} B of CAN frame handling (ids_on_frame, the decoder, the frame clock, "
          f"resampling), {step_b:,} B of the step and its loops")
    period_ms = system.sample_time * 1e3
    print(f"{f'budget: one {period_ms:g} ms period':34s} {int(round(16e6 * system.sample_time)):15d}")
    after = load()
    median = float(np.median(results["float"]["cycles"]))
    kf = "" if anchor is None else f"covariance-propagating KF {int(np.median(anchor['cycles'])):,} cycles, {anchor['flash']:,} B"
    write("codegen" if system.name == "dc_motor" else f"codegen_{system.name}",
          f"The generated C on the ATmega328P ({system.name})", [
              at_most("float32 ids_step, median cycles over the float-operation floor", median / bound, 1.2, "x",
                      f"floor {bound:,} cycles; {kf}" if kf else f"floor {bound:,} cycles"),
              Figure("float32 ids_step, median", median, "cycles", kf),
              Figure("float32 ids_step, mean cycles in the soft-float library (measured)", float_lib, "cycles",
                     f"floor {bound:,} cycles"),
              Figure("float32 ids_step, mean cycles in the IDS's own code (measured)", ids_code, "cycles"),
              Figure("float32, own cycles per float operation that 1.2x of the floor leaves", allowed, "cycles",
                     f"pure-arithmetic time updates spend {per_op:.1f}"),
              Figure("float32, own cycles per float operation in the time updates (measured)", per_op, "cycles"),
              at_most("flash, float build", results["float"]["flash"], 8192, "B", kf),
              Figure("flash, float build: CAN frame handling", frame_b, "B", f"the step and its loops {step_b:,} B"),
              Figure("fixed-point ids_step, median", float(np.median(results["fixed"]["cycles"])), "cycles"),
          ], before, after)
    return 0


if __name__ == "__main__":
    sys.exit(main())
