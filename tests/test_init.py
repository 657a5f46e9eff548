"""`idtool init`: a system TOML drafted from a DBC and a log; filled in with the roles and loops,
it reads the log as the hand-written description does."""

from __future__ import annotations

import re
import tomllib

import cantools
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tests.conftest import REPO
from toolchain.cli import main
from toolchain.draft import identifier, round_period
from toolchain.logs import read_log
from toolchain.system import load_system

DC = REPO / "datasets" / "dc_motor"
FIXTURE = REPO / "tests" / "fixtures" / "real"
DC_ROLES = """
[roles]
setpoint = "setpoint"
plant_inputs = ["pwm"]
plant_outputs = ["speed"]
context = ["current"]

[loops.speed]
kind = "plant"
inputs = ["pwm"]
outputs = ["speed"]
"""


def _fill(text: str, roles: str) -> str:
    """The draft with its commented roles and loops replaced by `roles`, put before the ECUs."""
    head, ecus = text.split("# Who sends and receives what", 1)
    return head + roles + "\n# Who sends and receives what" + ecus


def test_a_draft_from_the_dbc_and_a_log_reads_the_log_as_the_hand_written_description(tmp_path, capsys):
    out = tmp_path / "motor.toml"
    assert main(["init", "--dbc", str(DC / "dc_motor.dbc"), str(DC / "nominal.log"), "-o", str(out)]) == 0
    assert "4 signals, sample_time = 0.05" in capsys.readouterr().out
    text = out.read_text()
    assert "sample_time = 0.05" in text and '#sample_anchor = "speed"' in text
    assert 'role = "controller"  # guessed from the name' in text and 'receives = ["speed", "setpoint"]' in text
    with pytest.raises(Exception, match="roles"):
        load_system(out)  # until the roles are filled in
    out.write_text(_fill(text, DC_ROLES).replace('role = "..."', 'role = "context_sensor"'))
    ours, theirs = load_system(out), load_system("dc_motor")
    a, b = read_log(DC / "nominal.log", ours).samples, read_log(DC / "nominal.log", theirs).samples
    assert a[b.columns].equals(b)
    assert main(["decode", str(DC / "nominal.log"), "--system", str(out)]) == 0


def test_a_real_car_log_drafts_its_described_messages_and_counts_the_others(tmp_path, capsys):
    out = tmp_path / "car.toml"
    assert main(["init", "--dbc", str(FIXTURE / "sample_can_spec.dbc"), str(FIXTURE / "motec_1s5.log"),
                 "--name", "Race Car", "-o", str(out)]) == 0
    text = out.read_text()
    assert 'name = "race_car"' in text and "[signals.speed]" in text and "can_id = 0xD1" in text
    assert re.search(r"\d+ frames of ids the DBC does not describe", text) and "[ecus]" in text
    assert "message ID_D1 (id 0xD1, 4 bytes, period 20 ms" in text  # SPEED: the anchor this user picks
    text = re.sub(r"sample_time = \S+", "sample_time = 0.02", text)
    out.write_text(_fill(text, '\n[roles]\nplant_inputs = ["throttle"]\nplant_outputs = ["speed"]\n'
                               '[loops.speed]\nkind = "plant"\ninputs = ["throttle"]\noutputs = ["speed"]\n'))
    system = load_system(out)
    assert system.sample_time == 0.02 and len(system.signals) == 20
    log = read_log(FIXTURE / "motec_1s5.log", system, require=["speed", "throttle"])
    assert log.skipped["unknown id"] > 0 and len(log.samples) > 40  # 1.5 s at 20 ms, once every signal came
    # THROTTLE comes every 10 ms: two frames a sample is its usual, not a masquerade; a third is
    lines = (FIXTURE / "motec_1s5.log").read_text().splitlines()
    extra = [line for line in lines if " 140#" in line][100:110:2]
    (tmp_path / "masq.log").write_text("\n".join(sorted(lines + extra,
                                                         key=lambda x: float(x[1:x.index(")")]))) + "\n")
    capsys.readouterr()
    assert main(["decode", str(FIXTURE / "motec_1s5.log"), "--system", str(out), "--require", "speed"]) == 0
    assert "throttle:" not in capsys.readouterr().out
    assert main(["decode", str(tmp_path / "masq.log"), "--system", str(out), "--require", "speed"]) == 0
    assert "throttle: more than its usual 2 frames in 5 of" in capsys.readouterr().out


def test_drafts_are_refused_clearly(tmp_path, capsys):
    out = tmp_path / "x.toml"
    out.write_text("")
    assert main(["init", "--dbc", str(DC / "dc_motor.dbc"), "-o", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["init", "--dbc", str(tmp_path / "none.dbc"), "-o", str(tmp_path / "a.toml")]) == 2
    assert "none.dbc: no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ not a dbc")
    assert main(["init", "--dbc", str(bad), "-o", str(tmp_path / "b.toml")]) == 2
    assert "not a readable DBC" in capsys.readouterr().err
    other = tmp_path / "other.log"
    other.write_text("(1.000000) can0 7FF#00\n(1.010000) can0 7FF#00\n")
    assert main(["init", "--dbc", str(DC / "dc_motor.dbc"), str(other), "-o", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err
    assert "no frame of a message dc_motor.dbc describes" in err and err.count("\n") == 1
    assert not any(p.name.endswith(".toml") and p.name != "x.toml" for p in tmp_path.iterdir())


def test_a_draft_without_a_log_says_where_its_sample_time_came_from(tmp_path):
    out = tmp_path / "motor.toml"
    assert main(["init", "--dbc", str(DC / "dc_motor.dbc"), "-o", str(out)]) == 0
    assert "a GUESS (no log and no cycle time in the DBC)" in out.read_text()


def test_names_and_periods_as_a_system_description_takes_them():
    taken: set[str] = set()
    assert [identifier(n, taken) for n in ("SpeedSensor", "WS_FL", "class", "2nd", "SpeedSensor")] == [
        "speed_sensor", "ws_fl", "s_class", "s_2nd", "speed_sensor_2"]
    assert round_period(0.009983) == 0.01 and round_period(0.0500004) == 0.05 and round_period(0.0123456) == 0.0123


# hostile text: anything a DBC, a file name or --name may hold, but what each cannot (a DBC
# string has no '"'; a file name no '/' or NUL; no lone surrogates, which no TOML can hold)
_TRICKS = st.sampled_from(list("\n\r\t\x01\x1b\x7f[]=#'\\. é"))  # what breaks a quoted TOML string or a comment
_UNIT = st.text(_TRICKS | st.characters(max_codepoint=0x7E, blacklist_characters='"'), min_size=1, max_size=24)
_NAME = st.text(_TRICKS | st.characters(blacklist_categories=("Cs",), blacklist_characters='"/\0'), min_size=1, max_size=24)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(unit=_UNIT, name=st.text(_TRICKS | st.just('"'), min_size=1) | _NAME, file_name=_NAME)
@example(unit="a\n[roles]", name="-:", file_name='x"\n[x]')  # a name like an option, a newline in each
def test_a_draft_parses_back_to_what_was_meant_whatever_the_names(tmp_path_factory, unit, name, file_name):
    """Units with newlines or control characters, a --name or a DBC file name that would close a
    string and open a table: the draft is valid TOML whose values are the DBC's and the user's,
    with nothing injected, and `check` reads it (and asks for what a draft leaves out)."""
    folder = tmp_path_factory.mktemp("draft")
    dbc = folder / f"{file_name}.dbc"  # cantools knows a DBC by its suffix
    text = (DC / "dc_motor.dbc").read_text().replace('"rpm"', f'"{unit}"', 1)
    try:
        dbc.write_text(text, encoding="cp1252")  # cantools reads a DBC as cp1252
        read = cantools.database.load_file(str(dbc))
    except OSError:
        return  # a name this file system refuses (too long): nothing to draft from
    except Exception:  # a unit the DBC grammar cannot hold (a trailing backslash escapes the quote)
        return
    out = folder / "draft.toml"
    assert main(["init", "--dbc", str(dbc), f"--name={name}", "-o", str(out)]) == 0  # (a name may start with "-")
    draft = tomllib.loads(out.read_text(encoding="utf-8"))
    speed_unit = next(s.unit for m in read.messages for s in m.signals if s.name == "Speed")
    assert set(draft) == {"name", "description", "sample_time", "dbc", "signals", "ecus"}
    assert draft["name"] == identifier(name, set())
    assert draft["description"] == f"{name}: drafted from {dbc.name}"
    assert (folder / draft["dbc"]).resolve() == dbc.resolve()
    assert draft["signals"]["speed"]["unit"] == (speed_unit or "")
    assert set(draft["signals"]) == {"speed", "pwm", "current", "setpoint"}
    with pytest.raises(Exception) as refused:  # the draft's roles are the user's to fill in
        load_system(out)
    assert "roles" in str(refused.value)


def test_a_log_named_to_inject_tables_only_names_itself_in_a_comment(tmp_path):
    log = tmp_path / 'n\n[roles]\nplant_inputs = ["x"]\n.log'
    log.write_bytes((DC / "nominal.log").read_bytes())
    out = tmp_path / "draft.toml"
    assert main(["init", "--dbc", str(DC / "dc_motor.dbc"), str(log), "-o", str(out)]) == 0
    draft = tomllib.loads(out.read_text(encoding="utf-8"))
    assert set(draft) == {"name", "description", "sample_time", "dbc", "signals", "ecus"}
    assert draft["sample_time"] == load_system("dc_motor").sample_time
