"""The live monitor's soak: `make bench` (or `.venv/bin/python bench/monitor_soak.py [--hours H]`).

One hour of bus time (default) at 100 % load: the DC motor's own frames (its nominal log,
replayed lap after lap, a pause of a few periods between laps so that the IDS restarts: a lap's
end is not the next one's start) and, in every gap between them, a flood of foreign frames
(random 11- and 29-bit ids other than the system's, random lengths and payloads) until the bus
is full at its bit rate. (Random payloads on the system's own ids would be an injection attack,
which the IDS rightly reports: that is the attack campaigns' business, not the soak's.)
They go through `idtool monitor`'s loop (toolchain.live.monitor: python-can Message objects
from a bus, the frame clock, the IDS), and the bus then closes with an error, as a real one does.
RSS is sampled every simulated minute.

Beside it, measured in the same run on the same flood: the anchor, the receive-and-decode loop a
python-can + cantools user writes (bus.recv, then Database.decode_message on the ids it knows).

Goal: memory flat under the flood (the RSS growth between the first simulated minute and the end
at most 5 MB; the first minute holds the imports' and caches' one-time growth), and the
closed bus ending the run with its summary.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import time
from pathlib import Path

import can

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import load, load_note  # noqa: E402

from toolchain.canlog import read_frames  # noqa: E402
from toolchain.frameclock import GAP_SAMPLES  # noqa: E402
from toolchain.live import monitor  # noqa: E402
from toolchain.runtime import FrameSampler, IdsRuntime  # noqa: E402
from toolchain.sim.bus import frame_bits  # noqa: E402
from toolchain.system import load_system  # noqa: E402

GEN = REPO / "generated"
GOAL_GROWTH_MB = 5.0
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 1e6


class FloodBus(can.BusABC):
    """An in-memory bus that delivers the soak's frames in time order, then fails as a closed
    bus does (can.CanOperationError). Every `sample_every` s of bus time it calls `on_tick`."""

    def __init__(self, hours: float, system, seed: int, on_tick=None, sample_every: float = 60.0):
        super().__init__(channel="soak")
        self.frames = self._frames(hours, system, seed)
        self.on_tick, self.sample_every, self.next_tick = on_tick, sample_every, 0.0
        self.delivered = 0

    @staticmethod
    def _frames(hours: float, system, seed: int):
        rng = random.Random(seed)
        log = read_frames(REPO / "datasets" / "dc_motor" / "nominal.log")
        t0 = float(log["t"].iloc[0])
        period = system.sample_time
        span = (round((float(log["t"].iloc[-1]) - t0) / period) + 1) * period  # whole periods: no clock jump at a wrap
        own = [(float(t) - t0, int(k), bytes(d)) for t, k, d in zip(log["t"], log["can_id"], log["data"])]
        bitrate = system.platform.bus_bitrate
        own_ids = {k for _, k, _ in own}
        end, lap = hours * 3600.0, 0
        pause = (GAP_SAMPLES + 3) * period  # between laps: the IDS restarts (the log's end is not its start)
        while True:
            offset = lap * (span + pause)
            for i, (t, can_id, data) in enumerate(own):
                t += offset
                if t >= end:
                    return
                yield t, can_id, False, data
                nxt = (own[i + 1][0] + offset) if i + 1 < len(own) else offset + span + pause
                t += frame_bits(can_id, data) / bitrate
                while True:  # the flood fills the bus up to the next own frame
                    extended = rng.random() < 0.5
                    fid = rng.getrandbits(29 if extended else 11)
                    if not extended and fid in own_ids:
                        continue
                    payload = rng.randbytes(rng.randint(0, 8))
                    bits = frame_bits(fid, payload) + (20 if extended else 0)
                    if t + bits / bitrate > nxt:
                        break
                    yield t, fid, extended, payload
                    t += bits / bitrate
            lap += 1

    def _recv_internal(self, timeout):
        try:
            t, can_id, extended, data = next(self.frames)
        except StopIteration:
            raise can.CanOperationError("the soak's bus closed") from None
        if self.on_tick is not None and t >= self.next_tick:
            self.on_tick(t)
            self.next_tick += self.sample_every
        self.delivered += 1
        return can.Message(timestamp=t, arbitration_id=can_id, is_extended_id=extended, data=data), False

    def send(self, msg, timeout=None):
        raise can.CanOperationError("the soak's bus is receive-only")


def soak_ours(hours: float, seed: int) -> dict:
    system = load_system("dc_motor")
    ids = IdsRuntime(system, GEN / "calibration.json", GEN / "model.json", GEN / "localization.json")
    sampler = FrameSampler(system)
    samples = []
    bus = FloodBus(hours, system, seed, lambda t: samples.append((t, rss_mb())))
    events = []
    start = time.perf_counter()
    frames, error = monitor(bus, ids, sampler, events.append)
    seconds = time.perf_counter() - start
    bus.shutdown()
    samples.append((hours * 3600.0, rss_mb()))
    return dict(frames=frames, seconds=seconds, rss=samples, error=error, summary=ids.summary_line(sampler),
                alarms=len(events), cache=len(sampler.codec._decode_cache))


def soak_anchor(hours: float, seed: int) -> dict:
    system = load_system("dc_motor")
    db = system.load_dbc()
    known = {m.frame_id for m in db.messages}
    samples = []
    bus = FloodBus(hours, system, seed, lambda t: samples.append((t, rss_mb())))
    frames = decoded = 0
    start = time.perf_counter()
    while True:
        try:
            msg = bus.recv(timeout=0.05)
        except can.CanError:
            break
        frames += 1
        if not msg.is_extended_id and msg.arbitration_id in known:
            try:
                db.decode_message(msg.arbitration_id, msg.data)
                decoded += 1
            except Exception:  # the anchor's user skips what does not decode
                pass
    seconds = time.perf_counter() - start
    bus.shutdown()
    samples.append((hours * 3600.0, rss_mb()))
    return dict(frames=frames, seconds=seconds, rss=samples, decoded=decoded)


def growth(rss: list[tuple[float, float]]) -> tuple[float, float, float]:
    """(RSS after the first simulated minute, at the end, its peak), MB."""
    after_first = rss[1][1] if len(rss) > 1 else rss[0][1]
    return after_first, rss[-1][1], max(r for _, r in rss)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="bus time to soak (default 1 h)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    load_before = load()
    ours = soak_ours(args.hours, args.seed)
    anchor = soak_anchor(args.hours, args.seed)
    load_after = load()
    print(f"monitor soak: {args.hours:g} h of bus time at 100 % load (500 kbit/s, {ours['frames']:,} frames), "
          f"{load_note(load_before, load_after)}")
    print(f"{'':44s} {'frames/s':>10s} {'x bus':>7s} {'RSS 1 min':>10s} {'RSS end':>8s} {'peak':>7s} {'growth':>7s}")
    rate_bus = ours["frames"] / (args.hours * 3600.0)
    for name, r in (("idtool monitor (frame clock + IDS)", ours), ("anchor: python-can recv + cantools decode", anchor)):
        first, end, peak = growth(r["rss"])
        rate = r["frames"] / r["seconds"]
        print(f"{name:44s} {rate:10,.0f} {rate / rate_bus:7.2f} {first:8.1f} MB {end:6.1f} MB {peak:5.1f} MB "
              f"{end - first:+5.1f} MB")
    first, end, _ = growth(ours["rss"])
    ok_memory = end - first <= GOAL_GROWTH_MB
    ok_end = ours["error"] is not None
    print(f"goal: RSS growth after the first minute <= {GOAL_GROWTH_MB:g} MB: {end - first:+.1f} MB "
          f"({'met' if ok_memory else 'MISSED'}); decode cache {ours['cache']} entries (bounded at 4096)")
    print(f"goal: a closed bus ends the run with its summary: {'met' if ok_end else 'MISSED'} "
          f"(bus error: {ours['error']!r}; {ours['summary']})")
    return 0 if ok_memory and ok_end else 1


if __name__ == "__main__":
    sys.exit(main())
