"""localize: the table is derived from what the detectors observe, and judged on held-out runs."""

from __future__ import annotations

import functools
import json

import pytest

from tests.same_output import assert_same_output
from toolchain.cli import main
from toolchain.localize import LocalizeOptions, localize, to_csv, to_markdown
from toolchain.localize.montecarlo import Campaign, plan, run_all, truth
from toolchain.localize.table import derive, nearest_rows, pattern_of
from toolchain.localize.table import lookup_pattern as lookup
from toolchain.paper import PAPER_TABLE_II
from toolchain.system import load_system

from .conftest import REPO

CAL, MODEL = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
SMALL = ("nominal", "S1", "S2", "S3", "S6", "S10")


@functools.lru_cache(maxsize=None)
def _small(jobs: int = 1) -> dict:
    return localize(load_system("dc_motor"), "dc_motor", CAL, MODEL,
                    LocalizeOptions(runs=2, seed=3, jobs=jobs, scenarios=SMALL, duration=20.0))


def test_plan_is_deterministic_and_varies_the_runs():
    a, b = plan(4, 1), plan(4, 1)
    assert a == b
    s2 = [s for s in a if s.scenario == "S2"]
    assert len({s.seed for s in s2}) == 4 and len({s.magnitude for s in s2}) == 4
    assert all(0.07 <= s.magnitude <= 0.13 for s in a)
    assert [s.held_out for s in s2] == [False, True, False, True]
    assert plan(4, 2) != a


def test_truth_comes_from_the_attack_point_and_the_victim_ecu(system):
    assert truth(system, "S2") == {"target": "sensor", "class": "internal", "load": False}
    assert truth(system, "S5") == {"target": "sensor", "class": "external", "load": True}
    assert truth(system, "S8") == {"target": "controller", "class": "external", "load": False}
    assert truth(system, "S6")["target"] == "actuator"
    assert truth(system, "S1") == {"target": None, "class": None, "load": True}


def _record(scenario, pattern, context, held_out=False, target=("sensor", "internal"), load=False):
    return {"spec": {"scenario": scenario, "held_out": held_out}, "target": target[0], "class": target[1],
            "load": load, "pattern": dict(zip(("speed", "controller", "current", "armature"), pattern)),
            "context_in_window": context, "delay": 1, "monitored_samples": 100, "false_alarm_events": 0,
            "baseline": {"delay": None, "false_alarm_events": 0, "monitored_samples": 100}}


def test_rows_follow_the_observations_not_a_fixed_table(system):
    nominal = {"spec": {"scenario": "nominal", "held_out": False}, "target": None, "class": None, "load": False,
               "pattern": None, "context_q999": 0.1}
    records = [nominal, _record("S2", (1, 0, 0, 1), 0.0), _record("S6", (1, 0, 0, 1), 0.0, target=("actuator", "internal")),
               _record("S3", (1, 0, 0, 1), 0.5, load=True)]
    table = derive(records, system)
    rows = {tuple(r["pattern"]): r for r in table["rows"]}
    assert rows[(1, 0, 0, 1, 0)]["ambiguous"] and rows[(1, 0, 0, 1, 0)]["scenarios"] == ["S2", "S6"]
    assert rows[(1, 0, 0, 1, 1)]["attack"] == "sensor/internal" and rows[(1, 0, 0, 1, 1)]["load"] == [True]
    assert any("cannot tell" in n for n in table["notes"])
    # the same scenario observed differently gives a different table
    records[2] = _record("S6", (0, 0, 0, 1), 0.0, target=("actuator", "internal"))
    rows = {tuple(r["pattern"]): r for r in derive(records, system)["rows"]}
    assert not rows[(1, 0, 0, 1, 0)]["ambiguous"] and rows[(0, 0, 0, 1, 0)]["attack"] == "actuator/internal"
    assert lookup((0, 0, 0, 1, 0), derive(records, system)["rows"])[0] == "actuator/internal"
    assert lookup((1, 1, 1, 1, 1), derive(records, system)["rows"])[0] == "unknown pattern"
    assert lookup(None, [])[0] == "not detected"


def test_simulated_table_localizes_sensor_and_controller_attacks():
    result = _small()
    rows = {r["attack"]: r for r in result["rows"]}
    s2 = next(r for r in result["rows"] if "S2" in r["scenarios"])
    s10 = next(r for r in result["rows"] if "S10" in r["scenarios"])
    assert s2["pattern"][0] == 1 and s2["pairs"] == [["sensor", "internal"]]
    assert s10["pattern"][1] == 1 and s10["pairs"] == [["controller", "internal"]]
    assert "sensor/internal" in rows
    q = result["quality"]["scenarios"]
    assert q["S2"]["detection_rate"] == 1.0 and q["S2"]["localization_accuracy"] == 1.0
    assert q["S2"]["delay_median"] <= 3
    assert q["S10"]["detection_rate"] == 1.0 and q["S10"]["baseline_detection_rate"] == 0.0  # baseline trusts the controller
    assert q["nominal"]["false_alarm_events"] == 0 and q["S1"]["false_alarm_events"] == 0
    assert q["S6"]["detection_rate"] == 1.0  # an actuator bias is not taken for load
    assert len(result["paper_table_ii"]) == len(PAPER_TABLE_II)
    md, csv = to_markdown(result), to_csv(result)
    assert "Beside the paper's Table II" in md and csv.splitlines()[0].startswith("r_speed,r_controller,r_current,r_armature")


def test_jobs_do_not_change_the_result():
    assert json.dumps(_small(1), sort_keys=True) == json.dumps(_small(2), sort_keys=True)


def test_records_do_not_depend_on_the_process_count():
    specs = [s for s in plan(2, 5, ("S2", "S12"), 15.0)]
    campaign = Campaign("dc_motor", CAL, MODEL)
    assert run_all(specs, campaign, 1) == run_all(specs, campaign, 2)


def test_context_flag_uses_the_nominal_band(system):
    rec = _record("S3", (1, 0, 0, 1), 0.3, load=True)
    assert pattern_of(rec, system, 0.2)[-1] == 1 and pattern_of(rec, system, 0.4)[-1] == 0


def test_the_table_follows_the_platform_semantics():
    """Nothing of the table is written by hand: which of a period's duplicated frames the IDS
    samples changes what an external sensor attack (S4) looks like. (Runs of 30 s: in 20 s runs
    the attack may start by 4.4 s, and since the IDS is judged from its first sample both
    semantics then show S4 alike, before the duplicates' effect builds up.)"""
    system = load_system("dc_motor")
    default, first = (localize(system, "dc_motor", CAL, MODEL, LocalizeOptions(runs=2, seed=4, scenarios=("nominal", "S4"),
                                                                                duration=30.0, platform=p))
                      for p in ((), ("ids_sample=first",)))
    assert default["rows"][0]["pattern"] != first["rows"][0]["pattern"]
    assert first["platform"]["ids_sample"] == "first" and first["platform_changes"] == ["ids_sample=first"]


@pytest.mark.parametrize("argv, expect", [
    (["--platform", "ids_sample=middle"], "platform.ids_sample"),
    (["--platform", "nonsense"], "KEY=VALUE"),
    (["--platform", "bus_speed=3"], "unknown key"),
    (["--runs", "1"], "--runs"),
    (["--calibration", "nope.json"], "nope.json"),
    (["--jobs", "0"], "--jobs"),
    (["-o", "table.txt"], "table.txt"),
])
def test_bad_input_is_one_line_and_exit_2(argv, expect, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["localize", "--model", MODEL] + (["--calibration", CAL] if "--calibration" not in argv else []) + argv
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0]
    assert not list(tmp_path.iterdir())


def test_committed_localization_is_what_the_stage_writes(tmp_path, monkeypatch):
    """generated/localization.{json,md,csv}: regenerated byte for byte (10 runs per scenario)."""
    monkeypatch.chdir(REPO)
    out = tmp_path / "localization.json"
    assert main(["localize", "--runs", "10", "--jobs", "2", "-o", str(out)]) == 0
    for suffix in (".json", ".md", ".csv"):
        assert_same_output(out.with_suffix(suffix).read_bytes(), (REPO / "generated" / f"localization{suffix}").read_bytes(),
                           f"localization{suffix}")


def test_one_outlier_in_100_runs_makes_no_row_but_a_recurring_pattern_does(system):
    """One outlier among 100 runs must not turn a clean row ambiguous (it is reported instead);
    a pattern that recurs (2 of 100) is part of what the scenario does and makes the row ambiguous."""
    nominal = {"spec": {"scenario": "nominal", "held_out": False}, "target": None, "class": None, "load": False,
               "pattern": None, "context_q999": 0.1}
    records = [nominal] + [_record("S5", (1, 1, 0, 1), 0.5, target=("sensor", "external"), load=True)] * 99
    records += [_record("S5", (0, 1, 0, 0), 0.5, target=("sensor", "external"), load=True)]
    records += [_record("S9", (0, 1, 0, 0), 0.5, target=("controller", "external"), load=True)] * 100
    table = derive(records, system)
    rows = {tuple(r["pattern"]): r for r in table["rows"]}
    assert rows[(0, 1, 0, 0, 1)]["attack"] == "controller/external" and not rows[(0, 1, 0, 0, 1)]["ambiguous"]
    assert rows[(1, 1, 0, 1, 1)]["attack"] == "sensor/external"
    assert any("S5 showed pattern [0, 1, 0, 0, 1] in 1 of 100" in n for n in table["notes"])
    records[1] = _record("S5", (0, 1, 0, 0), 0.5, target=("sensor", "external"), load=True)  # 2 of 100 now
    rows = {tuple(r["pattern"]): r for r in derive(records, system)["rows"]}
    assert rows[(0, 1, 0, 0, 1)]["ambiguous"] and rows[(0, 1, 0, 0, 1)]["scenarios"] == ["S5", "S9"]


def test_a_pattern_one_bit_from_observed_rows_is_reported_as_their_union():
    """A residual just under its threshold (or one more just over it) must not leave an attack
    unlocalized; two bits away, or no residual bit at all, stays unknown."""
    def row(pattern, pairs, scenarios):
        return {"pattern": list(pattern), "pairs": [list(p) for p in pairs], "scenarios": scenarios, "load": [False]}

    rows = [row((1, 0, 0, 1, 0), [("sensor", "internal")], ["S2"]),
            row((0, 0, 0, 1, 1), [("actuator", "internal")], ["S7"]),
            row((0, 1, 0, 0, 0), [("controller", "internal")], ["S10"])]
    fallback = {tuple(r["pattern"]): r for r in nearest_rows(rows, 5, 4)}
    assert fallback[(1, 0, 0, 0, 0)]["attack"] == "sensor/internal"  # the armature just under its threshold
    both = fallback[(0, 0, 0, 1, 0)]  # one bit from S2's row and from S7's
    assert both["attack"] == "actuator/internal or sensor/internal" and both["ambiguous"]
    assert both["nearest"] == [[1, 0, 0, 1, 0], [0, 0, 0, 1, 1]]
    assert (1, 1, 1, 1, 1) not in fallback and (0, 0, 0, 0, 1) not in fallback  # two bits off; no residual
    assert not set(fallback) & {tuple(r["pattern"]) for r in rows}
    assert lookup((1, 0, 0, 0, 0), rows + list(fallback.values()))[0] == "sensor/internal (nearest rows)"
    assert lookup((1, 1, 1, 1, 1), rows + list(fallback.values()))[0] == "unknown pattern"
