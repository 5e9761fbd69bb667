"""One control period of the plant: RK4 steps of the plant's derivative (flight_model.integrator), the truth
model's command delay, and the AHRS's sample latched at its latency.

Commands and environment inputs are held constant over each period (zero-order hold of the actuator commands
between 100 Hz control updates); the truth's computation and transport delay make each command act that long
after its period starts, which may be more than a period: a command queue (newest first) holds the commands
still to act.

The period's RK4 steps end on the step grid and on the two instants of the truth's schedule (period_grid): the
command's switch and the AHRS's latch fall on a step's end exactly, whatever the step, so the step is a
numerical choice only and never moves the plant's delays (docs/model.md, "Integration step"). A step longer than
RK4's stability region allows for the plant's fast states is refused (step_stability).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numba
import numpy as np

from flight_model import airframe as af
from flight_model import integrator as rk4
from flight_model.airframe import AirframeError
from flight_model.equations_of_motion import N_COMMAND, X_QUAT
from flight_model.measurements import SAMPLE_PERIOD_S
from sitl_plant import plant_model as pm
from sitl_plant.plant_model import PlantModel
from sitl_plant.truth_dynamics import N_STATE, X_AHRS_QUAT, integrated_states, state_derivative


class PlantSetup(NamedTuple):
    """What one flight of the plant holds fixed, as its compiled loops read it (one record, not eight arguments):
    the model's parameters and tables, the RK4 schedule of a control period and the sensors' figures."""

    P: np.ndarray  # PlantModel.parameters()
    tables: tuple  # AeroTables.as_tuple()
    dt: float  # the nominal RK4 step (s): the grid's
    steps: int  # RK4 steps per control period (the grid's and the schedule's instants between: period_grid)
    delay: int  # steps from a period's start to its command acting (more than `steps` past a period)
    latch: int  # the step after which the AHRS takes its sample
    spec: np.ndarray  # SensorSpec.as_array()
    bias: np.ndarray  # the run's turn-on bias unit normals (sensors.draw_turn_on_bias)
    h: np.ndarray  # each step's length (s), `steps` of them summing to the control period


def plant_setup(model: PlantModel, steps: int, spec: np.ndarray, bias: np.ndarray) -> PlantSetup:
    """The setup of a flight of `model` at `steps` RK4 steps per control period (AirframeError if the truth's
    delays do not fit the period at that step)."""
    P = model.parameters()
    dt = SAMPLE_PERIOD_S / steps
    h, delay, latch = period_grid(P, dt, steps)
    return PlantSetup(P, model.aero_tables().as_tuple(), dt, h.shape[0], delay, latch, spec, bias, h)


def uniform_setup(P: np.ndarray, tables: tuple, dt: float, steps: int, delay: int, latch: int) -> PlantSetup:
    """A setup of `steps` equal steps of dt, the delay and latch given in steps (no sensor figures): a test's."""
    empty = np.zeros(0)
    return PlantSetup(P, tables, dt, steps, delay, latch, empty, empty, np.full(steps, dt))


def make_workspace() -> np.ndarray:
    """Scratch rows for rk4_step on the plant's state vector."""
    return rk4.make_workspace(N_STATE)


@numba.njit(cache=True, error_model="numpy")
def rk4_step(x, cmd, env, P, tables, dt, work):
    """Advance the plant's state x in place by one classical Runge-Kutta step of dt seconds."""
    rk4.rk4_step(state_derivative, x, cmd, env, P, tables, dt, integrated_states(P), work)


@numba.njit(cache=True, error_model="numpy", inline="always")
def rk4_advance(x, cmd, env, P, tables, dt, work):
    """The rest of an RK4 step whose first slope k1 = f(x) is already in work[0] (flight_model.integrator)."""
    rk4.rk4_advance(state_derivative, x, cmd, env, P, tables, dt, integrated_states(P), work)


GRID_SNAP_S = 1e-9  # an instant of the schedule this close to the step grid is on it (no sliver of a step)


def period_grid(P: np.ndarray, dt: float, steps: int) -> tuple[np.ndarray, int, int]:
    """(step lengths, command delay, AHRS latch) of one control period of `steps` steps of `dt` s.

    The truth model's computation delay (a fraction of the period) and the servos' transport delay make a
    command act that long after its period starts (any number of periods: command_at); the AHRS reports the
    attitude it latched its latency before the period's end (the latency must stay below a period). Both instants
    become step ends: the grid k dt and the two instants, so a step is cut short where an instant falls inside it
    (at most two more RK4 steps a period, none where the instants are on the grid). The delay counts the steps
    from a period's start to its command's switch, a whole number of periods of `steps` steps plus those before
    the switch's instant within its period; the latch counts those up to the sample. AirframeError when the
    delays do not fit.
    """
    period = dt * steps
    delay_s = P[pm.P_COMPUTE_DELAY] * period + P[pm.P_ACT_DELAY]
    latency_s = P[pm.P_AHRS_LATENCY]
    if not (delay_s >= 0.0 and 0.0 <= latency_s < period - GRID_SNAP_S):
        raise AirframeError(
            f"the truth model's command delay ({delay_s * 1e3:g} ms) must not be negative and its AHRS latency "
            f"({latency_s * 1e3:g} ms) must stay below one control period ({period * 1e3:g} ms)"
        )
    periods = math.floor(delay_s / period + GRID_SNAP_S / period)
    switch = max(delay_s - periods * period, 0.0)  # within [0, period)
    sample = period - latency_s
    ends = [k * dt for k in range(1, steps + 1)]
    for instant in (switch, sample):
        if GRID_SNAP_S < instant < period - GRID_SNAP_S and min(abs(instant - e) for e in ends) > GRID_SNAP_S:
            ends.append(instant)
    ends.sort()
    starts = [0.0, *ends[:-1]]
    h = np.array([end - start for start, end in zip(starts, ends, strict=True)])
    at = [sum(1 for e in ends if e <= instant + GRID_SNAP_S) for instant in (switch, sample)]
    if switch <= GRID_SNAP_S:
        at[0] = 0
    return h, periods * h.shape[0] + at[0], at[1]


def period_schedule(P: np.ndarray, dt: float, steps: int) -> tuple[int, int]:
    """(command delay, AHRS latch) in steps of the period's grid (period_grid); AirframeError when they do not
    fit."""
    _, delay, latch = period_grid(P, dt, steps)
    return delay, latch


RK4_REAL_AXIS_LIMIT = 2.785  # |lambda dt| where RK4's stability region meets the negative real axis


class FastMode(NamedTuple):
    """One of the plant's fast linear states: its name and eigenvalue (1/s)."""

    name: str
    eigenvalue: complex


def rk4_growth(z: complex) -> float:
    """|R(z)|, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24: the classical RK4's amplification of y' = lambda y per step,
    z = lambda dt."""
    return abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_boundary(direction: complex) -> float:
    """|z| at which RK4's stability region |R(z)| <= 1 ends along `direction` from the origin (2.785 on the
    negative real axis, 2.828 on the imaginary): the first crossing of a fine scan, refined by bisection."""
    return _boundary_along(direction / abs(direction))


@functools.lru_cache(maxsize=64)
def _boundary_along(unit: complex) -> float:
    """rk4_boundary along a unit direction, remembered: a campaign checks every run's step against the same few
    directions (a real lag's is -1 whatever its time constant), and the scan's 800-odd |R(z)| cost 2 ms a run."""
    r_lo, r_hi = 0.0, 0.0
    for k in range(1, 801):  # |z| to 4: beyond any stable ray of RK4's region
        r_hi = 4.0 * k / 800
        if rk4_growth(r_hi * unit) > 1.0 + 1e-12:
            break
        r_lo = r_hi
    else:
        return math.inf
    for _ in range(60):
        mid = 0.5 * (r_lo + r_hi)
        r_lo, r_hi = (mid, r_hi) if rk4_growth(mid * unit) <= 1.0 + 1e-12 else (r_lo, mid)
    return r_lo


def _second_order(wn: float, zeta: float) -> complex:
    """The upper root of s^2 + 2 zeta wn s + wn^2 (underdamped), or its faster root (overdamped)."""
    if zeta < 1.0:
        return complex(-zeta * wn, wn * math.sqrt(1.0 - zeta * zeta))
    return complex(-zeta * wn - wn * math.sqrt(zeta * zeta - 1.0), 0.0)


def fast_modes(P: np.ndarray, speed: float) -> list[FastMode]:
    """The eigenvalues of the plant's fast linear states at airspeed `speed` (m/s): the actuators (the design's
    first-order lags or the truth's servos), the engine, and the truth's IMU filters, vanes and Goman-Khrabrov
    lag where they are flown. Each is a linear filter whose eigenvalue the parameters give exactly (truth_dynamics:
    the vane's bandwidth and the GK lag scale with V, the rest are constants)."""
    v = max(speed, 1.0)
    modes = [FastMode("engine lag", complex(-1.0 / P[af.P_ENGINE_TAU]))]
    if P[pm.P_ACT2_ON] > 0.5:
        modes.append(FastMode("servo (2nd order)", _second_order(P[pm.P_ACT_WN], P[pm.P_ACT_ZETA])))
    else:
        modes.append(FastMode("actuator lag", complex(-1.0 / min(P[af.P_SURF_TAU : af.P_SURF_TAU + 6]))))
    if P[pm.P_IMU_ON] > 0.5:
        for name, tau in (("IMU gyro filter", P[pm.P_IMU_TAU_GYRO]), ("IMU accel filter", P[pm.P_IMU_TAU_ACCEL])):
            if tau > 0.0:
                modes.append(FastMode(name, complex(-1.0 / tau)))
    if P[pm.P_VANE_ON] > 0.5:
        if P[pm.P_VANE_WN_PER_M] > 0.0:
            modes.append(FastMode("vane (2nd order)", _second_order(P[pm.P_VANE_WN_PER_M] * v, P[pm.P_VANE_ZETA])))
        else:
            modes.append(FastMode("vane lag", complex(-v / max(P[pm.P_VANE_DISTANCE], 1e-9))))
    if P[pm.P_GK_ON] > 0.5:
        for name, tau_cv in (("GK alpha lag (tau2)", P[pm.P_GK_TAU2]), ("GK relaxation (tau1)", P[pm.P_GK_TAU1])):
            if tau_cv > 0.0:
                modes.append(FastMode(name, complex(-v / (tau_cv * P[af.P_MAC]))))
    return modes


def step_stability(P: np.ndarray, speed: float, dt: float) -> list[dict]:
    """For each fast mode (fast_modes), |lambda dt| against RK4's boundary along lambda's direction, and whether
    it is inside (with a margin of nothing: the boundary itself is neutral, not stable)."""
    rows = []
    for mode in fast_modes(P, speed):
        z = mode.eigenvalue * dt
        boundary = rk4_boundary(mode.eigenvalue)
        rows.append(
            {
                "state": mode.name,
                "eigenvalue_real": mode.eigenvalue.real,
                "eigenvalue_imag": mode.eigenvalue.imag,
                "lambda_dt": abs(z),
                "boundary": boundary,
                "stable": abs(z) < boundary,
            }
        )
    return rows


def check_step(P: np.ndarray, speed: float, step_s: float) -> int:
    """The number of RK4 steps per control period at `step_s`; AirframeError (exit 2 at a command line) naming
    the reason if the step does not divide the 10 ms period or a fast state at `speed` is outside RK4's
    stability region at it."""
    try:
        steps = rk4.steps_per_period(step_s * 1e3)
    except ValueError as exc:
        raise AirframeError(str(exc)) from None
    unstable = [r for r in step_stability(P, speed, step_s) if not r["stable"]]
    if unstable:
        worst = max(unstable, key=lambda r: r["lambda_dt"] / r["boundary"])
        largest = SAMPLE_PERIOD_S / steps * worst["boundary"] / worst["lambda_dt"]
        raise AirframeError(
            f"the integration step {step_s * 1e3:g} ms is outside RK4's stability region for the {worst['state']} "
            f"at {speed:g} m/s: |lambda dt| = {worst['lambda_dt']:.3g} against the boundary {worst['boundary']:.3g} "
            f"along its direction; the plant's fast states allow at most {largest * 1e3:.3g} ms"
        )
    return steps


def make_command_queue(setup: PlantSetup, command: np.ndarray) -> np.ndarray:
    """The commands still to act, newest first (row m: the command of m periods ago), deep enough for the setup's
    delay and every row `command` (what the actuators hold at the start)."""
    depth = setup.delay // setup.steps + 2
    return np.tile(np.asarray(command, dtype=np.float64)[:N_COMMAND], (depth, 1))


@numba.njit(cache=True, error_model="numpy", inline="always")
def push_command(queue, cmd):
    """A new period's command into the queue, the oldest out."""
    for row in range(queue.shape[0] - 1, 0, -1):
        queue[row, :] = queue[row - 1, :]
    queue[0, :] = cmd


@numba.njit(cache=True, error_model="numpy", inline="always")
def command_lag(step, delay, steps):
    """How many periods old the command acting in RK4 step `step` of a period is, the newest (this period's)
    acting `delay` steps after its period starts: ceil((delay - step) / steps), 0 once the delay has passed."""
    return (delay - step + steps - 1) // steps if delay > step else 0


@numba.njit(cache=True, error_model="numpy", inline="always")
def command_at(queue, step, setup):
    """The command acting in RK4 step `step` of the period whose command is queue[0]."""
    return queue[command_lag(step, setup.delay, setup.steps)]


@numba.njit(cache=True, error_model="numpy", inline="always")
def latch_ahrs(x):
    """The AHRS takes its sample now: it reports this attitude until the next latch."""
    for i in range(4):
        x[X_AHRS_QUAT + i] = x[X_QUAT + i]


@numba.njit(cache=True, error_model="numpy", inline="always")
def held_command(queue, setup):
    """The command acting as a period starts, before its own command is pushed (what the sensors' sample sees)."""
    return queue[max(command_lag(0, setup.delay, setup.steps) - 1, 0)]


@numba.njit(cache=True, error_model="numpy")
def integrate_period(x, queue, env, setup, work):
    """One control period of the setup's RK4 steps, queue[0] its command (push_command): each step flies the
    command acting then (command_at: the computation and transport delay); the AHRS's sample latched after step
    `latch`."""
    for s in range(setup.steps):
        rk4_step(x, command_at(queue, s, setup), env, setup.P, setup.tables, setup.h[s], work)
        if s + 1 == setup.latch:
            latch_ahrs(x)


@numba.njit(cache=True, error_model="numpy")
def simulate_open_loop(x0, commands, environment, P, tables, dt, steps_per_sample, log):
    """Integrate with commands[i] and environment[i] held for steps_per_sample steps each.

    log[0] is x0 and log[i + 1] the state after sample i. Returns the number of
    samples completed (fewer than requested if the state became non-finite).
    """
    x = x0.copy()
    work = np.zeros((6, x.shape[0]))
    log[0, :] = x
    for i in range(commands.shape[0]):
        for _ in range(steps_per_sample):
            rk4_step(x, commands[i], environment[i], P, tables, dt, work)
        log[i + 1, :] = x
        if not np.all(np.isfinite(x)):
            return i + 1
    return commands.shape[0]
