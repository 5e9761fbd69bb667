"""The NDI / NDI-DO / INDI controller: one step at the 100 Hz control period, over explicit state.

``controller_step`` is a pure step function in the manner of Drake's systems:
it reads the sensors, the setpoint, its own state vector and the parameter
vector, and writes the actuator command, the new state and telemetry. No
globals, no clock: ``ndido-sim`` calls it inside its compiled loop and the SITL
autopilot calls it once per HIL_SENSOR, so both fly the very same code.

Loops (Sections 3.1-3.2): outer (V, gamma, chi) -> middle (alpha, beta, mu) ->
inner (p, q, r) -> allocation; the NDO feeds d_hat to the inner loop. Which
loops run depends on the command mode; which law, on CTRL_LAW.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from autopilot.law import parameters as prm
from autopilot.law.allocate_surfaces import allocate_surfaces, axis_authority
from autopilot.law.disturbance_observer import disturbance_estimate, inertia_times, observer_update
from autopilot.law.inner_loop import differentiating_filter, model_moment_term, moment_demand, rate_reference
from autopilot.law.middle_loop import (
    angle_rate_reference,
    compensator_update,
    invert_on_reachable_axes,
    wind_axis_drift,
)
from autopilot.law.onboard_model import aero_forces_and_moments, control_effectiveness, flight_path_angles
from autopilot.law.outer_loop import outer_loop
from sitl_plant.aircraft import vehicle as vp
from sitl_plant.environment.atmosphere import density
from sitl_plant.sensors import (
    S_AIRSPEED,
    S_ALPHA,
    S_ALTITUDE,
    S_BETA,
    S_GYRO,
    S_QUAT,
    SAMPLE_PERIOD_S,
    SAMPLE_PERIOD_US,
)

# The declared period: one step per sensor sample, the flight computer's 100 Hz cycle (Section 3.1.3).
CONTROL_PERIOD_US = SAMPLE_PERIOD_US
CONTROL_PERIOD_S = SAMPLE_PERIOD_S

# Command modes: which loops run. The dialect's NDIDO_SETPOINT_KIND numbers them the same (a test checks it).
MODE_NAMES = ("rates", "aero-angles", "trajectory")
MODE_RATES, MODE_AERO_ANGLES, MODE_TRAJECTORY = range(len(MODE_NAMES))  # in MODE_NAMES' order

# Setpoint vector: three mode-specific values (rad/s | rad | m/s, rad, rad) and a thrust command (N)
# used by the rates and aero-angles modes (the trajectory mode computes its own).
SP_THRUST = 3
N_SETPOINT = 4

# Controller state vector.
CS_U_STAR = 0  # 6: previous surface command u* (rad)
CS_Z = 6  # 3: NDO internal state z (N m)
CS_XI = 9  # 3: middle-loop compensator integral, = x_dot_eps (rad/s)
CS_X_PREV = 12  # 3: previous measured alpha, beta, mu (rad)
CS_W_FILT = 15  # 3: INDI rate-gyro lag state (rad/s)
CS_ALPHA_C = 18  # previous alpha command, Newton's warm start (rad)
CS_THRUST = 19  # last thrust command (N)
CS_SATURATED = 20  # 1.0 when the previous allocation saturated a surface
N_CSTATE = 21

# Telemetry vector.
TL_OMEGA_C = 0  # 3: commanded body rates (rad/s)
TL_X_C = 3  # 3: commanded alpha, beta, mu (rad)
TL_D_HAT = 6  # 3: NDO estimate (N m)
TL_SATURATED = 9  # 1.0 when any surface hit its limit
TL_X_DOT_EPS = 10  # 3: compensator output (rad/s)
TL_FLIGHT_PATH = 13  # 3: measured gamma, chi, mu (rad)
TL_THRUST_C = 16
N_TELEMETRY = 17

# Workspace rows (each 6 wide).
_W_COEFFS, _W_FORCES, _W_SCRATCH, _W_G, _W_BOX, _W_VEC, _W_DERIV, _W_AUTH = 0, 1, 2, 4, 7, 9, 18, 24
N_WORK_ROWS = 25


def make_workspace() -> np.ndarray:
    return np.zeros((N_WORK_ROWS, 6))


@numba.njit(cache=True, error_model="numpy")
def initial_state(surfaces, thrust, sensors, params, P, cstate):
    """State for a smooth start from the current flight condition: d_hat = 0, no integral, u* = surfaces."""
    cstate[:] = 0.0
    cstate[CS_U_STAR : CS_U_STAR + 6] = surfaces
    p, q, r = sensors[S_GYRO], sensors[S_GYRO + 1], sensors[S_GYRO + 2]
    ip, iq, ir = inertia_times(P[vp.P_IXX], P[vp.P_IYY], P[vp.P_IZZ], P[vp.P_IXZ], p, q, r)
    cstate[CS_Z] = -params[prm.NDO_L_P] * ip
    cstate[CS_Z + 1] = -params[prm.NDO_L_Q] * iq
    cstate[CS_Z + 2] = -params[prm.NDO_L_R] * ir
    q0, q1, q2, q3 = sensors[S_QUAT], sensors[S_QUAT + 1], sensors[S_QUAT + 2], sensors[S_QUAT + 3]
    alpha, beta = sensors[S_ALPHA], sensors[S_BETA]
    cstate[CS_X_PREV] = alpha
    cstate[CS_X_PREV + 1] = beta
    cstate[CS_X_PREV + 2] = flight_path_angles(q0, q1, q2, q3, alpha, beta)[2]
    cstate[CS_W_FILT : CS_W_FILT + 3] = sensors[S_GYRO : S_GYRO + 3]
    cstate[CS_ALPHA_C] = alpha
    cstate[CS_THRUST] = thrust


def enter_mode(mode: int, cstate: np.ndarray) -> None:
    """Prepare the state for a new command mode, before its first step (the owner of cstate calls this).

    The middle loop's integral belongs to the target it was tracking: a new loop structure starts it from
    zero (the bumpless part is u*, kept). The outer loop's Newton solve starts from the last measured
    alpha, which the step keeps in CS_X_PREV.
    """
    if mode != MODE_RATES:
        cstate[CS_XI : CS_XI + 3] = 0.0
    if mode == MODE_TRAJECTORY:
        cstate[CS_ALPHA_C] = cstate[CS_X_PREV]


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
    p, q, r = sensors[S_GYRO], sensors[S_GYRO + 1], sensors[S_GYRO + 2]
    omega = sensors[S_GYRO : S_GYRO + 3]
    alpha, beta = sensors[S_ALPHA], sensors[S_BETA]
    speed = max(sensors[S_AIRSPEED], 1.0)
    rho = density(sensors[S_ALTITUDE])
    q0, q1, q2, q3 = sensors[S_QUAT], sensors[S_QUAT + 1], sensors[S_QUAT + 2], sensors[S_QUAT + 3]
    gamma, chi, mu = flight_path_angles(q0, q1, q2, q3, alpha, beta)
    u_star = cstate[CS_U_STAR : CS_U_STAR + 6]
    mass = P[vp.P_MASS]
    thrust_c = setpoint[SP_THRUST]

    # Nominal aerodynamics at the current state and the previous command u* (Eq. 16), and G (Eq. 17).
    aero_forces_and_moments(alpha, beta, speed, rho, p, q, r, u_star, P, tables, coeffs, forces)
    control_effectiveness(alpha, speed, rho, u_star, P, tables, derivatives, g_matrix)
    limits = P[vp.P_SURF_LIMIT : vp.P_SURF_LIMIT + 6]
    mask = int(params[prm.ALLOC_MASK])

    # Outer loop.
    if mode == MODE_TRAJECTORY:
        outer_loop(
            setpoint,
            speed,
            gamma,
            chi,
            rho,
            cstate[CS_ALPHA_C],
            u_star,
            params[prm.OUT_OMEGA_V : prm.OUT_OMEGA_C + 1],
            params[prm.OUT_NZ_MAX],
            P,
            tables,
            scratch[0],
            int(params[prm.AOA_SOLVE_ITER]),
            vec_a,
        )
        x_c[0], x_c[1], x_c[2] = vec_a[0], 0.0, vec_a[1]
        thrust_c = vec_a[2]
        cstate[CS_ALPHA_C] = vec_a[0]
    elif mode == MODE_AERO_ANGLES:
        x_c[0], x_c[1], x_c[2] = setpoint[0], setpoint[1], setpoint[2]

    # Middle loop.
    if mode == MODE_RATES:
        omega_c[0], omega_c[1], omega_c[2] = setpoint[0], setpoint[1], setpoint[2]
        for k in range(3):
            telemetry[TL_X_C + k] = math.nan
            telemetry[TL_X_DOT_EPS + k] = 0.0
    else:
        vec_b[0], vec_b[1], vec_b[2] = alpha, beta, mu
        angle_rate_reference(
            x_c, vec_b, params[prm.MID_OMEGA_A : prm.MID_OMEGA_M + 1], params[prm.MID_MUDOT_MAX], x_dot_c
        )
        gain = params[prm.MID_K_NDIDO] if law == prm.LAW_NDI_DO else params[prm.MID_K_NDI]
        # Conditional integration: while the surfaces saturate, the inner loop cannot follow and the
        # compensator would only wind up (docs/control-laws.md, "Anti-windup of the compensator").
        if cstate[CS_SATURATED] < 0.5:
            compensator_update(cstate[CS_XI : CS_XI + 3], cstate[CS_X_PREV : CS_X_PREV + 3], vec_b, x_dot_c, gain, dt)
        # Wind-axis force: body aero + thrust, rotated to wind axes, plus gravity (docs/control-laws.md).
        ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
        fx = forces[0] + cstate[CS_THRUST]
        fy, fz = forces[1], forces[2]
        w = mass * P[vp.P_GRAVITY]
        fyw = -ca * sb * fx + cb * fy - sa * sb * fz + w * math.cos(gamma) * math.sin(mu)
        fzw = -sa * fx + ca * fz + w * math.cos(gamma) * math.cos(mu)
        wind_axis_drift(beta, mu, gamma, speed, mass, fyw, fzw, P[vp.P_RIG] > 0.5, drift)
        for k in range(3):
            vec_a[k] = x_dot_c[k] + cstate[CS_XI + k]
            telemetry[TL_X_C + k] = x_c[k]
            telemetry[TL_X_DOT_EPS + k] = cstate[CS_XI + k]
        # The middle loop asks only for rates the active surfaces can make (middle_loop: the tunnel test's mask).
        axis_authority(g_matrix, limits, mask, authority)
        invert_on_reachable_axes(alpha, beta, vec_a, drift, omega, authority, omega_c)
    cstate[CS_X_PREV] = alpha
    cstate[CS_X_PREV + 1] = beta
    cstate[CS_X_PREV + 2] = mu

    # Inner loop (Eqs. 14-20), with the NDO (Eq. 34) or INDI's measured acceleration (Section 6).
    ixx, iyy, izz, ixz = P[vp.P_IXX], P[vp.P_IYY], P[vp.P_IZZ], P[vp.P_IXZ]
    i_omega[0], i_omega[1], i_omega[2] = inertia_times(ixx, iyy, izz, ixz, p, q, r)
    rate_reference(omega_c, omega, params[prm.NDI_OMEGA_P : prm.NDI_OMEGA_R + 1], vec_a)
    vec_b[0], vec_b[1], vec_b[2] = inertia_times(ixx, iyy, izz, ixz, vec_a[0], vec_a[1], vec_a[2])  # I w_dot_c
    if law == prm.LAW_INDI:
        differentiating_filter(cstate[CS_W_FILT : CS_W_FILT + 3], omega, params[prm.INDI_TAU], dt, vec_a)
        f_term[0], f_term[1], f_term[2] = inertia_times(ixx, iyy, izz, ixz, vec_a[0], vec_a[1], vec_a[2])
    else:
        model_moment_term(forces[3:6], i_omega, p, q, r, f_term)
    gains = params[prm.NDO_L_P : prm.NDO_L_R + 1]
    if law == prm.LAW_NDI_DO:
        disturbance_estimate(cstate[CS_Z : CS_Z + 3], gains, i_omega, d_hat)
    else:
        d_hat[:] = 0.0
    moment_demand(vec_b, f_term, d_hat, vec_a)
    lower, upper = work[_W_BOX], work[_W_BOX + 1]
    for j in range(6):
        reach = P[vp.P_SURF_RATE + j] * dt  # what the rate limit allows in one period
        lower[j] = max(-limits[j], u_star[j] - reach)
        upper[j] = min(limits[j], u_star[j] + reach)
    saturated = allocate_surfaces(
        g_matrix,
        vec_a,
        u_star,
        limits,
        lower,
        upper,
        mask,
        params[prm.ALLOC_SIGMA_MIN],
        command,
    )
    if law == prm.LAW_NDI_DO:
        # Eq. 42: the observer sees the saturated increment (anti-windup).
        observer_update(cstate[CS_Z : CS_Z + 3], gains, i_omega, f_term, g_matrix, command[:6], u_star, dt)
    cstate[CS_U_STAR : CS_U_STAR + 6] = command[:6]
    command[6] = min(max(thrust_c, P[vp.P_THRUST_MIN]), P[vp.P_THRUST_MAX])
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
