"""Build and drive the generated C: on the host (sanitizers) and on an ATmega328P under simavr.

Both speak the record format of c_harness/ids_io.h; records go in on stdin, outputs come back on
stdout, so one driver serves the tests and bench/codegen.py.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["AVR_FLAGS", "HERE", "HOST_FLAGS", "AvrBuild", "CResult", "avr_tools_missing", "build_avr", "build_host",
           "frame_records", "mailbox_bytes", "parse", "read_profile", "run_avr", "run_host", "step_records"]

HERE = Path(__file__).resolve().parent / "c_harness"  # the harness C: records in, outputs out
HOST_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-ffp-contract=off",
              "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g"]
AVR_FLAGS = ["-mmcu=atmega328p", "-Os", "-std=gnu99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion"]


@dataclass
class CResult:
    """The per-sample outputs of a C harness run (host or simavr), as arrays: what the tests hold
    to the Python reference.
    """

    flags: np.ndarray
    row: np.ndarray
    status: np.ndarray
    sample: np.ndarray
    power: np.ndarray  # float32 (int32 Q16 bits for the fixed-point build), records x loops
    steps: np.ndarray
    cycles: np.ndarray
    timing: np.ndarray  # ids_on_frame's timing flags of the last step (toolchain.timing.flag_bit)
    pair: np.ndarray  # ids_output_t.pair: 0, or q + 1 where frame timing narrowed the row to its pair q


def step_records(values: np.ndarray) -> bytes:
    """'S' records: float32 values, or counts for the fixed-point build (an int16 or int32 array,
    the build's width: scaling.encode)."""
    values = np.asarray(values)
    if values.dtype.kind in "iu":
        assert values.dtype.itemsize in (2, 4), values.dtype
        values = values.astype(f"<i{values.dtype.itemsize}")
    else:
        values = values.astype("<f4")
    return b"".join(b"S" + row.tobytes() for row in values)


def frame_records(frames) -> bytes:
    """'F' records of (key, data, t_us[, fd]): the length as ids_on_frame takes it (bit 7 set for a
    CAN FD frame), the first 8 data bytes (the runtime reads no more of a frame it accepts)."""
    out = []
    for frame in frames:
        can_id, data, t_us = frame[:3]
        fd = len(frame) > 3 and frame[3]
        length = min(len(data), 0x7F) | (0x80 if fd else 0)
        out.append(b"F" + struct.pack("<IB", can_id & 0xFFFFFFFF, length) + bytes(data)[:8].ljust(8, b"\0")
                   + struct.pack("<I", t_us & 0xFFFFFFFF))
    return b"".join(out)


def mailbox_bytes(loops: int, signals: int = 4, value_bytes: int = 4) -> int:
    """RAM of c_harness/avr_firmware.c's mailbox (command byte, input record, output record): what
    the firmware's .bss holds besides the IDS state."""
    return 1 + max(18, 1 + value_bytes * signals) + 8 + 4 * loops + 17


def parse(raw: bytes, loops: int) -> CResult:
    """The harness's binary output records (one per step) as a CResult for `loops` loops."""
    dtype = np.dtype([("flags", "u1"), ("row", "<i2"), ("status", "u1"), ("sample", "<u4"),
                      ("power", "<f4", (loops,)), ("steps", "<u4"), ("cycles", "<u4"), ("timing", "<u8"),
                      ("pair", "u1")])
    a = np.frombuffer(raw, dtype=dtype)
    return CResult(a["flags"], a["row"], a["status"], a["sample"], a["power"], a["steps"], a["cycles"], a["timing"], a["pair"])


def build_host(src: Path, out: Path) -> Path:
    """Compiles the generated C in `src` with the host harness (HOST_FLAGS: warnings as errors,
    sanitizers) into `out`.

    Returns
    -------
    Path
        The executable.
    """
    exe = out / "host_harness"
    subprocess.run(["gcc", *HOST_FLAGS, f"-I{src}", f"-I{HERE}", str(HERE / "host_harness.c"), str(src / "ids.c"),
                    "-o", str(exe)], check=True, capture_output=True, text=True)
    return exe


def run_host(exe: Path, records: bytes, loops: int) -> CResult:
    """Runs the host harness on input records; a sanitizer finding or non-zero exit fails.

    Returns
    -------
    CResult
    """
    proc = subprocess.run([str(exe)], input=records, capture_output=True,
                          env={"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=1", "UBSAN_OPTIONS": "halt_on_error=1"})
    if proc.returncode != 0 or proc.stderr:
        raise AssertionError(f"host harness failed ({proc.returncode}): {proc.stderr.decode()[:2000]}")
    return parse(proc.stdout, loops)


def avr_tools_missing() -> str | None:
    """What is missing to build and simulate the AVR firmware (avr-gcc, simavr...), or None: the
    reason a test skips.
    """
    for tool in ("avr-gcc", "avr-nm", "avr-size", "gcc", "pkg-config"):
        if shutil.which(tool) is None:
            return f"{tool} not installed (make test installs gcc-avr, avr-libc, simavr, libsimavr-dev as root)"
    if subprocess.run(["pkg-config", "--exists", "simavr"]).returncode != 0:
        return "libsimavr-dev (pkg-config simavr) not installed"
    return None


@dataclass
class AvrBuild:
    """An AVR firmware image of the generated C and the simavr runner that drives it, with the
    firmware's buffer addresses.
    """

    elf: Path
    runner: Path
    addresses: tuple[int, int, int]


def build_avr(src: Path, out: Path) -> AvrBuild:
    """Compiles the generated C in `src` into ATmega328P firmware and builds its libsimavr runner.

    Returns
    -------
    AvrBuild
    """
    elf = out / "ids_fw.elf"
    subprocess.run(["avr-gcc", *AVR_FLAGS, f"-I{src}", f"-I{HERE}", str(HERE / "avr_firmware.c"), str(src / "ids.c"),
                    "-o", str(elf)], check=True, capture_output=True, text=True)
    cflags = subprocess.run(["pkg-config", "--cflags", "simavr"], check=True, capture_output=True, text=True).stdout.split()
    runner = out / "avr_runner"
    subprocess.run(["gcc", "-O2", "-Wall", "-Wextra", "-Werror", *cflags, f"-I{src}", f"-I{HERE}", str(HERE / "avr_runner.c"),
                    "-o", str(runner), "-lsimavr", "-lelf"], check=True, capture_output=True, text=True)
    symbols = {}
    for line in subprocess.run(["avr-nm", str(elf)], check=True, capture_output=True, text=True).stdout.splitlines():
        parts = line.split()
        if len(parts) == 3:
            symbols[parts[2]] = int(parts[0], 16) & 0xFFFF
    return AvrBuild(elf, runner, tuple(symbols[n] for n in ("ids_mailbox_cmd", "ids_mailbox_in", "ids_mailbox_out")))


def read_profile(path: Path) -> dict[int, int]:
    """The runner's profile file: cycles within the steps per program byte address."""
    spent = {}
    for line in Path(path).read_text().splitlines():
        address, cycles = map(int, line.split())
        spent[address] = cycles
    return spent


def run_avr(build: AvrBuild, records: bytes, loops: int, stack_file: Path | None = None,
            profile_file: Path | None = None) -> CResult:
    """Runs the firmware under simavr on input records, writing its peak stack to `stack_file`
    and, with `profile_file`, the cycles within the steps per program address.

    Returns
    -------
    CResult
        The outputs, with the cycles of each ids_step.
    """
    stack_file = stack_file or build.elf.with_suffix(".stack")
    proc = subprocess.run([str(build.runner), str(build.elf), *map(str, build.addresses), str(stack_file),
                           *([str(profile_file)] if profile_file else [])], input=records, capture_output=True)
    if proc.returncode != 0:
        raise AssertionError(f"avr runner failed ({proc.returncode}): {proc.stderr.decode()[:2000]}")
    return parse(proc.stdout, loops)
