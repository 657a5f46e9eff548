"""A simulated CAN bus: a discrete-event scheduler, frame arbitration and bit-accurate timing.

Time is kept in integer microseconds so that runs are exactly reproducible. A frame queued by a
node waits until the bus is idle, wins arbitration by lowest identifier, occupies the bus for
its length in bits (with the bit stuffing its content causes), and is delivered to every other
node with the timestamp of its end of frame, which is what a logger records.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Callable, Protocol

__all__ = ["INTERFRAME_BITS", "CanBus", "Frame", "Node", "Scheduler", "frame_bits"]

INTERFRAME_BITS = 3


@dataclass(frozen=True)
class Frame:
    """One CAN frame as it appeared on the bus; `sender` is ground truth, not on the wire."""

    t_us: int
    can_id: int
    data: bytes
    sender: str

    @property
    def injected(self) -> bool:
        """Whether the attacker sent the frame."""
        return self.sender == "attacker"


class Node(Protocol):
    """What the simulated bus delivers frames to (an ECU of a testbed)."""

    name: str

    def on_frame(self, frame: Frame, t_us: int) -> None: ...


def _crc15(bits: list[int]) -> int:
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def frame_bits(can_id: int, data: bytes) -> int:
    """Bits a standard data frame occupies on the wire, stuff bits and interframe space included."""
    bits = [0]  # SOF
    bits += [(can_id >> i) & 1 for i in range(10, -1, -1)]
    bits += [0, 0, 0]  # RTR, IDE, r0
    dlc = len(data)
    bits += [(dlc >> i) & 1 for i in range(3, -1, -1)]
    for byte in data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = _crc15(bits)
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    stuffed, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            stuffed += 1
            last, run = 1 - bit, 1  # the stuff bit starts a new run
    # CRC delimiter, ACK slot and delimiter, 7 bits EOF: not stuffed
    return len(bits) + stuffed + 1 + 2 + 7 + INTERFRAME_BITS


class Scheduler:
    """Discrete-event loop: callbacks ordered by (time, insertion order)."""

    def __init__(self) -> None:
        self._queue: list[tuple[int, int, Callable[[int], None]]] = []
        self._seq = 0
        self.now_us = 0

    def at(self, t_us: int, action: Callable[[int], None]) -> None:
        """Runs `action` at t_us (not in the past), after the actions already set for then."""
        if t_us < self.now_us:
            raise ValueError(f"event scheduled in the past: {t_us} < {self.now_us}")
        heapq.heappush(self._queue, (t_us, self._seq, action))
        self._seq += 1

    def run_until(self, end_us: int) -> None:
        """Run every event before end_us."""
        queue = self._queue
        while queue and queue[0][0] < end_us:
            t_us, _, action = heapq.heappop(queue)
            self.now_us = t_us
            action(t_us)
        self.now_us = end_us


class CanBus:
    """Arbitration and delivery; every delivered frame is appended to `log`."""

    def __init__(self, scheduler: Scheduler, bitrate: int):
        self.scheduler = scheduler
        self.bit_us = 1e6 / bitrate
        self.nodes: list[Node] = []
        self.log: list[Frame] = []
        self._pending: list[tuple[int, int, int, bytes, str]] = []  # (can_id, seq, ready, data, sender)
        self._seq = 0
        self._busy_until = 0
        self._arbitration_scheduled = False
        self._bits_cache: dict[tuple[int, bytes], int] = {}

    def attach(self, node: Node) -> None:
        """Connects a node: it receives every frame from then on."""
        self.nodes.append(node)

    def send(self, sender: str, can_id: int, data: bytes, t_us: int) -> None:
        """Queue a frame at t_us; it goes out when it wins arbitration on an idle bus."""
        self._pending.append((can_id, self._seq, t_us, bytes(data), sender))
        self._seq += 1
        self._schedule_arbitration(max(t_us, self._busy_until))

    def _schedule_arbitration(self, t_us: int) -> None:
        if not self._arbitration_scheduled:
            self._arbitration_scheduled = True
            self.scheduler.at(t_us, self._arbitrate)

    def _arbitrate(self, t_us: int) -> None:
        self._arbitration_scheduled = False
        ready = [p for p in self._pending if p[2] <= t_us]
        if not ready:
            if self._pending:
                self._schedule_arbitration(min(p[2] for p in self._pending))
            return
        winner = min(ready)  # lowest id wins; equal ids (masquerade) in queueing order
        self._pending.remove(winner)
        can_id, _, _, data, sender = winner
        key = (can_id, data)
        bits = self._bits_cache.get(key)
        if bits is None:
            bits = self._bits_cache[key] = frame_bits(can_id, data)
        end_us = t_us + int(round(bits * self.bit_us))
        self._busy_until = end_us
        self.scheduler.at(end_us, lambda t: self._deliver(Frame(t, can_id, data, sender)))
        if self._pending:
            self._schedule_arbitration(end_us)

    def _deliver(self, frame: Frame) -> None:
        self.log.append(frame)
        for node in self.nodes:
            if node.name != frame.sender:
                node.on_frame(frame, frame.t_us)
        if self._pending:
            self._schedule_arbitration(max(self.scheduler.now_us, self._busy_until))
