"""Vehicle telemetry (decoded pymavlink messages) logged to a Rerun recording, batched.

Timelines:
- ``sim_time``: the vehicle's clock (``time_usec`` / ``time_boot_ms``, all on the same base), seconds, as a
  duration. Messages without a timestamp (HEARTBEAT, STATUSTEXT, COMMAND_ACK) take the latest vehicle time seen.
- ``wall_time``: the receiving GCS's clock, seconds since the Unix epoch, as a timestamp.

Frames and units:
- ``/world`` is NED (static ``ViewCoordinates.FRD``: x north, y east, z down), metres, about the first
  GLOBAL_POSITION_INT fix, by a flat-earth conversion on a sphere of the WGS-84 equatorial radius (the
  plant's own conversion, ``mavlink_bridge.geodesy``): good to centimetres over a few kilometres.
- ``/world/vehicle`` is the body frame (FRD). Its Transform3D rotation is ATTITUDE_QUATERNION (body to NED);
  MAVLink sends it w first, Rerun wants x y z w: converted in ``_on_attitude_quaternion`` and nowhere else.
  Its translation comes from GLOBAL_POSITION_INT. Each is logged at its own message's time, and the viewer
  combines the latest of each.
- Everything on the wire is SI and radians; this module is the user-facing edge, so angles become degrees
  here, and every series name carries its unit (``alpha_deg``, ``p_deg_s``, ``V_m_s``, ``d_hat_roll_N_m``).

Efficiency: per-message work is one tuple of the fields used, appended to the buffer of its message type.
Buffers go out as columns (``send_columns``, one chunk per entity and batch, unit conversion vectorised)
when the oldest buffered row is ``BATCH_WALL_S`` old in wall time, so a killed GCS loses well under a
second, and in ``flush``/``close``. Series styles (SeriesLines) are logged once, as static. Events are rare
and are sent at once.

Size cap (``max_bytes``, for a recording to a file): after each batch the file's size is read (flushed first
near the cap, so exact there: ``_check_size``); once it has reached the cap the recording ends (flushed, its
sinks closed) and nothing more is logged: the file stops within one batch past the cap (0.2 s of telemetry,
tens of kB), ``stopped`` says why and ``on_stop`` is told once. The same holds if the file can no longer be
read or grow (a full disk). A disk nearly full (less than ``FREE_FLOOR_BYTES`` free, capped or not) ends it
the same way while there is still room for what Rerun holds, so that file ends whole and reads back; only a
disk filled within one batch by someone else leaves a cut frame. The flight, the tlog and the link go on.
"""

from __future__ import annotations

import math
import shutil
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

import mavlink_bridge  # noqa: F401  (first: makes pymavlink MAVLink 2 before anything imports mavutil)
from gcs.console import warn
from gcs.vehicle_link import StatusTextAssembler
from gcs.vehicle_names import LAW_NAMES, MANEUVER_STATE_NAMES, MODE_NAMES
from mavlink_bridge.enums import char_field
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.geodesy import EARTH_RADIUS_M

SIM_TIMELINE = "sim_time"
WALL_TIMELINE = "wall_time"

WORLD = "/world"
VEHICLE = "/world/vehicle"
AIRFRAME = "/world/vehicle/airframe"
BODY_AXES = "/world/vehicle/body_axes"
VELOCITY = "/world/velocity"
TRAIL = "/world/trail"
EVENTS = "/events"

AERO_ANGLES_ACTUAL = "/plots/aero_angles/actual"
AERO_ANGLES_COMMANDED = "/plots/aero_angles/commanded"
BODY_RATES_ACTUAL = "/plots/body_rates/actual"
BODY_RATES_COMMANDED = "/plots/body_rates/commanded"
AIRSPEED_ACTUAL = "/plots/airspeed/actual"
AIRSPEED_COMMANDED = "/plots/airspeed/commanded"
FLIGHT_PATH_ACTUAL = "/plots/flight_path/actual"
FLIGHT_PATH_COMMANDED = "/plots/flight_path/commanded"
SURFACES_COMMANDED = "/plots/surfaces/commanded"
THRUST_COMMANDED = "/plots/thrust/commanded"
D_HAT = "/plots/d_hat/estimate"
ALTITUDE = "/plots/altitude/actual"
ATTITUDE_ACTUAL = "/plots/attitude/actual"

BATCH_WALL_S = 0.2  # buffer at most this much wall time per batch: ~100x cheaper than one rr.log per sample
MAX_PENDING_ROWS = 4096  # and at most this many rows (lockstep at --speed max: a lot of sim time per wall second)
CLOSE_FLUSH_S = 1.0  # longest wait for the sinks on close (a file takes milliseconds)
TRAIL_POINTS = 600  # 2 min of path at GLOBAL_POSITION_INT's default 5 Hz
TRAIL_MIN_PERIOD_S = 0.2  # sim time between trail points, so a fast position stream does not blow up the trail
VELOCITY_ARROW_S = 1.0  # the velocity arrow is the distance flown in this time
FULL_DISK_BYTES = 1 << 20  # less free than this when a write fails: the disk is full (one batch is tens of kB)
FLUSH_MARGIN_BYTES = 4 << 20  # what Rerun may hold unwritten (its 1 MiB batches, and ours) is less than this
FREE_FLOOR_BYTES = 2 * FLUSH_MARGIN_BYTES  # stop with this much free: what Rerun holds and the footer still fit

DEG = 180.0 / math.pi

# MAV_SEVERITY 0..7 (EMERGENCY..DEBUG) to Rerun's TextLogLevel.
SEVERITY_LEVELS = ("CRITICAL", "CRITICAL", "CRITICAL", "ERROR", "WARN", "INFO", "INFO", "DEBUG")
ACK_OK = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)

RED, GREEN, BLUE = (220, 50, 47), (40, 170, 60), (38, 110, 210)
LIGHT_RED, LIGHT_GREEN, LIGHT_BLUE = (250, 150, 140), (150, 220, 150), (140, 190, 250)
SURFACE_COLORS = ((220, 50, 47), (240, 130, 40), (38, 110, 210), (110, 170, 240), (40, 170, 60), (150, 90, 200))
ACTUAL_WIDTH, COMMANDED_WIDTH = 2.0, 1.0


@dataclass(frozen=True)
class _Series:
    """One grouped plot entity: columns [start, stop) of its message's buffered rows, times scale."""

    path: str
    start: int
    stop: int
    scale: float
    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    width: float


@dataclass
class _Buffer:
    """Rows of one message type waiting to be sent: their two times and the raw fields (SI, radians)."""

    sim_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)

    def append(self, sim_s: float, wall_s: float, row: tuple[float, ...]) -> None:
        self.sim_s.append(sim_s)
        self.wall_s.append(wall_s)
        self.rows.append(row)

    def take(self) -> tuple[list[float], list[float], np.ndarray]:
        sim_s, wall_s, rows = self.sim_s, self.wall_s, np.asarray(self.rows, dtype=np.float64)
        self.sim_s, self.wall_s, self.rows = [], [], []
        return sim_s, wall_s, rows


def _time_columns(sim_s: Sequence[float], wall_s: Sequence[float]) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(SIM_TIMELINE, duration=sim_s), rr.TimeColumn(WALL_TIMELINE, timestamp=wall_s)]


def flying_wing_mesh(span_m: float) -> rr.Mesh3D:
    """A flat delta wing with a shallow ridge, in the body frame (FRD, origin at the reference point).

    Not to scale: it marks where the vehicle is and how it is oriented at the scale of the trail.
    """
    half, length = 0.5 * span_m, 0.8 * span_m
    nose, tail, ridge = (0.5 * length, 0.0, 0.0), (-0.5 * length, 0.0, 0.0), (-0.3 * length, 0.0, -0.06 * span_m)
    left, right = (-0.5 * length, -half, 0.0), (-0.5 * length, half, 0.0)
    vertices = [nose, left, tail, right, ridge]
    triangles = [(0, 1, 2), (0, 2, 3), (0, 4, 1), (0, 3, 4), (1, 4, 2), (2, 4, 3)]
    return rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, albedo_factor=(200, 200, 210))


def _why(path: Path, exc: BaseException) -> str:
    """What stopped the file: Rerun's writer thread reports a full disk only in its own log, so the disk is asked."""
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return str(exc)
    return f"the disk is full: {free} bytes free" if free < FULL_DISK_BYTES else str(exc)


class RerunTelemetry:
    """Logs decoded pymavlink messages to ``recording`` (``None``: does nothing, for a ``none`` sink)."""

    def __init__(
        self,
        recording: rr.RecordingStream | None,
        surface_names: Sequence[str],
        *,
        marker_span_m: float = 10.0,
        file: Path | None = None,
        max_bytes: int | None = None,
        on_stop: Callable[[str], None] = warn,
    ):
        """``file``: the .rrd the recording writes (``gcs.rerun_sink.recording_file``), whose size ``max_bytes``
        caps; without a file there is no cap (a viewer or a server keeps its own window)."""
        if len(surface_names) != 6:
            raise ValueError(f"NDIDO_FLIGHT_STATE carries 6 surfaces; got {len(surface_names)} names")
        self.recording = recording
        self.file = file
        self.max_bytes = max_bytes if file is not None else None
        self._on_stop = on_stop
        self.stopped: str | None = None  # why the recording ended early (its cap, a full disk)
        self._last_size = -1  # the file's size at the last check
        self.surface_names = tuple(surface_names)
        self.counts: dict[str, int] = {}  # rows sent per entity path (what a test or a summary can check)
        self.chunks_sent = 0
        self._last_sim_s: float | None = None
        self._oldest_wall_s: float | None = None  # wall time of the oldest row still buffered
        self._pending = 0
        self._ned_origin: tuple[float, float, float] | None = None  # lat (deg), lon (deg), alt (m) of the first fix
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=TRAIL_POINTS)
        self._last_trail_sim_s = -math.inf
        self._mode: int | None = None
        self._armed: bool | None = None
        self._critical: bool | None = None
        self._law: int | None = None
        self._maneuver_state: int | None = None
        self._buffers: dict[int, _Buffer] = {}
        self._texts = StatusTextAssembler()
        self._handlers = {
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._on_attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._on_attitude,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._on_global_position_int,
            mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE: self._on_flight_state,
            mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER: self._on_observer,
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
            mavlink.MAVLINK_MSG_ID_COMMAND_ACK: self._on_command_ack,
            mavlink.MAVLINK_MSG_ID_NDIDO_MANEUVER_STATUS: self._on_maneuver_status,
        }
        self._series = self._series_layout()
        if recording is not None:
            self._log_static(marker_span_m)

    # --- public ---------------------------------------------------------------------------------

    def log_message(self, msg: Any, wall_time_s: float) -> None:
        """Log one decoded message received at ``wall_time_s`` (Unix seconds); other message types are ignored."""
        if self.recording is None:
            return
        handler = self._handlers.get(msg.get_msgId())
        if handler is not None:
            handler(msg, wall_time_s)
            self.poll(wall_time_s)

    def log_event(self, text: str, wall_time_s: float, level: str = "INFO", sim_time_s: float | None = None) -> None:
        """A line in ``/events`` (``level`` a Rerun TextLogLevel: CRITICAL ERROR WARN INFO DEBUG TRACE).

        Without ``sim_time_s`` the event takes the latest vehicle time seen (none yet: wall time only).
        """
        if self.recording is None:
            return
        sim_s = self._last_sim_s if sim_time_s is None else sim_time_s
        indexes = [rr.TimeColumn(WALL_TIMELINE, timestamp=[wall_time_s])]
        if sim_s is not None:
            indexes.append(rr.TimeColumn(SIM_TIMELINE, duration=[sim_s]))
        self._columns(self.recording, EVENTS, indexes, rr.TextLog.columns(text=[text], level=[level]))
        self.counts[EVENTS] = self.counts.get(EVENTS, 0) + 1

    def poll(self, wall_time_s: float) -> None:
        """Send the buffers if the oldest row is ``BATCH_WALL_S`` old: call it from an idle receive loop too."""
        if self._pending and (
            wall_time_s - self._oldest_wall_s >= BATCH_WALL_S or self._pending >= MAX_PENDING_ROWS  # type: ignore[operator]
        ):
            self.flush()

    def flush(self) -> None:
        """Send every buffered row now."""
        if self.recording is None or not self._pending:
            return
        for msg_id, buffer in self._buffers.items():
            if buffer.rows:
                self._send(msg_id, *buffer.take())
        self._pending = 0
        self._oldest_wall_s = None
        if self.file is not None:
            self._check_size()

    def _check_size(self) -> None:
        """End the recording once its file has reached the cap, the disk is nearly full, or the file can no longer
        be written or read.

        The size on disk trails what was sent by what Rerun still holds (its batcher flushes at 1 MiB or 0.2 s),
        so near the cap, near a full disk, and whenever the file has not grown since the last batch (a writer that
        has stopped: a full disk), the recording is flushed first, which makes the size exact and reports a dead
        writer. Elsewhere a stat and a statvfs are all it costs."""
        rec, path = self.recording, self.file
        assert rec is not None and path is not None
        cap = math.inf if self.max_bytes is None else self.max_bytes
        try:
            free = shutil.disk_usage(path.parent).free
            size = path.stat().st_size
            if free < FREE_FLOOR_BYTES or size >= cap - FLUSH_MARGIN_BYTES or size == self._last_size:
                rec.flush(timeout_sec=CLOSE_FLUSH_S)
                size = path.stat().st_size
        except (RuntimeError, TimeoutError, OSError) as exc:
            self._stop(f"{path}: cannot write the recording ({_why(path, exc)}); it stops here, the flight goes on")
            return
        self._last_size = size
        if free < FREE_FLOOR_BYTES:
            self._stop(
                f"{path}: the disk is nearly full ({free} bytes free, {size} bytes recorded); the recording stops "
                "here, whole, and the flight goes on"
            )
        elif size >= cap:
            self._stop(
                f"{path}: the recording reached its cap (--max-log-mb {self.max_bytes / 1e6:g}, {size} bytes); "
                "it stops here, the flight goes on"
            )

    def _stop(self, reason: str) -> None:
        rec, self.recording = self.recording, None  # nothing more is logged, so nothing piles up in memory
        self.stopped = reason
        self._buffers.clear()
        self._pending = 0
        self._oldest_wall_s = None
        try:
            rec.flush(timeout_sec=CLOSE_FLUSH_S)
        except (RuntimeError, TimeoutError, OSError):
            pass
        finally:
            rec.disconnect()
        self._on_stop(reason)

    def close(self) -> None:
        """Flush, then end the recording: its sinks get everything and a file sink writes its footer.

        The flush is bounded: to a viewer that has gone (a closed window, nothing at a connect: URL) Rerun's
        own default would wait forever, inside native code where Ctrl-C cannot reach it."""
        if self.recording is None:
            return
        self.flush()
        try:
            self.recording.flush(timeout_sec=CLOSE_FLUSH_S)
        except (RuntimeError, TimeoutError, OSError):
            pass  # a sink that is gone keeps what it had: nothing more can reach it
        finally:
            self.recording.disconnect()

    # --- buffering ------------------------------------------------------------------------------

    def _buffer(self, msg_id: int, sim_s: float, wall_s: float, row: tuple[float, ...]) -> None:
        buffer = self._buffers.get(msg_id)
        if buffer is None:
            buffer = self._buffers[msg_id] = _Buffer()
        buffer.append(sim_s, wall_s, row)
        self._last_sim_s = sim_s
        if self._oldest_wall_s is None:
            self._oldest_wall_s = wall_s
        self._pending += 1

    def _send(self, msg_id: int, sim_s: list[float], wall_s: list[float], rows: np.ndarray) -> None:
        indexes = _time_columns(sim_s, wall_s)
        rec = self.recording
        assert rec is not None
        for s in self._series.get(msg_id, ()):
            values = rows[:, s.start : s.stop]
            self._columns(
                rec, s.path, indexes, rr.Scalars.columns(scalars=values * s.scale if s.scale != 1.0 else values)
            )
            self._count(s.path, len(sim_s))
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            self._columns(rec, VEHICLE, indexes, rr.Transform3D.columns(quaternion=rows))
            self._count(VEHICLE + ":quaternion", len(sim_s))
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            self._send_position(indexes, sim_s, wall_s, rows)

    def _send_position(
        self, indexes: list[rr.TimeColumn], sim_s: list[float], wall_s: list[float], rows: np.ndarray
    ) -> None:
        """Vehicle translation, velocity arrow and trail from buffered (north, east, down, vn, ve, vd) rows."""
        rec = self.recording
        assert rec is not None
        ned = rows[:, 0:3]
        self._columns(rec, VEHICLE, indexes, rr.Transform3D.columns(translation=ned))
        self._count(VEHICLE + ":translation", len(sim_s))
        self._columns(rec, VELOCITY, indexes, rr.Arrows3D.columns(origins=ned, vectors=rows[:, 3:6] * VELOCITY_ARROW_S))
        self._count(VELOCITY, len(sim_s))
        trail_sim, trail_wall, strips = [], [], []
        for i, t in enumerate(sim_s):
            if t - self._last_trail_sim_s < TRAIL_MIN_PERIOD_S - 1e-9:  # 1 ns slack: ms timestamps in float
                continue
            self._last_trail_sim_s = t
            self._trail.append(tuple(ned[i]))
            trail_sim.append(t)
            trail_wall.append(wall_s[i])
            strips.append(list(self._trail))
        if strips:
            self._columns(rec, TRAIL, _time_columns(trail_sim, trail_wall), rr.LineStrips3D.columns(strips=strips))
            self._count(TRAIL, len(strips))

    def _columns(self, rec: rr.RecordingStream, path: str, indexes: list[rr.TimeColumn], columns: Any) -> None:
        """One send_columns: one chunk in the recording (counted: what a file's footer index would keep)."""
        rec.send_columns(path, indexes, columns)
        self.chunks_sent += 1

    def _count(self, key: str, n: int) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    # --- handlers: one tuple of raw fields per message (conversions happen per batch) -------------

    def _on_attitude_quaternion(self, m: Any, wall_s: float) -> None:
        # MAVLink: q1..q4 = w, x, y, z (body to NED). Rerun: x, y, z, w. The one place this is converted.
        self._buffer(m.get_msgId(), m.time_boot_ms * 1e-3, wall_s, (m.q2, m.q3, m.q4, m.q1))

    def _on_attitude(self, m: Any, wall_s: float) -> None:
        self._buffer(m.get_msgId(), m.time_boot_ms * 1e-3, wall_s, (m.roll, m.pitch, m.yaw))

    def _on_global_position_int(self, m: Any, wall_s: float) -> None:
        lat_deg, lon_deg, alt_m = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        if self._ned_origin is None:
            self._ned_origin = (lat_deg, lon_deg, alt_m)
        lat0, lon0, alt0 = self._ned_origin
        north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
        east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
        row = (north, east, alt0 - alt_m, m.vx * 0.01, m.vy * 0.01, m.vz * 0.01, alt_m, m.relative_alt * 1e-3)
        self._buffer(m.get_msgId(), m.time_boot_ms * 1e-3, wall_s, row)

    def _on_flight_state(self, m: Any, wall_s: float) -> None:
        # The setpoint is V gamma chi only in trajectory flight; NaN otherwise, so the plot shows a gap, not a
        # value that means something else (body rates or aero angles, which NDIDO_OBSERVER carries anyway).
        if m.setpoint_kind == mavlink.NDIDO_SETPOINT_KIND_TRAJECTORY:
            v_c, gamma_c, chi_c = m.setpoint
        else:
            v_c = gamma_c = chi_c = math.nan
        row = (m.alpha, m.beta, m.mu, m.p, m.q, m.r, m.airspeed, v_c, m.gamma, m.chi, gamma_c, chi_c, *m.surfaces)
        self._buffer(m.get_msgId(), m.time_usec * 1e-6, wall_s, (*row, m.thrust))

    def _on_observer(self, m: Any, wall_s: float) -> None:
        sim_s = m.time_usec * 1e-6
        self._buffer(m.get_msgId(), sim_s, wall_s, (*m.x_c, *m.omega_c, *m.d_hat))
        if m.law != self._law:
            if self._law is not None:
                old, new = (LAW_NAMES.get(law, str(law)).upper() for law in (self._law, m.law))
                self.log_event(f"law {old} -> {new}", wall_s)
            self._law = m.law

    # --- events ---------------------------------------------------------------------------------

    def _on_heartbeat(self, m: Any, wall_s: float) -> None:
        if m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return  # another ground station's heartbeat, not the vehicle's
        if m.custom_mode != self._mode:
            new = MODE_NAMES.get(m.custom_mode, str(m.custom_mode)).upper()
            old = "" if self._mode is None else f"{MODE_NAMES.get(self._mode, str(self._mode)).upper()} -> "
            failsafe = m.custom_mode == mavlink.NDIDO_CUSTOM_MODE_FAILSAFE
            self.log_event(
                f"{'FAILSAFE: ' if failsafe else ''}mode {old}{new}", wall_s, "CRITICAL" if failsafe else "INFO"
            )
            self._mode = m.custom_mode
        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self._armed:
            if self._armed is not None or armed:
                self.log_event("armed" if armed else "disarmed", wall_s)
            self._armed = armed
        critical = m.system_status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)
        if critical != self._critical:
            if critical:
                self.log_event("FAILSAFE: vehicle reports system_status CRITICAL", wall_s, "CRITICAL")
            elif self._critical:
                self.log_event("vehicle no longer CRITICAL", wall_s, "WARN")
            self._critical = critical

    def _on_statustext(self, m: Any, wall_s: float) -> None:
        text = self._texts.add(m)  # a long text comes in 50-character chunks: logged once, whole
        if text is not None:
            self.log_event(text, wall_s, SEVERITY_LEVELS[min(max(m.severity, 0), 7)])

    def _on_command_ack(self, m: Any, wall_s: float) -> None:
        command = mavlink.enums["MAV_CMD"].get(m.command)
        result = mavlink.enums["MAV_RESULT"].get(m.result)
        text = f"COMMAND_ACK {command.name if command else m.command}: {result.name if result else m.result}"
        self.log_event(text, wall_s, "INFO" if m.result in ACK_OK else "WARN")

    def _on_maneuver_status(self, m: Any, wall_s: float) -> None:
        if m.state == self._maneuver_state:
            return
        self._maneuver_state = m.state
        name = char_field(m.name)
        state = MANEUVER_STATE_NAMES.get(m.state, str(m.state)).upper()
        level = "ERROR" if m.state == mavlink.NDIDO_MANEUVER_STATE_FAILED else "INFO"
        self.log_event(f"maneuver {name} {state}", wall_s, level, sim_time_s=m.time_boot_ms * 1e-3)

    # --- layout ---------------------------------------------------------------------------------

    def _series_layout(self) -> dict[int, tuple[_Series, ...]]:
        """Which columns of each message's rows make which plot entity (indexes match the handlers' tuples)."""
        rgb, light = (RED, GREEN, BLUE), (LIGHT_RED, LIGHT_GREEN, LIGHT_BLUE)
        surface_names = tuple(f"{n}_cmd_deg" for n in self.surface_names)
        fs, obs = mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE, mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER
        return {
            fs: (
                _Series(AERO_ANGLES_ACTUAL, 0, 3, DEG, ("alpha_deg", "beta_deg", "mu_deg"), rgb, ACTUAL_WIDTH),
                _Series(BODY_RATES_ACTUAL, 3, 6, DEG, ("p_deg_s", "q_deg_s", "r_deg_s"), rgb, ACTUAL_WIDTH),
                _Series(AIRSPEED_ACTUAL, 6, 7, 1.0, ("V_m_s",), (RED,), ACTUAL_WIDTH),
                _Series(AIRSPEED_COMMANDED, 7, 8, 1.0, ("V_cmd_m_s",), (LIGHT_RED,), COMMANDED_WIDTH),
                _Series(FLIGHT_PATH_ACTUAL, 8, 10, DEG, ("gamma_deg", "chi_deg"), rgb[1:], ACTUAL_WIDTH),
                _Series(
                    FLIGHT_PATH_COMMANDED, 10, 12, DEG, ("gamma_cmd_deg", "chi_cmd_deg"), light[1:], COMMANDED_WIDTH
                ),
                _Series(SURFACES_COMMANDED, 12, 18, DEG, surface_names, SURFACE_COLORS, ACTUAL_WIDTH),
                _Series(THRUST_COMMANDED, 18, 19, 1.0, ("thrust_cmd_N",), (RED,), ACTUAL_WIDTH),
            ),
            obs: (
                _Series(
                    AERO_ANGLES_COMMANDED,
                    0,
                    3,
                    DEG,
                    ("alpha_cmd_deg", "beta_cmd_deg", "mu_cmd_deg"),
                    light,
                    COMMANDED_WIDTH,
                ),
                _Series(
                    BODY_RATES_COMMANDED,
                    3,
                    6,
                    DEG,
                    ("p_cmd_deg_s", "q_cmd_deg_s", "r_cmd_deg_s"),
                    light,
                    COMMANDED_WIDTH,
                ),
                _Series(D_HAT, 6, 9, 1.0, ("d_hat_roll_N_m", "d_hat_pitch_N_m", "d_hat_yaw_N_m"), rgb, ACTUAL_WIDTH),
            ),
            mavlink.MAVLINK_MSG_ID_ATTITUDE: (
                _Series(ATTITUDE_ACTUAL, 0, 3, DEG, ("roll_deg", "pitch_deg", "yaw_deg"), rgb, ACTUAL_WIDTH),
            ),
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (
                _Series(
                    ALTITUDE, 6, 8, 1.0, ("altitude_msl_m", "altitude_relative_m"), (BLUE, LIGHT_BLUE), ACTUAL_WIDTH
                ),
            ),
        }

    def _log_static(self, marker_span_m: float) -> None:
        rec = self.recording
        assert rec is not None
        rec.log(WORLD, rr.ViewCoordinates.FRD, static=True)  # NED: x north (forward), y east (right), z down
        rec.log(AIRFRAME, flying_wing_mesh(marker_span_m), static=True)
        axis = 0.8 * marker_span_m
        rec.log(
            BODY_AXES,
            rr.Arrows3D(
                vectors=[(axis, 0, 0), (0, axis, 0), (0, 0, axis)],
                colors=[RED, GREEN, BLUE],
                labels=["x_body (fwd)", "y_body (right)", "z_body (down)"],
            ),
            static=True,
        )
        rec.log(VELOCITY, rr.Arrows3D.from_fields(colors=[(250, 200, 40)], labels=["velocity (1 s)"]), static=True)
        rec.log(TRAIL, rr.LineStrips3D.from_fields(colors=[(120, 120, 255)], radii=[0.01 * marker_span_m]), static=True)
        for series in (s for group in self._series.values() for s in group):
            rec.log(
                series.path,
                rr.SeriesLines(names=series.names, colors=series.colors, widths=[series.width] * len(series.names)),
                static=True,
            )
