"""The identified models beside the testbed simulator's own: whether identification recovers
what generated the logs. Only meaningful for logs of `idtool simulate`, and said so."""

from __future__ import annotations

from ..ident import checks
from ..ident.identify import Identification, complex_json
from .run import reference_models

__all__ = ["compare_with_simulator"]


def compare_with_simulator(identification: Identification) -> None:
    """Where the system's testbed simulator knows a loop's model in closed form, put it beside
    the identified one in that loop's report (key "against_simulator")."""
    system = identification.system
    if not system.simulator:
        return
    for name, (A, B, C, D) in reference_models(system).items():
        if name in identification.loops:
            cmp = checks.against_reference(identification.loops[name].model, (A, B, C, D), system.sample_time)
            cmp["poles_true"] = [complex_json(p) for p in cmp["poles_true"]]
            cmp["note"] = "the testbed simulator's own model: meaningful for logs of `idtool simulate` only"
            identification.loops[name].report["against_simulator"] = cmp
