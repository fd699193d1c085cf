"""``agv hil --gps-profile`` (issue 20): the simulated truck emulates four receivers and the
unchanged runtime completes Riverside with each, with pd (time scale 10) and with mpc (whose
cycles take longer than the 5 ms of wall time a period has at scale 10: time scale 2).

Each run's raw NMEA is replayed too: the replay's cycle count is exact (no wall clock), so
the 10 Hz profile is checked to give two cycles per epoch there.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")


def hil(tmp_path: Path, profile: str, controller: str = "pd", scale: str = "10") -> tuple[dict, Path]:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "agv_mpc.cli", "hil", "--course", "riverside", "--controller", controller,
         "--time-scale", scale, "--gps-profile", profile, "--gps-noise", "--seed", "3",
         "--gps-timeout", "1.5",        # 150 ms of wall time at scale 10: CI machines are busy
         "--realtime-priority", "20",   # SCHED_FIFO where permitted (CI as root): busy machines
         "--json", str(tmp_path / "s.json"), "--out", str(out)],
        capture_output=True, text=True, timeout=400, cwd=tmp_path)
    s = json.loads((tmp_path / "s.json").read_text()) if (tmp_path / "s.json").exists() else {}
    assert proc.returncode == 0, (s.get("stop_reason"), proc.stderr[-2000:])
    assert s["completed"] and s["waypoints_reached"] == s["waypoints_total"] == 9
    assert s["truck"]["gps_profile"] == profile
    return s, out


def replay(tmp_path: Path, out: Path) -> dict:
    from agv_mpc.cli import drive as drive_cmd
    rc = drive_cmd.main(["--config", str(out / "hil-drive.toml"), "--replay", str(out / "drive" / "gps_raw.nmea"),
                         "--out", str(tmp_path / "replay")])
    assert rc == 0
    return json.loads((tmp_path / "replay" / "summary.json").read_text())


def test_thesis_profile_one_cycle_per_fix(tmp_path):
    s, out = hil(tmp_path, "thesis")
    rt = s["runtime"]
    assert rt["fix_rate_hz"] == pytest.approx(20.0, rel=0.05)
    assert rt["gnss"]["position_only_epochs"] == 0 and rt["gnss"]["fix_types"] == {"gps": rt["gnss"]["position_epochs"]}
    r = replay(tmp_path, out)
    # an epoch the truck dropped because it fell behind the wall clock is a gap the replay
    # predicts over (one cycle each); on an idle machine there are none
    lost = s["truck"]["epochs_skipped_late"]
    assert r["predict_cycles"] == lost and r["cycles"] == r["fixes_used"] + lost


def test_gga10_rmc1_profile_corrects_at_10_hz_loop_at_20_hz(tmp_path):
    s, out = hil(tmp_path, "gga10-rmc1")
    rt = s["runtime"]
    assert rt["fix_rate_hz"] == pytest.approx(10.0, rel=0.05) and rt["gps_period_s"] == pytest.approx(0.1)
    g = rt["gnss"]
    assert abs(g["position_only_epochs"] - 9 * g["velocity_epochs"]) <= 9
    assert rt["predict_cycles"] > 0.5 * rt["fixes_used"]       # live: as many as the wall clock allowed
    r = replay(tmp_path, out)
    # the replay is exact: one prediction cycle between each two epochs, the loop at 20 Hz
    lost = s["truck"]["epochs_skipped_late"]
    assert r["predict_cycles"] == pytest.approx(r["fixes_used"] + 2 * lost, abs=2)
    assert r["fix_rate_hz"] == pytest.approx(10.0, rel=0.02)


def test_rtk_profile_reports_rtk_fixed_and_its_centimetres(tmp_path):
    s, out = hil(tmp_path, "rtk")
    g = s["runtime"]["gnss"]
    assert g["fix_types"] == {"rtk_fixed": g["position_epochs"]}
    raw = (out / "drive" / "gps_raw.nmea").read_bytes()
    assert b"GPGST," in raw and b",4," in raw


def test_dual_antenna_profile_gives_a_heading_every_epoch(tmp_path):
    s, _ = hil(tmp_path, "dual-antenna")
    g = s["runtime"]["gnss"]
    assert g["heading_epochs"] >= g["position_epochs"] - 1 > 1000


PROFILES = ("thesis", "gga10-rmc1", "rtk", "dual-antenna")


@pytest.fixture(scope="module")
def mpc_runs(tmp_path_factory) -> dict:
    """The four MPC runs at once: at time scale 2 each is paced by the wall clock (about 55 s
    for Riverside) and uses well under half a core, so running them side by side costs one
    run's wall time instead of four (the suite's ten-minute budget). Each outcome is kept and
    checked by its own test below."""
    from concurrent.futures import ThreadPoolExecutor

    def one(profile: str):
        try:
            return hil(tmp_path_factory.mktemp(f"mpc-{profile}"), profile, controller="mpc",
                       scale="2")[0]
        except AssertionError as exc:       # reported by that profile's test
            return exc

    with ThreadPoolExecutor(max_workers=len(PROFILES)) as pool:
        return dict(zip(PROFILES, pool.map(one, PROFILES)))


@pytest.mark.slow
@pytest.mark.parametrize("profile", PROFILES)
def test_mpc_completes_riverside_with_each_profile(mpc_runs, profile):
    """Issue 20's "Done when": HIL with each --gps-profile completes Riverside with mpc too
    (``hil`` asserts completion, 9/9 waypoints and the profile the truck emulated)."""
    s = mpc_runs[profile]
    if isinstance(s, AssertionError):
        raise s
    rt = s["runtime"]
    g = rt["gnss"]
    if profile == "gga10-rmc1":
        assert rt["fix_rate_hz"] == pytest.approx(10.0, rel=0.05)
        assert rt["predict_cycles"] > 0.5 * rt["fixes_used"]   # live: wall-clock bound
    else:
        assert rt["fix_rate_hz"] == pytest.approx(20.0, rel=0.05)
    if profile == "rtk":
        assert g["fix_types"] == {"rtk_fixed": g["position_epochs"]}
    if profile == "dual-antenna":
        assert g["heading_epochs"] >= g["position_epochs"] - 1 > 1000
