"""``ndido-plant``: the SITL flight-dynamics process, talking MAVLink 2 to the autopilot over TCP.

The plant listens (as PX4's simulators do) on 127.0.0.1:4560 and the autopilot connects. Plant
identity sysid 1 / compid 200; the autopilot is 1 / 1. Every control period (10 ms of sim time) the
plant sends, with one time_usec (sim time since the last reset, from 0):

1. NDIDO_VANE_ANGLES     measured alpha, beta (rad);
2. HIL_STATE_QUATERNION  AHRS-measured attitude; TRUE body rates, position (degE7 about ORIGIN, mm MSL),
                         NED ground speed (cm/s), true airspeed (cm/s, in both airspeed fields) and
                         true specific force (mG): ground truth for the GCS and the metrics;
3. HIL_SENSOR            the tick: measured specific force (m/s^2) and rates (rad/s), mag 0, and the
                         air data as pressures at the measured altitude (see ``wire_values``).

The autopilot answers each HIL_SENSOR with HIL_ACTUATOR_CONTROLS carrying the same time_usec,
controls[0..5] = surface command / position limit, controls[6] = thrust / thrust_max_n, and
mode = SAFETY_ARMED | HIL_ENABLED (without ARMED the plant holds the trim command).

Clocks. ``lockstep`` (default): the plant integrates one period (RK4, zero-order hold) only when it
has the answer to the pending tick, then sends the next, paced by --speed (1 = wall clock, N = N times
faster, max = no pacing). ``realtime``: a wall-clock timer (100 Hz x --speed) advances with the latest
command received, never waiting.

MAV_CMD_NDIDO_RESET (COMMAND_LONG to 1/200; param1 airspeed m/s, param2 altitude m, param3 rig alpha
deg, 0 or NaN = default): re-trim, restart sim time and the noise stream (same seed), COMMAND_ACK
ACCEPTED, then tick from t = 0; or DENIED with a STATUSTEXT reason, the simulation unchanged.

When the autopilot disconnects the simulation pauses (the pending tick is re-sent to the next client
that connects) unless --exit-on-disconnect is given.

Exit codes: 0 stopped by SIGTERM/SIGINT; 1 runtime failure (port in use, unexpected error); 2 bad
options; 3 the autopilot disconnected and --exit-on-disconnect was given.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
import traceback
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

import numba
import numpy as np

import mavlink_bridge  # noqa: F401 - MAVLink 2 for the whole process, before anything imports mavutil
from mavlink_bridge.generated import ndido as mavlink
from mavlink_bridge.link import LOOPBACK, Link, LinkError, NoPeerError, check_address
from mavlink_bridge.tlog import TlogRecorder
from sitl_plant.aero.aero_database import load_aero_database
from sitl_plant.aircraft.vehicle import VEHICLE_NAMES, Vehicle, VehicleError, load_vehicle
from sitl_plant.cli_arguments import nonnegative_int, port_number, speed_factor
from sitl_plant.environment.atmosphere import density, isa
from sitl_plant.models.equations_of_motion import N_COMMAND, N_ENV, N_STATE, X_POS, X_RATE, state_derivative
from sitl_plant.models.integrator import rk4_step
from sitl_plant.realtime import GarbageSchedule, spin_until, use_realtime_scheduling, wait_timeout
from sitl_plant.sensors import (
    N_NOISE,
    N_SENSORS,
    S_ACCEL,
    S_AIRSPEED,
    S_ALPHA,
    S_ALTITUDE,
    S_BETA,
    S_GYRO,
    S_QUAT,
    SensorSpec,
    draw_turn_on_bias,
    measure,
)
from sitl_plant.stop_flag import StopFlag
from sitl_plant.trim import Trim, TrimError, trim_level_flight, trim_rig

PROG = "ndido-plant"
DEFAULT_PORT = 4560
PLANT_SYSTEM = 1
PLANT_COMPONENT = 200  # MAV_COMP_ID_USER1 range; the autopilot is 1/1
CONTROL_PERIOD_US = 10_000
CONTROL_PERIOD_S = CONTROL_PERIOD_US * 1e-6
FIELDS_UPDATED_ALL = 0x1FFF  # HIL_SENSOR: accel, gyro, mag, abs/diff pressure, pressure alt, temperature
ARMED_HIL = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED

# Defaults of a reset with 0/NaN parameters: ndido-sim's DEFAULT_CONDITIONS (a test keeps them equal).
DEFAULT_CONDITIONS = {"full-scale": (200.0, 3000.0), "scale-model": (30.0, 0.0)}

# Geodetic origin of the NED frame (PX4's SITL home), flat-earth conversion on a sphere of the WGS-84
# equatorial radius: good to centimetres over the few kilometres a manoeuvre covers.
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
EARTH_RADIUS_M = 6378137.0
STANDARD_GRAVITY = 9.80665  # mG of HIL_STATE_QUATERNION
ZERO_CELSIUS_K = 273.15

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_DISCONNECTED = 3

POLL_S = 0.05  # longest wait between checks of the stop flag and the connection
REBASE_LAG_S = 0.2  # pacing: when this far behind the wall-clock schedule, restart it instead of bursting
NOISE_CHUNK = 4096  # sensor-noise rows drawn at a time (row-major draws: chunking gives the same stream)
STATUSTEXT_LEN = 50
TLOG_FLUSH_S = 0.05  # plant.tlog reaches the disk at most this often: a flush per tick cost a system call

# Float wire values (wire_f), already in MAVLink units.
F_VANE_ALPHA = 0
F_VANE_BETA = 1
F_QUAT = 2  # 4: AHRS quaternion, scalar first
F_RATES = 6  # 3: true body rates (rad/s)
F_ACCEL = 9  # 3: measured specific force (m/s^2)
F_GYRO = 12  # 3: measured body rates (rad/s)
F_ABS_PRESSURE = 15  # hPa
F_DIFF_PRESSURE = 16  # hPa
F_PRESSURE_ALT = 17  # m
F_TEMPERATURE = 18  # degC
N_WIRE_F = 19
# Integer wire values (wire_i).
I_LAT = 0  # degE7
I_LON = 1
I_ALT = 2  # mm MSL
I_VEL = 3  # 3: NED ground speed, cm/s
I_IAS = 6  # cm/s
I_TAS = 7
I_ACCEL = 8  # 3: true specific force, mG
N_WIRE_I = 11

INT16 = (-32768.0, 32767.0)
UINT16 = (0.0, 65535.0)
INT32 = (-2147483648.0, 2147483647.0)
FLOAT32_MAX = float(np.finfo(np.float32).max)

# Workspace rows: 0-5 rk4_step's, 6 the state derivative of the sample, 7 its coefficients.
W_XDOT = 6
W_COEFFS = 7
N_WORK = 8


# --- compiled per-tick core ------------------------------------------------------------------------


@numba.njit(cache=True, inline="always", error_model="numpy")
def _wire_int(value, lo, hi):
    """A float as an integer MAVLink field: NaN -> 0, saturated to the field's range (struct would raise)."""
    if value != value:
        return 0
    return round(min(max(value, lo), hi))


@numba.njit(cache=True, inline="always", error_model="numpy")
def _wire_float(value):
    """float64 -> a value struct can pack as float32 (it raises on finite values beyond float32's range)."""
    if abs(value) > FLOAT32_MAX:
        return math.copysign(math.inf, value)
    return value


@numba.njit(cache=True, error_model="numpy")
def wire_values(x, cmd, env, P, tables, spec, noise_row, bias, truth_spec, zeros, work, sensors, truth, wire_f, wire_i):
    """Sample the sensors at state x (as ndido_sim's closed loop: state_derivative, then measure) and
    write every MAVLink field value of the tick into wire_f / wire_i. Returns whether x is finite.

    Air data travel as pressures at the measured barometric altitude h = pressure_alt, rounded to float32
    first so that a receiver recomputing from the float32 field gets bit-identical values:
    abs_pressure = p_ISA(h) / 100 and temperature = T_ISA(h) - 273.15 (atmosphere.isa), and
    diff_pressure = 0.5 rho(h) V |V| / 100 with V the measured airspeed and rho = atmosphere.density(h),
    the function the controller uses; so V = sqrt(200 dp / density(pressure_alt)) to float32 rounding
    (dp < 0 only for a noisy reading of a near-zero airspeed).
    """
    xdot, coeffs = work[W_XDOT], work[W_COEFFS]
    state_derivative(x, cmd, env, P, tables, xdot, coeffs)  # only the actuator rows depend on cmd
    measure(x, xdot, env, P, spec, noise_row, bias, sensors)
    measure(x, xdot, env, P, truth_spec, zeros, zeros, truth)  # perfect sensors: the ground truth

    wire_f[F_VANE_ALPHA] = _wire_float(sensors[S_ALPHA])
    wire_f[F_VANE_BETA] = _wire_float(sensors[S_BETA])
    for i in range(4):
        wire_f[F_QUAT + i] = _wire_float(sensors[S_QUAT + i])
    for i in range(3):
        wire_f[F_RATES + i] = _wire_float(x[X_RATE + i])
        wire_f[F_ACCEL + i] = _wire_float(sensors[S_ACCEL + i])
        wire_f[F_GYRO + i] = _wire_float(sensors[S_GYRO + i])
    altitude = np.float64(np.float32(_wire_float(sensors[S_ALTITUDE])))
    temperature, pressure, _ = isa(altitude)
    rho = density(altitude)
    airspeed = sensors[S_AIRSPEED]
    wire_f[F_ABS_PRESSURE] = pressure / 100.0
    wire_f[F_DIFF_PRESSURE] = _wire_float(0.5 * rho * airspeed * abs(airspeed) / 100.0)
    wire_f[F_PRESSURE_ALT] = altitude
    wire_f[F_TEMPERATURE] = temperature - ZERO_CELSIUS_K

    north, east, down = x[X_POS], x[X_POS + 1], x[X_POS + 2]
    lat = ORIGIN_LAT_DEG + math.degrees(north / EARTH_RADIUS_M)
    lon = ORIGIN_LON_DEG + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG))))
    wire_i[I_LAT] = _wire_int(lat * 1e7, INT32[0], INT32[1])
    wire_i[I_LON] = _wire_int(lon * 1e7, INT32[0], INT32[1])
    wire_i[I_ALT] = _wire_int(-down * 1000.0, INT32[0], INT32[1])
    for i in range(3):
        # The position derivative is the NED ground velocity (zero on the rig, which does not translate).
        wire_i[I_VEL + i] = _wire_int(xdot[X_POS + i] * 100.0, INT16[0], INT16[1])
        wire_i[I_ACCEL + i] = _wire_int(truth[S_ACCEL + i] / STANDARD_GRAVITY * 1000.0, INT16[0], INT16[1])
    tas = _wire_int(truth[S_AIRSPEED] * 100.0, UINT16[0], UINT16[1])
    wire_i[I_IAS] = tas
    wire_i[I_TAS] = tas
    return np.isfinite(x).all()


@numba.njit(cache=True, error_model="numpy")
def advance_period(
    x, cmd, env, P, tables, dt, steps, spec, noise_row, bias, truth_spec, zeros, work, sensors, truth, wire_f, wire_i
):
    """One control period in one call: `steps` RK4 steps holding cmd, then the next tick's wire values."""
    for _ in range(steps):
        rk4_step(x, cmd, env, P, tables, dt, work)
    return wire_values(
        x, cmd, env, P, tables, spec, noise_row, bias, truth_spec, zeros, work, sensors, truth, wire_f, wire_i
    )


# --- the simulation -------------------------------------------------------------------------------


def _param_or(value: float, default: float) -> float:
    """MAV_CMD_NDIDO_RESET's convention: 0 or NaN means the default."""
    return default if not math.isfinite(value) or value == 0.0 else float(value)


class Plant:
    """State, time, command and sensor-noise stream of one simulated vehicle (no I/O)."""

    def __init__(self, vehicle: Vehicle, realistic_sensors: bool, seed: int, steps_per_period: int) -> None:
        self.vehicle = vehicle
        self.P = vehicle.parameters()
        self.tables = load_aero_database().as_tuple()
        self.steps = steps_per_period
        self.dt = CONTROL_PERIOD_S / steps_per_period
        self.realistic = realistic_sensors
        self.seed = seed
        self.spec = (SensorSpec() if realistic_sensors else SensorSpec.perfect()).as_array()
        self.truth_spec = SensorSpec.perfect().as_array()
        self.bias = draw_turn_on_bias(seed) if realistic_sensors else np.zeros(N_NOISE)
        self.zeros = np.zeros(N_NOISE)
        self.env = np.zeros(N_ENV)  # no wind: the in-process runs the SITL must match have none either
        # controls[j] * scale[j] -> command in rad (surfaces) and N (thrust), as the protocol normalises them.
        self.scale = np.append(vehicle.surface_limits_rad, vehicle.thrust_max_n)
        self.x = np.zeros(N_STATE)
        self.cmd = np.zeros(N_COMMAND)
        self._controls = np.zeros(N_COMMAND)
        self.work = np.zeros((N_WORK, N_STATE))
        self.sensors = np.zeros(N_SENSORS)
        self.truth = np.zeros(N_SENSORS)
        self._wire_f = np.zeros(N_WIRE_F)
        self._wire_i = np.zeros(N_WIRE_I, dtype=np.int64)
        self.wire_f: list[float] = []
        self.wire_i: list[int] = []
        self.tick = 0
        self.finite = True
        self._trims: dict[tuple[float, float, float], Trim] = {}
        self._noise = np.zeros((NOISE_CHUNK, N_NOISE))
        self._rng: np.random.Generator | None = None
        self.trim = self.trim_at(math.nan, math.nan, math.nan)
        self.reset(self.trim)
        self._warm_up()

    @property
    def time_usec(self) -> int:
        return self.tick * CONTROL_PERIOD_US

    def trim_at(self, airspeed: float, altitude: float, alpha_deg: float) -> Trim:
        """The trim of a reset's parameters (0/NaN = default); TrimError if none exists. Cached."""
        if self.vehicle.rig_mode:
            key = (0.0, 0.0, _param_or(alpha_deg, 0.0))  # the tunnel speed is fixed, altitude meaningless
        else:
            speed, height = DEFAULT_CONDITIONS[self.vehicle.name]
            key = (_param_or(airspeed, speed), _param_or(altitude, height), 0.0)
        if key not in self._trims:
            if self.vehicle.rig_mode:
                self._trims[key] = trim_rig(self.vehicle, math.radians(key[2]))
            else:
                self._trims[key] = trim_level_flight(self.vehicle, key[0], key[1])
        return self._trims[key]

    def reset(self, trim: Trim) -> None:
        """Back to `trim` at t = 0 with the noise stream restarted (same seed, same turn-on bias)."""
        self.trim = trim
        self.x[:] = trim.state
        self.cmd[:] = trim.command
        self.tick = 0
        if self.realistic:
            # draw_sensor_noise's stream, drawn a chunk at a time: row k is the noise of tick k.
            self._rng = np.random.Generator(np.random.PCG64(self.seed))
            self._noise = self._rng.standard_normal((NOISE_CHUNK, N_NOISE))
        self._sample(
            wire_values(
                self.x,
                self.cmd,
                self.env,
                self.P,
                self.tables,
                self.spec,
                self._noise[0],
                self.bias,
                self.truth_spec,
                self.zeros,
                self.work,
                self.sensors,
                self.truth,
                self._wire_f,
                self._wire_i,
            )
        )

    def set_command(self, controls: Sequence[float], armed: bool) -> bool:
        """Decode HIL_ACTUATOR_CONTROLS; False (command unchanged) if a used control is not finite."""
        if not armed:
            self.cmd[:] = self.trim.command
            return True
        c = self._controls
        c[:] = controls[:N_COMMAND]
        if not np.isfinite(c).all():
            return False
        np.multiply(c, self.scale, out=self.cmd)
        return True

    def advance(self) -> None:
        """Integrate one control period holding the command, then sample the new tick."""
        self.tick += 1
        row = self.tick % NOISE_CHUNK
        if row == 0 and self._rng is not None:
            self._noise = self._rng.standard_normal((NOISE_CHUNK, N_NOISE))
        self._sample(
            advance_period(
                self.x,
                self.cmd,
                self.env,
                self.P,
                self.tables,
                self.dt,
                self.steps,
                self.spec,
                self._noise[row],
                self.bias,
                self.truth_spec,
                self.zeros,
                self.work,
                self.sensors,
                self.truth,
                self._wire_f,
                self._wire_i,
            )
        )

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the per-period call now, on scratch copies, not at the first tick."""
        advance_period(
            self.x.copy(),
            self.cmd,
            self.env,
            self.P,
            self.tables,
            self.dt,
            self.steps,
            self.spec,
            self._noise[0],
            self.bias,
            self.truth_spec,
            self.zeros,
            self.work.copy(),
            self.sensors.copy(),
            self.truth.copy(),
            self._wire_f.copy(),
            self._wire_i.copy(),
        )

    def _sample(self, finite: bool) -> None:
        self.finite = finite
        # Python lists once per tick: reading numpy scalars one at a time costs more than the conversion.
        self.wire_f = self._wire_f.tolist()
        self.wire_i = self._wire_i.tolist()


# --- process plumbing -----------------------------------------------------------------------------


class EventLog:
    """Plant events: one line each on stderr and, with --log-dir, in plant.log (flushed per line)."""

    def __init__(self, path: Path | None, stream: TextIO = sys.stderr) -> None:
        self._stream = stream
        self._file: TextIO | None = open(path, "a", buffering=1) if path else None  # noqa: SIM115 - closed in close()

    def __call__(self, text: str) -> None:
        print(f"{PROG}: {text}", file=self._stream, flush=True)
        if self._file is not None:
            stamp = datetime.now(UTC).isoformat(timespec="milliseconds")
            self._file.write(f"{stamp} {text}\n")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def statustext_chunks(text: str, chunk_id: int) -> list[Any]:
    """STATUSTEXT messages carrying `text` (MAVLink 2 chunking: a chunk shorter than 50 bytes ends it)."""
    data = text.encode("ascii", "replace")
    pieces = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)] or [b""]
    if len(pieces[-1]) == STATUSTEXT_LEN:
        pieces.append(b"")  # exactly 50 bytes would read as "continued"
    single = len(pieces) == 1
    return [
        mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_ERROR, piece, 0 if single else chunk_id, seq)
        for seq, piece in enumerate(pieces)
    ]


class PlantServer:
    """The MAVLink side: accept the autopilot, send ticks, apply commands and resets, pace the clock."""

    def __init__(
        self,
        plant: Plant,
        link: Link,
        log: EventLog,
        stop: StopFlag,
        *,
        clock: str,
        speed: float,
        exit_on_disconnect: bool,
    ) -> None:
        self.plant = plant
        self.link = link
        self.log = log
        self.stop = stop
        self.clock = clock
        self.speed = speed
        self.exit_on_disconnect = exit_on_disconnect
        self.ticks_sent = 0
        self.stale_controls = 0
        self._tick_sent = False  # the current state's tick has gone out
        self._due = 0.0  # wall time (monotonic) at which the current tick may go out / the timer fires
        self._wall0 = 0.0  # lockstep pacing: wall time of sim time 0
        self._client: tuple[str, int] | None = None
        self._connections_seen = 0
        self._warned_controls = False
        self._warned_state = False
        self._statustext_id = 0
        self.garbage = GarbageSchedule()
        # Message objects reused every tick: only their fields change.
        self._vane = mavlink.MAVLink_ndido_vane_angles_message(0, 0.0, 0.0)
        self._state = mavlink.MAVLink_hil_state_quaternion_message(
            0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        self._sensor = mavlink.MAVLink_hil_sensor_message(
            0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, FIELDS_UPDATED_ALL, 0
        )

    # --- main loops ---------------------------------------------------------------------------

    def run(self) -> int:
        """Serve until a stop signal (EXIT_OK) or, with exit_on_disconnect, a disconnect (EXIT_DISCONNECTED)."""
        loop = self._lockstep_iteration if self.clock == "lockstep" else self._realtime_iteration
        while not self.stop.requested:
            if not self._connected():
                if self.exit_on_disconnect and self._connections_seen > 0:
                    self.log("exiting: the autopilot disconnected and --exit-on-disconnect is set")
                    return EXIT_DISCONNECTED
                continue
            loop()
        return EXIT_OK

    def _lockstep_iteration(self) -> None:
        delay = POLL_S
        if not self._tick_sent:
            delay = self._due - time.monotonic()
            if delay <= 0.0:
                self._send_tick()
                delay = POLL_S
        self._dispatch(self.link.poll(min(delay, POLL_S)))

    def _realtime_iteration(self) -> None:
        now = spin_until(self._due)  # at once unless the tick is within the spin margin (see sitl_plant.realtime)
        if now >= self._due:
            if self._tick_sent:
                self._advance()  # with the latest command received (zero-order hold)
            self._send_tick()
            period = CONTROL_PERIOD_S / self.speed
            self._due += period
            if now - self._due > REBASE_LAG_S:
                self._due = now + period  # fell far behind (a stall): resume the timer, do not burst
            self.garbage.collect()  # the idle point: a period until the next tick
        self._dispatch(self.link.poll(wait_timeout(self._due, time.monotonic(), POLL_S)))

    # --- connection -----------------------------------------------------------------------------

    def _connected(self) -> bool:
        """True with a client; otherwise report a disconnect, wait a little for a client, and return False."""
        link = self.link
        if link.stats.connections != self._connections_seen:
            if self._client is not None:  # within one poll the old stream ended or was superseded
                self._on_disconnect("a new connection took its place")
                if self.exit_on_disconnect:
                    return False
            self._connections_seen = link.stats.connections
            if link.has_peer:
                self._on_connect()
        if link.has_peer:
            return True
        if self._client is not None:
            self._on_disconnect(link.closed_reason or "connection closed")
            if self.exit_on_disconnect:
                return False
        link.accept(POLL_S)
        return False

    def _on_connect(self) -> None:
        self._client = self.link.peer
        peer = f"{self._client[0]}:{self._client[1]}" if self._client else "?"
        self.log(f"autopilot connected from {peer}; sending the tick at t = {self.plant.time_usec * 1e-6:.2f} s")
        self._tick_sent = False  # (re)send the pending tick: a new client has not seen it
        self._rebase()

    def _on_disconnect(self, reason: str) -> None:
        peer = f"{self._client[0]}:{self._client[1]}" if self._client else "?"
        self._client = None
        action = "exiting" if self.exit_on_disconnect else "simulation paused, waiting for a new connection"
        self.log(
            f"autopilot {peer} disconnected: {reason}; t = {self.plant.time_usec * 1e-6:.2f} s, "
            f"{self.ticks_sent} ticks sent; {action}"
        )

    # --- ticks ----------------------------------------------------------------------------------

    def _rebase(self) -> None:
        now = time.monotonic()
        self._wall0 = now - self.plant.time_usec * 1e-6 / self.speed
        self._due = now

    def _send_tick(self) -> None:
        p = self.plant
        f, i, t = p.wire_f, p.wire_i, p.time_usec
        vane, state, sensor = self._vane, self._state, self._sensor
        vane.time_usec, vane.alpha, vane.beta = t, f[F_VANE_ALPHA], f[F_VANE_BETA]
        state.time_usec = t
        state.attitude_quaternion = f[F_QUAT : F_QUAT + 4]
        state.rollspeed, state.pitchspeed, state.yawspeed = f[F_RATES : F_RATES + 3]
        state.lat, state.lon, state.alt = i[I_LAT], i[I_LON], i[I_ALT]
        state.vx, state.vy, state.vz = i[I_VEL : I_VEL + 3]
        state.ind_airspeed, state.true_airspeed = i[I_IAS], i[I_TAS]
        state.xacc, state.yacc, state.zacc = i[I_ACCEL : I_ACCEL + 3]
        sensor.time_usec = t
        sensor.xacc, sensor.yacc, sensor.zacc = f[F_ACCEL : F_ACCEL + 3]
        sensor.xgyro, sensor.ygyro, sensor.zgyro = f[F_GYRO : F_GYRO + 3]
        sensor.abs_pressure, sensor.diff_pressure = f[F_ABS_PRESSURE], f[F_DIFF_PRESSURE]
        sensor.pressure_alt, sensor.temperature = f[F_PRESSURE_ALT], f[F_TEMPERATURE]
        link = self.link
        try:
            # One batch, one sendall: the tick reaches the autopilot in one segment, so it wakes and parses
            # once per tick, with one system call here instead of one per packet.
            with link.batch():
                link.send(vane)
                link.send(state)
                link.send(sensor)  # last: the tick the autopilot answers
        except NoPeerError:
            return  # the connection went; _connected() reports it, and the next client gets this tick
        self._tick_sent = True
        self.ticks_sent += 1

    def _advance(self) -> None:
        self.plant.advance()
        if not self.plant.finite and not self._warned_state:
            self._warned_state = True
            self.log(
                f"the state became non-finite at t = {self.plant.time_usec * 1e-6:.2f} s "
                "(diverged); send MAV_CMD_NDIDO_RESET to restart"
            )

    # --- incoming -------------------------------------------------------------------------------

    def _dispatch(self, messages: list[Any]) -> None:
        for msg in messages:  # in arrival order: an answer, then a reset, is not the same as the reverse
            msg_id = msg.get_msgId()
            if msg_id == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._on_controls(msg)
            elif msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG:
                self._on_command(msg)

    def _on_controls(self, msg: Any) -> None:
        p = self.plant
        if self.clock == "lockstep":
            if not self._tick_sent or msg.time_usec != p.time_usec:
                self.stale_controls += 1  # an answer to an earlier tick, or from before a reset
                return
        elif msg.time_usec > p.time_usec:
            self.stale_controls += 1  # from before a reset (a later time than ours cannot be an answer)
            return
        armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if not p.set_command(msg.controls, armed) and not self._warned_controls:
            self._warned_controls = True
            self.log(f"non-finite actuator command at t = {p.time_usec * 1e-6:.2f} s: holding the previous one")
        if self.clock == "lockstep":
            self._advance()
            self._tick_sent = False
            self.garbage.collect()  # before the next tick goes out: a collection never holds a sent tick up
            self._due = self._wall0 + p.time_usec * 1e-6 / self.speed
            if time.monotonic() - self._due > REBASE_LAG_S:
                self._rebase()  # the autopilot is slower than the requested speed: do not burst to catch up

    def _on_command(self, msg: Any) -> None:
        if msg.target_system not in (0, PLANT_SYSTEM) or msg.target_component not in (0, PLANT_COMPONENT):
            return  # for someone else
        if msg.command != mavlink.MAV_CMD_NDIDO_RESET:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        p = self.plant
        request = f"airspeed {msg.param1:g} m/s, altitude {msg.param2:g} m, rig alpha {msg.param3:g} deg"
        try:
            trim = p.trim_at(msg.param1, msg.param2, msg.param3)
        except TrimError as exc:
            self.log(f"reset denied ({request}): {exc}")
            self._statustext_id = self._statustext_id % 65535 + 1
            for text in statustext_chunks(f"reset denied: {exc}", self._statustext_id):
                self._send_quietly(text)
            self._ack(msg, mavlink.MAV_RESULT_DENIED)
            return  # the simulation goes on unchanged: the pending tick stays pending
        p.reset(trim)
        self._warned_controls = self._warned_state = False
        self._ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        self.log(f"reset ({request}): {describe_trim(trim)}; t = 0")
        self._tick_sent = False  # tick t = 0 goes out next, after the ACK
        self._rebase()

    def _ack(self, msg: Any, result: int) -> None:
        ack = mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        self._send_quietly(ack)

    def _send_quietly(self, msg: Any) -> None:
        with contextlib.suppress(NoPeerError):  # the client went away: _connected() reports it
            self.link.send(msg)


def describe_trim(trim: Trim) -> str:
    if trim.rig:
        return f"rig balance at alpha {math.degrees(trim.alpha_rad):.2f} deg, tunnel {trim.speed_m_s:g} m/s"
    return (
        f"trim {trim.speed_m_s:g} m/s at {trim.altitude_m:g} m: alpha {math.degrees(trim.alpha_rad):.3f} deg, "
        f"elevons {math.degrees(float(trim.surfaces_rad[0])):.3f} deg, thrust {trim.thrust_n:.1f} N"
    )


# --- command line ---------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "SITL flight-dynamics plant for the ndido autopilot. Listens on TCP (default 127.0.0.1:4560); the "
            "autopilot connects. Every 10 ms of sim time it sends NDIDO_VANE_ANGLES, HIL_STATE_QUATERNION and "
            "HIL_SENSOR (the tick) and integrates the 6-DOF model (or the 3-DOF tunnel rig) with the "
            "HIL_ACTUATOR_CONTROLS the autopilot answers. MAV_CMD_NDIDO_RESET re-trims and restarts at t = 0."
        ),
        epilog=(
            "clocks:\n"
            "  lockstep  wait for the answer to each tick before integrating; --speed paces it\n"
            "            (1 = wall clock, N = N times faster, max = as fast as the autopilot answers)\n"
            "  realtime  a wall-clock timer at 100 Hz x --speed; integrates with the latest command\n\n"
            "exit codes: 0 stopped by SIGTERM/SIGINT, 1 runtime failure (e.g. port in use), 2 bad options,\n"
            "            3 autopilot disconnected with --exit-on-disconnect"
        ),
    )
    parser.add_argument(
        "--vehicle", default="full-scale", help=f"one of: {', '.join(VEHICLE_NAMES)} (default full-scale)"
    )
    parser.add_argument("--rig", action="store_true", help="3-DOF wind-tunnel rig instead of free flight (scale-model)")
    parser.add_argument(
        "--sensors", choices=("perfect", "realistic"), default="realistic", help="sensor model (default realistic)"
    )
    parser.add_argument(
        "--seed", type=nonnegative_int, default=0, help="sensor-noise and turn-on-bias seed (default 0)"
    )
    parser.add_argument(
        "--port",
        type=port_number,
        default=DEFAULT_PORT,
        help=f"TCP port to listen on, 0 = any free one (default {DEFAULT_PORT})",
    )
    parser.add_argument("--bind", default=LOOPBACK, help=f"address to listen on (default {LOOPBACK})")
    parser.add_argument(
        "--allow-remote", action="store_true", help="allow --bind to a non-loopback address (exposes the plant)"
    )
    parser.add_argument(
        "--speed", type=speed_factor, default=1.0, metavar="1|N|max", help="sim time per wall time (default 1)"
    )
    parser.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help="default lockstep")
    parser.add_argument(
        "--step-ms", type=float, default=1.0, help="RK4 step in ms; must divide the 10 ms control period (default 1)"
    )
    parser.add_argument(
        "--exit-on-disconnect",
        action="store_true",
        help=f"exit with code {EXIT_DISCONNECTED} when the autopilot disconnects (default: pause and keep listening)",
    )
    parser.add_argument(
        "--log-dir", type=Path, help="write plant.log (events) and plant.tlog (every packet of the link) there"
    )
    return parser


def validate(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[Vehicle, str, int]:
    """(vehicle, bind host, RK4 steps per period), or parser.error (exit 2) with the reason."""
    try:
        host = check_address(args.bind, args.allow_remote)
    except LinkError as exc:
        parser.error(f"--bind {args.bind}: {exc}; add --allow-remote to listen there deliberately")
    try:
        vehicle = load_vehicle(args.vehicle).with_rig(args.rig)
    except VehicleError as exc:
        parser.error(str(exc))
    steps = round(CONTROL_PERIOD_S * 1e3 / args.step_ms) if math.isfinite(args.step_ms) and args.step_ms > 0 else 0
    if steps < 1 or abs(steps * args.step_ms - CONTROL_PERIOD_S * 1e3) > 1e-9:
        parser.error(f"--step-ms {args.step_ms:g} does not divide the 10 ms control period (try 1, 2, 2.5, 5 or 10)")
    if args.clock == "realtime" and math.isinf(args.speed):
        parser.error("--clock realtime runs on a wall-clock timer: give a finite --speed")
    return vehicle, host, steps


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    vehicle, host, steps = validate(parser, args)
    stop = StopFlag()
    stop.install()
    recorder: TlogRecorder | None = None
    log_path: Path | None = None
    if args.log_dir is not None:
        try:
            args.log_dir.mkdir(parents=True, exist_ok=True)
            recorder = TlogRecorder(args.log_dir / "plant.tlog", max_flush_delay_s=TLOG_FLUSH_S)
        except OSError as exc:
            print(f"{PROG}: cannot write to --log-dir {args.log_dir}: {exc}", file=sys.stderr)
            return EXIT_ERROR
        log_path = args.log_dir / "plant.log"
    log = EventLog(log_path)
    link: Link | None = None
    try:
        try:
            # Bind before the slow part (trim, compiled code): a port in use fails at once.
            link = Link.tcpin(
                args.port,
                host,
                source_system=PLANT_SYSTEM,
                source_component=PLANT_COMPONENT,
                allow_remote=args.allow_remote,
                recorder=recorder,
            )
        except OSError as exc:
            log(f"cannot listen on {host}:{args.port}: {exc}")
            return EXIT_ERROR
        plant = Plant(vehicle, args.sensors == "realistic", args.seed, steps)  # trims and compiles (or loads)
        if stop.requested:  # a signal during the (possibly long) compilation: never announce the endpoint
            log(f"stop (signal {stop.signal_name}) before listening")
            return EXIT_OK
        endpoint = f"tcp:{link.local_address[0]}:{link.local_address[1]}"
        speed = "max" if math.isinf(args.speed) else f"{args.speed:g}"
        log(
            f"start: {vehicle.name}{' on the rig' if vehicle.rig_mode else ''}, {args.sensors} sensors "
            f"(seed {args.seed}), {args.clock} clock at speed {speed}, RK4 {plant.dt * 1e3:g} ms; "
            f"{describe_trim(plant.trim)}; listening on {endpoint}"
        )
        print(f"{PROG} listening on {endpoint}", flush=True)
        server = PlantServer(
            plant, link, log, stop, clock=args.clock, speed=args.speed, exit_on_disconnect=args.exit_on_disconnect
        )
        server.garbage.freeze()  # after the trim and the compile: no collector pause inside the loop
        if args.clock == "realtime":
            log(f"realtime clock: {use_realtime_scheduling()}")
        code = server.run()
        why = f"signal {stop.signal_name}" if stop.requested else "autopilot disconnected"
        log(
            f"stop ({why}): t = {plant.time_usec * 1e-6:.2f} s, {server.ticks_sent} ticks sent, "
            f"{server.stale_controls} stale answers ignored"
        )
        return code
    except Exception:
        log(f"error:\n{traceback.format_exc()}")
        return EXIT_ERROR
    finally:
        if link is not None:
            link.close()
        if recorder is not None:
            recorder.close()
        log.close()


if __name__ == "__main__":
    sys.exit(main())
