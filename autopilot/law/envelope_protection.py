"""Envelope protection: the alpha, load-factor, bank and speed limits every command mode is flown within.

ENV_PROTECT selects the protections (bits below; a scenario that flies past a limit on purpose lifts it,
autopilot.scenario's [envelope] table); each step reports the ones that cut its command (the same bits),
which the vehicle forwards to the GCS (NDIDO_SATURATION_ENVELOPE_*). The limits are ENV_ALPHA_MAX,
ENV_NZ_MAX, ENV_MU_MAX and ENV_VS_FACTOR (docs/control-laws.md, "Envelope protection"):

- aero-angles: alpha_c is cut to ENV_ALPHA_MAX and to the alpha whose normal force L + T sin(alpha) is
  ENV_NZ_MAX m g at the present dynamic pressure (the design model's; alpha_for_normal_force); |mu_c| to
  ENV_MU_MAX.
- every mode, closed loop (pitch_rate_limit, after the middle loop or on the rates mode's command): q_c is cut
  so that the measured alpha (the vane's) and the measured normal load factor (the accelerometer's) approach
  ENV_ALPHA_MAX (and -ENV_ALPHA_MAX inverted) and ENV_NZ_MAX as first-order lags at the middle loop's alpha
  bandwidth; in the rates mode p_c so that mu approaches ENV_MU_MAX at its bandwidth.
- trajectory and recover: the outer loop's own normal-acceleration and bank limits (outer_loop), with
  alpha_c within min(ENV_ALPHA_MAX, the lift curve's front side); they never command a speed below
  V_min = ENV_VS_FACTOR x the 1 g stall speed, and below it give up the climb for the speed
  (sustainable_climb). The trajectory mode's normal-acceleration demand is also held to (V / V_min)^2 g, the
  stall margin of 1 g at V_min (stall_margin_load_factor, ArduPlane's stall prevention).
- rates and aero-angles: below V_min the thrust command is the engine's maximum (Airbus's alpha floor gives
  TOGA thrust).
On the rig the support carries the load and holds the speed: only the alpha limit applies there.
"""

from __future__ import annotations

import math

import numba

from autopilot.law.interface import (
    PROTECT_ALPHA,
    PROTECT_BANK,
    PROTECT_LOAD_FACTOR,
)
from autopilot.law.outer_loop import ALPHA_MAX_RAD, lift_drag
from flight_model import airframe as af

NORMAL_FORCE_ITERATIONS = 14  # bisection on [0, alpha_c]: 33 deg / 2^14 = 0.002 deg


@numba.njit(cache=True, error_model="numpy")
def stall_speed(rho, surfaces, P, tables, coeffs):
    """The 1 g stall speed (m/s): V_s = sqrt(2 m g / (rho S CL_max)), CL_max at the front side's end."""
    cl_max, _ = lift_drag(ALPHA_MAX_RAD, 1.0, surfaces, P, tables, coeffs)
    return math.sqrt(2.0 * P[af.P_MASS] * P[af.P_GRAVITY] / (rho * P[af.P_AREA] * max(cl_max, 1e-3)))


@numba.njit(cache=True, error_model="numpy")
def sustainable_climb(rho, speed, alpha, surfaces, P, tables, coeffs):
    """The steepest flight-path angle (rad) the maximum thrust holds at constant speed: from the speed equation
    m V_dot = T cos(alpha) - D - m g sin(gamma) = 0, sin(gamma) = (T_max cos(alpha) - D(alpha)) / (m g)."""
    qs = 0.5 * rho * speed * speed * P[af.P_AREA]
    _, drag = lift_drag(alpha, qs, surfaces, P, tables, coeffs)
    weight = P[af.P_MASS] * P[af.P_GRAVITY]
    return math.asin(min(max((P[af.P_THRUST_MAX] * math.cos(alpha) - drag) / weight, -1.0), 1.0))


@numba.njit(cache=True, error_model="numpy")
def stall_margin_load_factor(speed, speed_floor):
    """The load factor (g) that keeps the wing's stall margin at the speed floor's: n <= (V / V_min)^2, +inf
    without a floor (the speed protection lifted, or the rig).

    At V_min = ENV_VS_FACTOR V_s the wing flies 1 g at CL_max / ENV_VS_FACTOR^2; pulling n g at V asks for
    CL = n (V_min / V)^2 times that, so the limit holds every manoeuvre at or below the lift coefficient of 1 g at
    V_min. This is ArduPlane's stall prevention (Plane::update_load_factor: the bank limited so that
    1 / cos(roll) <= (V / AIRSPEED_MIN)^2), applied here to the whole normal-acceleration demand (docs/control-laws.md,
    "Low energy (issue 24)"). Below V_min it is under 1 g: the flight path bends down and the speed comes back."""
    if speed_floor <= 0.0:
        return math.inf
    ratio = speed / speed_floor
    return ratio * ratio


@numba.njit(cache=True, error_model="numpy")
def normal_force(alpha, qs, thrust, surfaces, P, tables, coeffs):
    """L + T sin(alpha) (N): the force normal to the flight path, at beta = 0 and zero rates."""
    lift, _ = lift_drag(alpha, qs, surfaces, P, tables, coeffs)
    return lift + thrust * math.sin(alpha)


@numba.njit(cache=True, error_model="numpy")
def alpha_for_normal_force(alpha_c, target, qs, thrust, surfaces, P, tables, coeffs):
    """The largest alpha in [0, alpha_c] whose normal force is at most `target` (N); alpha_c if it is.

    The normal force rises with alpha on the front side of the lift curve (alpha_c <= ALPHA_MAX_RAD here),
    so bisection finds the crossing."""
    if normal_force(alpha_c, qs, thrust, surfaces, P, tables, coeffs) <= target:
        return alpha_c
    lo, hi = 0.0, alpha_c
    if normal_force(lo, qs, thrust, surfaces, P, tables, coeffs) >= target:
        return lo
    for _ in range(NORMAL_FORCE_ITERATIONS):
        mid = 0.5 * (lo + hi)
        if normal_force(mid, qs, thrust, surfaces, P, tables, coeffs) > target:
            hi = mid
        else:
            lo = mid
    return lo


@numba.njit(cache=True, error_model="numpy")
def protect_aero_angles(x_c, speed, rho, thrust, protect, limits, surfaces, P, tables, coeffs):
    """Cut the aero-angle command x_c = [alpha_c, beta_c, mu_c] in place; returns the cut flags.

    limits: [alpha_max (rad), nz_max (g), mu_max (rad)]."""
    cuts = 0
    if protect & PROTECT_ALPHA and x_c[0] > limits[0]:
        x_c[0] = limits[0]
        cuts |= PROTECT_ALPHA
    if P[af.P_RIG] > 0.5:
        return cuts
    if protect & PROTECT_LOAD_FACTOR and x_c[0] > 0.0:
        qs = 0.5 * rho * speed * speed * P[af.P_AREA]
        target = limits[1] * P[af.P_MASS] * P[af.P_GRAVITY]
        alpha = min(x_c[0], ALPHA_MAX_RAD)  # past the front side the wing gives less, not more
        cut = alpha_for_normal_force(alpha, target, qs, thrust, surfaces, P, tables, coeffs)
        if cut < x_c[0] and cut < alpha:
            x_c[0] = cut
            cuts |= PROTECT_LOAD_FACTOR
    if protect & PROTECT_BANK and abs(x_c[2]) > limits[2]:
        x_c[2] = math.copysign(limits[2], x_c[2])
        cuts |= PROTECT_BANK
    return cuts


LIFT_SLOPE_STEP_RAD = math.radians(1.0)  # the central difference of the body normal force's slope
SLOPE_FLOOR_SHARE = 0.5  # the slope used is at least half the front side's secant slope (see pitch_rate_limit)


@numba.njit(cache=True, error_model="numpy")
def wind_normal_load_factor(f_x, f_z, alpha, g):
    """n_w = (L + T sin alpha) / (m g) from the accelerometer's specific force (body FRD, m/s^2) and the vane's
    alpha, at beta = 0: minus the specific force along the wind z axis, z_w = -sin(alpha) x_b + cos(alpha) z_b."""
    return (math.sin(alpha) * f_x - math.cos(alpha) * f_z) / g


@numba.njit(cache=True, error_model="numpy")
def body_normal_force(alpha, qs, surfaces, P, tables, coeffs):
    """-Z (N) of the design model at beta = 0 and zero rates: L cos(alpha) + D sin(alpha) (thrust has no z)."""
    lift, drag = lift_drag(alpha, qs, surfaces, P, tables, coeffs)
    return lift * math.cos(alpha) + drag * math.sin(alpha)


@numba.njit(cache=True, error_model="numpy")
def normal_load_factor_slope(alpha, qs, surfaces, P, tables, coeffs):
    """dn/dalpha (g/rad) of the body normal load factor, the design model's, at alpha clamped to the front side.

    Past the front side the slope falls to zero and then changes sign, and a limiter dividing by it would ask
    for unbounded rates; the slope is therefore held at least SLOPE_FLOOR_SHARE of the front side's secant
    (n(ALPHA_MAX) - n(0)) / ALPHA_MAX."""
    weight = P[af.P_MASS] * P[af.P_GRAVITY]
    h = LIFT_SLOPE_STEP_RAD
    a = min(max(alpha, h), ALPHA_MAX_RAD - h)
    local = (
        body_normal_force(a + h, qs, surfaces, P, tables, coeffs)
        - body_normal_force(a - h, qs, surfaces, P, tables, coeffs)
    ) / (2.0 * h)
    secant = (
        body_normal_force(ALPHA_MAX_RAD, qs, surfaces, P, tables, coeffs)
        - body_normal_force(0.0, qs, surfaces, P, tables, coeffs)
    ) / ALPHA_MAX_RAD
    return max(local, SLOPE_FLOOR_SHARE * secant, 1e-6 * weight) / weight


@numba.njit(cache=True, error_model="numpy")
def pitch_rate_bounds(alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g):
    """(q_min, q_max_alpha, q_max_load) (rad/s): the pitch rates that fly the measured alpha, inverted alpha and load
    factor back to their limits as first-order lags at `bandwidth` (pitch_rate_limit); +-inf where a limit is lifted."""
    q_hold = (n_w - math.cos(gamma) * math.cos(mu)) * g / max(speed, 1.0)
    q_min, q_max_alpha, q_max_load = -math.inf, math.inf, math.inf
    if limits[0] < math.inf:
        q_max_alpha = q_hold + bandwidth * (limits[0] - alpha)
        # The database's lift curve is odd in alpha (CL_min at -33..-35 deg): past -alpha_max the wing is on
        # its back side inverted, and alpha is flown back the same way, q_c >= q_hold + bw (-alpha_max - alpha).
        q_min = q_hold + bandwidth * (-limits[0] - alpha)
    if limits[1] < math.inf:
        q_max_load = q_hold + bandwidth * (limits[1] - n_z) / n_alpha
    return q_min, q_max_alpha, q_max_load


@numba.njit(cache=True, error_model="numpy")
def pitch_rate_limit(omega_c, alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g):
    """Cut q_c in place to the pitch rate that brings the measured alpha and load factor to their limits as
    first-order lags at `bandwidth` (1/s); returns the cut flags (docs/control-laws.md, "Envelope protection").

    At beta = 0, alpha_dot = q - (n_w - cos(gamma) cos(mu)) g / V exactly (the wind-axis normal force equation),
    n_w the measured normal load factor in wind axes (wind_normal_load_factor). The pitch rate that holds alpha is
    therefore q_hold = (n_w - cos(gamma) cos(mu)) g / V, and
      alpha:        q_c <= q_hold + bandwidth (alpha_max - alpha)                 -> alpha_dot = bw (alpha_max - alpha)
                    q_c >= q_hold + bandwidth (-alpha_max - alpha)                (the same, inverted)
      load factor:  q_c <= q_hold + bandwidth (nz_max - n_z) / (dn_z / dalpha)    -> n_z_dot ~ bw (nz_max - n_z)
    with n_z = -f_z / g the accelerometer's body normal load factor (what the structure and the campaigns see) and
    n_alpha its slope (normal_load_factor_slope). Both are measured, so the cut closes a loop on what was flown, not
    on the design model's forecast. limits: [alpha_max (rad), nz_max (g)], inf when lifted."""
    cuts = 0
    q_min, q_max_alpha, q_max_load = pitch_rate_bounds(alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g)
    if omega_c[1] > q_max_alpha:
        omega_c[1] = q_max_alpha
        cuts |= PROTECT_ALPHA
    if omega_c[1] < q_min:
        omega_c[1] = q_min
        cuts |= PROTECT_ALPHA
    if omega_c[1] > q_max_load:
        omega_c[1] = q_max_load
        cuts |= PROTECT_LOAD_FACTOR
    return cuts


@numba.njit(cache=True, error_model="numpy")
def protection_pitch_rate(q_c, alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g):
    """The pitch rate (rad/s) the protection asks for while it is active, NaN while it is not: active means the
    measured alpha past +-alpha_max or the load factor past nz_max, or the command q_c (before pitch_rate_limit) at
    or past a bound. It is the bound that flies the limit back: q_min inverted (alpha below -alpha_max, or q_c at
    q_min), else the lower of the alpha and load-factor returns. The allocation's nose-down priority puts the share
    of the pitch demand this rate accounts for before the lateral rate return (allocate_surfaces)."""
    q_min, q_max_alpha, q_max_load = pitch_rate_bounds(alpha, n_w, n_z, gamma, mu, speed, limits, bandwidth, n_alpha, g)
    q_max = min(q_max_alpha, q_max_load)
    if alpha < -limits[0] or q_c <= q_min:
        return q_min
    if alpha > limits[0] or n_z > limits[1] or q_c >= q_max:
        return q_max
    return math.nan


@numba.njit(cache=True, error_model="numpy")
def protect_bank_rate(omega_c, mu, protect, mu_max, bandwidth, P):
    """The rates mode's bank protection: cut p_c in place so that mu approaches +-mu_max at `bandwidth` (1/s),
    omega_mu (-mu_max - mu) <= p_c <= omega_mu (mu_max - mu), the roll rate taken as the bank rate, which it is
    at low alpha (docs/control-laws.md states the approximation); returns the cut flag."""
    if P[af.P_RIG] > 0.5 or not protect & PROTECT_BANK:
        return 0
    p_max = bandwidth * (mu_max - mu)
    p_min = bandwidth * (-mu_max - mu)
    if p_min <= omega_c[0] <= p_max:
        return 0
    omega_c[0] = min(max(omega_c[0], p_min), p_max)
    return PROTECT_BANK
