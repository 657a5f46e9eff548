"""What Lesi et al. publish, kept in one place for idtool to set its own results beside: the
reports compare with these figures, no stage computes with them."""

from __future__ import annotations

__all__ = ["PAPER_COLUMNS", "PAPER_HAND_SET", "PAPER_TABLE_II"]

# Section V's hand-set noise of the DC motor's filters, per built-in system and loop (calibrate
# reports them beside the Q and R it estimates from the data)
PAPER_HAND_SET = {"dc_motor": {"speed": {"Q": 0.005, "R": 0.1}, "controller": {"Q": 0.5, "R": 0.0005},
                               "current": {"Q": "1e-5 I", "R": 0.2}}}

# Table II: the residual pattern over r_speed, r_ctrl, DC current (load), r_DC -> the attacks it
# points to (target, class), and whether under load (localize compares its derived table with it)
PAPER_COLUMNS = ("r_speed", "r_ctrl", "DC current", "r_DC")
PAPER_TABLE_II = (
    ((1, 0, 0, 0), (("sensor", "internal"), ("actuator", "internal")), False),
    ((1, 0, 1, 0), (("sensor", "internal"), ("actuator", "internal")), True),
    ((0, 1, 0, 1), (("sensor", "external"),), False),
    ((0, 1, 1, 1), (("sensor", "external"),), True),
    ((0, 1, 0, 0), (("controller", "internal"),), False),
    ((1, 1, 1, 0), (("controller", "internal"),), True),
    ((1, 1, 0, 1), (("controller", "external"),), False),
    ((1, 1, 1, 1), (("controller", "external"),), True),
)
