"""Signal values <-> CAN payloads, per the system's DBC (cantools does the bit layout)."""

from __future__ import annotations

import cantools

from .system import SystemDescription


class SignalCodec:
    """Encodes one system signal into its frame and decodes frames into system signals.

    Encoding saturates at the DBC's [minimum, maximum] as ECU firmware does; decoding is cached
    per payload because a control loop repeats the same few payloads many times.
    """

    def __init__(self, system: SystemDescription):
        self.db = system.load_dbc()
        self.signals = system.signals
        self._by_id: dict[int, list[tuple[str, str]]] = {}
        self._limits: dict[str, tuple[float | None, float | None]] = {}
        for name, sig in system.signals.items():
            self._by_id.setdefault(sig.can_id, []).append((name, sig.dbc_signal))
            dbc_sig = self.db.get_message_by_frame_id(sig.can_id).get_signal_by_name(sig.dbc_signal)
            self._limits[name] = (dbc_sig.minimum, dbc_sig.maximum)
        self._decode_cache: dict[tuple[int, bytes], dict[str, float]] = {}
        self._encode_cache: dict[tuple[str, float], tuple[int, bytes]] = {}

    @property
    def known_ids(self) -> set[int]:
        return {m.frame_id for m in self.db.messages}

    def encode(self, name: str, value: float) -> tuple[int, bytes]:
        """(can_id, payload) of one signal's frame; memoized on the exact value (a simulation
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
        message = self.db.get_message_by_frame_id(sig.can_id)
        data = message.encode({sig.dbc_signal: value}, scaling=True, padding=True, strict=True)
        return sig.can_id, bytes(data)

    def decode(self, can_id: int, data: bytes) -> dict[str, float]:
        """System signals carried by this frame; raises KeyError / cantools DecodeError."""
        key = (can_id, data if type(data) is bytes else bytes(data))
        values = self._decode_cache.get(key)
        if values is None:
            decoded = self.db.decode_message(can_id, key[1], decode_choices=False)
            # 15 significant digits drop the binary noise of raw * scale (0.026000000000000002)
            values = {name: float(f"{float(decoded[dbc_name]):.15g}") for name, dbc_name in self._by_id.get(can_id, [])}
            self._decode_cache[key] = values
        return values

    def decode_one(self, name: str, can_id: int, data: bytes) -> float:
        return self.decode(can_id, data)[name]


DecodeError = cantools.database.errors.DecodeError
ENCODE_CACHE_SIZE = 100_000
