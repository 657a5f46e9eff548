"""The detector parameter records: calibration.json's names, read back as written, and their
mappings into the ECU's units."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from toolchain.artifacts import json_ready
from toolchain.detectors import Replica, Schedule, Threshold
from toolchain.detectors.artifact import load_detectors, load_model
from toolchain.detectors.detector import detector_json
from toolchain.errors import InputError
from toolchain.schema import Fields
from toolchain.system import load_system

GENERATED = Path(__file__).resolve().parents[1] / "generated"

finite = st.floats(-1e6, 1e6, allow_nan=False)
positive = st.floats(1e-6, 1e6, allow_nan=False)
counts = st.integers(0, 1000)


@given(kind=st.sampled_from(["fixed", "adaptive"]), g=positive, a=positive, c0=finite)
def test_a_threshold_reads_back_as_written(kind, g, a, c0):
    thr = Threshold(kind, g, a if kind == "adaptive" else 0.0, c0 if kind == "adaptive" else 0.0)
    assert Threshold.from_fields(Fields("calibration.json", thr.to_json("current"))) == thr


@given(c0=finite, lead=st.integers(0, 7), hold=counts, sign=st.sampled_from([-1, 0, 1]), window=st.integers(0, 20),
       confirm=st.integers(0, 7), guard=counts, step=st.floats(0, 1e3), limits=st.none() | st.tuples(finite, finite))
def test_a_schedule_reads_back_as_written_or_is_refused_saying_why(c0, lead, hold, sign, window, confirm, guard, step,
                                                                     limits):
    sch = Schedule(c0, lead, hold, sign, window, confirm, guard, step, limits)
    valid = (not confirm or confirm > lead) and (limits is None or limits[0] < limits[1]) and (limits or not guard)
    if valid:
        assert Schedule.from_fields(Fields("calibration.json", sch.to_json())) == sch
    else:
        with pytest.raises(InputError, match="calibration.json:(confirm_lead|input_limits): (must|missing)"):
            Schedule.from_fields(Fields("calibration.json", sch.to_json()))


def test_an_adaptive_threshold_never_falls_below_its_nominal_level():
    thr = Threshold("adaptive", 10.0, 2.0, 1.5)
    np.testing.assert_array_equal(thr.values(np.array([-5.0, 1.5, 3.0]), 3), [13.0, 13.0, 16.0])
    np.testing.assert_array_equal(Threshold("fixed", 10.0).values(np.array([3.0]), 1), [10.0])
    np.testing.assert_array_equal(thr.values(None, 2), [10.0, 10.0])  # no context: the nominal one


def test_mappings_move_levels_into_the_ecus_units_and_keep_the_counts():
    sch = Schedule(0.5, 2, 30, -1, 5, 6, 8, 64.0, (0.0, 255.0))
    counts_of = sch.mapped(lambda v: v * 4, lambda v: v / 2)
    assert counts_of == dataclasses.replace(sch, c0=2.0, guard_step=32.0, input_limits=(0.0, 127.5))
    assert Schedule().mapped(lambda v: v + 1, lambda v: v + 1).input_limits is None
    rep = Replica((0.0, 255.0), 1.0).mapped(lambda v: v * 2)
    assert rep == Replica((0.0, 510.0), 2.0)
    assert Threshold("adaptive", 9.0, 3.0, 1.0).mapped(lambda v: v * 2) == Threshold("adaptive", 18.0, 6.0, 2.0)


def test_a_replica_writes_its_deadband_only_where_it_has_one():
    assert Replica.json_fields(None) == {"command_limits": None}
    assert Replica.json_fields(Replica((0.0, 255.0))) == {"command_limits": [0.0, 255.0]}
    fields = Replica.json_fields(Replica((0.0, 255.0), 1.0))
    assert fields["rounding_deadband"] == 1.0 and "rounding_deadband_form" in fields


def test_records_are_values_a_copy_of_a_detector_never_shares_a_change():
    sch = Schedule(0.5, 2, 30)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sch.c0 = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("system_name", ["dc_motor", "lane_keeping"])
def test_a_detector_read_from_calibration_json_writes_back_the_same(system_name):
    """artifact.load_detectors is the inverse of detector.detector_json: every parameter of every
    kind survives the round trip, under the names calibration.json gives it."""
    system = load_system(system_name)
    root = GENERATED / {"dc_motor": "", "lane_keeping": "lane_keeping"}[system_name]
    model_data = load_model(root / "model.json", system)
    written = json.loads((root / "calibration.json").read_text())["detectors"]
    for name, det in load_detectors(root / "calibration.json", system, model_data).items():
        again = json.loads(json.dumps(json_ready(detector_json(det))))
        _assert_same(again, {k: written[name][k] for k in again}, name)


def _assert_same(a, b, where: str) -> None:
    """Equal, the numbers to 1e-10 (L = A K and Sigma^-1 are computed again, not read)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and a and not isinstance(a[0], (int, float, list)):
        assert a == b, where
    elif isinstance(a, (int, float, list)) and not isinstance(a, bool):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-10, atol=1e-15, err_msg=where)
    else:
        assert a == b, where
