"""GCS Rerun logging benchmark: the CPU one core needs to keep up with a maneuver's telemetry, against the target.

It synthesises the telemetry a maneuver asks for, at 100 Hz of simulated time: ATTITUDE_QUATERNION, ATTITUDE,
NDIDO_OBSERVER and NDIDO_FLIGHT_STATE every 10 ms, GLOBAL_POSITION_INT (5 Hz), VFR_HUD (4 Hz), SERVO_OUTPUT_RAW,
HIGHRES_IMU (10 Hz), NDIDO_MANEUVER_STATUS (2 Hz), SYS_STATUS and HEARTBEAT (1 Hz), as a smooth pull-up with
realistic values. It encodes them with pymavlink, then times separately, on one CPU:

1. decoding the byte stream (pymavlink ``parse_buffer``), and
2. ``RerunTelemetry.log_message`` on the decoded messages into a ``save:`` sink (a temporary .rrd), as fast as it
   goes, with wall times advancing at the sim rate (``--speed 1``), so batches are the size they are live.
   Process CPU time, so Rerun's own encoder and file-writer threads count; ``close()`` is inside the timing.

It prints CPU seconds per simulated second, that as a percentage of one core, and its ratio to the issue's target
(at most 25 % of one core for 100 Hz telemetry; ratio < 1 meets it). A benchmark: it never passes or fails.
Run: ``.venv/bin/python bench/gcs_rerun.py [--seconds 60] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mavlink_bridge  # noqa: F401  (first: MAVLink 2)
from gcs.rerun_sink import open_recording, send_default_blueprint
from gcs.rerun_telemetry import RerunTelemetry
from mavlink_bridge.generated import ndido as mavlink

TARGET_CORE_FRACTION = 0.25  # issue 5: keeping up with 100 Hz telemetry uses at most 25 % of one core
CONTROL_PERIOD_MS = 10
SURFACES = (
    "inner_elevon_left",
    "inner_elevon_right",
    "outer_elevon_left",
    "outer_elevon_right",
    "rudder_l",
    "rudder_r",
)
# Every how many 10 ms periods each stream goes out (the maneuver's 100 Hz requests, the rest at their defaults).
EVERY = {"fast": 1, "gpi": 20, "vfr": 25, "servo": 10, "imu": 10, "status": 50, "heartbeat": 100}


def synthetic_telemetry(seconds: float) -> list:
    """The messages a maneuver's flight sends, in order: a gentle pull-up at 25 m/s, 10 ms apart."""
    out: list = []
    for k in range(round(seconds * 1000 / CONTROL_PERIOD_MS)):
        t_ms = k * CONTROL_PERIOD_MS
        t = t_ms * 1e-3
        alpha, pitch = 0.1 + 0.4 * math.sin(0.5 * t) ** 2, 0.05 + 0.5 * math.sin(0.5 * t) ** 2
        q = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
        rates = (0.01 * math.sin(t), 0.25 * math.sin(t), -0.01 * math.cos(t))
        out.append(mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, *rates, [0.0] * 4))
        out.append(mavlink.MAVLink_attitude_message(t_ms, 0.0, pitch, 0.2, *rates))
        out.append(
            mavlink.MAVLink_ndido_observer_message(
                t_ms * 1000, [0.1, -0.3 * alpha, 0.02], list(rates), [alpha + 0.01, 0.0, 0.0], 1, 4, 0
            )
        )
        out.append(
            mavlink.MAVLink_ndido_flight_state_message(
                t_ms * 1000,
                alpha,
                0.001,
                0.0,
                25.0 - 2.0 * alpha,
                pitch - alpha,
                0.2,
                *rates,
                pitch,
                mavlink.NDIDO_SETPOINT_KIND_AERO_ANGLES,
                [alpha + 0.01, 0.0, 0.0],
                [-0.1 * alpha, -0.1 * alpha, 0.05, 0.05, 0.0, 0.0],
                20.0,
            )
        )
        if k % EVERY["gpi"] == 0:
            lat = 473977418 + round(25.0 * t / 111319.5 * 1e7)
            out.append(
                mavlink.MAVLink_global_position_int_message(t_ms, lat, 85455939, 500000, 100000, 2500, 0, -50, 0)
            )
        if k % EVERY["vfr"] == 0:
            out.append(mavlink.MAVLink_vfr_hud_message(25.0, 25.0, 11, 40, 500.0, 0.5))
        if k % EVERY["servo"] == 0:
            out.append(mavlink.MAVLink_servo_output_raw_message(t_ms * 1000, 0, *([1500] * 7), 1000))
        if k % EVERY["imu"] == 0:
            out.append(mavlink.MAVLink_highres_imu_message(t_ms * 1000, *([0.1] * 13), 0x1E3F, 0))
        if k % EVERY["status"] == 0:
            out.append(mavlink.MAVLink_ndido_maneuver_status_message(t_ms, 1, 3, t, t / seconds, b"cobra"))
        if k % EVERY["heartbeat"] == 0:
            out.append(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, 0x81, 4, 4, 3
                )
            )
            out.append(mavlink.MAVLink_sys_status_message(*([0] * 3), 100, 0xFFFF, -1, -1, *([0] * 6)))
    return out


def encode(msgs: list) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    return b"".join(m.pack(mav) for m in msgs)


def time_decode(stream: bytes, read_size: int = 1024) -> tuple[list, float]:
    """Decode ``stream`` the way a socket delivers it (reads of ``read_size`` bytes); (messages, CPU s)."""
    mav = mavlink.MAVLink(None, 255, 190)
    decoded: list = []
    cpu0 = time.process_time()
    for i in range(0, len(stream), read_size):
        decoded.extend(mav.parse_buffer(stream[i : i + read_size]) or ())
    return decoded, time.process_time() - cpu0


def time_logging(decoded: list, rrd_dir: Path) -> tuple[float, int, int]:
    """Log ``decoded`` through RerunTelemetry into a .rrd; (CPU s including close, rows sent, file bytes)."""
    path = rrd_dir / "bench.rrd"
    recording, _ = open_recording(f"save:{path}", rrd_dir)
    send_default_blueprint(recording)
    telemetry = RerunTelemetry(recording, SURFACES)
    wall0 = time.time()
    sim_ms = 0
    cpu0 = time.process_time()
    for msg in decoded:
        sim_ms = getattr(msg, "time_boot_ms", sim_ms)  # wall time follows sim time: --speed 1 batching
        telemetry.log_message(msg, wall0 + sim_ms * 1e-3)
    telemetry.close()
    cpu = time.process_time() - cpu0
    return cpu, sum(telemetry.counts.values()), path.stat().st_size


def run(seconds: float) -> dict:
    msgs = synthetic_telemetry(seconds)
    decoded, decode_cpu = time_decode(encode(msgs))
    assert len(decoded) == len(msgs), (len(decoded), len(msgs))
    with tempfile.TemporaryDirectory() as tmp:
        log_cpu, rows, rrd_bytes = time_logging(decoded, Path(tmp))
    n = len(msgs)
    core_fraction = log_cpu / seconds
    total_fraction = (log_cpu + decode_cpu) / seconds
    return {
        "sim_seconds": seconds,
        "messages": n,
        "messages_per_sim_s": n / seconds,
        "rows_sent": rows,
        "rrd_bytes_per_sim_s": rrd_bytes / seconds,
        "rerun_cpu_s_per_sim_s": core_fraction,
        "rerun_us_per_message": 1e6 * log_cpu / n,
        "decode_cpu_s_per_sim_s": decode_cpu / seconds,
        "decode_us_per_message": 1e6 * decode_cpu / n,
        "rerun_percent_of_one_core": 100.0 * core_fraction,
        "rerun_plus_decode_percent_of_one_core": 100.0 * total_fraction,
        "target_percent_of_one_core": 100.0 * TARGET_CORE_FRACTION,
        "ratio_to_target": core_fraction / TARGET_CORE_FRACTION,
        "ratio_to_target_with_decode": total_fraction / TARGET_CORE_FRACTION,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of telemetry (default 60)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    args = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one CPU: Rerun's threads share the core
    r = run(args.seconds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['messages']} messages over {r['sim_seconds']:g} s of sim time ({r['messages_per_sim_s']:.0f}/s)")
    decode_pct, rerun_pct = 100 * r["decode_cpu_s_per_sim_s"], r["rerun_percent_of_one_core"]
    print(f"decode (pymavlink):   {r['decode_us_per_message']:6.1f} us/message, {decode_pct:5.2f} % of one core")
    print(f"RerunTelemetry:       {r['rerun_us_per_message']:6.1f} us/message, {rerun_pct:5.2f} % of one core")
    print(
        f"target <= {r['target_percent_of_one_core']:.0f} % of one core: ratio {r['ratio_to_target']:.3f} "
        f"(with decode {r['ratio_to_target_with_decode']:.3f}); .rrd {r['rrd_bytes_per_sim_s'] / 1e3:.1f} kB per sim s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
