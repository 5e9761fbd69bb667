"""Recordings capped in size (--max-log-mb), and a full disk: the file stops, a warning is given, the flight goes on.

The real writers: ``TlogRecorder`` (every tlog of ndido-gcs and ndido-sitl) and ``RerunTelemetry`` to a real Rerun
file sink. A full disk is an OSError(ENOSPC) from the file the recorder writes (a wrapper around the real file
that refuses bytes past a budget, as a full filesystem does), so the test needs no mount. The end-to-end case
runs a real ndido-sitl (lockstep) and ndido-gcs with tiny caps and flies a maneuver to its end.
"""

from __future__ import annotations

import collections
import errno
import io
import itertools
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rrd_reading import temporal_chunks
from tlog_reading import tlog_messages

import mavlink_bridge  # noqa: F401
from flight_model.airframe import load_airframe
from gcs import rerun_sink
from gcs import rerun_telemetry as rt
from mavlink_bridge.addresses import LOOPBACK, free_udp_port
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import Link
from mavlink_bridge.tlog import TlogRecorder
from ndido_process.recording_cap import MB, log_size_mb, max_bytes_of

REPO = Path(__file__).resolve().parents[1]
ENC = mavlink.MAVLink(None, 1, 1)


def _packet(t: int) -> bytes:
    return mavlink.MAVLink_ndido_vane_angles_message(t, 0.2, 0.01).pack(ENC)


RECORD_BYTES = 8 + len(_packet(0))  # the timestamp and one packet
SURFACES = load_airframe("full-scale").surface_names


class FullDisk(io.RawIOBase):
    """The real file, refusing with ENOSPC every write past `budget` bytes (what fits is written, as a
    filesystem that runs out mid-write does)."""

    def __init__(self, real: io.BufferedWriter, budget: int) -> None:
        self.real, self.budget = real, budget

    def writable(self) -> bool:
        return True

    def write(self, data: bytes) -> int:
        room = max(0, self.budget - self.real.tell())
        if len(data) > room:
            self.real.write(data[:room])
            self.real.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.real.write(data)

    def flush(self) -> None:
        self.real.flush()

    def close(self) -> None:
        self.real.close()


def test_tlog_stops_at_its_cap_with_whole_records_and_one_warning(tmp_path: Path) -> None:
    path = tmp_path / "capped.tlog"
    warnings: list[str] = []
    cap = 10 * RECORD_BYTES + RECORD_BYTES // 2  # ten whole records fit, the eleventh would cross the cap
    rec = TlogRecorder(path, max_bytes=cap, on_stop=warnings.append)
    written = [rec.record(_packet(t)) for t in range(25)]
    assert written == [True] * 10 + [False] * 15  # never raises: the caller (the flight) goes on
    assert path.stat().st_size == 10 * RECORD_BYTES <= cap
    assert len(warnings) == 1 and "reached its cap" in warnings[0] and str(path) in warnings[0]
    assert rec.stopped == warnings[0] and rec.records == 10 and rec.dropped == 15
    rec.flush()
    rec.close()
    assert [m.time_usec for m in tlog_messages(path)] == list(range(10))  # every record whole and readable


def test_tlog_cap_counts_an_appended_file(tmp_path: Path) -> None:
    path = tmp_path / "appended.tlog"
    with TlogRecorder(path) as rec:
        for t in range(4):
            rec.record(_packet(t))
    with TlogRecorder(path, append=True, max_bytes=6 * RECORD_BYTES, on_stop=lambda _: None) as rec:
        assert [rec.record(_packet(t)) for t in range(4)] == [True, True, False, False]
    assert path.stat().st_size == 6 * RECORD_BYTES


def test_tlog_on_a_full_disk_ends_with_a_clear_error_and_the_link_goes_on(tmp_path: Path) -> None:
    """ENOSPC in the middle of a link's traffic: the recording ends with the reason, sending and receiving go on."""
    path = tmp_path / "full.tlog"
    warnings: list[str] = []
    rec = TlogRecorder(path, on_stop=warnings.append)
    rec._file = FullDisk(rec._file, budget=7 * RECORD_BYTES + 5)  # the disk fills in the eighth record
    server = Link.udpin(0, LOOPBACK, source_system=1, source_component=1, recorder=rec)
    client = Link.udpout(LOOPBACK, server.local_address[1], source_system=255, source_component=190)
    try:
        received = []
        for t in range(20):
            client.send(mavlink.MAVLink_ndido_vane_angles_message(t, 0.2, 0.01))
            deadline = time.monotonic() + 2.0
            while len(received) <= t and time.monotonic() < deadline:
                received += [m for m in server.poll(0.05) if m.get_type() == "NDIDO_VANE_ANGLES"]
        server.send(mavlink.MAVLink_heartbeat_message(1, 8, 0, 0, 0, 3))  # and the vehicle still sends
    finally:
        server.close()
        client.close()
    assert [m.time_usec for m in received] == list(range(20))  # every message reached the vehicle
    assert len(warnings) == 1 and "No space left on device" in warnings[0] and "flight goes on" in warnings[0]
    assert rec.stopped is not None and rec.records == 7 and rec.dropped == 20 + 1 - 7  # 20 in, 1 out
    rec.close()
    # What reached the disk stays readable up to the partial record the full disk cut.
    assert [m.time_usec for m in tlog_messages(path)] == list(range(7))


def test_tlog_batch_refused_by_a_full_disk_as_it_reaches_its_cap_stops_once(tmp_path: Path) -> None:
    """A batch whose records before the cap meet a full disk: one warning (the disk's, not also the cap's), none of
    the batch counted written, all of it dropped."""
    path = tmp_path / "full-at-cap.tlog"
    warnings: list[str] = []
    rec = TlogRecorder(path, max_bytes=3 * RECORD_BYTES, on_stop=warnings.append)
    rec._file = FullDisk(rec._file, budget=RECORD_BYTES)  # the disk fills in the second record
    assert rec.record_many([_packet(t) for t in range(5)]) == 0  # the cap at the fourth, the disk at the second
    assert len(warnings) == 1 and "No space left on device" in warnings[0]
    assert rec.records == 0 and rec.dropped == 5
    rec.close()


def test_tlog_flush_on_a_full_disk_stops_the_recording(tmp_path: Path) -> None:
    """A buffered write that fails only at the flush (where a full disk usually shows) ends the recording too."""
    path = tmp_path / "flush.tlog"
    warnings: list[str] = []
    rec = TlogRecorder(path, on_stop=warnings.append)
    rec._file = io.BufferedWriter(FullDisk(open(path, "wb"), budget=0), buffer_size=1 << 16)  # noqa: SIM115
    assert rec.record(_packet(1), flush=False)  # buffered: no error yet
    rec.flush()
    assert rec.stopped is not None and len(warnings) == 1 and "No space left on device" in warnings[0]
    assert not rec.record(_packet(2))
    rec.close()


def test_max_log_mb_values() -> None:
    assert max_bytes_of(0) is None and max_bytes_of(1.5) == 1_500_000
    assert log_size_mb("0.25") == 0.25
    for bad in ("-1", "nan", "inf", "ten"):
        with pytest.raises(Exception, match="a size in MB"):
            log_size_mb(bad)


# --- the Rerun recording ------------------------------------------------------------------------------------


def _telemetry_messages(n: int) -> list[tuple[object, float]]:
    """n periods of the 100 Hz tracking streams (the traffic of a maneuver), with their receive wall times."""
    out = []
    wall0 = 1.8e9
    for k in range(n):
        t_us = 10_000 * k
        fs = mavlink.MAVLink_ndido_flight_state_message(
            t_us, 0.1, 0.01, 0.02, 30.0, 0.0, 0.1, 0.01, 0.02, 0.03, 0.1, 1, [30, 0, 0], [0.1] * 6, 10.0, 100.0, 1.0
        )
        ob = mavlink.MAVLink_ndido_observer_message(t_us, [0.1] * 3, [0.1] * 3, [0.1] * 3, 1, 1, 0)
        aq = mavlink.MAVLink_attitude_quaternion_message(t_us // 1000, 1, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0])
        gp = mavlink.MAVLink_global_position_int_message(
            t_us // 1000, 473977000 + k, 85455000, 100000, 1, 3000, 0, 0, 0
        )
        out += [(m, wall0 + 0.01 * k) for m in (fs, ob, aq, gp)]
    return out


def test_rrd_stops_within_one_batch_of_its_cap_and_stays_readable(tmp_path: Path) -> None:
    path = tmp_path / "capped.rrd"
    recording, _ = rerun_sink.open_recording(f"save:{path}", tmp_path)
    rerun_sink.send_default_blueprint(recording)
    warnings: list[str] = []
    cap = 200_000
    telemetry = rt.RerunTelemetry(
        recording, SURFACES, file=rerun_sink.recording_file(recording), max_bytes=cap, on_stop=warnings.append
    )
    sizes = [0]  # the file's size after each batch while it records
    for msg, wall in _telemetry_messages(3000):  # 30 s of a maneuver: well past the cap
        before = telemetry._pending
        telemetry.log_message(msg, wall)
        if telemetry.recording is not None and telemetry._pending < before:
            sizes.append(path.stat().st_size)
    assert telemetry.recording is None and telemetry.stopped is not None  # nothing more is logged or held
    telemetry.close()
    assert len(warnings) == 1 and "reached its cap" in warnings[0] and str(path) in warnings[0]
    batch = max(b - a for a, b in itertools.pairwise(sizes))  # the largest one batch wrote
    size = path.stat().st_size
    assert cap <= size <= cap + batch, (size, cap, batch)
    chunks = temporal_chunks(path)  # a whole stream Rerun's reader reads to its end
    assert rt.AERO_ANGLES_ACTUAL in chunks


def test_rrd_to_a_file_that_cannot_grow_ends_with_the_reason(tmp_path: Path) -> None:
    """The file removed from under the recording (as a disk that is gone or refuses it): the recording stops."""
    path = tmp_path / "gone.rrd"
    recording, _ = rerun_sink.open_recording(f"save:{path}", tmp_path)
    warnings: list[str] = []
    telemetry = rt.RerunTelemetry(
        recording, SURFACES, file=rerun_sink.recording_file(recording), max_bytes=10 * MB, on_stop=warnings.append
    )
    messages = _telemetry_messages(100)
    for msg, wall in messages[:200]:
        telemetry.log_message(msg, wall)
    path.unlink()
    for msg, wall in messages[200:]:
        telemetry.log_message(msg, wall)
    telemetry.close()
    assert telemetry.stopped is not None and len(warnings) == 1 and "cannot write the recording" in warnings[0]


def test_rrd_on_a_full_disk_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rerun's file writer thread dies on ENOSPC and reports it only in its own log; the reason given is the disk's."""
    path = tmp_path / "full.rrd"
    recording, _ = rerun_sink.open_recording(f"save:{path}", tmp_path)
    warnings: list[str] = []
    telemetry = rt.RerunTelemetry(
        recording, SURFACES, file=rerun_sink.recording_file(recording), max_bytes=MB, on_stop=warnings.append
    )

    def writer_gone(timeout_sec: float) -> None:
        raise RuntimeError("File-writer thread shut down prematurely")  # what rerun-sdk 0.41 raises then

    monkeypatch.setattr(recording, "flush", writer_gone)
    monkeypatch.setattr(rt.shutil, "disk_usage", lambda _: shutil_usage(free=4096))
    for msg, wall in _telemetry_messages(100):
        telemetry.log_message(msg, wall)
    assert telemetry.recording is None and len(warnings) == 1
    assert "the disk is full: 4096 bytes free" in warnings[0] and "flight goes on" in warnings[0]


def test_rrd_on_a_nearly_full_disk_stops_while_its_file_is_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With no cap, the disk's free space falls below the floor after 2 s of telemetry: the recording stops with
    the reason while Rerun's writer can still write what it holds, and the file reads back to its end."""
    path = tmp_path / "nearly-full.rrd"
    recording, _ = rerun_sink.open_recording(f"save:{path}", tmp_path)
    warnings: list[str] = []
    telemetry = rt.RerunTelemetry(
        recording, SURFACES, file=rerun_sink.recording_file(recording), on_stop=warnings.append
    )
    messages = _telemetry_messages(1000)
    for msg, wall in messages[:800]:
        telemetry.log_message(msg, wall)
    assert telemetry.recording is not None
    monkeypatch.setattr(rt.shutil, "disk_usage", lambda _: shutil_usage(free=rt.FREE_FLOOR_BYTES - 1))
    for msg, wall in messages[800:]:
        telemetry.log_message(msg, wall)
    assert telemetry.recording is None and len(warnings) == 1
    assert "the disk is nearly full" in warnings[0] and "flight goes on" in warnings[0]
    telemetry.close()
    chunks = temporal_chunks(path)  # a whole stream: Rerun's reader reads it to its end
    assert rt.AERO_ANGLES_ACTUAL in chunks


def shutil_usage(free: int) -> tuple[int, int, int]:
    return DiskUsage(total=1 << 30, used=(1 << 30) - free, free=free)


DiskUsage = collections.namedtuple("DiskUsage", "total used free")  # shutil.disk_usage's fields


# --- end to end: ndido-sitl and ndido-gcs with tiny caps fly a maneuver to its end ----------------------------


def test_capped_recordings_of_a_real_sitl_and_gcs_while_a_maneuver_completes(tmp_path: Path) -> None:
    from test_sitl_end_to_end import Launcher

    port = free_udp_port()
    sitl_cap_mb, gcs_cap_mb = 0.3, 0.2
    launcher = Launcher(port, tmp_path / "sitl", speed="2", extra=("--plant", "design", "--max-log-mb", "0.3"))
    try:
        launcher.wait_started()
        cmd = [sys.executable, "-m", "gcs.cli", "--master", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "300"]
        cmd += ["--out", str(tmp_path / "gcs"), "--rerun", f"save:{tmp_path / 'gcs' / 'flight.rrd'}"]
        cmd += ["--max-log-mb", str(gcs_cap_mb), "maneuver", "aoa-pulse", "--json", "--no-progress"]
        gcs = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    finally:
        assert launcher.stop() == 0
    assert gcs.returncode == 0, gcs.stderr[-3000:]  # the maneuver completed: the flight went on past the caps
    report = json.loads(gcs.stdout)
    assert report["maneuver_state"] == "completed" and math.isfinite(report["metrics"]["rmse_alpha_deg"])
    run = tmp_path / "sitl"
    files = {
        "gcs.tlog": (tmp_path / "gcs" / "gcs.tlog", gcs_cap_mb),
        "flight.rrd": (tmp_path / "gcs" / "flight.rrd", None),  # within one batch past the cap (the test above)
        "plant.tlog": (run / "plant.tlog", sitl_cap_mb),
        "autopilot gcs tlog": (next(run.glob("gcs-*.tlog")), sitl_cap_mb),
    }
    for name, (path, cap_mb) in files.items():
        size = path.stat().st_size
        assert size >= 0.5 * gcs_cap_mb * MB, f"{name}: {size} bytes, the cap was not reached: a test of nothing"
        if cap_mb is not None:
            assert size <= cap_mb * MB, f"{name}: {size} bytes past its cap"
    assert gcs.stderr.count("warning:") >= 2 and "reached its cap" in gcs.stderr  # the tlog's and the .rrd's
    assert "reached its cap" in (run / "plant.log").read_text()
    assert "reached its cap" in next(run.glob("autopilot-*.log")).read_text()
