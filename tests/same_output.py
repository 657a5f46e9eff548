"""Committed outputs against what the stages write here: the same text, numbers to 1e-6.

Same inputs and seed give byte-identical outputs on one machine (the tests that run a stage twice
check that). The committed files were written on another machine, whose OpenBLAS kernel rounds
a few matrix products differently in the last digits (measured: 2.7e-8 relative at most in the
DC motor's model.json, nothing else different). So a committed output must be the same text,
word for word, with every number equal to 1e-6 relative: a real change of a stage still fails.
calibration.json is held to SOLVER_RTOL: its stealthy bounds are convex programs' optima, as
exact as the solver's tolerances (Clarabel's 1e-8 gaps); a fresh install's cvxpy and Clarabel
moved them by up to 1.9e-6 relative (2026-12-24), its thresholds and noise by 8e-8 at most.
"""

from __future__ import annotations

import re

NUMBER = re.compile(r"-?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
RTOL, ATOL = 1e-6, 1e-9
SOLVER_RTOL = 1e-5  # numbers that come out of a convex solver


def assert_same_output(new: bytes, committed: bytes, what: str, rtol: float = RTOL) -> None:
    if new == committed:
        return
    a, b = new.decode(), committed.decode()
    words_a, words_b = NUMBER.split(a), NUMBER.split(b)
    assert words_a == words_b, f"{what}: the text differs (not only numbers): run the stage and commit its output"
    worst = (0.0, "", "")
    for x, y in zip(NUMBER.findall(a), NUMBER.findall(b)):
        if x != y:
            fx, fy = float(x), float(y)
            excess = (abs(fx - fy) - ATOL) / max(abs(fx), abs(fy), ATOL)
            worst = max(worst, (excess, x, y))
    assert worst[0] <= rtol, f"{what}: {worst[1]} where the committed file has {worst[2]} ({worst[0]:.2g} relative)"
