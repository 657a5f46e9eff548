"""Signal values <-> CAN payloads, per the system's DBC (cantools does the bit layout).

A frame is named by its key: the id with the IDE flag in bit 31 for a 29-bit id, as SocketCAN's
can_id and the generated C's ids_on_frame take it, so that an extended frame 0x00000110 is never
taken for the standard 0x110. A frame is a DBC message's only with the message's frame format:
at least its DBC length, at most 8 bytes (64 for a CAN FD message).
"""

from __future__ import annotations

import numpy as np

from .pycan import cantools
from .system import SystemDescription

__all__ = ["CAN_ERR_FLAG", "DECODE_CACHE_SIZE", "EFF_FLAG", "ENCODE_CACHE_SIZE", "FD_KEY_FLAG", "LEN_FD_FLAG", "DecodeError",
           "FrameRejected", "SignalCodec", "frame_key", "key_text", "message_key"]

EFF_FLAG = 0x80000000  # SocketCAN's CAN_EFF_FLAG: the id is 29 bits
CAN_ERR_FLAG = 0x20000000  # SocketCAN's CAN_ERR_FLAG: an error frame (no data frame's key has bit 29)
CLASSIC_MAX_BYTES, FD_MAX_BYTES = 8, 64
FD_KEY_FLAG = 1 << 32  # the decode cache's mark of a CAN FD frame (beyond every key)
LEN_FD_FLAG = 0x80  # ids_on_frame's len: bit 7 set for a CAN FD frame
DECODE_CACHE_SIZE = 4096  # distinct payloads remembered (a control loop repeats a few; a flood must not grow it)
ENCODE_CACHE_SIZE = 100_000

DecodeError = cantools.database.errors.DecodeError


def frame_key(can_id: int, extended: bool) -> int:
    """The id as the IDS names a frame: bit 31 set for a 29-bit id."""
    return int(can_id) | EFF_FLAG if extended else int(can_id)


def key_text(key: int) -> str:
    """0x110 for a standard id, 0x00000110 (eight digits, as candump writes it) for an extended one."""
    return f"0x{key & ~EFF_FLAG:08X}" if key & EFF_FLAG else f"0x{key:03X}"


def message_key(message) -> int:
    """A cantools message's frame key (`frame_key`: the id, bit 31 set for a 29-bit one), the
    key the readers and the generated C look frames up by.
    """
    return frame_key(message.frame_id, message.is_extended_frame)


class FrameRejected(ValueError):
    """A frame that is no DBC message of the system: why (for the counts the reports give)."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(detail)


class SignalCodec:
    """Encodes one system signal into its frame and decodes frames into system signals.

    Encoding saturates at the DBC's [minimum, maximum] as ECU firmware does; decoding is cached
    per payload (bounded: a flood of random payloads must not grow the cache) because a control
    loop repeats the same few payloads many times.
    """

    def __init__(self, system: SystemDescription):
        self.db = system.load_dbc()
        self.signals = system.signals
        self.messages = {message_key(m): m for m in self.db.messages}
        self._by_key: dict[int, list[tuple[str, str]]] = {}
        self._limits: dict[str, tuple[float | None, float | None]] = {}
        self._scaling: dict[str, tuple[float, float]] = {}
        for name, sig in system.signals.items():
            key = frame_key(sig.can_id, sig.extended)
            self._by_key.setdefault(key, []).append((name, sig.dbc_signal))
            dbc_sig = self.messages[key].get_signal_by_name(sig.dbc_signal)
            self._limits[name] = (dbc_sig.minimum, dbc_sig.maximum)
            self._scaling[name] = (dbc_sig.scale, dbc_sig.offset)
        self._decode_cache: dict[tuple[int, bytes], dict[str, float]] = {}
        self._encode_cache: dict[tuple[str, float], tuple[int, bytes]] = {}
        self._values: dict[str, dict[int, float]] = {}  # per signal, value() of each raw met

    @property
    def known_keys(self) -> set[int]:
        """Every frame key the DBC describes."""
        return set(self.messages)

    def signal_key(self, name: str) -> int:
        """The frame key (frame_key) of the message carrying signal `name`."""
        sig = self.signals[name]
        return frame_key(sig.can_id, sig.extended)

    def encode(self, name: str, value: float) -> tuple[int, bytes]:
        """(frame key, payload) of one signal's frame; memoized on the exact value (a simulation
        sends the same quantized speeds and integer commands over and over)."""
        key = (name, value)
        frame = self._encode_cache.get(key)
        if frame is None:
            if len(self._encode_cache) > ENCODE_CACHE_SIZE:
                self._encode_cache.clear()
            frame = self._encode_cache[key] = self._encode(name, value)
        return frame

    def _encode(self, name: str, value: float) -> tuple[int, bytes]:
        lo, hi = self._limits[name]
        if lo is not None and value < lo:
            value = lo
        if hi is not None and value > hi:
            value = hi
        sig = self.signals[name]
        message = self.messages[self.signal_key(name)]
        data = message.encode({sig.dbc_signal: value}, scaling=True, padding=True, strict=True)
        return self.signal_key(name), bytes(data)

    def check(self, key: int, data: bytes, fd: bool = False):
        """The DBC message this frame is, or FrameRejected saying why it is none."""
        message = self.messages.get(key)
        if message is None:
            raise FrameRejected("unknown id", f"id {key_text(key)} is not in the DBC")
        if fd != bool(message.is_fd):
            raise FrameRejected("frame format", f"{message.name} ({key_text(key)}) is a "
                                                f"{'CAN FD' if message.is_fd else 'classic CAN'} message per the DBC; "
                                                f"this frame is {'CAN FD' if fd else 'classic'}")
        most = FD_MAX_BYTES if message.is_fd else CLASSIC_MAX_BYTES
        if not message.length <= len(data) <= most:
            raise FrameRejected("bad length", f"{message.name} ({key_text(key)}) has {message.length} data bytes "
                                              f"per the DBC{' (CAN FD)' if message.is_fd else ''}; this frame has "
                                              f"{len(data)}")
        return message

    def decode(self, key: int, data: bytes, fd: bool = False) -> dict[str, float]:
        """System signals carried by this frame (none for a DBC message the system does not use);
        raises FrameRejected for a frame of no DBC message (unknown key, frame format, length)."""
        cache_key = (key | FD_KEY_FLAG if fd else key, data if type(data) is bytes else bytes(data))
        values = self._decode_cache.get(cache_key)
        if values is None:
            message = self.check(key, cache_key[1], fd)
            decoded = message.decode(cache_key[1], decode_choices=False)
            # 15 significant digits drop the binary noise of raw * scale (0.026000000000000002)
            values = {name: float(f"{float(decoded[dbc_name]):.15g}") for name, dbc_name in self._by_key.get(key, [])}
            if len(self._decode_cache) >= DECODE_CACHE_SIZE:
                self._decode_cache.clear()
            self._decode_cache[cache_key] = values
        return values

    def decode_frames(self, key: int, payload: np.ndarray, length: np.ndarray, fd: np.ndarray
                      ) -> dict[str, np.ndarray]:
        """decode over many frames of one DBC message, given as rows of `payload` (each its first
        `length` bytes): {system signal: its values}. The bit fields of a plain message (no
        multiplexing, integer signals, at most 8 bytes) are cut from the payloads as 64-bit
        words, each distinct raw value converted once (the very floats decode gives); others go
        frame by frame. FrameRejected's `index` names the first frame that is no DBC message."""
        message = self.messages[key]
        most = FD_MAX_BYTES if message.is_fd else CLASSIC_MAX_BYTES
        bad = (np.asarray(fd, bool) != bool(message.is_fd)) | (length < message.length) | (length > most)
        if bad.any():
            i = int(np.argmax(bad))
            try:
                self.check(key, payload[i, :length[i]].tobytes(), bool(fd[i]))
            except FrameRejected as exc:
                exc.index = i
                raise
        names = self._by_key.get(key, [])
        if not names:
            return {}
        signals = [message.get_signal_by_name(dbc) for _, dbc in names]
        if message.is_multiplexed() or most > CLASSIC_MAX_BYTES or any(s.is_float or s.length > 63 for s in signals):
            out = {name: np.empty(len(payload)) for name, _ in names}
            for i in range(len(payload)):
                try:
                    values = self.decode(key, payload[i, :length[i]].tobytes(), bool(fd[i]))
                except DecodeError as exc:
                    exc.index = i
                    raise
                for name, _ in names:
                    out[name][i] = values[name]
            return out
        words = np.ascontiguousarray(payload[:, :CLASSIC_MAX_BYTES])
        little, big = words.view("<u8")[:, 0], words.view(">u8")[:, 0]
        out = {}
        for (name, _), sig in zip(names, signals):
            mask = np.uint64((1 << sig.length) - 1)
            if sig.byte_order == "little_endian":
                raw = (little >> np.uint64(sig.start)) & mask
            else:  # cantools' Motorola numbering: the MSB's place counted from the payload's first bit
                msb = 8 * (sig.start // 8) + (7 - sig.start % 8)
                raw = (big >> np.uint64(64 - msb - sig.length)) & mask
            raw = raw.astype(np.int64)
            if sig.is_signed:
                raw = np.where(raw >= 1 << (sig.length - 1), raw - (1 << sig.length), raw)
            out[name] = self.value_of(name, raw)
        return out

    def limits(self, name: str) -> tuple[float | None, float | None]:
        """The DBC's [minimum, maximum] of a signal, where encoding saturates (None: unbounded)."""
        return self._limits[name]

    def resolution(self, name: str) -> float:
        """The smallest step of a signal's value on the bus (its DBC scale)."""
        return abs(float(self._scaling[name][0]))

    def raw(self, name: str, value: float) -> int:
        """The raw DBC field a decoded value came from."""
        scale, offset = self._scaling[name]
        return round((value - offset) / scale)

    def value(self, name: str, raw: int) -> float:
        """The decoded value of a raw DBC field, the very float decode gives for it."""
        scale, offset = self._scaling[name]
        return float(f"{float(raw * scale + offset):.15g}")

    def raw_of(self, name: str, values) -> np.ndarray:
        """raw over an array of decoded values."""
        scale, offset = self._scaling[name]
        return np.round((np.asarray(values, dtype=float) - offset) / scale).astype(np.int64)

    def value_of(self, name: str, raws) -> np.ndarray:
        """value over an array of raw fields (each distinct one formatted once, and remembered:
        a simulation campaign decodes the same few hundred raws run after run)."""
        raws = np.asarray(raws, dtype=np.int64)
        uniques, back = np.unique(raws, return_inverse=True)
        known = self._values.setdefault(name, {})
        if len(known) > ENCODE_CACHE_SIZE:
            known.clear()
        values = np.array([known[r] if r in known else known.setdefault(r, self.value(name, r)) for r in uniques.tolist()])
        return values[back.reshape(raws.shape)] if raws.size else np.zeros(raws.shape)

    def decode_one(self, name: str, key: int, data: bytes) -> float:
        """Signal `name`'s physical value from one frame's payload."""
        return self.decode(key, data)[name]
