"""Loop-at-a-time stability margins of the sampled closed loop (issue 24; docs/control-laws.md, "Stability margins").

Method. The closed loop is a discrete map over one 10 ms control period, exactly as ``closed_loop.fly`` flies it:
sample the sensors from the plant's state, run ``controller_step``, push the command into the truth's delay queue,
integrate the plant over the period with RK4 (the command held; the computation and transport delays, the servos,
the IMU filter, the vanes and the AHRS latch all inside). Its state s = [plant state, command queue, controller
state]. A central-difference Jacobian about a trim gives

    s[k+1] = A s[k] + B e[k],     y[k] = C s[k]

where e is added to one channel as the controller reads it (a gyro axis, a vane, or the mu the controller
computes: the AHRS quaternion turned about the wind x-axis, which moves mu and neither gamma nor chi) and y is the
same channel as the plant's sensors report it. Breaking the loop there (the controller reads v in place of y + e)
leaves A_open = A - B C and the broken-loop transfer G(z) = C (zI - A_open)^-1 B from the controller's input v to the
sensor's output y, every other loop closed. Closing it is v = y, a positive feedback of G; the loop transfer in
the negative-feedback convention is therefore L = -G (closed loop 1 / (1 + L)), and its gain, phase and delay
margins are python-control's ``stability_margins`` of L's frequency response up to the Nyquist frequency. The
convention is checked on every loop: the closed loop A_open + B C must be stable, and A_open + k B C must stay
stable up to each gain margin and lose stability beyond it (``gain_margin_check``).

Linearisation choices: perfect sensors (no noise, no bias), still air, the truth servo's deadband taken out (its
describing-function gain tends to 1 at amplitudes well above its half-width; the margins are those of the linear
part). The allocation, the envelope protections and the compensator's conditional integration are inside their
linear region at a trim (checked: no surface at a limit, no cut).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import NamedTuple

import numpy as np

from autopilot.law.controller import N_CSTATE, N_WORK_ROWS, controller_step, initial_state
from autopilot.law.interface import (
    CONTROL_PERIOD_S,
    MODE_AERO_ANGLES,
    MODE_TRAJECTORY,
    N_TELEMETRY,
    SP_THRUST,
    TL_ENVELOPE,
    TL_SATURATED,
    empty_setpoints,
)
from autopilot.law.onboard_model import flight_path_angles
from autopilot.law.parameters import ParameterSet, law_code
from flight_model import measurements as ms
from flight_model.aero.aero_database import load_aero_database
from flight_model.airframe import load_airframe
from flight_model.equations_of_motion import N_COMMAND, N_ENV, X_SURF, X_THRUST
from flight_model.integrator import DEFAULT_STEP_S
from flight_model.trim import Trim, trim_level_flight, trim_level_flight_at_alpha
from ndido_sim.errors import UsageError
from sitl_plant import plant_model as pm
from sitl_plant.integrator import PlantSetup, held_command, integrate_period, plant_setup, push_command
from sitl_plant.plant_model import PlantModel, file_truth
from sitl_plant.sensors import N_BIAS, N_NOISE, SensorSpec, measure
from sitl_plant.truth_dynamics import N_STATE, plant_state, state_derivative

INNER_LOOPS = ("p", "q", "r")
MIDDLE_LOOPS = ("alpha", "beta", "mu")
LOOPS = INNER_LOOPS + MIDDLE_LOOPS
_GYRO_AXIS = {"p": 0, "q": 1, "r": 2}
MODES = {"trajectory": MODE_TRAJECTORY, "aero-angles": MODE_AERO_ANGLES}
DEFAULT_LAWS = ("ndi", "ndi-do")
# MIL-DTL-9490E (2008), its gain- and phase-margin table: 6 dB of gain and 45 deg of phase margin for the modes
# below the airframe's first structural mode, at nominal conditions.
REQUIRED_GAIN_MARGIN_DB = 6.0
REQUIRED_PHASE_MARGIN_DEG = 45.0
N_FREQUENCIES = 1200
MAX_MARGIN_DB = 60.0
LOWEST_FREQUENCY_RAD_S = 1e-3  # below the phugoid and the spiral: the closed loop's slowest moving modes


class Margins(NamedTuple):
    """One broken loop's margins, two-sided as MIL-DTL-9490E states them (+/-6 dB, +/-45 deg) for a stable closed loop.

    gain_up_db: the smallest gain increase (dB) that destabilises, over the phase crossings where |L| < 1 (inf
    with none); gain_down_db: the smallest decrease (a negative dB figure; -inf with none), where |L| > 1 at a
    phase crossing (a conditionally stable loop, or an unstable open loop). phase_margin_deg: the smallest phase
    change, lag or lead, that puts L on -1 at a gain crossing (|PM| of python-control's figure there); delay_margin_s:
    the smallest pure delay that does, (PM mod 360 deg) / w_c over the gain crossings (inf with none)."""

    gain_up_db: float
    gain_up_rad_s: float
    gain_down_db: float
    gain_down_rad_s: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    delay_margin_s: float

    def meets(self) -> bool:
        """The MIL-DTL-9490E requirement: +/-6 dB and +/-45 deg."""
        return (
            self.gain_up_db >= REQUIRED_GAIN_MARGIN_DB
            and self.gain_down_db <= -REQUIRED_GAIN_MARGIN_DB
            and self.phase_margin_deg >= REQUIRED_PHASE_MARGIN_DEG
        )


@dataclass(frozen=True)
class SampledLoop:
    """The closed loop at a trim, ready to step: the plant's setup, the controller's, and the trim's state."""

    setup: PlantSetup
    mode: int
    setpoint: np.ndarray
    env: np.ndarray
    params: np.ndarray
    airframe_vector: np.ndarray  # the design model's parameters, the controller's
    design_tables: tuple
    s0: np.ndarray  # [plant state, command queue (rows newest first), controller state]
    queue_rows: int


def condition_trim(vehicle: str, speed_m_s: float | None, altitude_m: float | None, alpha_deg: float | None) -> Trim:
    """Level trim at a speed, or at an angle of attack (the speed then follows); TrimError when there is none."""
    airframe = load_airframe(vehicle)
    default_speed, default_altitude = airframe.default_condition
    altitude = default_altitude if altitude_m is None else altitude_m
    if alpha_deg is not None:
        return trim_level_flight_at_alpha(airframe, math.radians(alpha_deg), altitude)
    return trim_level_flight(airframe, default_speed if speed_m_s is None else speed_m_s, altitude)


def build_loop(
    trim: Trim, law: str, plant: str = "truth", params: ParameterSet | None = None, mode: str = "trajectory"
):
    """The sampled closed loop of `law` on `plant` ("truth" or "design") at `trim`, holding it (trajectory: V, gamma
    0, chi 0; aero-angles: alpha, beta 0, mu 0)."""
    values = (params or ParameterSet()).copy()
    values.set("CTRL_LAW", law_code(law))
    model = PlantModel(trim.airframe, file_truth(trim.airframe.name)).with_plant(plant)
    spec = SensorSpec.perfect().as_array()
    setup = plant_setup(model, round(CONTROL_PERIOD_S / DEFAULT_STEP_S), spec, np.zeros(N_BIAS))
    P = setup.P.copy()
    P[pm.P_ACT_DEADBAND] = 0.0  # the linear part (module docstring)
    setup = setup._replace(P=P)
    airframe_P = trim.airframe.parameters()
    design_tables = load_aero_database().as_tuple()
    env = np.zeros(N_ENV)
    x0 = plant_state(trim.state, airframe_P, design_tables, env)
    rows = setup.delay // setup.steps + 2
    queue = np.tile(x0[X_SURF : X_THRUST + 1], (rows, 1))
    sensors = sample(x0, queue, setup, env)
    cstate = np.zeros(N_CSTATE)
    initial_state(trim.surfaces_rad, trim.thrust_n, sensors, values.values, airframe_P, cstate)
    setpoint = empty_setpoints()  # no altitude held: the margins are the loops of Table 2's modes
    if mode == "trajectory":
        setpoint[:3] = trim.speed_m_s, 0.0, 0.0
    else:
        setpoint[:3] = trim.alpha_rad, 0.0, 0.0
    setpoint[SP_THRUST] = trim.thrust_n
    s0 = np.concatenate([x0, queue.ravel(), cstate])
    loop = SampledLoop(setup, MODES[mode], setpoint, env, values.values, airframe_P, design_tables, s0, rows)
    return replace(loop, s0=settle(loop))


def _split(loop: SampledLoop, s: np.ndarray):
    x = s[:N_STATE].copy()
    queue = s[N_STATE : N_STATE + loop.queue_rows * N_COMMAND].reshape(loop.queue_rows, N_COMMAND).copy()
    cstate = s[N_STATE + loop.queue_rows * N_COMMAND :].copy()
    return x, queue, cstate


def measured(channel: str, sensors: np.ndarray) -> float:
    """The channel as the plant's sensors report it: a gyro axis, a vane, or the mu computed from them."""
    if channel in _GYRO_AXIS:
        return sensors[ms.S_GYRO + _GYRO_AXIS[channel]]
    if channel == "alpha":
        return sensors[ms.S_ALPHA]
    if channel == "beta":
        return sensors[ms.S_BETA]
    q = sensors[ms.S_QUAT : ms.S_QUAT + 4]
    return flight_path_angles(q[0], q[1], q[2], q[3], sensors[ms.S_ALPHA], sensors[ms.S_BETA])[2]


def inject(channel: str, sensors: np.ndarray, e: float) -> None:
    """Add e to the channel as the controller reads it (in place). mu: the attitude turned by e about the wind
    x-axis (body components from the vanes' alpha, beta), q' = q (x) [cos(e/2), a sin(e/2)], which leaves the
    velocity's direction in NED, so gamma and chi, unchanged and turns the wind-axis bank by e."""
    if channel in _GYRO_AXIS:
        sensors[ms.S_GYRO + _GYRO_AXIS[channel]] += e
    elif channel == "alpha":
        sensors[ms.S_ALPHA] += e
    elif channel == "beta":
        sensors[ms.S_BETA] += e
    else:
        alpha, beta = sensors[ms.S_ALPHA], sensors[ms.S_BETA]
        a = (math.cos(alpha) * math.cos(beta), math.sin(beta), math.sin(alpha) * math.cos(beta))
        c, s = math.cos(0.5 * e), math.sin(0.5 * e)
        d0, d1, d2, d3 = c, s * a[0], s * a[1], s * a[2]
        q0, q1, q2, q3 = sensors[ms.S_QUAT : ms.S_QUAT + 4]
        sensors[ms.S_QUAT] = q0 * d0 - q1 * d1 - q2 * d2 - q3 * d3
        sensors[ms.S_QUAT + 1] = q0 * d1 + q1 * d0 + q2 * d3 - q3 * d2
        sensors[ms.S_QUAT + 2] = q0 * d2 - q1 * d3 + q2 * d0 + q3 * d1
        sensors[ms.S_QUAT + 3] = q0 * d3 + q1 * d2 - q2 * d1 + q3 * d0


def step(loop: SampledLoop, s: np.ndarray, channel: str = "q", e: float = 0.0):
    """One control period from s: (next s, the channel measured at s, the controller's telemetry)."""
    x, queue, cstate = _split(loop, s)
    sensors = sample(x, queue, loop.setup, loop.env)
    y = measured(channel, sensors)
    inject(channel, sensors, e)
    command = np.zeros(N_COMMAND)
    telemetry = np.zeros(N_TELEMETRY)
    work = np.zeros((N_WORK_ROWS, 6))
    controller_step(
        loop.mode,
        loop.setpoint,
        sensors,
        cstate,
        loop.params,
        loop.airframe_vector,
        loop.design_tables,
        work,
        command,
        telemetry,
    )
    push_command(queue, command)
    integrate_period(x, queue, loop.env, loop.setup, np.zeros((6, N_STATE)))
    return np.concatenate([x, queue.ravel(), cstate]), y, telemetry


def sample(x: np.ndarray, queue: np.ndarray, setup: PlantSetup, env: np.ndarray) -> np.ndarray:
    """The sensors' sample at a period's start (closed_loop.fly's): the accelerometer sees the command the plant
    holds then (held_command)."""
    xdot = np.zeros(N_STATE)
    state_derivative(x, held_command(queue, setup), env, setup.P, setup.tables, xdot, np.zeros(6))
    out = np.zeros(ms.N_SENSORS)
    measure(x, xdot, env, setup.P, setup.spec, np.zeros(N_NOISE), setup.bias, out)
    return out


def settle(loop: SampledLoop, periods: int = 50) -> np.ndarray:
    """The state after a few periods of the closed loop from the trim: the controller's own states (its
    compensator, observer and filters) at their values for this trim, the point the Jacobian is taken about."""
    s = loop.s0.copy()
    for _ in range(periods):
        s = step(loop, s)[0]
    # A state still NaN is one the mode never starts (the trajectory mode's path filter, in the aero-angles mode):
    # unread, it is constant; zero keeps it out of the differences.
    return np.nan_to_num(s, nan=0.0)


def closed_loop_jacobian(loop: SampledLoop) -> np.ndarray:
    """A of the period map about loop.s0 (central differences): s' = A s, every loop closed."""
    s0 = loop.s0
    a = np.zeros((s0.size, s0.size))
    for i in range(s0.size):
        h = 1e-6 * (1.0 + abs(s0[i]))
        plus, minus = s0.copy(), s0.copy()
        plus[i] += h
        minus[i] -= h
        a[:, i] = (step(loop, plus)[0] - step(loop, minus)[0]) / (2.0 * h)
    return a


def channel_vectors(loop: SampledLoop, channel: str) -> tuple[np.ndarray, np.ndarray]:
    """(B, C) of one channel: s' = A s + B e with e added to the channel as the controller reads it, y = C s the
    channel as the sensors report it."""
    s0, h = loop.s0, 1e-6
    b = (step(loop, s0, channel, h)[0] - step(loop, s0, channel, -h)[0]) / (2.0 * h)
    c = np.zeros(s0.size)
    for i in range(s0.size):
        d = 1e-6 * (1.0 + abs(s0[i]))
        plus, minus = s0.copy(), s0.copy()
        plus[i] += d
        minus[i] -= d
        c[i] = (_measured_at(loop, plus, channel) - _measured_at(loop, minus, channel)) / (2.0 * d)
    return b, c


def _measured_at(loop: SampledLoop, s: np.ndarray, channel: str) -> float:
    x, queue, _ = _split(loop, s)
    return measured(channel, sample(x, queue, loop.setup, loop.env))


def broken_loop(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_open, B, C) of the loop broken at the channel (the controller reading v for y + e), with the states that
    neither the input reaches nor the output sees taken out (they do not change G, and make it ill-conditioned)."""
    a_open = a - np.outer(b, c)
    keep = np.ones(b.size, dtype=bool)
    changed = True
    while changed:
        changed = False
        for i in np.flatnonzero(keep):
            others = keep.copy()
            others[i] = False
            frozen = abs(b[i]) == 0.0 and not np.any(a_open[i, others]) and abs(a_open[i, i] - 1.0) < 1e-12
            unseen = c[i] == 0.0 and not np.any(a_open[others, i])
            if frozen or unseen:
                keep[i] = False
                changed = True
    return a_open[np.ix_(keep, keep)], b[keep], c[keep]


def loop_frequency_response(a_open, b, c, omega: np.ndarray, dt: float = CONTROL_PERIOD_S) -> np.ndarray:
    """L(e^{j w dt}) = -C (zI - A_open)^-1 B at each w (rad/s): the negative-feedback loop transfer."""
    n = b.size
    z = np.exp(1j * omega * dt)
    lhs = z[:, None, None] * np.eye(n)[None] - a_open[None].astype(complex)
    solved = np.linalg.solve(lhs, np.broadcast_to(b.astype(complex), (omega.size, n))[..., None])[..., 0]
    return -(solved @ c)


def frequency_grid(dt: float = CONTROL_PERIOD_S, points: int = N_FREQUENCIES) -> np.ndarray:
    """Log-spaced from LOWEST_FREQUENCY_RAD_S to just below the Nyquist frequency pi / dt."""
    return np.geomspace(LOWEST_FREQUENCY_RAD_S, 0.999 * math.pi / dt, points)


def margins_of_response(response: np.ndarray, omega: np.ndarray) -> Margins:
    """The margins of a loop's frequency response (python-control's stability_margins on its FRD, every crossing)."""
    import control

    frd = control.FrequencyResponseData(response, omega, smooth=True)
    gm, pm_deg, _, w180, wc, _ = control.stability_margins(frd, returnall=True)
    gm, w180 = np.asarray(gm, float), np.asarray(w180, float)
    pm_deg, wc = np.asarray(pm_deg, float), np.asarray(wc, float)
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(gm)
    # A crossing beyond +/-MAX_MARGIN_DB is the neutral modes' (heading, position: |L| unbounded toward w = 0), not
    # a gain a loop could lose.
    up, down = (db > 0.0) & (db < MAX_MARGIN_DB), (db < 0.0) & (db > -MAX_MARGIN_DB)
    gain_up, w_up = (float(db[up].min()), float(w180[up][np.argmin(db[up])])) if up.any() else (math.inf, math.nan)
    gain_down, w_down = (
        (float(db[down].max()), float(w180[down][np.argmax(db[down])])) if down.any() else (-math.inf, math.nan)
    )
    if pm_deg.size:
        k = int(np.argmin(np.abs(pm_deg)))
        phase, w_p = float(abs(pm_deg[k])), float(wc[k])
        delay = float(np.min(np.radians(np.remainder(pm_deg, 360.0)) / np.maximum(wc, 1e-12)))
    else:
        phase, w_p, delay = math.inf, math.nan, math.inf
    return Margins(gain_up, w_up, gain_down, w_down, phase, w_p, delay)


def crossing_phase_margins(response: np.ndarray, omega: np.ndarray) -> list[tuple[float, float]]:
    """(|PM| deg, w rad/s) at every gain crossing of a loop's frequency response: a loop broken at an inner signal
    with its outer loops closed can cross |L| = 1 more than once (the yaw rate's sideslip crossing near 2 rad/s
    and its rate loop's near 14)."""
    import control

    frd = control.FrequencyResponseData(response, omega, smooth=True)
    _, pm_deg, _, _, wc, _ = control.stability_margins(frd, returnall=True)
    return [(float(abs(p)), float(w)) for p, w in zip(np.atleast_1d(pm_deg), np.atleast_1d(wc), strict=True)]


def unstable_count(a: np.ndarray) -> int:
    """Eigenvalues outside the unit circle (by more than the Jacobian's numerical noise)."""
    return int(np.sum(np.abs(np.linalg.eigvals(a)) > 1.0 + 1e-6))


def gain_margin_check(a_open, b, c, margins: Margins, tolerance: float = 0.05) -> bool:
    """The sign convention, checked: with L = -G, the loop scaled by k is A_open + k B C; a stable closed loop (k = 1)
    must stay stable up to (1 - tol) of each gain margin and lose stability beyond (1 + tol) of it."""
    if unstable_count(a_open + np.outer(b, c)):
        return False
    for db, toward in ((margins.gain_up_db, 1.0 - tolerance), (margins.gain_down_db, 1.0 - tolerance)):
        if not math.isfinite(db):
            continue
        k = 10.0 ** (db / 20.0)
        inside, beyond = k**toward, k ** (2.0 - toward)  # in dB: (1 - tol) and (1 + tol) of the margin
        if unstable_count(a_open + inside * np.outer(b, c)) or not unstable_count(a_open + beyond * np.outer(b, c)):
            return False
    return True


@dataclass(frozen=True)
class LoopReport:
    law: str
    plant: str
    loop: str
    speed_m_s: float
    alpha_deg: float
    altitude_m: float
    gain_up_db: float
    gain_up_rad_s: float
    gain_down_db: float
    gain_down_rad_s: float
    phase_margin_deg: float
    gain_crossover_rad_s: float
    delay_margin_s: float
    closed_loop_radius: float  # the largest |eigenvalue| of A but the neutral ones at 1 (< 1: stable)
    convention_checked: bool
    meets_requirement: bool

    def to_json(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def closed_loop_radius(a: np.ndarray) -> float:
    eig = np.linalg.eigvals(a)
    moving = eig[np.abs(eig - 1.0) > 1e-7]
    return float(np.max(np.abs(moving))) if moving.size else 0.0


def loop_margins(loop: SampledLoop, a: np.ndarray, channel: str, omega: np.ndarray | None = None):
    """(Margins, convention checked) of the loop broken at `channel`, A the closed loop's Jacobian."""
    omega = frequency_grid() if omega is None else omega
    b, c = channel_vectors(loop, channel)
    a_open, b_r, c_r = broken_loop(a, b, c)
    m = margins_of_response(loop_frequency_response(a_open, b_r, c_r, omega), omega)
    return m, gain_margin_check(a_open, b_r, c_r, m)


def loop_response(loop: SampledLoop, a: np.ndarray, channel: str, omega: np.ndarray | None = None) -> np.ndarray:
    """L(e^{j w dt}) of the loop broken at `channel` on `omega` (default frequency_grid), A the closed loop's."""
    omega = frequency_grid() if omega is None else omega
    a_open, b_r, c_r = broken_loop(a, *channel_vectors(loop, channel))
    return loop_frequency_response(a_open, b_r, c_r, omega)


def condition_margins(
    trim: Trim,
    laws: tuple[str, ...] = DEFAULT_LAWS,
    plants: tuple[str, ...] = ("design", "truth"),
    loops: tuple[str, ...] = LOOPS,
    params: ParameterSet | None = None,
    mode: str = "trajectory",
) -> list[LoopReport]:
    """Every loop's margins at a trim, for each law and plant."""
    rows = []
    for law in laws:
        for plant in plants:
            loop = build_loop(trim, law, plant, params, mode)
            _check_linear_region(loop, trim)
            a = closed_loop_jacobian(loop)
            radius = closed_loop_radius(a)
            for channel in loops:
                m, checked = loop_margins(loop, a, channel)
                condition = (trim.speed_m_s, math.degrees(trim.alpha_rad), trim.altitude_m)
                rows.append(LoopReport(law, plant, channel, *condition, *m, radius, checked, m.meets()))
    return rows


class NotLinearError(UsageError):
    """The trim is not inside the controller's linear region (a surface saturated, a protection cutting)."""


def _check_linear_region(loop: SampledLoop, trim: Trim) -> None:
    _, _, telemetry = step(loop, loop.s0)
    if telemetry[TL_SATURATED] > 0.5 or telemetry[TL_ENVELOPE] != 0.0:
        raise NotLinearError(
            f"at {trim.speed_m_s:.1f} m/s, alpha {math.degrees(trim.alpha_rad):.1f} deg the controller is not in its "
            "linear region (a surface saturated or an envelope protection cutting the command): no margins there"
        )
