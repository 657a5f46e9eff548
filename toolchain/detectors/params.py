"""The parameters of each detector kind, named once: calibrate's Detector, the ECU's loop
configuration (codegen.config.Loop, its values float32 or fixed-point counts), the Python
reference, the C templates and calibration.json all use these records and these names.

A record is a value (frozen): a detector changes one by `dataclasses.replace`, so copies of a
detector never share a change.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

__all__ = ["Replica", "Schedule", "Threshold"]


@dataclass(frozen=True)
class Threshold:
    """What the statistic is judged against: `g`, or, adaptive, g(c) = a max(c, c0) + g (never
    below the nominal threshold g). calibration.json's `threshold` (the adaptive form names g `b`)."""

    kind: str = "fixed"  # "fixed" | "adaptive"
    g: float = 0.0
    a: float = 0.0
    c0: float = 0.0

    @property
    def adaptive(self) -> bool:
        """Whether the threshold follows the context."""
        return self.kind == "adaptive"

    def values(self, c: np.ndarray | None, n: int) -> np.ndarray:
        """The threshold at each of n samples of context c (the fixed one without a context)."""
        if self.adaptive and c is not None:
            return self.a * np.maximum(c, self.c0) + self.g
        return np.full(n, self.g)

    def to_json(self, context: str | None = None) -> dict[str, Any]:
        """calibration.json's `threshold` (`context`: the signal an adaptive one follows)."""
        if not self.adaptive:
            return {"kind": "fixed", "g": self.g}
        return {"kind": "adaptive", "a": self.a, "b": self.g, "c0": self.c0, "form": "g = a * max(c, c0) + b",
                "context": context}

    @classmethod
    def from_json(cls, d: dict) -> "Threshold":
        """The threshold of calibration.json's `threshold` (checked by schema.check_calibration)."""
        if d["kind"] == "fixed":
            return cls("fixed", float(d["g"]))
        return cls("adaptive", float(d["b"]), float(d["a"]), float(d["c0"]))

    def mapped(self, value: Callable[[float], float]) -> "Threshold":
        """The same threshold with its levels through `value` (float32, or a unit's counts); c0 is a context."""
        return replace(self, g=value(self.g), a=value(self.a), c0=value(self.c0))


@dataclass(frozen=True)
class Schedule:
    """A scheduled detector's rules for its load gain (calibration.json's estimation.schedule,
    without the load filter's matrices). All zero: not scheduled.

    Where c > c0 (load), from `lead` samples before to `hold` after, the filter runs its load
    gain. With load_sign (+1 / -1, the way a load moves the output) a deviation the other way
    cancels the episode, and with change_window W so does a change against it over W samples
    while the context rises. With confirm_lead (> lead) an alarm pointing the load's way is
    decided by a copy whose context runs from confirm_lead samples before. With
    saturation_guard a copy raises no alarm from a sample in load context where the input is
    at input_limits, or moves by more than guard_step in one sample, to saturation_guard samples
    after."""

    c0: float = 0.0
    lead: int = 0
    hold: int = 0
    load_sign: int = 0
    change_window: int = 0
    confirm_lead: int = 0
    saturation_guard: int = 0
    guard_step: float = 0.0
    input_limits: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        """calibration.json's estimation.schedule, without the load filter's matrices."""
        return {"c0": self.c0, "lead": self.lead, "hold": self.hold, "load_sign": self.load_sign,
                "change_window": self.change_window, "confirm_lead": self.confirm_lead,
                "saturation_guard": self.saturation_guard, "guard_step": self.guard_step,
                "input_limits": list(self.input_limits) if self.input_limits else None}

    @classmethod
    def from_json(cls, d: dict) -> "Schedule":
        """The rules of calibration.json's estimation.schedule (checked by schema.check_calibration)."""
        limits = d.get("input_limits")
        return cls(float(d["c0"]), int(d["lead"]), int(d["hold"]), int(d["load_sign"]), int(d["change_window"]),
                   int(d.get("confirm_lead", 0)), int(d.get("saturation_guard", 0)), float(d.get("guard_step", 0.0)),
                   (float(limits[0]), float(limits[1])) if limits else None)

    def mapped(self, context: Callable[[float], float], input_value: Callable[[float], float]) -> "Schedule":
        """The same rules with c0 through `context` and guard_step and input_limits through
        `input_value` (float32, or the context's and the loop's first input's counts)."""
        limits = self.input_limits
        return replace(self, c0=context(self.c0), guard_step=input_value(self.guard_step),
                       input_limits=(input_value(limits[0]), input_value(limits[1])) if limits else None)

    def confirming(self) -> "Schedule":
        """The confirming copy's rules: its context decided confirm_lead samples late."""
        return replace(self, lead=self.confirm_lead, confirm_lead=0)


@dataclass(frozen=True)
class Replica:
    """A controller replica that knows its command saturates at command_limits. Its judged
    residual is the raw one less rounding_deadband toward 0: what the command's integer rounding
    explains (0: not used)."""

    command_limits: tuple[float, float]
    rounding_deadband: float = 0.0

    @staticmethod
    def json_fields(replica: "Replica | None") -> dict[str, Any]:
        """calibration.json's command_limits (None: no replica) and rounding_deadband (where used)."""
        out: dict[str, Any] = {"command_limits": list(replica.command_limits) if replica else None}
        if replica and replica.rounding_deadband:
            out["rounding_deadband"] = replica.rounding_deadband
            out["rounding_deadband_form"] = ("the residual (before the resynchronization's scaling) less this toward "
                                             "0, 0 within it, is what the power judges; the filter learns from the raw one")
        return out

    def mapped(self, value: Callable[[float], float]) -> "Replica":
        """The same replica with its levels through `value` (float32, or the command's counts)."""
        lo, hi = self.command_limits
        return Replica((value(lo), value(hi)), value(self.rounding_deadband))
