"""The IDS on a live bus (python-can, any interface): monitor a bus, replay a log onto one.

Monitoring samples frames by their timestamps (FrameSampler), so a log replayed faster than real
time onto a bus that preserves timestamps (python-can's virtual bus, in one process) is judged
exactly as the log itself; on a hardware bus the timestamps are reception times and a replay
must run in real time.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import pandas as pd

from .can_codec import CAN_ERR_FLAG, frame_key
from .errors import InputError
from .pycan import can
from .runtime import AlarmEvent, FrameSampler, IdsRuntime

__all__ = ["RECV_POLL", "monitor", "open_bus", "replay"]

RECV_POLL = 0.05  # s: how often a blocking receive wakes up to check the stop conditions


def open_bus(interface: str, channel: str, bitrate: int | None = None, **options) -> can.BusABC:
    """A python-can bus, or the one-line error saying why it cannot be opened."""
    kwargs = dict(options)
    if bitrate:
        kwargs["bitrate"] = bitrate
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError, TypeError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError("--interface", f"cannot open {interface} channel {channel!r}: {text}") from None


def replay(frames: pd.DataFrame, bus: can.BusABC, speed: float = 1.0, stop: threading.Event | None = None) -> int:
    """Send a log's frames (t, can_id, data) with their timing scaled by 1/speed (0: at once,
    in order). Each message carries its log time as timestamp. Returns the frames sent."""
    if frames.empty:
        return 0
    t_first = float(frames["t"].iloc[0])
    start = time.monotonic()
    sent = 0
    extended = frames["extended"].tolist() if "extended" in frames else [int(i) > 0x7FF for i in frames["can_id"]]
    for t, can_id, data, ext in zip(frames["t"].tolist(), frames["can_id"].tolist(), frames["data"].tolist(), extended):
        if stop is not None and stop.is_set():
            break
        if speed > 0:
            delay = (t - t_first) / speed - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
        bus.send(can.Message(arbitration_id=int(can_id), data=bytes(data), is_extended_id=bool(ext),
                             timestamp=float(t)))
        sent += 1
    return sent


def monitor(bus: can.BusABC, ids: IdsRuntime, sampler: FrameSampler, on_event: Callable[[AlarmEvent], None],
            duration: float | None = None, idle_timeout: float | None = None,
            stop: threading.Event | None = None) -> tuple[int, str | None]:
    """Run the IDS on every frame received until `duration` s pass, no frame comes for
    `idle_timeout` s, `stop` is set, or the bus fails. Returns the frames received and the bus
    error that ended the run (None: it ended as asked); the open period is judged either way."""
    error = None
    start = last = time.monotonic()
    received = 0
    while True:
        now = time.monotonic()
        if (stop is not None and stop.is_set()) or (duration is not None and now - start >= duration) or \
                (idle_timeout is not None and now - last >= idle_timeout):
            break
        try:
            msg = bus.recv(timeout=RECV_POLL)
        except (can.CanError, OSError) as exc:  # a closed or failed bus: end with what was judged
            error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            break
        if msg is None:
            continue
        last = time.monotonic()
        received += 1
        if msg.is_remote_frame:
            sampler.ignored["error or remote frame"] = sampler.ignored.get("error or remote frame", 0) + 1
            continue
        # an error frame goes to the sampler's timing residuals (a burst is a bus-off attack)
        key = CAN_ERR_FLAG | (msg.arbitration_id & 0x1FFFFFFF) if msg.is_error_frame else \
            frame_key(msg.arbitration_id, msg.is_extended_id)
        for sample in sampler.on_frame(key, bytes(msg.data), msg.timestamp, bool(msg.is_fd)):
            for event in ids.feed_sample(sample):
                on_event(event)
    for sample in sampler.flush():
        for event in ids.feed_sample(sample):
            on_event(event)
    return received, error
