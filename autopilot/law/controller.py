"""The controller of every law (CTRL_LAW): one step at the 100 Hz control period, over explicit state.

``controller_step`` is a pure step function in the manner of Drake's systems:
it reads the sensors, the setpoint, its own state vector and the parameter
vector, and writes the actuator command, the new state and telemetry. No
globals, no clock: ``ndido-sim`` calls it inside its compiled loop and the SITL
autopilot calls it once per HIL_SENSOR, so both fly the very same code.

Loops (Sections 3.1-3.2): outer (V, gamma, chi) -> middle (alpha, beta, mu) ->
inner (p, q, r) -> allocation; the NDO feeds d_hat to the inner loop. Which
loops run depends on the command mode; which law, on CTRL_LAW. The laws beyond
the paper (adrc, smc, ibks, indi-sync: docs/control-laws.md) differ only in the
inner loop's moment demand, the point it is allocated about and, for ibks, the
middle loop's integral; they share the loops, the allocation and the state vector.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from autopilot.law import air_data, incremental, sliding_mode
from autopilot.law import envelope_protection as envelope
from autopilot.law import extended_state_observer as eso
from autopilot.law import parameters as prm
from autopilot.law.allocate_surfaces import (
    ALLOC_WORK_ROWS,
    about_preferred_point,
    allocate_with_nose_down_priority,
    axis_authority,
)
from autopilot.law.altitude_hold import altitude_hold_gamma
from autopilot.law.disturbance_observer import disturbance_estimate, inertia_solve, inertia_times, observer_update
from autopilot.law.hedging import acceleration_deficit, hedge_update
from autopilot.law.inner_loop import (
    compensate_actuator_lag,
    differentiating_filter,
    lag_compensation_ratio,
    model_moment_term,
    moment_demand,
    rate_reference,
)
from autopilot.law.interface import (
    CONTROL_PERIOD_S,
    GUIDED_MODES,
    MODE_AERO_ANGLES,
    MODE_RATES,
    MODE_RECOVER,
    MODE_TRAJECTORY,
    PROTECT_ALPHA,
    PROTECT_BANK,
    PROTECT_LOAD_FACTOR,
    PROTECT_SPEED,
    SP_HOLD_ALTITUDE,
    SP_THRUST,
    TL_D_HAT,
    TL_ENVELOPE,
    TL_FLIGHT_PATH,
    TL_OMEGA_C,
    TL_RECOVERED,
    TL_SATURATED,
    TL_THRUST_C,
    TL_X_C,
    TL_X_DOT_EPS,
)
from autopilot.law.middle_loop import (
    angle_rate_reference,
    compensator_update,
    invert_on_reachable_axes,
    kinematics_transpose_times,
    wind_axis_drift,
    wrap,
)
from autopilot.law.onboard_model import aero_forces_and_moments, control_effectiveness, flight_path_angles
from autopilot.law.outer_loop import outer_loop, path_filter
from autopilot.law.recovery import middle_loop_scale, pull_limit, recovered
from autopilot.law.spin import PHASE_RECOVER, PHASE_SPIN, filter_rotation, spin_phase
from flight_model import airframe as af
from flight_model import measurements as ms
from flight_model.atmosphere import density
from flight_model.named_vector import Layout

# Controller state vector.
CONTROLLER_STATE = Layout(
    ("CS_U_STAR", 6),  # previous surface command u* (rad)
    ("CS_Z", 3),  # NDO internal state z (N m)
    ("CS_XI", 3),  # middle-loop compensator integral, = x_dot_eps (rad/s)
    ("CS_X_PREV", 3),  # previous measured alpha, beta, mu (rad)
    ("CS_W_FILT", 3),  # INDI rate-gyro lag state (rad/s)
    "CS_ALPHA_C",  # previous alpha command, Newton's warm start (rad)
    "CS_THRUST",  # last thrust command (N)
    "CS_SATURATED",  # 1.0 when the previous allocation saturated a surface
    "CS_ENGAGED",  # 0.0 until the first step after initial_state, which starts the ADRC observer
    ("CS_ESO_RATE", 3),  # adrc's ESO z1, the estimated body rates (rad/s)
    ("CS_ESO_TOTAL", 3),  # adrc's ESO z2, the total disturbance (rad/s^2)
    ("CS_TWIST", 3),  # smc super-twisting integral v (rad/s^2)
    ("CS_SYNC_GYRO", 6),  # indi-sync/ibks filter on the gyro: value (rad/s) then rate (rad/s^2)
    ("CS_SERVO", 6),  # onboard servo-model estimate of the surface positions (rad)
    ("CS_SYNC_SERVO", 12),  # the same filter on that estimate: value (rad) then rate (rad/s)
    ("CS_SYNC_OMEGA_C", 6),  # ibks's command filter on w_c: value (rad/s) then rate (rad/s^2)
    ("CS_TURN", 2),  # the outer loop's course-turn latch: 0 or the large turn's sign, and the chi_c it is for (rad)
    "CS_PITCH_LIMITED",  # 1.0 when the previous step's closed-loop pitch-rate limit cut q_c (anti-windup)
    "CS_SPIN_ROTATION",  # the recover mode's low-passed rotation about the flight path (spin.filter_rotation, rad/s)
    ("CS_PATH_FILT", 2),  # the trajectory mode's filtered gamma, chi (rad); NaN: start from the next measurement
    "CS_ALT_INT",  # HOLD's altitude-error integral (m s); 0 while no altitude is held
    ("CS_SURF_OUTER", 6),  # the surfaces the outer loop's lift model reads: u* low-passed at OUT_SURF_WF (rad)
    ("CS_AIR", air_data.N_AIR_STATE),  # the air-data estimate: alpha_hat, beta_hat (rad), their kinematic rates (rad/s)
    ("CS_HEDGE", 3),  # MID_HEDGE's rate deficit delta (rad/s): what the saturation has cost the inner loop's rates
)
(
    CS_U_STAR,
    CS_Z,
    CS_XI,
    CS_X_PREV,
    CS_W_FILT,
    CS_ALPHA_C,
    CS_THRUST,
    CS_SATURATED,
    CS_ENGAGED,
    CS_ESO_RATE,
    CS_ESO_TOTAL,
    CS_TWIST,
    CS_SYNC_GYRO,
    CS_SERVO,
    CS_SYNC_SERVO,
    CS_SYNC_OMEGA_C,
    CS_TURN,
    CS_PITCH_LIMITED,
    CS_SPIN_ROTATION,
    CS_PATH_FILT,
    CS_ALT_INT,
    CS_SURF_OUTER,
    CS_AIR,
    CS_HEDGE,
) = CONTROLLER_STATE.offsets
N_CSTATE = CONTROLLER_STATE.end

# Workspace rows (each 6 wide).
_W_COEFFS, _W_FORCES, _W_SCRATCH, _W_G, _W_BOX, _W_VEC, _W_DERIV, _W_AUTH, _W_LAW, _W_ENV = (
    0,
    1,
    2,
    4,
    7,
    9,
    18,
    24,
    25,
    28,
)
_W_ALLOC = 30  # the allocator's active-set workspace (ALLOC_WORK_ROWS rows)
_W_HOLD = _W_ALLOC + ALLOC_WORK_ROWS  # the nose-down priority's levels (N m) and the protection's pitch rate (rad/s)
# The rate loop's lag-compensation ratios rho this period (1: none) and the inner loop's bandwidths the hedge models.
_W_LEAD = _W_HOLD + 1
_W_PREF = _W_LEAD + 1  # the allocation's preferred point u_p, and [demand, levels] restated about it (N m)
N_WORK_ROWS = _W_PREF + 2


RATE_BOX_IN_QP = prm.TABLE[prm.ALLOC_RATE_BOX].values.index("in-qp")
HEDGE_SATURATION = prm.TABLE[prm.MID_HEDGE].values.index("saturation")
PRIORITY_NOSE_DOWN = prm.TABLE[prm.ALLOC_PRIORITY].values.index("nose-down")
NO_BANK_LIMIT_RAD = 0.5 * math.pi - 1e-3  # the bank protection lifted: the outer loop's tan(mu_max) stays finite


def make_workspace() -> np.ndarray:
    return np.zeros((N_WORK_ROWS, 6))


@numba.njit(cache=True, error_model="numpy")
def initial_state(surfaces, thrust, sensors, params, P, cstate):
    """State for a smooth start from the current flight condition: d_hat = 0, no integral, u* = surfaces."""
    cstate[:] = 0.0
    cstate[CS_U_STAR : CS_U_STAR + 6] = surfaces
    p, q, r = sensors[ms.S_GYRO], sensors[ms.S_GYRO + 1], sensors[ms.S_GYRO + 2]
    ip, iq, ir = inertia_times(P[af.P_IXX], P[af.P_IYY], P[af.P_IZZ], P[af.P_IXZ], p, q, r)
    cstate[CS_Z] = -params[prm.NDO_L_P] * ip
    cstate[CS_Z + 1] = -params[prm.NDO_L_Q] * iq
    cstate[CS_Z + 2] = -params[prm.NDO_L_R] * ir
    q0, q1, q2, q3 = sensors[ms.S_QUAT], sensors[ms.S_QUAT + 1], sensors[ms.S_QUAT + 2], sensors[ms.S_QUAT + 3]
    alpha, beta = sensors[ms.S_ALPHA], sensors[ms.S_BETA]
    cstate[CS_X_PREV] = alpha
    cstate[CS_X_PREV + 1] = beta
    cstate[CS_X_PREV + 2] = flight_path_angles(q0, q1, q2, q3, alpha, beta)[2]
    cstate[CS_W_FILT : CS_W_FILT + 3] = sensors[ms.S_GYRO : ms.S_GYRO + 3]
    cstate[CS_ALPHA_C] = alpha
    cstate[CS_THRUST] = thrust
    # The synchronised filters and the servo estimate at rest at the present rates and surfaces.
    cstate[CS_SYNC_GYRO : CS_SYNC_GYRO + 3] = sensors[ms.S_GYRO : ms.S_GYRO + 3]
    cstate[CS_SERVO : CS_SERVO + 6] = surfaces
    cstate[CS_SURF_OUTER : CS_SURF_OUTER + 6] = surfaces
    cstate[CS_SYNC_SERVO : CS_SYNC_SERVO + 6] = surfaces
    cstate[CS_SYNC_OMEGA_C : CS_SYNC_OMEGA_C + 3] = sensors[ms.S_GYRO : ms.S_GYRO + 3]
    # CS_ENGAGED = 0: the ESO's start needs the model's moment, which the first step computes.
    cstate[CS_PATH_FILT : CS_PATH_FILT + 2] = math.nan
    arm = params[prm.ADC_VANE_ARM_MAC] * P[af.P_MAC]
    air_data.start_estimate(
        cstate[CS_AIR : CS_AIR + air_data.N_AIR_STATE], sensors, P[af.P_RIG] > 0.5, P[af.P_GRAVITY], arm
    )


def enter_mode(mode: int, cstate: np.ndarray) -> None:
    """Prepare the state for a new command mode, before its first step (the owner of cstate calls this).

    The middle loop's integral belongs to the target it was tracking: a new loop structure starts it from
    zero (the bumpless part is u*, kept). The outer loop's Newton solve starts from the last measured
    alpha, which the step keeps in CS_X_PREV.
    """
    if mode != MODE_RATES:
        cstate[CS_XI : CS_XI + 3] = 0.0
    cstate[CS_HEDGE : CS_HEDGE + 3] = 0.0  # the deficit belongs to the rate command of the loop structure left
    if mode in GUIDED_MODES:
        cstate[CS_ALPHA_C] = cstate[CS_X_PREV]
        cstate[CS_SURF_OUTER : CS_SURF_OUTER + 6] = cstate[CS_U_STAR : CS_U_STAR + 6]  # the lift model's from here
        cstate[CS_TURN] = 0.0  # a new course command picks its own way round
        cstate[CS_SPIN_ROTATION] = 0.0  # the spin test's filter starts from no rotation
        cstate[CS_PATH_FILT : CS_PATH_FILT + 2] = math.nan  # the path filter starts from the flight path flown


@numba.njit(cache=True, error_model="numpy")
def outer_loop_surfaces(filtered, u_star, params):
    """The surfaces the outer loop's lift model reads: u* through the exact-discretised first-order lag at
    OUT_SURF_WF, advanced one period (in place); returns it. The alpha solve (Eq. 30) counts the elevons' lift; fed
    the last command itself it closes a loop elevon -> lift -> alpha_c -> q_c -> elevon at the rate loop's
    frequency, whose gain grows as 1 / dynamic pressure (docs/control-laws.md, "Stability margins")."""
    blend = 1.0 - math.exp(-params[prm.OUT_SURF_WF] * CONTROL_PERIOD_S)
    for j in range(6):
        filtered[j] += blend * (u_star[j] - filtered[j])
    return filtered


@numba.njit(cache=True, error_model="numpy")
def _observed_surfaces(command, u_star, limits, params, P, cstate):
    """The surfaces the observer's increment G (u - u*) takes (NDO_INCREMENT): the command just allocated, as the
    paper's Eq. 42 has it, or the onboard servo model's estimate of where the surfaces are now, u* held over the
    period just flown (incremental.servo_estimate, the design's first-order lag): the lag is then no disturbance
    for the observer to estimate (docs/control-laws.md, "Disturbance observer")."""
    if int(params[prm.NDO_INCREMENT]) != prm.NDO_SERVO_MODEL:
        return command[:6]
    return cstate[CS_SERVO : CS_SERVO + 6]  # advanced this period by _advance_servo_model


@numba.njit(cache=True, error_model="numpy")
def _lag_compensated(law, params):
    """Whether the rate loop compensates the surfaces' lag (NDI_LAG_WC_*): every law whose allocation starts from
    u*, but adrc, whose observer predicts from the command and loses gain margin to the lead (GM- -7.6 -> -1.6 dB on
    p at 120 m/s, truth plant); the synchronised incremental laws take theirs from the filtered servo estimate."""
    if law == prm.LAW_INDI_SYNC or law == prm.LAW_IBKS or law == prm.LAW_ADRC:
        return False
    return params[prm.NDI_LAG_WC_P] > 0.0 or params[prm.NDI_LAG_WC_Q] > 0.0 or params[prm.NDI_LAG_WC_R] > 0.0


@numba.njit(cache=True, error_model="numpy")
def _advance_servo_model(law, u_star, limits, P, cstate):
    """The onboard servo model over the period just flown (u* held), once a period, for the lag compensation and the
    observer's servo-model increment (NDO_INCREMENT). Advanced whether or not they are on, so that either can be
    switched on in flight from a current estimate; the synchronised laws advance it themselves."""
    if law != prm.LAW_INDI_SYNC and law != prm.LAW_IBKS:
        servo = cstate[CS_SERVO : CS_SERVO + 6]
        taus, rates = P[af.P_SURF_TAU : af.P_SURF_TAU + 6], P[af.P_SURF_RATE : af.P_SURF_RATE + 6]
        incremental.servo_estimate(servo, u_star, limits, taus, rates, CONTROL_PERIOD_S)


@numba.njit(cache=True, error_model="numpy")
def _compensate_lag(g_matrix, u_star, mask, params, P, cstate, scratch, demand, lead):
    """The rate loop's demand with the surfaces' first-order lag compensated on each axis to NDI_LAG_WC_* (inner_loop
    .compensate_actuator_lag; docs/control-laws.md, "Inner loop"), in place; the ratios rho into lead[3]; scratch
    2 x 6."""
    gap, moments = scratch[0], scratch[1]
    servo = cstate[CS_SERVO : CS_SERVO + 6]
    for j in range(6):
        gap[j] = u_star[j] - servo[j]
    _moment_of(g_matrix, gap, moments[:3])
    taus = P[af.P_SURF_TAU : af.P_SURF_TAU + 6]
    for k in range(3):
        moments[3 + k] = lag_compensation_ratio(params[prm.NDI_LAG_WC_P + k], taus, mask, CONTROL_PERIOD_S)
    compensate_actuator_lag(demand, moments[:3], moments[3:6])
    lead[:] = moments[3:6]


@numba.njit(cache=True, error_model="numpy")
def middle_loop_gain(law, params):
    """The compensator gain K of Eq. 25: Table 2's for ndi-do, NDI's for the other laws, none for ibks
    (backstepping as Acquatella et al. state it has no integral; its robustness is the increment's)."""
    if law == prm.LAW_NDI_DO:
        return params[prm.MID_K_NDIDO]
    if law == prm.LAW_IBKS:
        return 0.0
    return params[prm.MID_K_NDI]


@numba.njit(cache=True, error_model="numpy")
def _sliding_mode_term(omega_c, omega, moment_aero, bandwidths, params, P, cstate, scratch, out):
    """smc's switching acceleration nu on s = w_c - w (sliding_mode), into out[3]; scratch 6 wide."""
    s, gain = scratch[:3], scratch[3:6]
    for k in range(3):
        s[k] = omega_c[k] - omega[k]
    inertia = P[af.P_IXX], P[af.P_IYY], P[af.P_IZZ]
    sliding_mode.switching_gain(params[prm.SMC_D_FRAC], moment_aero, *inertia, params[prm.SMC_ETA], gain)
    if int(params[prm.SMC_VARIANT]) == prm.SMC_SUPER_TWISTING:
        integrate = cstate[CS_SATURATED] < 0.5  # held while a surface saturates, as the compensator is
        twist = cstate[CS_TWIST : CS_TWIST + 3]
        sliding_mode.super_twisting_term(s, gain, bandwidths, twist, integrate, CONTROL_PERIOD_S, out)
    else:
        sliding_mode.boundary_layer_term(s, gain, params[prm.SMC_PHI], out)


@numba.njit(cache=True, error_model="numpy")
def _moment_of(g_matrix, u, out):
    """G u (N m), into out[3]."""
    for k in range(3):
        m = 0.0
        for j in range(6):
            m += g_matrix[k, j] * u[j]
        out[k] = m


@numba.njit(cache=True, error_model="numpy")
def _adrc_demand(omega_c, omega, f_term, g_matrix, u_star, params, P, cstate, rate_demand, d_hat):
    """adrc (extended_state_observer): the rate demand kp (w_c - z1) into rate_demand, the total
    disturbance I z2 into d_hat, and G u* into f_term, so that the demand I rate_demand - f_term - d_hat
    is I b - G u*: the increment about u* that makes the surfaces' moment G u = I b."""
    ixx, iyy, izz, ixz = P[af.P_IXX], P[af.P_IYY], P[af.P_IZZ], P[af.P_IXZ]
    z1, z2 = cstate[CS_ESO_RATE : CS_ESO_RATE + 3], cstate[CS_ESO_TOTAL : CS_ESO_TOTAL + 3]
    _moment_of(g_matrix, u_star, rate_demand)  # G u* (scratch use of rate_demand)
    if cstate[CS_ENGAGED] < 0.5:
        # A bumpless start: z2 = I^-1 (F - G u*), the design model's value of f at engagement; from then on
        # the observer is model-free.
        z1[:] = omega
        z2[0], z2[1], z2[2] = inertia_solve(
            ixx, iyy, izz, ixz, f_term[0] - rate_demand[0], f_term[1] - rate_demand[1], f_term[2] - rate_demand[2]
        )
    f_term[:] = rate_demand
    l1, l2 = eso.observer_gains(params[prm.ADRC_W_O], CONTROL_PERIOD_S)
    eso.observer_correct(z1, z2, omega, l1, l2)
    d_hat[0], d_hat[1], d_hat[2] = inertia_times(ixx, iyy, izz, ixz, z2[0], z2[1], z2[2])
    kp = params[prm.ADRC_W_C]
    for k in range(3):
        rate_demand[k] = kp * (omega_c[k] - z1[k])


@numba.njit(cache=True, error_model="numpy")
def _adrc_predict(g_matrix, command, params, P, cstate, scratch):
    """The ESO's time update with b = I^-1 G u: u the command just allocated (ADRC_ESO_INPUT = command, the
    default), or where the onboard servo model puts the surfaces at the end of the coming period, u_hat +
    (1 - exp(-dt / tau)) (u - u_hat) (servo-model): the surfaces' 20 rad/s lag, one Gao's rule assumes far above
    w_o, is then in the model b0 u and not in the total disturbance (docs/control-laws.md, "adrc")."""
    if int(params[prm.ADRC_ESO_INPUT]) == prm.ADRC_ESO_SERVO_MODEL:
        servo, taus = cstate[CS_SERVO : CS_SERVO + 6], P[af.P_SURF_TAU : af.P_SURF_TAU + 6]
        for k in range(3):
            m = 0.0
            for j in range(6):
                blend = 1.0 - math.exp(-CONTROL_PERIOD_S / taus[j])
                m += g_matrix[k, j] * (servo[j] + blend * (command[j] - servo[j]))
            scratch[k] = m
    else:
        _moment_of(g_matrix, command[:6], scratch)
    b = inertia_solve(P[af.P_IXX], P[af.P_IYY], P[af.P_IZZ], P[af.P_IXZ], scratch[0], scratch[1], scratch[2])
    scratch[0], scratch[1], scratch[2] = b
    z1, z2 = cstate[CS_ESO_RATE : CS_ESO_RATE + 3], cstate[CS_ESO_TOTAL : CS_ESO_TOTAL + 3]
    eso.observer_predict(z1, z2, scratch, CONTROL_PERIOD_S)


@numba.njit(cache=True, error_model="numpy")
def _synchronised_measurements(omega, u_star, params, P, cstate, phi):
    """indi-sync and ibks (incremental): advance the servo estimate by the period just flown, and pass it and
    the gyro through one second-order filter. Returns u_0, the filtered estimate (the allocation's base);
    w_dot_0 is the gyro filter's rate state."""
    dt = CONTROL_PERIOD_S
    incremental.filter_coefficients(params[prm.SYNC_FILT_WN], params[prm.SYNC_FILT_ZETA], dt, phi)
    servo = cstate[CS_SERVO : CS_SERVO + 6]
    limits, rates = P[af.P_SURF_LIMIT : af.P_SURF_LIMIT + 6], P[af.P_SURF_RATE : af.P_SURF_RATE + 6]
    incremental.servo_estimate(servo, u_star, limits, P[af.P_SURF_TAU : af.P_SURF_TAU + 6], rates, dt)
    g = CS_SYNC_GYRO
    incremental.filter_update(cstate[g : g + 3], cstate[g + 3 : g + 6], omega, phi)
    f = CS_SYNC_SERVO
    incremental.filter_update(cstate[f : f + 6], cstate[f + 6 : f + 12], servo, phi)
    return cstate[f : f + 6]


@numba.njit(cache=True, error_model="numpy")
def _backstepping_terms(mode, omega_c, x_c, alpha, beta, mu, cstate, phi, scratch, rate_demand):
    """ibks: add the virtual control's derivative (w_c through the same filter, a command filter) and the
    coupling term g^T (x_c - x) (middle_loop.kinematics_transpose_times) to w_dot_c; scratch 6 wide."""
    c = CS_SYNC_OMEGA_C
    incremental.filter_update(cstate[c : c + 3], cstate[c + 3 : c + 6], omega_c, phi)
    for k in range(3):
        rate_demand[k] += cstate[c + 3 + k]
    if mode == MODE_RATES:
        return
    error, coupling = scratch[:3], scratch[3:6]
    error[0], error[1], error[2] = x_c[0] - alpha, x_c[1] - beta, wrap(x_c[2] - mu)
    kinematics_transpose_times(alpha, beta, error, coupling)
    for k in range(3):
        rate_demand[k] += coupling[k]


@numba.njit(cache=True, error_model="numpy")
def envelope_pitch_limit(
    phase,
    sensors,
    alpha,
    gamma,
    mu,
    speed,
    rho,
    env_limits,
    rig,
    u_star,
    params,
    P,
    tables,
    scratch,
    omega_c,
    protection,
):
    """The closed-loop alpha and load-factor limit on q_c (envelope_protection.pitch_rate_limit) in every mode,
    and the recover mode's spin phases (spin): in PHASE_SPIN p_c = r_c = 0 with q_c holding alpha, in
    PHASE_NOSE_DOWN p_c = r_c = 0 with q_c the limit (nose down). Cuts omega_c in place; returns the cut flags.
    protection[0]: the pitch rate the protection asks for (envelope_protection.protection_pitch_rate), NaN if none."""
    protection[0] = math.nan
    g = P[af.P_GRAVITY]
    f_x, f_z = sensors[ms.S_ACCEL], sensors[ms.S_ACCEL + 2]
    n_w = envelope.wind_normal_load_factor(f_x, f_z, alpha, g)
    if rig:  # the support carries the load and holds the flight path: alpha_dot = q there
        n_w = math.cos(gamma) * math.cos(mu)
    coeffs, limits = scratch[0], scratch[1, :2]  # the aero lookup's coefficients; [alpha_max, nz_max]
    limits[0] = env_limits[0]
    limits[1] = math.inf if rig else env_limits[1]
    q_hold = (n_w - math.cos(gamma) * math.cos(mu)) * g / max(speed, 1.0)
    if phase != PHASE_RECOVER:
        omega_c[0], omega_c[1], omega_c[2] = 0.0, q_hold, 0.0
    if limits[0] == math.inf and limits[1] == math.inf:
        return 0
    n_alpha = 1.0
    if limits[1] < math.inf:
        qs = 0.5 * rho * speed * speed * P[af.P_AREA]
        n_alpha = envelope.normal_load_factor_slope(alpha, qs, u_star, P, tables, coeffs)
    n_z = -f_z / g
    bandwidth = params[prm.MID_OMEGA_A]
    protection[0] = envelope.protection_pitch_rate(
        omega_c[1], alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g
    )
    return envelope.pitch_rate_limit(omega_c, alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g)


@numba.njit(cache=True, error_model="numpy")
def controller_step(mode, setpoint, sensors, cstate, params, P, tables, work, command, telemetry):
    """One control period. Writes command[7] (six surfaces in rad, thrust in N) and telemetry."""
    dt = CONTROL_PERIOD_S
    law = int(params[prm.CTRL_LAW])
    coeffs, forces = work[_W_COEFFS], work[_W_FORCES]
    scratch, g_matrix = work[_W_SCRATCH : _W_SCRATCH + 2], work[_W_G : _W_G + 3]
    derivatives = work[_W_DERIV : _W_DERIV + 6]
    omega_c, x_c, x_dot_c, drift, vec_a, vec_b = (
        work[_W_VEC, :3],
        work[_W_VEC + 1, :3],
        work[_W_VEC + 2, :3],
        work[_W_VEC + 3, :3],
        work[_W_VEC + 4, :3],
        work[_W_VEC + 5, :3],
    )
    f_term, d_hat, i_omega = work[_W_VEC + 6, :3], work[_W_VEC + 7, :3], work[_W_VEC + 8, :3]
    authority = work[_W_AUTH, :3]

    # What the flight computer has (Section 5.2.1).
    p, q, r = sensors[ms.S_GYRO], sensors[ms.S_GYRO + 1], sensors[ms.S_GYRO + 2]
    omega = sensors[ms.S_GYRO : ms.S_GYRO + 3]
    rig = P[af.P_RIG] > 0.5
    # alpha and beta everywhere below are the air-data estimate's (air_data): the vanes blended with the inertial
    # kinematics, so that the vanes' white noise does not reach the model terms and the surfaces at full bandwidth.
    alpha, beta = air_data.update_estimate(
        cstate[CS_AIR : CS_AIR + air_data.N_AIR_STATE],
        sensors,
        air_data.filter_gain(params[prm.ADC_OMEGA_C], dt),
        dt,
        rig,
        P[af.P_GRAVITY],
        params[prm.ADC_VANE_ARM_MAC] * P[af.P_MAC],
    )
    speed = max(sensors[ms.S_AIRSPEED], 1.0)
    rho = density(sensors[ms.S_ALTITUDE])
    q0, q1, q2, q3 = sensors[ms.S_QUAT], sensors[ms.S_QUAT + 1], sensors[ms.S_QUAT + 2], sensors[ms.S_QUAT + 3]
    gamma, chi, mu = flight_path_angles(q0, q1, q2, q3, alpha, beta)
    u_star = cstate[CS_U_STAR : CS_U_STAR + 6]
    mass = P[af.P_MASS]
    thrust_c = setpoint[SP_THRUST]

    # Nominal aerodynamics at the current state and the previous command u* (Eq. 16), and G (Eq. 17).
    aero_forces_and_moments(alpha, beta, speed, rho, p, q, r, u_star, P, tables, coeffs, forces)
    control_effectiveness(alpha, speed, rho, u_star, P, tables, derivatives, g_matrix)
    limits = P[af.P_SURF_LIMIT : af.P_SURF_LIMIT + 6]
    mask = int(params[prm.ALLOC_MASK])

    # Envelope protection's limits (envelope_protection): [alpha_max, nz_max, mu_max], each lifted when its
    # ENV_PROTECT bit is clear, and the speed floor.
    protect = int(params[prm.ENV_PROTECT])
    env_limits = work[_W_ENV, :3]
    env_limits[0] = params[prm.ENV_ALPHA_MAX] if protect & PROTECT_ALPHA else math.inf
    env_limits[1] = params[prm.ENV_NZ_MAX] if protect & PROTECT_LOAD_FACTOR else math.inf
    env_limits[2] = params[prm.ENV_MU_MAX] if protect & PROTECT_BANK else NO_BANK_LIMIT_RAD
    speed_floor = 0.0
    if protect & PROTECT_SPEED and not rig:
        speed_floor = params[prm.ENV_VS_FACTOR] * envelope.stall_speed(rho, u_star, P, tables, scratch[0])
    cuts = 0
    # The recover mode past the alpha limit: spin or deep stall (spin), from the measured alpha and rotation.
    phase = PHASE_RECOVER
    if mode == MODE_RECOVER:
        cstate[CS_SPIN_ROTATION] = filter_rotation(cstate[CS_SPIN_ROTATION], alpha, p, r, dt)
        if protect & PROTECT_ALPHA:  # its nose-down is the alpha limit's: lifted, there is none to fly
            phase = spin_phase(alpha, params[prm.ENV_ALPHA_MAX], cstate[CS_SPIN_ROTATION])

    # Outer loop.
    s_c = work[_W_ENV + 1, :3]
    if mode == MODE_TRAJECTORY or mode == MODE_RECOVER:  # noqa: SIM109 (numba: no tuple membership here)
        s_c[0], s_c[1], s_c[2] = setpoint[0], setpoint[1], setpoint[2]
        if mode == MODE_TRAJECTORY and not math.isnan(setpoint[SP_HOLD_ALTITUDE]):  # HOLD: gamma from the altitude
            s_c[1] = altitude_hold_gamma(
                setpoint[SP_HOLD_ALTITUDE], sensors[ms.S_ALTITUDE], speed, params, cstate[CS_ALT_INT : CS_ALT_INT + 1]
            )
        else:
            cstate[CS_ALT_INT] = 0.0
        nz_protected = env_limits[1]
        if mode == MODE_TRAJECTORY:  # the stall margin of 1 g at V_min (issue 24: a 4 g pull at 120 m/s departed)
            env_limits[1] = min(nz_protected, envelope.stall_margin_load_factor(speed, speed_floor))
        nz_envelope = env_limits[1]
        if mode == MODE_RECOVER:
            s_c[1], s_c[2] = 0.0, chi  # level, on the course flown: no lateral demand (recovery)
            env_limits[1] = min(nz_protected, pull_limit(mu, params[prm.ENV_NZ_MAX]))  # roll first, then pull
        if s_c[0] < speed_floor:
            s_c[0] = speed_floor
            cuts |= PROTECT_SPEED
        if speed < speed_floor:
            # Energy priority (docs/control-laws.md): the flight path first, the speed given up when thrust runs
            # out; but below the floor the climb is given up, to the steepest the maximum thrust sustains.
            s_c[1] = min(
                s_c[1], envelope.sustainable_climb(rho, speed, cstate[CS_ALPHA_C], u_star, P, tables, scratch[0])
            )
            cuts |= PROTECT_SPEED
        surfaces_outer = outer_loop_surfaces(cstate[CS_SURF_OUTER : CS_SURF_OUTER + 6], u_star, params)
        flown = work[_W_LAW + 2, :4]
        flown[0], flown[1], flown[2], flown[3] = speed, gamma, chi, mu
        if mode == MODE_TRAJECTORY:  # the loops on gamma and chi see them through the path filter (outer_loop)
            flown[1], flown[2] = path_filter(
                cstate[CS_PATH_FILT : CS_PATH_FILT + 2], gamma, chi, params[prm.OUT_PATH_WF]
            )
        alpha_cut, load_cut, bank_cut = outer_loop(
            s_c,
            flown,
            rho,
            cstate[CS_ALPHA_C],
            surfaces_outer,
            params[prm.OUT_OMEGA_V : prm.OUT_OMEGA_C + 1],
            env_limits,
            cstate[CS_TURN : CS_TURN + 2],
            P,
            tables,
            scratch[0],
            int(params[prm.AOA_SOLVE_ITER]),
            vec_a,
        )
        if alpha_cut:
            cuts |= PROTECT_ALPHA
        if load_cut and env_limits[1] >= nz_envelope:  # the recovery's roll-first hold is not the envelope's
            cuts |= PROTECT_LOAD_FACTOR
        if bank_cut:
            cuts |= PROTECT_BANK
        x_c[0], x_c[1], x_c[2] = vec_a[0], 0.0, vec_a[1]  # beta_c = 0: the guided modes fly coordinated
        thrust_c = vec_a[2]
        cstate[CS_ALPHA_C] = vec_a[0]
        env_limits[1] = nz_protected  # the closed-loop limit below holds the envelope's, not the roll-first hold
        if phase == PHASE_SPIN:
            thrust_c = P[af.P_THRUST_MIN]  # power inhibits spin recovery (docs/control-laws.md, "Spin recovery")
    else:
        if speed < speed_floor:  # below the floor: all the thrust there is
            thrust_c = P[af.P_THRUST_MAX]
            cuts |= PROTECT_SPEED
        if mode == MODE_AERO_ANGLES:
            x_c[0], x_c[1], x_c[2] = setpoint[0], setpoint[1], setpoint[2]
            cuts |= envelope.protect_aero_angles(
                x_c, speed, rho, cstate[CS_THRUST], protect, env_limits, u_star, P, tables, scratch[0]
            )

    # Middle loop.
    if mode == MODE_RATES:
        omega_c[0], omega_c[1], omega_c[2] = setpoint[0], setpoint[1], setpoint[2]
        vec_b[0], vec_b[1] = params[prm.MID_OMEGA_A], params[prm.MID_OMEGA_M]
        cuts |= envelope.protect_bank_rate(omega_c, mu, protect, env_limits[2], params[prm.MID_OMEGA_M], P)
        for k in range(3):
            telemetry[TL_X_C + k] = math.nan
            telemetry[TL_X_DOT_EPS + k] = 0.0
    else:
        vec_b[0], vec_b[1], vec_b[2] = alpha, beta, mu
        bandwidths = work[_W_ENV, 3:6]
        bandwidths[:] = params[prm.MID_OMEGA_A : prm.MID_OMEGA_M + 1]
        if mode == MODE_RECOVER:  # the bandwidths the authority at this dynamic pressure allows (recovery)
            for k in range(3):
                bandwidths[k] *= middle_loop_scale(speed, s_c[0])
        angle_rate_reference(x_c, vec_b, bandwidths, params[prm.MID_MUDOT_MAX], x_dot_c)
        gain = middle_loop_gain(law, params)
        # Conditional integration: while the surfaces saturate, the inner loop cannot follow and the
        # compensator would only wind up (docs/control-laws.md, "Anti-windup of the compensator").
        # The same while the closed-loop pitch-rate limit cuts q_c below what the middle loop asked.
        if cstate[CS_SATURATED] < 0.5 and cstate[CS_PITCH_LIMITED] < 0.5:
            compensator_update(cstate[CS_XI : CS_XI + 3], cstate[CS_X_PREV : CS_X_PREV + 3], vec_b, x_dot_c, gain, dt)
        # Wind-axis force: body aero + thrust, rotated to wind axes, plus gravity (docs/control-laws.md).
        ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
        fx = forces[0] + cstate[CS_THRUST]
        fy, fz = forces[1], forces[2]
        w = mass * P[af.P_GRAVITY]
        fyw = -ca * sb * fx + cb * fy - sa * sb * fz + w * math.cos(gamma) * math.sin(mu)
        fzw = -sa * fx + ca * fz + w * math.cos(gamma) * math.cos(mu)
        wind_axis_drift(beta, mu, gamma, speed, mass, fyw, fzw, rig, drift)
        for k in range(3):
            vec_a[k] = x_dot_c[k] + cstate[CS_XI + k]
            telemetry[TL_X_C + k] = x_c[k]
            telemetry[TL_X_DOT_EPS + k] = cstate[CS_XI + k]
        # The middle loop asks only for rates the active surfaces can make (middle_loop: the tunnel test's mask).
        axis_authority(g_matrix, limits, mask, authority)
        invert_on_reachable_axes(alpha, beta, vec_a, drift, omega, authority, omega_c)
        if int(params[prm.MID_HEDGE]) == HEDGE_SATURATION:  # the reference moved back by the saturation's cost
            for k in range(3):
                omega_c[k] -= cstate[CS_HEDGE + k]
    # Past the alpha limit in the recover mode: stop the rotation, then nose down (spin).
    protection = work[_W_HOLD, 3:4]  # the protection's own pitch rate, for the allocation's nose-down priority
    pitch_cuts = envelope_pitch_limit(
        phase, sensors, alpha, gamma, mu, speed, rho, env_limits, rig, u_star, params, P, tables, scratch, omega_c,
        protection,
    )  # fmt: skip
    cuts |= pitch_cuts
    cstate[CS_PITCH_LIMITED] = 1.0 if pitch_cuts != 0 or phase != PHASE_RECOVER else 0.0
    cstate[CS_X_PREV] = alpha
    cstate[CS_X_PREV + 1] = beta
    cstate[CS_X_PREV + 2] = mu

    # Inner loop (Eqs. 14-20): w_dot_c = Omega (w_c - w), then each law's moment demand and the point the
    # allocation takes its increment from: u* for the model-based laws, the filtered servo estimate for the
    # synchronised incremental ones.
    ixx, iyy, izz, ixz = P[af.P_IXX], P[af.P_IYY], P[af.P_IZZ], P[af.P_IXZ]
    i_omega[0], i_omega[1], i_omega[2] = inertia_times(ixx, iyy, izz, ixz, p, q, r)
    bandwidths = params[prm.NDI_OMEGA_P : prm.NDI_OMEGA_R + 1]
    rate_reference(omega_c, omega, bandwidths, vec_a)
    base = u_star
    d_hat[:] = 0.0
    law_vec = work[_W_LAW, :3]
    model_moment_term(forces[3:6], i_omega, p, q, r, f_term)  # F = M_a(x, u*) - w x I w
    if law == prm.LAW_INDI:
        # Section 6: F is I w_dot_meas, the gyro through s / (tau s + 1).
        differentiating_filter(cstate[CS_W_FILT : CS_W_FILT + 3], omega, params[prm.INDI_TAU], dt, law_vec)
        f_term[0], f_term[1], f_term[2] = inertia_times(ixx, iyy, izz, ixz, law_vec[0], law_vec[1], law_vec[2])
    elif law == prm.LAW_NDI_DO:
        disturbance_estimate(cstate[CS_Z : CS_Z + 3], params[prm.NDO_L_P : prm.NDO_L_R + 1], i_omega, d_hat)
    elif law == prm.LAW_SMC:
        _sliding_mode_term(omega_c, omega, forces[3:6], bandwidths, params, P, cstate, work[_W_LAW + 2], law_vec)
        for k in range(3):
            vec_a[k] += law_vec[k]
    elif law == prm.LAW_ADRC:
        _adrc_demand(omega_c, omega, f_term, g_matrix, u_star, params, P, cstate, vec_a, d_hat)
    elif law == prm.LAW_INDI_SYNC or law == prm.LAW_IBKS:
        phi = work[_W_LAW + 1, :4]  # the synchronised filter's coefficients, shared by both filters below
        base = _synchronised_measurements(omega, u_star, params, P, cstate, phi)
        if law == prm.LAW_IBKS:
            _backstepping_terms(mode, omega_c, x_c, alpha, beta, mu, cstate, phi, work[_W_LAW + 2], vec_a)
        rate = cstate[CS_SYNC_GYRO + 3 : CS_SYNC_GYRO + 6]  # w_dot_0, synchronised with the base
        f_term[0], f_term[1], f_term[2] = inertia_times(ixx, iyy, izz, ixz, rate[0], rate[1], rate[2])
    vec_b[0], vec_b[1], vec_b[2] = inertia_times(ixx, iyy, izz, ixz, vec_a[0], vec_a[1], vec_a[2])  # I w_dot_c
    moment_demand(vec_b, f_term, d_hat, vec_a)
    _advance_servo_model(law, u_star, limits, P, cstate)
    # Only after an unsaturated period: the inversion is of the servo's linear lag, and a rate- or position-bound
    # surface is not on it (the compensator's conditional integration, the same flag).
    lead = work[_W_LEAD, :3]
    lead[:] = 1.0
    if _lag_compensated(law, params) and cstate[CS_SATURATED] < 0.5:
        _compensate_lag(g_matrix, u_star, mask, params, P, cstate, work[_W_LAW + 1 : _W_LAW + 3], vec_a, lead)
    lower, upper = work[_W_BOX], work[_W_BOX + 1]
    rate_in_qp = int(params[prm.ALLOC_RATE_BOX]) == RATE_BOX_IN_QP
    for j in range(6):
        reach = P[af.P_SURF_RATE + j] * dt  # what the rate limit allows in one period
        lower[j] = max(-limits[j], u_star[j] - reach) if rate_in_qp else -limits[j]
        upper[j] = min(limits[j], u_star[j] + reach) if rate_in_qp else limits[j]
    # The nose-down priority (ALLOC_PRIORITY; allocate_surfaces): the share of the pitch demand the alpha and
    # load-factor protection asks for, at its own rate q_prot through the rate loop's pitch gain, gives way only to
    # the lateral moment that holds the present roll and yaw rates, w_dot = 0: -F - d_hat.
    levels = work[_W_HOLD, :3]
    q_prot = protection[0]
    nose_down = int(params[prm.ALLOC_PRIORITY]) == PRIORITY_NOSE_DOWN and math.isfinite(q_prot)
    pitch_gain = params[prm.ADRC_W_C] if law == prm.LAW_ADRC else bandwidths[1]
    levels[0], levels[2] = -f_term[0] - d_hat[0], -f_term[2] - d_hat[2]
    levels[1] = vec_a[1] + lead[1] * iyy * pitch_gain * (q_prot - omega_c[1]) if nose_down else 0.0  # rho_q: as v
    preferred, shifted = work[_W_PREF], work[_W_PREF + 1]  # about u*'s symmetric part: no lateral null-space drift
    about_preferred_point(g_matrix, base, mask, vec_a, levels, preferred, shifted)
    saturated = allocate_with_nose_down_priority(
        g_matrix,
        shifted[0:3],
        shifted[3:6],
        nose_down,
        preferred,
        limits,
        lower,
        upper,
        mask,
        params[prm.ALLOC_SIGMA_MIN],
        params[prm.ALLOC_W_ROLL : prm.ALLOC_W_YAW + 1],  # contiguous in params.toml: roll, pitch, yaw
        params[prm.ALLOC_GAMMA],
        work[_W_ALLOC : _W_ALLOC + ALLOC_WORK_ROWS],
        command,
    )
    if not rate_in_qp:  # the rate bound as a clip after the allocation (ALLOC_RATE_BOX = clip-after)
        for j in range(6):
            reach = P[af.P_SURF_RATE + j] * dt
            clipped = min(max(command[j], u_star[j] - reach), u_star[j] + reach)
            saturated = saturated or clipped != command[j]
            command[j] = clipped
    # The hedge moves the middle loop's reference, so not where the spin phases fly their own rates; it models the
    # inner loop each law flies (adrc's rate gain is ADRC_W_C), and the deficit is the uncompensated demand's.
    if mode != MODE_RATES and phase == PHASE_RECOVER and int(params[prm.MID_HEDGE]) == HEDGE_SATURATION:
        acceleration_deficit(g_matrix, vec_a, command, base, lead, P, work[_W_LAW + 2], law_vec)
        inner_gains = work[_W_LEAD, 3:6]
        for k in range(3):
            inner_gains[k] = params[prm.ADRC_W_C] if law == prm.LAW_ADRC else bandwidths[k]
        hedge_update(cstate[CS_HEDGE : CS_HEDGE + 3], law_vec, inner_gains, saturated, dt)
    else:
        cstate[CS_HEDGE : CS_HEDGE + 3] = 0.0
    if law == prm.LAW_NDI_DO:
        # Eq. 42: the observer sees the saturated increment (anti-windup).
        gains = params[prm.NDO_L_P : prm.NDO_L_R + 1]
        applied = _observed_surfaces(command, u_star, limits, params, P, cstate)
        observer_update(cstate[CS_Z : CS_Z + 3], gains, i_omega, f_term, g_matrix, applied, u_star, dt)
    elif law == prm.LAW_ADRC:
        _adrc_predict(g_matrix, command, params, P, cstate, law_vec)
    cstate[CS_ENGAGED] = 1.0
    cstate[CS_U_STAR : CS_U_STAR + 6] = command[:6]
    command[6] = min(max(thrust_c, P[af.P_THRUST_MIN]), P[af.P_THRUST_MAX])
    cstate[CS_THRUST] = command[6]

    for k in range(3):
        telemetry[TL_OMEGA_C + k] = omega_c[k]
        telemetry[TL_D_HAT + k] = d_hat[k]
    telemetry[TL_SATURATED] = 1.0 if saturated else 0.0
    cstate[CS_SATURATED] = telemetry[TL_SATURATED]
    telemetry[TL_FLIGHT_PATH] = gamma
    telemetry[TL_FLIGHT_PATH + 1] = chi
    telemetry[TL_FLIGHT_PATH + 2] = mu
    telemetry[TL_THRUST_C] = command[6]
    telemetry[TL_ENVELOPE] = cuts
    telemetry[TL_RECOVERED] = 0.0
    if mode == MODE_RECOVER and recovered(mu, gamma, speed, s_c[0], p, q, r):
        telemetry[TL_RECOVERED] = 1.0
