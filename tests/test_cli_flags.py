"""Bad flag values of every subcommand (issue 21): each one is refused at
parse time with exit status 2, a message naming the flag and its allowed range, and no
traceback. Faults guarded against: ``--delay -1`` and ``--max-waypoints 1`` raised deep in
the run, ``--time-limit -5`` ran a 0 s run, ``--max-waypoints 0`` silently meant the whole
course, ``bench --seeds 0`` / ``--jobs 0`` printed empty tables and exited 0; ``hil
--max-waypoints 1`` printed the truck's traceback and ``hil --time-limit -5`` never ended,
``gps --min-course-speed nan`` was taken."""
from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys

import pytest

from agv_mpc.benchmarks.conditions import CONDITIONS
from agv_mpc.cli.main import COMMANDS
from agv_mpc.cli.main import main as agv
from agv_mpc.loop.controllers import CONTROLLERS

SIM = ["sim", "--course", "square-spiral", "--controller", "pd"]
BENCH = ["bench", "--course", "square-spiral", "--controllers", "pd"]
CHECK = ["check", "square-spiral"]
CODEGEN = ["codegen", "--out", "unused-out"]
GENERATE = ["generate", "--out", "unused-out"]
HIL = ["hil", "--course", "square-spiral", "--controller", "pd"]
DRIVE = ["drive", "--config", "unused.toml"]
GPS = ["gps", "unused.nmea"]
EXPORT = ["export", "--course", "riverside", "--geojson", "unused.geojson"]

BAD = [
    (SIM, "--delay", "-1"), (SIM, "--delay", "nan"), (SIM, "--delay", "inf"),
    (SIM, "--assumed-delay", "-0.1"),
    (SIM, "--max-waypoints", "1"), (SIM, "--max-waypoints", "-3"), (SIM, "--max-waypoints", "0"),
    (SIM, "--time-limit", "-5"), (SIM, "--time-limit", "0"), (SIM, "--seed", "-1"),
    (SIM, "--seed", "1.5"), (SIM, "--live-port", "70000"), (SIM, "--live-speed", "-1"),
    (BENCH, "--seeds", "0"), (BENCH, "--jobs", "0"), (BENCH, "--jobs", "-2"),
    (BENCH, "--max-waypoints", "0"), (BENCH, "--max-waypoints", "1"),
    (CHECK, "--short-segment-m", "-1"), (CHECK, "--max-segment-m", "0"),
    (CHECK, "--max-issues", "-1"),
    (CODEGEN, "--horizon", "0"), (CODEGEN, "--horizon", "100000"), (CODEGEN, "--windows", "0"),
    (CODEGEN, "--states", "0"), (CODEGEN, "--time-limit", "-5"), (CODEGEN, "--tolerance", "-1"),
    (GENERATE, "--count", "0"), (GENERATE, "--count", "-1"), (GENERATE, "--seed", "-1"),
    (HIL, "--max-waypoints", "1"), (HIL, "--max-waypoints", "0"), (HIL, "--time-limit", "-5"),
    (HIL, "--time-scale", "0"), (HIL, "--time-scale", "nan"), (HIL, "--seed", "-1"),
    (HIL, "--gps-timeout", "0"), (HIL, "--baud", "0"), (HIL, "--avoidance-port", "65535"),
    (HIL, "--live-port", "-1"),
    (DRIVE, "--engage-at", "-1"), (DRIVE, "--live-port", "70000"),
    (GPS, "--max-length", "5"), (GPS, "--no-valid-after", "0"), (GPS, "--min-course-speed", "nan"),
    (GPS, "--position-tolerance", "0"),
    (EXPORT, "--every", "0"),
]


def _run(argv: list[str]) -> int:
    try:
        return agv(argv)
    except SystemExit as exc:     # argparse inside a subcommand that does not catch it
        return int(exc.code or 0)


@pytest.mark.parametrize("base,flag,value", BAD, ids=[f"{b[0]} {f} {v}" for b, f, v in BAD])
def test_a_bad_number_is_exit_2_naming_the_flag_and_its_range(base, flag, value, capsys,
                                                               tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                  # nothing may be written before the check
    rc = _run(base + [flag, value])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"argument {flag}:" in err and repr(value) in err
    assert "must be" in err and any(w in err for w in (">=", ">", "in ["))
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("cmd", [["sim", "--course", "square-spiral", "--controller", "pd",
                                  "--delay", "-1"],
                                 ["bench", "--course", "riverside", "--seeds", "0"],
                                 ["generate", "--out", "x", "--count", "0"]])
def test_the_installed_command_prints_no_traceback(cmd, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "agv_mpc.cli", *cmd], capture_output=True,
                          text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and cmd[-2] in proc.stderr


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_no_numeric_flag_is_a_bare_int_or_float(name):
    """Every numeric flag of every subcommand goes through a range-checking type
    (cli/argtypes.py)."""
    module = importlib.import_module(COMMANDS[name][0])
    parser = module.build_parser() if hasattr(module, "build_parser") else module._parser()
    bare = [a.option_strings for a in parser._actions if a.type in (int, float)]
    assert bare == []


def _four_waypoint_course(tmp_path):
    path = tmp_path / "four.rddf"
    path.write_text("1,33.97480,-117.32800,30,15\n2,33.97480,-117.32750,30,15\n"
                    "3,33.97530,-117.32750,30,15\n4,33.97530,-117.32700,30,0\n")
    return path


def test_max_waypoints_above_the_course_keeps_the_whole_course(tmp_path, capsys):
    course = _four_waypoint_course(tmp_path)
    rc = _run(["sim", "--course", str(course), "--controller", "pd", "--max-waypoints", "12",
               "--json", "-"])
    cap = capsys.readouterr()
    assert rc == 0
    summary = json.loads(cap.out)           # --json -: stdout is the JSON and nothing else
    assert summary["waypoints_total"] == 4 and summary["completed"]
    assert "--max-waypoints 12" in cap.err and "keeping the whole course" in cap.err
    assert "completed=True" in cap.err      # the one-line summary moved to stderr


def test_course_on_stdin_and_bench_json_on_stdout(tmp_path):
    course = _four_waypoint_course(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "agv_mpc.cli", "bench", "--course", "-",
                           "--controllers", "pd", "--jobs", "1", "--json", "-"],
                          input=course.read_text(), capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    (run,) = json.loads(proc.stdout)["runs"]
    assert run["course"] == "stdin" and run["status"] == "ok" and run["waypoints_total"] == 4
    assert "### cross-track RMS" in proc.stderr and "1/1 runs" in proc.stderr
    assert not (tmp_path / "-").exists()


def test_two_file_flags_cannot_both_read_stdin(capsys):
    assert _run(["sim", "--course", "-", "--controller", "pd", "--config", "-"]) == 2
    assert "--course, --config" in capsys.readouterr().err


def test_help_lists_every_registered_controller_and_condition(capsys):
    for cmd in (["sim", "--help"], ["bench", "--help"]):
        assert _run(cmd) == 0
        out = capsys.readouterr().out
        for name in CONTROLLERS:
            assert name in out
        if cmd[0] == "bench":
            for name, cond in CONDITIONS.items():
                assert name in out and cond.description[:30] in out
    # a typo in a controller name is still refused with the known names
    assert _run(SIM[:-1] + ["pd-retunde"]) == 2
    assert "pd-retuned" in capsys.readouterr().err


def test_argtypes_accept_the_edges_of_their_ranges():
    from agv_mpc.cli.argtypes import MAX_WAYPOINTS, POSITIVE_SECONDS, SECONDS
    assert SECONDS("0") == 0.0 and SECONDS("0.35") == 0.35
    assert MAX_WAYPOINTS("2") == 2
    assert POSITIVE_SECONDS("0.05") == 0.05
    with pytest.raises(argparse.ArgumentTypeError):
        POSITIVE_SECONDS("0")


def test_sim_says_what_it_wrote_and_no_plot_it_did_not(tmp_path, capsys):
    """``agv sim --out`` ends with what it wrote; with ``--no-plots`` it does not point the
    reader at a path.png that is not there (issue 21: the job says where it wrote what)."""
    course = _four_waypoint_course(tmp_path)
    for extra, png in (([], True), (["--no-plots"], False)):
        out = tmp_path / ("plots" if png else "no-plots")
        assert _run(["sim", "--course", str(course), "--controller", "pd", "--out", str(out),
                     *extra]) == 0
        err = capsys.readouterr().err
        (line,) = [ln for ln in err.splitlines() if ln.startswith(f"wrote {out}/")]
        assert ("path.png" in line) == png == (out / "path.png").exists()
        assert "log.csv, summary.json" in line


def test_hil_refuses_an_unknown_controller_before_starting_the_truck(capsys, tmp_path,
                                                                      monkeypatch):
    """``agv hil --controller pdx`` is a usage error (exit 2, the known names listed) at parse
    time; it started the truck and failed in agv drive with exit 1."""
    monkeypatch.chdir(tmp_path)
    assert _run(HIL[:-1] + ["pd-retunde"]) == 2
    err = capsys.readouterr().err
    assert "argument --controller" in err and "pd-retuned" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
    assert _run(["hil", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in CONTROLLERS)


@pytest.mark.parametrize("base", [SIM, DRIVE, HIL], ids=["sim", "drive", "hil"])
def test_mcap_to_standard_output_is_refused_not_a_file_named_dash(base, capsys, tmp_path,
                                                                   monkeypatch):
    """``--mcap -`` (MCAP is binary) is exit 2 naming the flag before anything runs; it wrote a
    file named ``-`` in the working folder (issue 21: '-' never names a file)."""
    monkeypatch.chdir(tmp_path)
    assert _run(base + ["--mcap", "-"]) == 2
    err = capsys.readouterr().err
    assert "--mcap needs a file" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
