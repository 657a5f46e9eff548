"""Reading long CAN logs: `make bench` (or `.venv/bin/python bench/reader.py`).

A candump -L log of the DC motor's nominal run (datasets/dc_motor/nominal.log, 9,600 frames in
120 s) is tiled to 1 and 10 million frames (time running on, so the frame clock sees one long
recording), and read into sampled signals:
- idtool: the reader every stage uses (toolchain.logs.stream_can_log: blocks of frames, the
  samples spooled to a temporary file), its samples formed and let go; and the same writing them
  as `idtool decode LOG -o samples.csv` does;
- anchor: python-can's LogReader with cantools' decode_message per frame, collected per signal
  and joined onto the anchor frames with pandas.merge_asof, as cantools' users write it
  (notes/can-logs.md). It holds every decoded frame, so it is run on the 1-million-frame log only
  (at its rate the 10-million one takes minutes).

Decompression bombs (gzip, 2 GiB each when decompressed: NUL bytes with no newline, newlines,
one frame repeated) are read the same way, each in a fresh process, to their refusal
(toolchain/bounded.py), beside the time Python's gzip takes merely to decompress the same bomb
(the least a reader without a bound spends before it could refuse). Goal: refused within 10 s
and 500 MB.

Each read runs in a fresh process, which reports its own peak RSS (some 200 MB of it is the
interpreter with numpy, pandas, cantools and python-can loaded). Goals: idtool's reader at least
5x the anchor's frames/s; idtool's peak RSS on 10 million frames within 10 % (or 20 MB) of its
peak on 1 million, i.e. independent of the log's length.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from figures import Figure, at_least, write
from machine import load, load_note

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "measurements" / "reader.md"
SOURCE = REPO / "datasets" / "dc_motor" / "nominal.log"
SPAN_S = 120.0


def write_tiled(path: Path, frames: int) -> None:
    """The nominal log repeated, each copy SPAN_S later, cut at `frames` frames."""
    lines = SOURCE.read_text().splitlines()
    stamps = [float(line[1:line.index(")")]) for line in lines]
    rests = [line[line.index(")") + 1:] for line in lines]
    with open(path, "w") as fh:
        written, tile = 0, 0
        while written < frames:
            take = min(len(lines), frames - written)
            shift = tile * SPAN_S
            fh.write("".join(f"({s + shift:.6f}){r}\n" for s, r in zip(stamps[:take], rests[:take])))
            written += take
            tile += 1


CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {repo!r})
kind, path, out = sys.argv[1:4]
from toolchain.system import load_system
system = load_system("dc_motor")
start = time.perf_counter()
if kind == "idtool":  # the samples formed, piece by piece, and let go (the anchor's stay in memory)
    from toolchain.logs import stream_can_log
    samples = stream_can_log(path, system, lambda s: None).samples
elif kind == "decode":  # idtool decode LOG -o samples.csv
    from toolchain.logs import samples_to_csv, stream_can_log
    with open(out, "wb") as fh:
        got = stream_can_log(path, system, lambda s: fh.write(samples_to_csv(s, system, header=fh.tell() == 0)))
    samples = got.samples
elif kind == "bomb":  # to its refusal
    from toolchain.errors import InputError
    from toolchain.logs import stream_can_log
    try:
        stream_can_log(path, system, lambda s: None)
        samples = "read (not refused)"
    except InputError as exc:
        samples = exc.problem
elif kind == "gunzip":  # the bomb decompressed, nothing more
    import gzip
    with gzip.open(path, "rb") as fh:
        while fh.read(1 << 20):
            pass
    samples = 0
else:
    sys.path.insert(0, {bench!r})
    from run import anchor_read
    samples = len(anchor_read(path, system))
elapsed = time.perf_counter() - start
print(json.dumps({{"seconds": elapsed, "samples": samples,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def measure(kind: str, path: Path, out: Path) -> dict:
    code = CHILD.format(repo=str(REPO), bench=str(REPO / "bench"))
    done = subprocess.run([sys.executable, "-c", code, kind, str(path), str(out)], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


BOMB_BYTES = 2 << 30


def write_bombs(folder: Path) -> dict[str, Path]:
    """The gzip bombs, each BOMB_BYTES of content."""
    import gzip
    frame = SOURCE.read_text().splitlines()[0].encode() + b"\n"
    blocks = {"NUL bytes, no newline": b"\0" * (1 << 20), "newlines": b"\n" * (1 << 20),
              "one frame repeated": frame * ((1 << 20) // len(frame))}
    out = {}
    for i, (name, block) in enumerate(blocks.items()):
        path = out[name] = folder / f"bomb{i}.log.gz"
        with gzip.open(path, "wb", compresslevel=1) as fh:
            for _ in range(BOMB_BYTES // len(block)):
                fh.write(block)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs=2, default=[1_000_000, 10_000_000], metavar=("SHORT", "LONG"))
    args = parser.parse_args()
    short, long = args.frames
    load_before = load()
    rows = []
    with tempfile.TemporaryDirectory(prefix="idtool-bench-reader-") as tmp:
        tmp = Path(tmp)
        paths = {n: tmp / f"{n}.log" for n in (short, long)}
        for n, p in paths.items():
            write_tiled(p, n)
        anchor = measure("anchor", paths[short], tmp / "anchor.csv")
        ours = {n: measure("idtool", p, tmp / f"ours{n}.csv") for n, p in paths.items()}
        decode = {n: measure("decode", p, tmp / f"decode{n}.csv") for n, p in paths.items()}
        bombs = write_bombs(tmp)
        refused = {name: measure("bomb", p, tmp / "bomb.csv") for name, p in bombs.items()}
        unzipped = {name: measure("gunzip", p, tmp / "bomb.csv") for name, p in bombs.items()}
        sizes = {name: p.stat().st_size for name, p in bombs.items()}
    load_after = load()
    rate = {n: n / r["seconds"] for n, r in ours.items()}
    anchor_rate = short / anchor["seconds"]
    growth = max(runs[long]["rss_mb"] - runs[short]["rss_mb"] for runs in (ours, decode))
    bounded = growth <= max(20.0, 0.10 * ours[short]["rss_mb"])
    for what, runs in (("idtool reader", ours), ("idtool decode -o samples.csv", decode)):
        for n in (short, long):
            r = runs[n]
            rows.append((f"{what}, {n:,} frames", f"{n / r['seconds'] / 1e3:,.0f} k frames/s", f"{r['seconds']:.1f} s",
                         f"{r['rss_mb']:.0f} MB", f"{r['samples']:,}"))
    rows.append((f"anchor: python-can + cantools, {short:,} frames", f"{anchor_rate / 1e3:,.0f} k frames/s",
                 f"{anchor['seconds']:.1f} s", f"{anchor['rss_mb']:.0f} MB", f"{anchor['samples']:,}"))
    header = ("read", "rate", "time", "peak RSS", "samples")
    table = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]
    bomb_rows = ["| bomb (gzip, 2 GiB of content) | compressed | refused after | peak RSS | refusal | gzip alone: "
                 "decompressing it |", "|---|---|---|---|---|---|"]
    bombs_ok = True
    for name, r in refused.items():
        ok = isinstance(r["samples"], str) and r["samples"] != "read (not refused)" and r["seconds"] <= 10 \
            and r["rss_mb"] <= 500
        bombs_ok &= ok
        bomb_rows.append(f"| {name} | {sizes[name] / 2**20:.1f} MiB | {r['seconds']:.2f} s | {r['rss_mb']:.0f} MB | "
                         f"{str(r['samples'])[:70]} | {unzipped[name]['seconds']:.1f} s |")
    speedup = rate[short] / anchor_rate
    goals = [
        f"- frames/s against the anchor, {short:,} frames: {speedup:.1f}x (goal >= 5x): "
        f"{'met' if speedup >= 5 else 'MISSED'}",
        f"- peak RSS from {short:,} to {long:,} frames: {growth:+.0f} MB (goal: within 10 % or 20 MB, "
        f"independent of the length): {'met' if bounded else 'MISSED'}",
        f"- every bomb refused within 10 s and 500 MB: {'met' if bombs_ok else 'MISSED'}",
    ]
    machine = f"Machine {load_note(load_before, load_after)}."
    text = "\n".join(["# Reading long CAN logs", "", "Written by `bench/reader.py` (`make bench`); do not edit.", "",
                      __doc__.split("\n\n", 1)[1].strip(), "", machine, "", *table, "", *bomb_rows, "", *goals, ""])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)
    print(text)
    anchor_text = f"python-can + cantools {anchor_rate / 1e3:,.0f} k frames/s, {anchor['rss_mb']:.0f} MB"
    write("reader", "Reading long CAN logs", [
        at_least(f"reader over the anchor, {short:,} frames", speedup, 5.0, "x", anchor_text),
        Figure(f"reader, {long:,} frames", rate[long] / 1e3, "k frames/s", anchor_text),
        Figure(f"peak RSS growth from {short:,} to {long:,} frames", growth, "MB", "",
               f"<= {max(20.0, 0.10 * ours[short]['rss_mb']):.0f} MB", bool(bounded)),
        Figure("slowest bomb refusal", max(r["seconds"] for r in refused.values()), "s",
               f"gzip alone {max(u['seconds'] for u in unzipped.values()):.1f} s", "<= 10 s within 500 MB", bool(bombs_ok)),
    ], load_before, load_after)


if __name__ == "__main__":
    main()
