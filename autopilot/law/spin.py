"""Spin and deep-stall recovery (the recover mode past the alpha limit): detection, the phases, the moment balance.

docs/control-laws.md, "Spin recovery", gives the sources. The recover mode's wings-level roll and pull
(recovery) needs attached flow: past ENV_ALPHA_MAX the outer loop's alpha command is on the front side of the
lift curve, but the measured alpha is not, and a rotation about the flight path may sustain itself (a spin).
Each period the recover mode so classifies the flight from what is measured:

- PHASE_SPIN: |alpha| > ENV_ALPHA_MAX (an inverted spin is past -ENV_ALPHA_MAX: the lift curve is odd in alpha)
  and the rotation about the flight path, the wind-axis roll rate p_w = p cos(alpha) + r sin(alpha) (a steep
  spin's rotation about the vertical is about the velocity vector), low-passed over SPIN_FILTER_S, exceeds
  SPIN_RATE_RAD_S. p_c = r_c = 0: the inner loop turns it into roll and yaw moments against the rotation,
  within what the surfaces give at that alpha (the allocation saturates, not the command); q_c is the
  envelope's closed-loop alpha limit, which flies the measured alpha back to the limit at the middle loop's
  bandwidth (nose down); idle thrust. The literature's order, the rotation first and then the nose down, is
  not open to this airframe past 60 deg, where the tip rudders' yawing moment is below the spin's own
  (docs/control-laws.md, "Spin recovery"): the two are flown at once, and the roll authority on the
  rotation grows with cos(alpha) as the nose comes down.
- PHASE_NOSE_DOWN: |alpha| > ENV_ALPHA_MAX with the rotation below that (the deep stall: alpha beyond the
  limit, low rates): the same commands, with the outer loop's thrust.
- PHASE_RECOVER: alpha within the limit: the existing recovery (wings level, then pull; recovery).

SPIN_RATE_RAD_S is the recovery's own "no rotation left" figure (recovery.RECOVERED_RATE_RAD_S).
SPIN_FILTER_S makes the yaw rate "sustained": a second, against a spin turn of 2-4 s (a rotation of less than
a second is a transient the nose-down phase flies through).

moment_balance states whether authority toward alpha = 0 exists at a spin state: the pitching moment the elevons
give at full deflection that way (nose down erect; nose up, M > 0, inverted) against the inertial pitching moment of
the rotation, from Euler's pitch equation Iyy q_dot = M + (Izz - Ixx) p r + Ixz (r^2 - p^2), whose inertial term has
the sign of alpha in a spin about the velocity vector: pro-spin erect and inverted alike. (That is the (Izz - Ixx)
p r term's, odd in alpha; Ixz (r^2 - p^2) = -Ixz Omega^2 cos(2 alpha) is even and breaks the mirror, but both
airframes' files give Ixz = 0.)
"""

from __future__ import annotations

import math

import numba
import numpy as np

from autopilot.law.onboard_model import aero_forces_and_moments, control_effectiveness
from autopilot.law.recovery import RECOVERED_RATE_RAD_S
from flight_model import airframe as af

PHASE_RECOVER, PHASE_NOSE_DOWN, PHASE_SPIN = 0, 1, 2
PHASE_NAMES = ("recover", "nose-down", "spin")
SPIN_RATE_RAD_S = RECOVERED_RATE_RAD_S
SPIN_FILTER_S = 1.0


@numba.njit(cache=True, error_model="numpy")
def flight_path_rotation(alpha, p, r):
    """p_w = p cos(alpha) + r sin(alpha) (rad/s): the body rotation about the velocity vector at beta = 0."""
    return p * math.cos(alpha) + r * math.sin(alpha)


@numba.njit(cache=True, error_model="numpy")
def filter_rotation(filtered, alpha, p, r, dt):
    """One step of the first-order low-pass (time constant SPIN_FILTER_S) on p_w; returns the new value."""
    share = dt / (SPIN_FILTER_S + dt)  # backward Euler of tau x_dot = u - x
    return filtered + share * (flight_path_rotation(alpha, p, r) - filtered)


@numba.njit(cache=True, error_model="numpy")
def spin_phase(alpha, alpha_max, filtered_rotation):
    """The recovery phase the measured alpha and the filtered rotation call for (module docstring)."""
    if not abs(alpha) > alpha_max:  # an inverted spin is past -alpha_max (the lift curve is odd in alpha)
        return PHASE_RECOVER
    if abs(filtered_rotation) > SPIN_RATE_RAD_S:
        return PHASE_SPIN
    return PHASE_NOSE_DOWN


@numba.njit(cache=True, error_model="numpy")
def nose_down_surfaces(alpha, speed, rho, P, tables, derivatives, g_matrix, out, direction=1.0):
    """Each surface at its limit in the direction that lowers direction x the pitching moment (the sign of dM/du at
    zero deflection, the design model's G), into out[6]: direction = +1 the full nose-down deflection (an erect spin,
    alpha > 0), -1 the full nose-up one (an inverted spin, alpha < 0: toward alpha = 0 is M > 0, stick aft)."""
    out[:] = 0.0
    control_effectiveness(alpha, speed, rho, out, P, tables, derivatives, g_matrix)
    for j in range(6):
        dm = direction * g_matrix[1, j]
        out[j] = -math.copysign(P[af.P_SURF_LIMIT + j], dm) if dm != 0.0 else 0.0


BALANCE_ALPHA_STEP_RAD = math.radians(1.0)  # the nose-down's path is checked at every degree


def pitch_balance_at(alpha: float, spin_rate: float, speed: float, rho: float, P: np.ndarray, tables) -> tuple:
    """(aerodynamic, inertial) pitching moments (N m) at alpha with the rotation spin_rate (rad/s) about the velocity
    vector at beta = 0, p = Omega cos(alpha), r = Omega sin(alpha), q = 0, the surfaces at full deflection toward
    alpha = 0 (nose down for alpha > 0, nose up for alpha < 0: nose_down_surfaces)."""
    p, r = spin_rate * math.cos(alpha), spin_rate * math.sin(alpha)
    surfaces, derivatives, g_matrix = np.zeros(6), np.zeros((6, 6)), np.zeros((3, 6))
    nose_down_surfaces(alpha, speed, rho, P, tables, derivatives, g_matrix, surfaces, math.copysign(1.0, alpha))
    coeffs, forces = np.zeros(6), np.zeros(6)
    aero_forces_and_moments(alpha, 0.0, speed, rho, p, 0.0, r, surfaces, P, tables, coeffs, forces)
    inertial = (P[af.P_IZZ] - P[af.P_IXX]) * p * r + P[af.P_IXZ] * (r * r - p * p)
    return float(forces[4]), float(inertial)


def moment_balance(
    alpha: float, spin_rate: float, speed: float, rho: float, P: np.ndarray, tables, alpha_max: float
) -> dict:
    """Whether the elevons can pitch the nose toward alpha = 0 from a spin at alpha (rad, erect > 0 or inverted < 0),
    rotating at spin_rate (rad/s) about the velocity vector at speed (m/s) and density rho, all the way to
    +-alpha_max (rad; the sign of alpha), on the design model.

    The recovery passes through every alpha between; where the wing's own moment turns pro-spin (the pitch break
    past the front side) the margin is smallest, so the balance is the worst one on that path, the rotation held
    (it is what the inertia keeps while the nose comes down). With s = sign(alpha), the moment toward alpha = 0 is
    -s M: the inertial (Izz - Ixx) Omega^2 sin(alpha) cos(alpha) has the sign of alpha, pro-spin erect and
    inverted alike. Returns the figures at the worst alpha: the aerodynamic moment at full deflection toward
    alpha = 0 (N m), the inertial moment (N m), their sum, the sum toward alpha = 0 (s x net: negative means
    authority) and whether the authority holds all the way ("nose_down_authority": toward alpha = 0, which
    inverted is a nose-up moment in body axes)."""
    s = math.copysign(1.0, alpha)
    start = s * alpha_max
    worst = None
    steps = max(1, math.ceil(abs(alpha - start) / BALANCE_ALPHA_STEP_RAD))
    for k in range(steps + 1):
        a = start + (alpha - start) * k / steps
        aero, inertial = pitch_balance_at(a, spin_rate, speed, rho, P, tables)
        if worst is None or s * (aero + inertial) > s * (worst[1] + worst[2]):
            worst = (a, aero, inertial)
    a, aero, inertial = worst
    return {
        "alpha_deg": math.degrees(alpha),
        "spin_rate_deg_s": math.degrees(spin_rate),
        "speed_m_s": speed,
        "worst_alpha_deg": math.degrees(a),
        "pitching_moment_recovery_n_m": aero,
        "inertial_pitching_moment_n_m": inertial,
        "net_n_m": aero + inertial,
        "net_against_recovery_n_m": s * (aero + inertial),
        "nose_down_authority": s * (aero + inertial) < 0.0,
    }
