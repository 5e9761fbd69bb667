"""Telemetry streams: which message goes when (the scheduler) and what it says (the builders).

Intervals are counted on the autopilot's own control-period clock (10 ms per period flown), so in
lockstep they are simulation time: a GCS asking 100 Hz gets every control period even when the
plant runs many times faster than real time; in realtime that clock is the wall clock's 100 Hz
timer. MAV_CMD_SET_MESSAGE_INTERVAL sets them (-1 stops a stream, 0 restores its default); a
request faster than the control period is served every period, which is all the data there is.
HOME_POSITION and ODOMETRY are streams that are off by default, as on PX4's GCS links (home goes when it
changes and when asked); a GCS may still ask for them at a rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from autopilot.law.interface import CONTROL_PERIOD_US, TL_D_HAT, TL_FLIGHT_PATH, TL_OMEGA_C, TL_X_C
from autopilot.vehicle import standard_modes
from autopilot.vehicle.commander import FailsafeCause
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.vehicle.info import autopilot_version
from flight_model import measurements as ms
from flight_model.airframe import GRAVITY_M_S2
from flight_model.kinematics import body_to_ned
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.geodesy import north_east_m
from mavlink_bridge.struct_codec import Codec, Values

STOPPED = -1  # a stream's interval when it is off
FLOAT32_MAX = 3.4028234663852886e38

DEFAULT_INTERVALS_US = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1_000_000,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50_000,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50_000,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: 100_000,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 250_000,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 200_000,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 100_000,
    mavlink.MAVLINK_MSG_ID_NDIDO_OBSERVER: 100_000,
    mavlink.MAVLINK_MSG_ID_NDIDO_FLIGHT_STATE: 100_000,
    mavlink.MAVLINK_MSG_ID_NDIDO_MANEUVER_STATUS: 500_000,  # 2 Hz, and on every state change
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1_000_000,  # PX4's rate; MAVSDK's in_air and landed_state
    # ODOMETRY repeats ATTITUDE_QUATERNION and GLOBAL_POSITION_INT in 233 bytes: PX4 streams it on onboard links
    # only (30 Hz), not to a GCS; here too it goes when asked (MAVSDK's set_rate_odometry).
    mavlink.MAVLINK_MSG_ID_ODOMETRY: STOPPED,
    mavlink.MAVLINK_MSG_ID_CURRENT_MODE: 1_000_000,  # and on every mode change (standard modes)
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: STOPPED,  # sent when home changes and on request
}

# SYS_STATUS sensors (present and enabled): what the plant simulates. Gyro, accelerometer, barometer (the
# HIL_SENSOR's absolute pressure) and pitot (differential pressure); the AHRS's attitude, whose heading is
# referenced to north (sitl_plant.sensors: the heading error is a rotation about down), the reference a
# magnetometer gives a real AHRS, hence 3D_MAG with AHRS; GPS for the position and ground velocity of
# HIL_STATE_QUATERNION (GLOBAL_POSITION_INT, ODOMETRY). Healthy while plant data is fresh and finite.
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_AHRS
)
# The loops flown: healthy while armed and out of failsafe.
CONTROL = mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
# Pre-arm checks: healthy when arming would be accepted (Commander.arm refuses only without plant data).
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# No battery is simulated: the battery fields say "not sent" as common.xml defines it (UINT16_MAX, -1, -1),
# which is how QGroundControl reads them; MAV_SYS_STATUS_SENSOR_BATTERY is not present.
VOLTAGE_NOT_SENT, CURRENT_NOT_SENT, REMAINING_NOT_SENT = 0xFFFF, -1, -1
UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20  # ODOMETRY: "If unknown, assign NaN value to first element"
# The streams a GCS asks at up to 100 Hz, built as field values and packed with each message's precompiled struct
# (mavlink_bridge.struct_codec, byte for byte pymavlink's frame) rather than through a pymavlink message object:
# at 100 Hz of three streams the objects and pymavlink's generic pack were most of a lockstep period's telemetry.
# The rest (1 Hz and slower, or on request) keep pymavlink's objects.
FAST_STREAMS = Codec(
    (
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "HIGHRES_IMU",
        "VFR_HUD",
        "GLOBAL_POSITION_INT",
        "SERVO_OUTPUT_RAW",
        "NDIDO_OBSERVER",
        "NDIDO_FLIGHT_STATE",
    )
)
_ZERO_Q = (0.0, 0.0, 0.0, 0.0)
_UNUSED_SERVOS = (0,) * 8  # SERVO_OUTPUT_RAW's servo9_raw..servo16_raw: a values tuple has every field


@dataclass
class Stream:
    msg_id: int
    default_us: int
    interval_us: int  # -1: stopped
    next_due_us: int = 0


class TelemetryScheduler:
    def __init__(self, defaults: dict[int, int] = DEFAULT_INTERVALS_US) -> None:
        self.streams = {i: Stream(i, us, us) for i, us in defaults.items()}

    def set_interval(self, msg_id: int, interval_us: float, now_us: int) -> str | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL; the reason when refused."""
        stream = self.streams.get(msg_id)
        if stream is None:
            return f"message {msg_id} is not a stream here"
        if interval_us == STOPPED:
            stream.interval_us = STOPPED
        elif interval_us == 0:
            stream.interval_us = stream.default_us
        elif interval_us > 0:
            stream.interval_us = max(1, round(interval_us))
        else:
            return f"interval {interval_us:g} us: use -1 (stop), 0 (default) or a positive interval"
        stream.next_due_us = now_us  # the new rate takes effect at once
        return None

    def interval(self, msg_id: int) -> int | None:
        stream = self.streams.get(msg_id)
        return None if stream is None else stream.interval_us

    def due(self, now_us: int) -> list[int]:
        out = []
        for s in self.streams.values():
            if s.interval_us < 0 or now_us < s.next_due_us:
                continue
            out.append(s.msg_id)
            s.next_due_us += max(s.interval_us, CONTROL_PERIOD_US)
            if s.next_due_us <= now_us:  # fell behind (a pause, a rate change): no burst to catch up
                s.next_due_us = now_us + max(s.interval_us, CONTROL_PERIOD_US)
        return out


@dataclass
class PeriodClock:
    """The control-period clock: 10 ms per period flown, monotonic across plant resets. Telemetry is stamped
    with it (the time of the sensor sample a period flew on); in lockstep it is simulation time."""

    time_us: int = 0
    periods: int = 0

    def tick(self) -> None:
        self.time_us += CONTROL_PERIOD_US
        self.periods += 1

    @property
    def time_boot_ms(self) -> int:
        return (self.time_us // 1000) & 0xFFFFFFFF


@dataclass(frozen=True)
class LinkStatus:
    """What SYS_STATUS and HEARTBEAT report of the links and the loop (the service's, on demand)."""

    plant_data_fresh: bool = False
    load: float = 0.0  # the last period's compute time as a fraction of the period
    errors_comm: int = 0  # GCS packets not used: bad bytes, unknown IDs, bad signatures, bad content, dropped
    rejected_signature: int = 0
    plant_errors: int = 0
    overruns: int = 0
    non_finite: int = 0
    drop_rate: int = 0  # c% (0.01 %) dropped over both links: plant samples lost, GCS datagrams dropped


class TelemetryBuilder:
    """Builds each streamed message from the flight computer, the period clock and the link status (read-only)."""

    def __init__(self, computer: FlightComputer, clock: PeriodClock, link_status: Callable[[], LinkStatus]) -> None:
        self.fc = computer
        self.clock = clock
        self._link_status = link_status
        # FAST_STREAMS' messages as field values (their constructors' order), each with its layout.
        self.fields: dict[int, tuple[Any, Callable[[], tuple[Any, ...]]]] = {
            layout.msg_id: (layout, values)
            for layout, values in (
                (FAST_STREAMS["ATTITUDE"], self.attitude),
                (FAST_STREAMS["ATTITUDE_QUATERNION"], self.attitude_quaternion),
                (FAST_STREAMS["HIGHRES_IMU"], self.highres_imu),
                (FAST_STREAMS["VFR_HUD"], self.vfr_hud),
                (FAST_STREAMS["GLOBAL_POSITION_INT"], self.global_position_int),
                (FAST_STREAMS["SERVO_OUTPUT_RAW"], self.servo_output_raw),
                (FAST_STREAMS["NDIDO_OBSERVER"], self.ndido_observer),
                (FAST_STREAMS["NDIDO_FLIGHT_STATE"], self.ndido_flight_state),
            )
        }
        self.builders: dict[int, Callable[[], Any]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink.MAVLINK_MSG_ID_NDIDO_MANEUVER_STATUS: self.maneuver_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            mavlink.MAVLINK_MSG_ID_CURRENT_MODE: self.current_mode,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }
        for msg_id, (layout, values) in self.fields.items():  # every message built, as an object (REQUEST_MESSAGE)
            self.builders[msg_id] = partial(_message, layout, values)

    def build(self, msg_id: int) -> Any | None:
        """The message msg_id as a pymavlink message object (None if it is not one we build)."""
        builder = self.builders.get(msg_id)
        return None if builder is None else builder()

    def prepare(self, msg_id: int) -> Any | None:
        """The message msg_id ready to send: FAST_STREAMS' as Values (Link.send_values packs them), the others as
        pymavlink message objects; None if it is not one we build."""
        fast = self.fields.get(msg_id)
        if fast is not None:
            return Values(fast[0], fast[1]())
        builder = self.builders.get(msg_id)
        return None if builder is None else builder()

    # --- the flight computer's state ------------------------------------------------------------

    def heartbeat(self) -> Any:
        cmd = self.fc.commander
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
        if cmd.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if cmd.failsafe is not None:
            status = mavlink.MAV_STATE_CRITICAL
        elif cmd.armed and self._link_status().plant_data_fresh:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC, base, cmd.custom_mode, status, 3
        )

    def sys_status(self, status: LinkStatus | None = None) -> Any:
        """SYS_STATUS with one GCS link's figures (status; default the link status callback's)."""
        c = status if status is not None else self._link_status()
        cmd = self.fc.commander
        data_ok = c.plant_data_fresh and self.fc.plant_data.valid
        health = (SENSORS if data_ok else 0) | (CONTROL if cmd.armed and cmd.failsafe is None else 0)
        if data_ok and cmd.failsafe is not FailsafeCause.PLANT_LOST:
            health |= PREARM
        load = clamp_int(1000.0 * c.load, 0, 1000)
        return mavlink.MAVLink_sys_status_message(
            SENSORS | CONTROL | PREARM,
            SENSORS | CONTROL | PREARM,
            health,
            load,
            VOLTAGE_NOT_SENT,
            CURRENT_NOT_SENT,
            REMAINING_NOT_SENT,
            min(c.drop_rate, 10000),  # drop_rate_comm: plant samples lost and GCS datagrams dropped
            min(c.errors_comm, 0xFFFF),
            min(c.rejected_signature, 0xFFFF),  # errors_count1: GCS packets with a missing or bad signature
            min(c.plant_errors, 0xFFFF),  # errors_count2: plant packets that did not parse
            min(c.overruns, 0xFFFF),  # errors_count3: realtime deadline overruns
            min(c.non_finite, 0xFFFF),  # errors_count4: sensor ticks not flown (incomplete or non-finite)
        )

    def extended_sys_state(self) -> Any:
        """In the air unless the plant holds the vehicle where it met the ground (as PX4 says ON_GROUND): it starts
        airborne at its trim, free or on the rig (where the model flies in the tunnel's flow), and only a ground
        contact, until a reset, puts it on the ground. Not a VTOL."""
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND if self.fc.on_ground else mavlink.MAV_LANDED_STATE_IN_AIR
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def current_mode(self) -> Any:
        cmd = self.fc.commander
        return standard_modes.current_mode(cmd.custom_mode, cmd.intended_mode)

    def autopilot_version(self) -> Any:
        config = self.fc.config
        return autopilot_version(f"{config.name}/rig" if config.rig else config.name)

    # --- FAST_STREAMS: field values in the generated constructor's order --------------------------

    def attitude(self) -> tuple[Any, ...]:
        roll, pitch, yaw = self.fc.plant_data.euler()
        g = self.fc.plant_data.sensors[ms.S_GYRO : ms.S_GYRO + 3].tolist()
        return (self.clock.time_boot_ms, roll, pitch, yaw, g[0], g[1], g[2])

    def attitude_quaternion(self) -> tuple[Any, ...]:
        q = self.fc.plant_data.sensors[ms.S_QUAT : ms.S_QUAT + 4].tolist()
        g = self.fc.plant_data.sensors[ms.S_GYRO : ms.S_GYRO + 3].tolist()
        return (self.clock.time_boot_ms, q[0], q[1], q[2], q[3], g[0], g[1], g[2], _ZERO_Q)

    def highres_imu(self) -> tuple[Any, ...]:
        imu = self.fc.plant_data.imu
        updated = 0x1E3F  # acc, gyro, abs/diff pressure, pressure altitude, temperature (no magnetometer)
        if imu is None:
            return (self.clock.time_us, *([0.0] * 13), 0, 0)
        return (
            self.clock.time_us,
            imu.xacc,
            imu.yacc,
            imu.zacc,
            imu.xgyro,
            imu.ygyro,
            imu.zgyro,
            0.0,
            0.0,
            0.0,
            imu.abs_pressure,
            imu.diff_pressure,
            imu.pressure_alt,
            imu.temperature,
            updated,
            0,
        )

    def vfr_hud(self) -> tuple[Any, ...]:
        vn, ve, vd = self.fc.plant_data.velocity_ned()
        _, _, yaw = self.fc.plant_data.euler()
        heading = clamp_int(math.degrees(yaw) % 360.0, 0, 359)
        thrust_max = self.fc.flight.thrust_range[1]
        throttle = clamp_int(100.0 * self.fc.flight.command[6] / thrust_max, 0, 100)
        return (self.fc.plant_data.airspeed, math.hypot(vn, ve), heading, throttle, self.fc.plant_data.altitude, -vd)

    def global_position_int(self) -> tuple[Any, ...]:
        st = self.fc.plant_data.state
        _, _, yaw = self.fc.plant_data.euler()
        hdg = clamp_int(math.degrees(yaw) % 360.0 * 100.0, 0, 35999)
        if st is None:
            return (self.clock.time_boot_ms, 0, 0, 0, 0, 0, 0, 0, hdg)
        home = self.fc.home
        relative = st.alt - (home.alt_mm if home is not None else 0)
        return (
            self.clock.time_boot_ms,
            st.lat,
            st.lon,
            st.alt,
            clamp_int(relative, -(2**31), 2**31 - 1),
            st.vx,
            st.vy,
            st.vz,
            hdg,
        )

    def home_position(self) -> Any:
        """HOME_POSITION: home (the start point) in the geodetic frame and in the local NED frame, whose origin is
        mavlink_bridge.geodesy's ORIGIN at 0 m MSL (ODOMETRY's frame). An air start has no ground: q is the
        identity and the approach vector zero, as PX4 sends them."""
        home = self.fc.home
        if home is None:  # before the first period: home is not known yet
            return None
        north, east = north_east_m(home.lat * 1e-7, home.lon * 1e-7)
        return mavlink.MAVLink_home_position_message(
            home.lat,
            home.lon,
            home.alt_mm,
            north,
            east,
            -home.alt_mm * 1e-3,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.clock.time_us,
        )

    def odometry(self) -> Any:
        """ODOMETRY: position in the local NED frame (MAV_FRAME_LOCAL_NED, HOME_POSITION's), the AHRS attitude
        (scalar first), and velocity and body rates in the body frame (child MAV_FRAME_BODY_FRD), as the message
        defines them; the velocity is the ground velocity rotated into body axes (v_body = R^T v_ned)."""
        data = self.fc.plant_data
        st = data.state
        q = data.sensors[ms.S_QUAT : ms.S_QUAT + 4]
        g = data.sensors[ms.S_GYRO : ms.S_GYRO + 3]
        if st is None:
            north = east = down = 0.0
        else:
            north, east = north_east_m(st.lat * 1e-7, st.lon * 1e-7)
            down = -st.alt * 1e-3
        r = body_to_ned(float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        vn, ve, vd = data.velocity_ned()
        u = r[0] * vn + r[3] * ve + r[6] * vd
        v = r[1] * vn + r[4] * ve + r[7] * vd
        w = r[2] * vn + r[5] * ve + r[8] * vd
        quality = 100 if self._link_status().plant_data_fresh and data.valid else -1  # -1: "odometry has failed"
        return mavlink.MAVLink_odometry_message(
            self.clock.time_us,
            mavlink.MAV_FRAME_LOCAL_NED,
            mavlink.MAV_FRAME_BODY_FRD,
            north,
            east,
            down,
            list(map(float, q)),
            u,
            v,
            w,
            float(g[0]),
            float(g[1]),
            float(g[2]),
            UNKNOWN_COVARIANCE,
            UNKNOWN_COVARIANCE,
            self.fc.home_count & 0xFF,  # reset_counter: the estimate jumps at every reset (a new home)
            mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
            quality,
        )

    def servo_output_raw(self) -> tuple[Any, ...]:
        """Surfaces as 1000-2000 us (1500 centred, the ends at the position limits); servo 7 the throttle."""
        u = self.fc.flight.command
        limits = self.fc.flight.limits
        pwm = [clamp_int(1500.0 + 500.0 * u[j] / limits[j], 1000, 2000) for j in range(6)]
        thrust_max = self.fc.flight.thrust_range[1]
        pwm.append(clamp_int(1000.0 + 1000.0 * u[6] / thrust_max, 1000, 2000))
        return (self.clock.time_us & 0xFFFFFFFF, 0, *pwm, 0, *_UNUSED_SERVOS)  # servo8, then servo9-16 (extensions)

    def ndido_observer(self) -> tuple[Any, ...]:
        tl = self.fc.flight.telemetry
        return (
            self.clock.time_us,
            tl[TL_D_HAT : TL_D_HAT + 3].tolist(),
            tl[TL_OMEGA_C : TL_OMEGA_C + 3].tolist(),
            tl[TL_X_C : TL_X_C + 3].tolist(),
            self.fc.flight.law,
            self.fc.commander.custom_mode,
            self.fc.flight.saturation,
        )

    def ndido_flight_state(self) -> tuple[Any, ...]:
        """The period's flow and flight-path angles as the controller saw them, its setpoint and its
        actuator commands: one message per period holds a whole row of a maneuver's tracking record."""
        s = self.fc.plant_data.sensors.tolist()  # Python floats: one conversion, not one numpy scalar per field
        tl = self.fc.flight.telemetry
        _, pitch, _ = self.fc.plant_data.euler()
        flight = self.fc.flight
        return (
            self.clock.time_us,
            s[ms.S_ALPHA],
            s[ms.S_BETA],
            tl[TL_FLIGHT_PATH + 2],
            s[ms.S_AIRSPEED],
            tl[TL_FLIGHT_PATH],
            tl[TL_FLIGHT_PATH + 1],
            s[ms.S_GYRO],
            s[ms.S_GYRO + 1],
            s[ms.S_GYRO + 2],
            pitch,
            flight.flown_mode,  # NDIDO_SETPOINT_KIND numbers the controller's MODE_* (a test checks it)
            flight.flown_setpoint[:3].tolist(),
            flight.command[:6].tolist(),
            float(flight.command[6]),
            s[ms.S_ALTITUDE],
            -s[ms.S_ACCEL + 2] / GRAVITY_M_S2,  # n = -f_z / g, as HIGHRES_IMU's reader takes it
        )

    def maneuver_status(self) -> Any:
        r = self.fc.runner
        name = r.name.encode("ascii", errors="replace")[:16]
        return mavlink.MAVLink_ndido_maneuver_status_message(
            self.clock.time_boot_ms, r.upload_id, r.state, float(np.float32(r.time_in_maneuver)), r.progress, name
        )


def _message(layout: Any, values: Callable[[], tuple[Any, ...]]) -> Any:
    """A fast stream's message as a pymavlink object (its layout's class on the values)."""
    return layout.cls(*values())


# --- fields that must always encode ------------------------------------------------------------


def clamp_int(value: float, lo: int, hi: int) -> int:
    """Round into an integer field's range (NaN -> lo): telemetry must never fail to encode."""
    if not math.isfinite(value):
        return lo
    return int(min(max(round(value), lo), hi))


def clamp_float32_fields(msg: Any) -> Any:
    """msg with every finite float field beyond float32's range clamped to +-FLT_MAX (NaN and inf encode as
    they are): a telemetry value blown up by extreme sensor input must still encode, not lose the message."""
    for name, kind in zip(msg.fieldnames, msg.fieldtypes, strict=True):
        if kind != "float":
            continue
        value = getattr(msg, name)
        if isinstance(value, list | tuple):
            setattr(msg, name, [_clamp_f32(float(v)) for v in value])
        else:
            setattr(msg, name, _clamp_f32(float(value)))
    return msg


def _clamp_f32(value: float) -> float:
    return max(-FLOAT32_MAX, min(FLOAT32_MAX, value)) if math.isfinite(value) else value
