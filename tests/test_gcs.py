"""`ndido-gcs` against a running `ndido-sitl`: real launcher, plant and autopilot processes, and the GCS
as a child process with its real UDP socket, tlog and Rerun recording.

One SITL (lockstep at SITL_SPEED, perfect sensors) serves the whole module; the tests run in order on one
xdist worker (the `gcs-sitl` group). Each GCS invocation binds the SITL's GCS port for its lifetime, as
QGroundControl would.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rrd_reading import component_rows, temporal_chunks, verify_rrd
from sitl_harness import read_until
from test_sitl_end_to_end import STARTUP_TIMEOUT_S, Launcher  # the launcher harness, shared with the SITL's own test
from tlog_reading import tlog_messages

import mavlink_bridge  # noqa: F401
from gcs.maneuver_flight import why_not_completed
from mavlink_bridge.addresses import free_udp_port

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.xdist_group("gcs-sitl")
GCS_TIMEOUT_S = 120.0
# Lockstep at --speed max spins a CPU for the module's whole ten minutes, mostly between the GCS's commands, and
# slows every other test on a 2-core machine; 5x real time flies this module's maneuvers (about 90 s of sim
# time) in under 20 s of wall time at a fifth of a CPU. The metrics do not depend on the speed (lockstep).
SITL_SPEED = "5"


class GcsRunner:
    def __init__(self, port: int, work: Path) -> None:
        self.port = port
        self.work = work

    def command(self, *args: str, rerun: str = "none", tlog: Path | None = None) -> list[str]:
        cmd = [sys.executable, "-m", "gcs.cli", "--master", f"udpin:127.0.0.1:{self.port}", "--rerun", rerun]
        if tlog is not None:
            cmd += ["--tlog", str(tlog)]
        return cmd + list(args)

    def run(self, *args: str, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run(
            self.command(*args, **kwargs), cwd=self.work, capture_output=True, text=True, timeout=GCS_TIMEOUT_S
        )

    def json(self, *args: str, **kwargs) -> dict:
        proc = self.run(*args, "--json", **kwargs)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def gcs(tmp_path_factory) -> GcsRunner:
    work = tmp_path_factory.mktemp("gcs")
    port = free_udp_port()
    # The design plant: the GCS scores what the vehicle measured, and with perfect sensors on the design plant
    # that is the true state ndido-sim scores, so the two sets of metrics can be compared to the float32 of the
    # wire (on the truth plant the vanes' and the IMU's dynamics sit between them; test_sitl_end_to_end flies it).
    launcher = Launcher(port, work / "sitl", speed=SITL_SPEED, extra=("--plant", "design"))
    try:
        launcher.wait_started()
        runner = GcsRunner(port, work)
        # The autopilot heartbeats after its warm-up, which on a cold numba cache compiles the controller.
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        answered = False
        while not answered and time.monotonic() < deadline:
            answered = runner.run("--heartbeat-timeout", "2", "status").returncode == 0
        assert answered, f"the SITL never answered a status: {launcher.stderr_path.read_text()[-3000:]}"
        yield runner
    finally:
        assert launcher.stop() == 0


def test_status_reports_the_vehicle(gcs: GcsRunner) -> None:
    doc = gcs.json("status")
    assert doc["system"] == 1 and doc["component"] == 1 and doc["type"] == "fixed-wing"
    assert doc["mode"] == "hold" and doc["law"] == "ndi-do" and doc["armed"] is True
    assert doc["link_received"] > 10 and doc["link_quality_percent"] > 50.0
    # The flight's own figures, from its telemetry (the vehicle holds its trim: 200 m/s, 3000 m, about 1 g).
    flight = doc["flight"]
    assert flight["mode"] == "hold" and flight["law"] == "ndi-do" and flight["failsafe"] is False
    assert 150.0 < flight["airspeed_m_s"] < 250.0 and 2000.0 < flight["altitude_m"] < 4000.0
    assert 0.5 < flight["load_factor_g"] < 1.5 and abs(flight["gamma_deg"]) < 30.0


def test_watch_off_a_terminal_prints_the_summary_only(gcs: GcsRunner) -> None:
    """Piped (not a TTY): no live line on stderr, the summary with the last status on stdout."""
    result = gcs.run("watch", "--seconds", "1.5")
    assert result.returncode == 0, result.stderr
    assert "\x1b[K" not in result.stderr
    assert "NDIDO_FLIGHT_STATE" in result.stdout and " m/s " in result.stdout and "no failsafe" in result.stdout
    document = gcs.json("watch", "--seconds", "1.0")
    assert document["messages"]["HEARTBEAT"] >= 1 and document["flight"]["airspeed_m_s"] > 0.0


def test_params_get_set_and_refusals_leave_the_value(gcs: GcsRunner) -> None:
    listed = gcs.json("params", "list")
    assert len(listed) >= 20 and listed["CTRL_LAW"] == 1.0 and listed["NDO_L_P"] == 3.0
    assert gcs.json("params", "set", "NDO_L_P", "4.5") == {"NDO_L_P": 4.5}
    assert gcs.json("params", "get", "ndo_l_p") == {"NDO_L_P": 4.5}
    out_of_range = gcs.run("params", "set", "NDO_L_P", "1e6")
    assert out_of_range.returncode == 4 and "NDO_L_P" in out_of_range.stderr and "refused" in out_of_range.stderr
    unknown = gcs.run("params", "set", "NO_SUCH_PARAM", "1")
    assert unknown.returncode == 4 and "unknown parameter 'NO_SUCH_PARAM'" in unknown.stderr
    assert gcs.json("params", "get", "NDO_L_P") == {"NDO_L_P": 4.5}
    assert gcs.json("params", "set", "NDO_L_P", "3") == {"NDO_L_P": 3.0}


def test_modes_setpoints_law_and_arming(gcs: GcsRunner) -> None:
    assert gcs.run("rates", "--q", "2").returncode == 0
    assert gcs.json("status")["mode"] == "rates"
    too_fast = gcs.run("rates", "--p", "500")
    assert too_fast.returncode == 4 and "360 deg/s" in too_fast.stderr
    assert gcs.run("aero-angles", "--alpha", "5").returncode == 0
    assert gcs.json("status")["mode"] == "aero-angles"
    beyond = gcs.run("aero-angles", "--alpha", "100")
    assert beyond.returncode == 4 and "alpha" in beyond.stderr
    assert gcs.run("trajectory", "--V", "200", "--gamma", "2").returncode == 0
    assert gcs.json("status")["mode"] == "trajectory"
    assert gcs.run("law", "indi").returncode == 0
    assert gcs.json("status")["law"] == "indi"
    assert gcs.run("law", "ndi-do").returncode == 0
    refused = gcs.run("disarm")
    assert refused.returncode == 4 and "21196" in refused.stderr
    assert gcs.json("status")["armed"] is True
    assert gcs.run("mode", "hold").returncode == 0
    assert gcs.json("status")["mode"] == "hold"
    bad = gcs.run("mode", "sideways")
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def test_bad_input_exits_2_with_the_reason(gcs: GcsRunner, tmp_path: Path) -> None:
    unknown = gcs.run("maneuver", "no-such-maneuver")
    assert unknown.returncode == 2 and "unknown scenario 'no-such-maneuver'" in unknown.stderr
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\nmode = 'rates'\n[[segment]]\nstart_s = 'soon'\n")
    malformed = gcs.run("maneuver", str(broken))
    assert malformed.returncode == 2 and "broken.toml" in malformed.stderr
    assert gcs.run("rates", "--q", "nan").returncode == 2
    assert gcs.run("--rerun", "bogus:1", "watch", "--seconds", "0.1").returncode == 2


def test_unreachable_vehicle_is_a_clear_error() -> None:
    port = free_udp_port()  # nobody sends there
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--master", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "1", "status"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 3
    assert "no HEARTBEAT from the vehicle" in proc.stderr and "ndido-sitl" in proc.stderr
    assert time.monotonic() - started < 30


def test_non_loopback_needs_allow_remote_and_warns_without_signing(tmp_path: Path) -> None:
    refused = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--master", "udpin:0.0.0.0:14550", "status"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert refused.returncode == 2 and "add --allow-remote" in refused.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything was opened or written
    port = free_udp_port()
    allowed = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--allow-remote", "--master", f"udpin:0.0.0.0:{port}",
         "--heartbeat-timeout", "0.5", "status"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert allowed.returncode == 3 and "WARNING" in allowed.stderr and "signing is off" in allowed.stderr


def test_scenario_for_another_vehicle_is_refused(gcs: GcsRunner) -> None:
    proc = gcs.run("maneuver", "rig-aoa-pulse", "--no-progress")
    assert proc.returncode == 4
    assert "scenario is for the scale-model" in proc.stderr and "full-scale" in proc.stderr
    assert gcs.json("status")["mode"] == "hold"


def test_cobra_maneuver_metrics_tlog_and_recording(gcs: GcsRunner, tmp_path: Path) -> None:
    from autopilot.scenario import load_scenario
    from autopilot.tracking_metrics import T_ALPHA, tracking_metrics
    from ndido_sim.run import metrics, run_scenario

    rrd, tlog = tmp_path / "cobra.rrd", tmp_path / "cobra.tlog"
    report = gcs.json("maneuver", "cobra", "--law", "ndi-do", "--no-progress", rerun=f"save:{rrd}", tlog=tlog)
    sim = run_scenario(load_scenario("cobra"), "ndi-do", sensors="perfect", plant="design")
    expected = metrics(sim)

    # The document has ndido-sim run --json's keys, metrics included.
    for key in ("scenario", "law", "vehicle", "rig", "diverged", "divergence_reason", "sim_time_s", "metrics"):
        assert key in report
    assert report["scenario"] == "cobra" and report["law"] == "ndi-do" and report["diverged"] is False
    assert report["maneuver_state"] == "completed" and report["sim_time_s"] == pytest.approx(30.0)
    assert set(report["metrics"]) == set(expected)
    coverage = report["telemetry_coverage"]
    assert coverage > 0.5, coverage

    # Recomputed from the tlog the GCS wrote, over the rows that arrived, the metrics equal ndido-sim's
    # over the same rows to the float32 of the wire (measured: 1e-6 relative); all rows: within 2%.
    from gcs.flight_record import FlightRecord

    msgs = tlog_messages(tlog)
    running = [m for m in msgs if m.get_type() == "NDIDO_MANEUVER_STATUS" and m.state == 3]
    record = FlightRecord(load_scenario("cobra"), running[0].upload_id)
    for m in msgs:
        record.take(m)
    as_sent = {k: math.nan if v is None else v for k, v in report["metrics"].items()}  # JSON null: NaN
    assert record.metrics() == pytest.approx(as_sent, rel=1e-12, nan_ok=True)
    rows, _, _ = record.rows()
    received = np.isfinite(rows[:, T_ALPHA])
    assert np.nanmax(np.abs(rows[received, T_ALPHA] - sim.truth[received, T_ALPHA])) < 1e-5
    truth = sim.truth.copy()
    truth[~received] = np.nan
    commands, setpoints = sim.commands[:, :6].copy(), sim.setpoints[:, :3].copy()
    commands[~received[:-1]] = np.nan  # a row's setpoint and commands came in its own message
    setpoints[~received[:-1]] = np.nan
    limits = sim.surface_limits.astype(np.float32).astype(np.float64)
    same_rows = tracking_metrics("rates", truth, setpoints, commands, limits, sim.trim.airframe.surface_names)
    # final_pitch_deg: since issue 24's air-data estimate the SITL's pitch runs a constant 1.7e-4 deg from
    # ndido-sim's over the whole flight, alpha agreeing within 1e-5 deg (cause not found; noted in issue 24's
    # close): its bound is 1e-3 deg, still a hundredth of the tracking figures' resolution.
    close = {"final_pitch_deg": 1e-3}
    for key in ("rmse_q_deg_s", "peak_q_deg_s", "max_alpha_deg", "final_alpha_deg", "final_pitch_deg"):
        assert report["metrics"][key] == pytest.approx(same_rows[key], rel=1e-4, abs=close.get(key, 1e-4)), key
        if coverage > 0.95:
            assert report["metrics"][key] == pytest.approx(expected[key], rel=0.02, abs=0.05), key
    # The command figures too (the lost rows interpolated alike on both sides).
    activity = "control_activity_deg_s"
    assert report["metrics"][activity] == pytest.approx(same_rows[activity], rel=1e-4), activity

    # The tlog: both directions, readable by pymavlink's mavlogdump with our dialect.
    kinds = Counter(m.get_type() for m in msgs)
    assert kinds["NDIDO_MANEUVER_UPLOAD"] >= 1 and kinds["COMMAND_LONG"] >= 1  # what the GCS sent
    assert kinds["NDIDO_FLIGHT_STATE"] >= 0.5 * 3000 and kinds["HEARTBEAT"] >= 2
    dump = subprocess.run(
        [sys.executable, "-m", "mavlink_bridge.mavlogdump", "--types", "NDIDO_FLIGHT_STATE", str(tlog)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert dump.returncode == 0 and dump.stdout.count("NDIDO_FLIGHT_STATE {") == kinds["NDIDO_FLIGHT_STATE"]

    # The recording: read back with Rerun's own reader; one row per NDIDO_FLIGHT_STATE received, same values.
    _check_recording(rrd, msgs)


def _check_recording(rrd: Path, msgs: list) -> None:
    from gcs import rerun_telemetry as rt

    states = sorted((m for m in msgs if m.get_type() == "NDIDO_FLIGHT_STATE"), key=lambda m: m.time_usec)
    chunks = temporal_chunks(rrd)
    for path in (rt.VEHICLE, rt.AERO_ANGLES_ACTUAL, rt.BODY_RATES_ACTUAL, rt.SURFACES_COMMANDED, rt.EVENTS):
        assert path in chunks, path
    rates = component_rows(chunks[rt.BODY_RATES_ACTUAL], "Scalars:scalars")
    assert len(rates) == len(states)  # one row per message received, none lost between the link and the file
    q_logged = np.array([row[1] for row in rates])
    np.testing.assert_allclose(q_logged, np.degrees([m.q for m in states]), rtol=1e-6, atol=1e-9)
    verify_rrd(rrd)


def test_ctrl_c_during_a_maneuver_is_quick_and_leaves_whole_records(gcs: GcsRunner, tmp_path: Path) -> None:
    rrd, tlog = tmp_path / "split.rrd", tmp_path / "split.tlog"
    proc = subprocess.Popen(
        gcs.command("maneuver", "split-s", "--no-progress", rerun=f"save:{rrd}", tlog=tlog),
        cwd=gcs.work, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=dict(os.environ),
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        assert read_until(proc.stderr, "maneuver split-s started", GCS_TIMEOUT_S) is not None, "never started"
        proc.send_signal(signal.SIGINT)
        sent = time.monotonic()
        said = read_until(proc.stderr, "interrupted", 30.0)
        acknowledged = math.inf if said is None else said - sent
        rest = proc.communicate(timeout=30)[1]
        exited = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, rest[-2000:]
    # Said at once (measured 0.0x s); closing the records and the interpreter's exit follow (0.3 s on a quiet
    # machine, about 1 s with two test suites on two cores).
    assert acknowledged < 1.0, f"Ctrl-C acknowledged after {acknowledged:.2f} s"
    assert exited < 10.0, f"exit {exited:.2f} s after Ctrl-C"
    assert "the tlog and the recording are closed" in rest
    msgs = tlog_messages(tlog)
    assert any(m.get_type() == "NDIDO_FLIGHT_STATE" for m in msgs)
    verify_rrd(rrd)
    # The vehicle flies on (its GCS-lost failsafe would take over after 3 s); the next GCS finds it.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and gcs.json("status")["mode"] == "maneuver":
        time.sleep(0.5)
    assert gcs.json("status")["mode"] in ("hold", "failsafe")


def test_lost_link_during_a_maneuver_exits_3_with_whole_records(tmp_path: Path) -> None:
    """The SITL (real time, so the Cobra lasts 30 s) is stopped under a flying GCS."""
    port = free_udp_port()
    launcher = Launcher(port, tmp_path / "sitl", speed="1")
    rrd, tlog = tmp_path / "lost.rrd", tmp_path / "lost.tlog"
    runner = GcsRunner(port, tmp_path)
    proc = None
    try:
        launcher.wait_started()
        proc = subprocess.Popen(
            runner.command("--heartbeat-timeout", "120", "maneuver", "cobra", "--no-progress", rerun=f"save:{rrd}",
                           tlog=tlog),
            cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stderr is not None
        assert read_until(proc.stderr, "maneuver cobra started", GCS_TIMEOUT_S) is not None, "never started"
        time.sleep(1.0)
    finally:
        launcher.stop()
    assert proc is not None
    rest = proc.communicate(timeout=60)[1]
    assert proc.returncode == 3, rest[-2000:]
    assert "link lost" in rest
    assert any(m.get_type() == "NDIDO_FLIGHT_STATE" for m in tlog_messages(tlog))
    verify_rrd(rrd)


def test_signed_vehicle_obeys_only_the_keyed_ground_station(tmp_path: Path) -> None:
    key = tmp_path / "key.txt"
    key.write_text("  correct horse battery staple \n")  # surrounding whitespace is stripped
    port = free_udp_port()
    launcher = Launcher(port, tmp_path / "sitl", speed=SITL_SPEED, extra=("--signing-key-file", str(key)))
    runner = GcsRunner(port, tmp_path)
    try:
        launcher.wait_started()
        keyed = ("--signing-key-file", str(key), "--heartbeat-timeout", "120")
        doc = json.loads(runner.run(*keyed, "status", "--json").stdout)
        assert doc["signing"] is True and doc["mode"] == "hold"
        assert json.loads(runner.run(*keyed, "params", "set", "NDO_L_Q", "5", "--json").stdout) == {"NDO_L_Q": 5.0}
        unkeyed = runner.run("params", "set", "NDO_L_Q", "7")
        assert unkeyed.returncode == 3 and "--signing-key-file" in unkeyed.stderr
        wrong = tmp_path / "wrong.txt"
        wrong.write_text("tr0ub4dor&3\n")
        assert runner.run("--signing-key-file", str(wrong), "rates", "--q", "5").returncode == 3
        assert json.loads(runner.run(*keyed, "params", "get", "NDO_L_Q", "--json").stdout) == {"NDO_L_Q": 5.0}
        assert json.loads(runner.run(*keyed, "status", "--json").stdout)["mode"] == "hold"
    finally:
        assert launcher.stop() == 0


def test_a_maneuver_not_completed_is_reported_with_the_vehicles_abort_reason() -> None:
    """The two-hour soak's one unfinished Cobra was aborted by a 106 ms plant stall, but reported as the envelope
    cut HOLD warned of after it: the newest warning. The abort text is the reason; without one, the newest warning."""
    soak = [
        "maneuver cobra aborted: plant data lost",
        "FAILSAFE: no plant data for 105.7 ms, trim held",
        "envelope: command cut to the load-factor limit 4.0 g",
    ]
    assert why_not_completed(soak) == "maneuver cobra aborted: plant data lost"
    assert why_not_completed(soak[1:]) == "envelope: command cut to the load-factor limit 4.0 g"
    assert why_not_completed([]) is None
