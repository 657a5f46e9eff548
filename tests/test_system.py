"""The system description: the default loads, and every malformed file is refused by key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from toolchain.cli import main
from toolchain.errors import InputError
from toolchain.system import load_system

DEFAULT = Path(__file__).resolve().parents[1] / "datasets" / "dc_motor" / "system.toml"


def test_default_system_declares_the_papers_testbed(system):
    assert system.name == "dc_motor"
    assert system.sample_time == 0.05
    assert list(system.signals) == ["setpoint", "speed", "pwm", "current"]
    assert system.roles.plant_inputs == ("pwm",) and system.roles.plant_outputs == ("speed",)
    assert system.roles.context == ("current",)
    loops = {name: (loop.kind, loop.inputs, loop.outputs) for name, loop in system.loops.items()}
    assert loops == {"speed": ("plant", ("pwm",), ("speed",)), "controller": ("controller", ("setpoint", "speed"), ("pwm",)),
                     "current": ("context", ("pwm",), ("current",)),
                     "armature": ("plant", ("pwm", "speed"), ("current",))}  # the load-free armature equation
    # the paper's r_speed, r_ctrl and r_DC: the armature is a second plant loop, not the plant's
    assert system.loops_by_kind() == {"plant": "speed", "controller": "controller", "context": "current"}
    assert system.signals["speed"].message == "Speed" and system.signals["speed"].can_id == 0x110
    assert system.ecu_with_role("controller").receives == ("speed", "setpoint")
    assert system.platform.controller_trigger == "each_frame"
    assert system.platform.injection_rate == 10.0


def test_a_path_names_a_file_too(system):
    assert load_system(DEFAULT).signals == system.signals


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT.read_text()
    assert old in text, old
    path = tmp_path / "system.toml"
    path.write_text(text.replace(old, new, 1))
    (tmp_path / "dc_motor.dbc").write_bytes((DEFAULT.parent / "dc_motor.dbc").read_bytes())
    return path


@pytest.mark.parametrize("old, new, key, problem", [
    ('outputs = ["speed"]\n\n[loops.controller]', 'outputs = ["sped"]\n\n[loops.controller]',
     "loops.speed.outputs", "unknown signal 'sped'"),
    ('plant_inputs = ["pwm"]', 'plant_inputs = ["torque"]', "roles.plant_inputs", "unknown signal 'torque'"),
    ("sample_time = 0.05", "sample_time = 0", "sample_time", "must be 0.0001 to 60 s"),
    ("sample_time = 0.05", "sample_time = -1", "sample_time", "must be 0.0001 to 60 s"),
    ("sample_time = 0.05", 'sample_time = "50ms"', "sample_time", "expected a number"),
    ("sample_time = 0.05", "", "sample_time", "missing"),
    ("can_id = 0x110", "can_id = 0x7FF", "signals.speed.can_id", "not in dc_motor.dbc"),
    ('dbc_signal = "Speed"', 'dbc_signal = "Velocity"', "signals.speed.dbc_signal", "no signal 'Velocity'"),
    ('kind = "plant"', 'kind = "observer"', "loops.speed.kind", "must be one of"),
    ('inputs = ["setpoint", "speed"]', 'inputs = ["speed"]', "loops.controller.inputs", "[setpoint, measured output]"),
    ('receives = ["speed", "setpoint"]', 'receives = ["spead"]', "ecus.controller.receives", "unknown signal"),
    ('controller_trigger = "each_frame"', 'controller_trigger = "sometimes"', "platform.controller_trigger", "must be one of"),
    ("injection_rate = 10.0", "injection_rate = 10.0\nrate_limit = 3", "platform.rate_limit", "unknown key"),
    ('dbc = "dc_motor.dbc"', 'dbc = "missing.dbc"', "dbc", "does not exist"),
    ('outputs = ["speed"]\n\n[loops.controller]', 'outputs = ["speed"]\nexogenous_inputs = true\n\n[loops.controller]',
     "loops.speed.exogenous_inputs", "under feedback"),
])
def test_bad_description_names_the_key(tmp_path, old, new, key, problem):
    path = _variant(tmp_path, old, new)
    with pytest.raises(InputError) as err:
        load_system(path)
    assert err.value.source == str(path)
    assert err.value.place == key
    assert problem in err.value.problem


def test_bad_description_through_the_cli_is_one_line_and_status_2(tmp_path, capsys):
    path = _variant(tmp_path, "sample_time = 0.05", "sample_time = 0")
    out = tmp_path / "x.csv"
    status = main(["simulate", "--scenario", "nominal", "--system", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert re.fullmatch(r"idtool: error: .*system\.toml:sample_time: must be 0\.0001 to 60 s.*\n", err)
    assert not out.exists()


def test_invalid_toml_and_unknown_system(tmp_path):
    bad = tmp_path / "s.toml"
    bad.write_text("name = \n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_system(bad)
    with pytest.raises(InputError, match="no such system description.*dc_motor"):
        load_system("lane_keeping_v9")
