"""The command line: subcommands, output formats, and errors before any work is done."""

from __future__ import annotations

import subprocess
import sys

import pytest

from toolchain.cli import main


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "simulate" in out and "decode" in out


def test_simulate_writes_every_requested_format(tmp_path, capsys):
    outs = [tmp_path / "a.csv", tmp_path / "a.log", tmp_path / "a.asc"]
    args = ["simulate", "--scenario", "S9", "--duration", "3", "--seed", "4"]
    assert main(args + sum((["-o", str(p)] for p in outs), [])) == 0
    assert all(p.stat().st_size > 0 for p in outs) and (tmp_path / "dc_motor.dbc").is_file()
    assert "injected" in capsys.readouterr().out
    first = [p.read_bytes() for p in outs]
    assert main(args + sum((["-o", str(p)] for p in outs), [])) == 0
    assert [p.read_bytes() for p in outs] == first  # same seed, byte-identical files
    assert b"1970" in outs[2].read_bytes()  # the ASC header carries the log's start, not the wall clock


@pytest.mark.parametrize("args, problem", [
    (["--scenario", "S14"], "unknown scenario 'S14'"),
    (["--scenario", "S2", "-o", "{tmp}/x.parquet"], "unknown output format '.parquet'"),
    (["--scenario", "S1", "--load", "5:3:0.2"], "need START < STOP"),
    (["--scenario", "S1", "--load", "five"], "expected START:STOP:TORQUE"),
    (["--scenario", "nominal", "--duration", "0.01"], "shorter than two sample periods"),
    (["--scenario", "nominal", "--system", "{tmp}/none.toml"], "no such system description"),
])
def test_simulate_refuses_bad_arguments_with_status_2(args, problem, tmp_path, capsys):
    args = [a.format(tmp=tmp_path) for a in args]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "x.csv")]
    assert main(["simulate"] + args) == 2
    err = capsys.readouterr().err
    assert err.startswith("idtool: error: ") and err.count("\n") == 1 and problem in err
    assert list(tmp_path.iterdir()) == []


def test_console_script_runs_without_traceback_on_bad_input(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,setpoint,speed,pwm,current\n0,1,2,x,4\n")
    proc = subprocess.run([sys.executable, "-m", "toolchain", "decode", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"idtool: error: {bad}:line 2: column 'pwm': not a finite number: 'x'"


def _children(pid: int) -> list[int]:
    """The live child processes of `pid` (from /proc: Linux, where the suite runs)."""
    import os
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry))
    return out


@pytest.mark.parametrize(("signal_name", "whom", "when"), [
    ("SIGINT", "group", "importing"),  # Ctrl-C while the libraries load
    ("SIGINT", "group", "workers"),  # Ctrl-C reaches the workers too: a terminal signals the whole group
    ("SIGTERM", "parent", "workers"),  # a service manager stops idtool: its workers must not outlive it
])
def test_a_signal_ends_any_stage_with_one_line_status_130_and_no_worker_left(signal_name, whom, when, tmp_path):
    import os
    import signal
    import time
    out = tmp_path / "loc.json"
    proc = subprocess.Popen([sys.executable, "-m", "toolchain", "localize", "--runs", "6", "--jobs", "2", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    workers: list[int] = []
    deadline = time.monotonic() + 120
    if when == "importing":
        time.sleep(0.3)
    else:  # until both workers are spawned and importing or running
        while len(workers) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
            workers = _children(proc.pid)
        time.sleep(1.0)
        assert proc.poll() is None, "the campaign ended before the signal"
    sig = getattr(signal, signal_name)
    os.killpg(proc.pid, sig) if whom == "group" else os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.decode() == "idtool: interrupted\n", (proc.returncode, err.decode()[-2000:])
    time.sleep(0.2)
    assert not [w for w in workers if os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().split()[2] != "Z"]
    assert not list(tmp_path.iterdir()), "something was written"
