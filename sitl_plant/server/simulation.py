"""One simulated vehicle for the plant server: state, time, command and sensor-noise stream, and the compiled
per-tick core that samples the sensors into the values the HIL messages carry (no I/O here).

Per tick the values are, in MAVLink units (``wire_values`` gives the details):
- NDIDO_VANE_ANGLES     measured alpha, beta (rad);
- HIL_STATE_QUATERNION  AHRS-measured attitude; TRUE body rates, position (degE7 about mavlink_bridge.geodesy's
                        origin, mm MSL), NED ground speed (cm/s), true airspeed (cm/s) and true specific force
                        (mG): ground truth for the GCS and the metrics;
- HIL_SENSOR            measured specific force (m/s^2) and rates (rad/s), and the air data as pressures at
                        the measured altitude.

A free flight ends at ground contact (``sitl_plant.ground_contact``): the state at the contact point, interpolated
within its RK4 step, is brought to rest and held there, time still ticking and the sensors still sampled (at rest),
until a reset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numba
import numpy as np

from flight_model import airframe as af
from flight_model import measurements as ms
from flight_model.atmosphere import density, isa
from flight_model.equations_of_motion import E_WIND, N_COMMAND, N_ENV, X_POS, X_RATE
from flight_model.named_vector import Layout
from flight_model.trim import Trim, trim_level_flight, trim_rig
from mavlink_bridge.geodesy import EARTH_RADIUS_M, ORIGIN_LAT_DEG, ORIGIN_LON_DEG
from sitl_plant import plant_model as pm
from sitl_plant.ground import DEFAULT_TERRAIN_HEIGHT_M
from sitl_plant.ground_contact import below_ground, come_to_rest, contact_point, inertial_speed
from sitl_plant.integrator import check_step, integrate_period, make_command_queue, plant_setup, push_command
from sitl_plant.plant_model import PlantModel
from sitl_plant.sensors import N_BIAS, N_NOISE, SensorSpec, draw_turn_on_bias, ground_truth_parameters, measure
from sitl_plant.truth_dynamics import N_STATE, plant_state, state_derivative
from sitl_plant.turbulence import tunnel_unsteadiness

STANDARD_GRAVITY = 9.80665  # mG of HIL_STATE_QUATERNION
ZERO_CELSIUS_K = 273.15
NOISE_CHUNK = 4096  # sensor-noise rows drawn at a time (row-major draws: chunking gives the same stream)
TUNNEL_SAMPLES = 60_000  # the tunnel fluctuation's length in ticks: 600 s, the longest scenario

# Float wire values (wire_f), already in MAVLink units.
WIRE_FLOATS = Layout(
    "F_VANE_ALPHA",
    "F_VANE_BETA",
    ("F_QUAT", 4),  # AHRS quaternion, scalar first
    ("F_RATES", 3),  # true body rates (rad/s)
    ("F_ACCEL", 3),  # measured specific force (m/s^2)
    ("F_GYRO", 3),  # measured body rates (rad/s)
    "F_ABS_PRESSURE",  # hPa
    "F_DIFF_PRESSURE",  # hPa
    "F_PRESSURE_ALT",  # m
    "F_TEMPERATURE",  # degC
)
(
    F_VANE_ALPHA,
    F_VANE_BETA,
    F_QUAT,
    F_RATES,
    F_ACCEL,
    F_GYRO,
    F_ABS_PRESSURE,
    F_DIFF_PRESSURE,
    F_PRESSURE_ALT,
    F_TEMPERATURE,
) = WIRE_FLOATS.offsets
N_WIRE_F = WIRE_FLOATS.end
# Integer wire values (wire_i).
WIRE_INTS = Layout(
    "I_LAT",  # degE7
    "I_LON",
    "I_ALT",  # mm MSL
    ("I_VEL", 3),  # NED ground speed, cm/s
    "I_IAS",  # cm/s
    "I_TAS",
    ("I_ACCEL", 3),  # true specific force, mG
)
I_LAT, I_LON, I_ALT, I_VEL, I_IAS, I_TAS, I_ACCEL = WIRE_INTS.offsets
N_WIRE_I = WIRE_INTS.end

INT16 = (-32768.0, 32767.0)
UINT16 = (0.0, 65535.0)
INT32 = (-2147483648.0, 2147483647.0)
FLOAT32_MAX = float(np.finfo(np.float32).max)

# Workspace rows: 0-5 rk4_step's, 6 the state derivative of the sample, 7 its coefficients, 8 the period's start
# state (from which a ground contact's period is flown again to the contact point).
W_XDOT = 6
W_COEFFS = 7
W_START = 8
N_WORK = 9


class GroundContact(NamedTuple):
    """Where a free flight met the ground: its time since the last reset and its ground speed."""

    time_s: float
    speed_m_s: float


class GroundTruth(NamedTuple):
    """How the tick's ground truth is measured: the plant's parameters without the truth model's sensing
    (ground_truth_parameters), perfect sensors, zero noise and bias: the state's own values."""

    P: np.ndarray
    spec: np.ndarray
    zeros: np.ndarray


class TickBuffers(NamedTuple):
    """What the per-tick core writes: its workspace, the measured and the true sensor vectors, the wire values."""

    work: np.ndarray  # (N_WORK, N_STATE)
    sensors: np.ndarray
    truth: np.ndarray
    wire_f: np.ndarray  # N_WIRE_F floats
    wire_i: np.ndarray  # N_WIRE_I int64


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
def wire_values(x, cmd, env, noise_row, setup, ground, at_rest, out):
    """Sample the sensors at state x (as ndido_sim's closed loop: state_derivative, then measure) and
    write every MAVLink field value of the tick into out.wire_f / out.wire_i. Returns whether x is finite.

    at_rest: the vehicle is held on the ground (come_to_rest), where nothing moves: the state derivative is zero, so
    the accelerometer reads the ground's reaction, -g_body, and the ground speed is zero.

    The ground truth (HIL_STATE_QUATERNION's airspeed and specific force) is measured as `ground` says: the
    plant's parameters without the truth model's sensing (filters, vanes, latency), so it is the state's.

    Air data travel as pressures at the measured barometric altitude h = pressure_alt, rounded to float32
    first so that a receiver recomputing from the float32 field gets bit-identical values:
    abs_pressure = p_ISA(h) / 100 and temperature = T_ISA(h) - 273.15 (atmosphere.isa), and
    diff_pressure = 0.5 rho(h) V |V| / 100 with V the measured airspeed and rho = atmosphere.density(h),
    the function the controller uses; so V = sqrt(200 dp / density(pressure_alt)) to float32 rounding
    (dp < 0 only for a noisy reading of a near-zero airspeed).
    """
    sensors, truth, wire_f, wire_i = out.sensors, out.truth, out.wire_f, out.wire_i
    xdot, coeffs = out.work[W_XDOT], out.work[W_COEFFS]
    state_derivative(x, cmd, env, setup.P, setup.tables, xdot, coeffs)  # only the actuator rows depend on cmd
    if at_rest:
        xdot[:] = 0.0
    measure(x, xdot, env, setup.P, setup.spec, noise_row, setup.bias, sensors)
    measure(x, xdot, env, ground.P, ground.spec, ground.zeros, ground.zeros, truth)  # perfect, undelayed

    wire_f[F_VANE_ALPHA] = _wire_float(sensors[ms.S_ALPHA])
    wire_f[F_VANE_BETA] = _wire_float(sensors[ms.S_BETA])
    for i in range(4):
        wire_f[F_QUAT + i] = _wire_float(sensors[ms.S_QUAT + i])
    for i in range(3):
        wire_f[F_RATES + i] = _wire_float(x[X_RATE + i])
        wire_f[F_ACCEL + i] = _wire_float(sensors[ms.S_ACCEL + i])
        wire_f[F_GYRO + i] = _wire_float(sensors[ms.S_GYRO + i])
    altitude = np.float64(np.float32(_wire_float(sensors[ms.S_ALTITUDE])))
    temperature, pressure, _ = isa(altitude)
    rho = density(altitude)
    airspeed = sensors[ms.S_AIRSPEED]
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
        wire_i[I_ACCEL + i] = _wire_int(truth[ms.S_ACCEL + i] / STANDARD_GRAVITY * 1000.0, INT16[0], INT16[1])
    tas = _wire_int(truth[ms.S_AIRSPEED] * 100.0, UINT16[0], UINT16[1])
    wire_i[I_IAS] = tas
    wire_i[I_TAS] = tas
    return np.isfinite(x).all()


@numba.njit(cache=True, error_model="numpy")
def advance_period(x, queue, cmd, env, next_env, noise_row, setup, ground, terrain_height, out):
    """One control period in one call: cmd into the command queue, the setup's RK4 steps (each step's command
    as the delay has it, the AHRS latched after step `latch`: integrator.integrate_period) in env, then the next
    tick's wire values in next_env. Returns (x finite, the ground contact's time into the period in s, its ground
    speed): NaN, NaN without contact; with one, x is the contact point brought to rest."""
    push_command(queue, cmd)
    out.work[W_START, :] = x
    integrate_period(x, queue, env, setup, out.work)
    into = speed = math.nan
    if below_ground(x, setup.P, terrain_height):
        into = contact_point(x, out.work[W_START], queue, env, setup, terrain_height, out.work)
        speed = inertial_speed(x)
        come_to_rest(x, setup.P)
    return wire_values(x, cmd, next_env, noise_row, setup, ground, into == into, out), into, speed


# --- the simulation -------------------------------------------------------------------------------


def _param_or(value: float, default: float) -> float:
    """MAV_CMD_NDIDO_RESET's convention: 0 or NaN means the default."""
    return default if not math.isfinite(value) or value == 0.0 else float(value)


class Plant:
    """State, time, command, sensor-noise and tunnel streams of one simulated vehicle (no I/O).

    `model` is what is flown: the truth model (the effects it activates) or the design model; the trims are
    its nominal airframe's, as ndido-sim's are.
    """

    def __init__(
        self,
        model: PlantModel,
        realistic_sensors: bool,
        seed: int,
        steps_per_period: int,
        terrain_height_m: float = DEFAULT_TERRAIN_HEIGHT_M,
    ) -> None:
        self.airframe = model.airframe
        self.terrain_height_m = terrain_height_m
        self.plant = model.plant
        self.airframe_P = self.airframe.parameters()  # the design model's, to which a trim's truth states settle
        self.realistic = realistic_sensors
        self.seed = seed
        spec = (SensorSpec() if realistic_sensors else SensorSpec.perfect()).as_array()
        bias = draw_turn_on_bias(seed) if realistic_sensors else np.zeros(N_BIAS)
        self.setup = plant_setup(model, steps_per_period, spec, bias)
        self.ground = GroundTruth(
            ground_truth_parameters(self.setup.P), SensorSpec.perfect().as_array(), np.zeros(N_NOISE)
        )
        # No wind (the in-process runs the SITL must match have none either) but, on the truth rig, the tunnel's
        # free-stream fluctuation: one row per tick, TUNNEL_SAMPLES long, repeating beyond.
        self.env = np.zeros((TUNNEL_SAMPLES, N_ENV))
        # controls[j] * scale[j] -> command in rad (surfaces) and N (thrust), as the protocol normalises them.
        self.scale = np.append(self.airframe.surface_limits_rad, self.airframe.thrust_max_n)
        self._scale = self.scale.tolist()
        self.x = np.zeros(N_STATE)
        self.cmd = np.zeros(N_COMMAND)
        self.queue = make_command_queue(self.setup, self.cmd)  # the commands still to act (the delay), newest first
        self.out = TickBuffers(
            np.zeros((N_WORK, N_STATE)),
            np.zeros(ms.N_SENSORS),
            np.zeros(ms.N_SENSORS),
            np.zeros(N_WIRE_F),
            np.zeros(N_WIRE_I, dtype=np.int64),
        )
        self.wire_f: list[float] = []
        self.wire_i: list[int] = []
        self.tick = 0
        self.finite = True
        self.contact: GroundContact | None = None  # since the last reset; held at rest while it stands
        self._trims: dict[tuple[float, float, float], Trim] = {}
        self._noise = np.zeros((NOISE_CHUNK, N_NOISE))
        self._rng: np.random.Generator | None = None
        self.trim = self.trim_at(math.nan, math.nan, math.nan)
        self.reset(self.trim)
        self._warm_up()

    @property
    def sensors(self) -> np.ndarray:
        """The measured sensor vector of the current tick (what HIL_SENSOR and the vane message carry)."""
        return self.out.sensors

    @property
    def time_usec(self) -> int:
        return self.tick * ms.SAMPLE_PERIOD_US

    def trim_at(self, airspeed: float, altitude: float, alpha_deg: float) -> Trim:
        """The trim of a reset's parameters (0/NaN = default); TrimError if none exists. Cached."""
        if self.airframe.rig_mode:
            key = (0.0, 0.0, _param_or(alpha_deg, 0.0))  # the tunnel speed is fixed, altitude meaningless
        else:
            speed, height = self.airframe.default_condition
            key = (_param_or(airspeed, speed), _param_or(altitude, height), 0.0)
        if key not in self._trims:
            if self.airframe.rig_mode:
                self._trims[key] = trim_rig(self.airframe, math.radians(key[2]))
            else:
                self._trims[key] = trim_level_flight(self.airframe, key[0], key[1])
        return self._trims[key]

    def step_error(self, speed: float) -> str | None:
        """Why the integration step cannot fly at airspeed `speed` (a fast state outside RK4's stability region,
        sitl_plant.integrator.check_step), or None. The command line checks the default speed; a reset asks again
        at its own, since the vanes' and the GK lag's eigenvalues scale with V."""
        try:
            check_step(self.setup.P, speed, self.setup.dt)  # the grid's nominal step, its longest
        except af.AirframeError as exc:
            return str(exc)
        return None

    def reset(self, trim: Trim) -> None:
        """Back to `trim` at t = 0 with the noise stream restarted (same seed, same turn-on bias)."""
        self.trim = trim
        self.x[:] = plant_state(trim.state, self.airframe_P, self.setup.tables, np.zeros(N_ENV))
        self.cmd[:] = trim.command
        self.queue[:] = trim.command
        self.tick = 0
        self.contact = None
        if self.realistic:
            # draw_sensor_noise's stream, drawn a chunk at a time: row k is the noise of tick k.
            self._rng = np.random.Generator(np.random.PCG64(self.seed))
            self._noise = self._rng.standard_normal((NOISE_CHUNK, N_NOISE))
        if self.setup.P[pm.P_TUNNEL_TU] > 0.0:  # ndido-sim's series for the same seed, so the two agree
            self.env[:, E_WIND] = tunnel_unsteadiness(
                TUNNEL_SAMPLES,
                ms.SAMPLE_PERIOD_S,
                self.setup.P[af.P_RIG_SPEED],
                self.setup.P[pm.P_TUNNEL_TU],
                self.setup.P[pm.P_TUNNEL_SCALE],
                self.seed,
            )
        self._sample(
            wire_values(self.x, self.cmd, self.env[0], self._noise[0], self.setup, self.ground, False, self.out)
        )

    def set_command(self, controls: Sequence[float], armed: bool) -> bool:
        """Decode HIL_ACTUATOR_CONTROLS; False (command unchanged) if a used control is not finite."""
        if not armed:
            self.cmd[:] = self.trim.command
            return True
        used = controls[:N_COMMAND]
        if not all(map(math.isfinite, used)):
            return False
        self.cmd[:] = [c * k for c, k in zip(used, self._scale, strict=True)]  # one numpy call, not three
        return True

    def _env(self, tick: int) -> np.ndarray:
        return self.env[tick % TUNNEL_SAMPLES]

    def advance(self) -> GroundContact | None:
        """Integrate one control period (the earlier commands acting through the command delay, then this
        period's), then sample the new tick; on the ground the state is held and only time and the sensors' noise
        go on. Returns the ground contact this period made, if it made one."""
        env = self._env(self.tick)
        self.tick += 1
        row = self.tick % NOISE_CHUNK
        if row == 0 and self._rng is not None:
            self._noise = self._rng.standard_normal((NOISE_CHUNK, N_NOISE))
        next_env, noise = self._env(self.tick), self._noise[row]
        if self.contact is not None:
            self._sample(wire_values(self.x, self.cmd, next_env, noise, self.setup, self.ground, True, self.out))
            return None
        finite, into, speed = advance_period(
            self.x,
            self.queue,
            self.cmd,
            env,
            next_env,
            noise,
            self.setup,
            self.ground,
            self.terrain_height_m,
            self.out,
        )
        self._sample(finite)
        if math.isnan(into):
            return None
        self.contact = GroundContact((self.tick - 1) * ms.SAMPLE_PERIOD_S + into, speed)
        return self.contact

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the per-period call now, on scratch copies, not at the first tick."""
        scratch = TickBuffers(*(buffer.copy() for buffer in self.out))
        advance_period(
            self.x.copy(),
            self.queue.copy(),
            self.cmd,
            self.env[0],
            self.env[0],
            self._noise[0],
            self.setup,
            self.ground,
            self.terrain_height_m,
            scratch,
        )

    def _sample(self, finite: bool) -> None:
        self.finite = finite
        # Python lists once per tick: reading numpy scalars one at a time costs more than the conversion.
        self.wire_f = self.out.wire_f.tolist()
        self.wire_i = self.out.wire_i.tolist()


def describe_trim(trim: Trim) -> str:
    if trim.rig:
        return f"rig balance at alpha {math.degrees(trim.alpha_rad):.2f} deg, tunnel {trim.speed_m_s:g} m/s"
    return (
        f"trim {trim.speed_m_s:g} m/s at {trim.altitude_m:g} m: alpha {math.degrees(trim.alpha_rad):.3f} deg, "
        f"elevons {math.degrees(float(trim.surfaces_rad[0])):.3f} deg, thrust {trim.thrust_n:.1f} N"
    )
