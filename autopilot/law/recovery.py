"""Upset recovery (the recover mode): the command it flies and when it is done.

The recover mode is the trajectory mode's outer loop with a fixed command (docs/control-laws.md, "Upset
recovery"): gamma_c = 0, chi_c = the course flown (no lateral demand, so mu_c = 0, reached by the wrapped,
shorter way) and V_c = the hold speed, never below the speed floor. Solving alpha_c for the bank flown makes
the sequence of the upset-recovery training aids (FAA AC 120-111: unload, roll wings level, then pull to the
horizon, then recover speed) fall out of the one law: inverted, the demand's component along the lift
direction is zero, so the wing is unloaded while it rolls; upright, the pull to the horizon is the
normal-acceleration demand, held within ENV_NZ_MAX; thrust follows the speed error. The one step the law does
not give by itself is "roll first, then pull": a pull while the bank is still large rolls the lift vector and
saturates the elevons that must also roll (a rolling pull is what the aids warn against), so the pull is held
to 1 g until the bank is within PULL_BANK_RAD (pull_limit).

An upset is flown slow, where Table 2's middle-loop bandwidths ask for more than the surfaces have: the angular
acceleration they can give scales with the dynamic pressure q, and the fastest response to an angle error of a
given size under an acceleration limit a_max scales with sqrt(a_max) (a bang-bang double integrator reaches an
angle D in 2 sqrt(D / a_max)). The recover mode so flies the middle loop's bandwidths times
sqrt(q / q_hold) = V / V_hold (capped at 1; same density), which keeps the demanded share of the authority
that of the hold condition Table 2 was set for (middle_loop_scale). It has no constant of its own.

The vehicle has recovered when every figure below holds at once; the vehicle's commander then enters HOLD,
and the metrics (recovery_time_s) take the first period at which they hold.
"""

from __future__ import annotations

import math

import numba

RECOVERED_MU_RAD = math.radians(10.0)  # wings level
RECOVERED_GAMMA_RAD = math.radians(5.0)  # nose on the horizon: the goal for gamma error, 5 deg
RECOVERED_RATE_RAD_S = math.radians(10.0)  # no rotation left (a pull through the horizon is not level flight)
RECOVERED_SPEED_FRACTION = 0.1  # within 10 % of the hold speed: HOLD's trim alpha then gives about 1 g


PULL_BANK_RAD = math.radians(30.0)  # the full pull waits until the bank is within this...
FULL_PULL_BANK_RAD = math.radians(15.0)  # ...and is reached at this one (linear between: no step in the demand)


@numba.njit(cache=True, error_model="numpy")
def pull_limit(mu, nz_max):
    """The load factor (g) the recovery may pull at bank mu: 1 g beyond PULL_BANK_RAD, nz_max within
    FULL_PULL_BANK_RAD, linear between."""
    share = (PULL_BANK_RAD - abs(mu)) / (PULL_BANK_RAD - FULL_PULL_BANK_RAD)
    return 1.0 + (nz_max - 1.0) * min(max(share, 0.0), 1.0)


@numba.njit(cache=True, error_model="numpy")
def middle_loop_scale(speed, hold_speed):
    """The factor on the middle loop's bandwidths in the recover mode: sqrt(q / q_hold) = V / V_hold, at most 1."""
    return min(speed / max(hold_speed, 1.0), 1.0)


@numba.njit(cache=True, error_model="numpy")
def recovered(mu, gamma, speed, speed_c, p, q, r):
    """Whether the flight is level, wings level, steady and at the hold speed (all in SI, rad)."""
    steady = max(abs(p), abs(q), abs(r)) <= RECOVERED_RATE_RAD_S
    level = abs(mu) <= RECOVERED_MU_RAD and abs(gamma) <= RECOVERED_GAMMA_RAD
    return steady and level and abs(speed - speed_c) <= RECOVERED_SPEED_FRACTION * speed_c
