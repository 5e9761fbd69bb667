"""Issue 24 items 5 and 6: the closed-loop alpha and load-factor limit on q_c, and the spin and deep-stall recovery.

The limiter's algebra is checked on its own; the flights are the compiled closed loop on the truth plant, where the
feedforward cut alone was measured past its limit (issue 24: 8.4-11.3 g against 4 g).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.law import envelope_protection as envelope
from autopilot.law import interface, spin
from autopilot.law.interface import TL_ENVELOPE
from autopilot.law.parameters import ParameterSet
from autopilot.scenario import parse_scenario
from autopilot.tracking_metrics import T_ALPHA, T_P, T_R
from flight_model.aero.aero_database import load_aero_database
from flight_model.airframe import load_airframe
from flight_model.atmosphere import density
from ndido_sim.run import T_NZ, run_scenario
from ndido_sim.studies.trajectory_campaign import (
    ENVELOPE_ALPHA_MARGIN_DEG,
    ENVELOPE_NZ_MARGIN_G,
    envelope_after_capture,
)

G = 9.80665
PARAMS = ParameterSet()
PRIORITIES = PARAMS.spec("ALLOC_PRIORITY").values
ALPHA_MAX = PARAMS.get("ENV_ALPHA_MAX")
NZ_MAX = PARAMS.get("ENV_NZ_MAX")
BANDWIDTH = PARAMS.get("MID_OMEGA_A")


# --- the limiter's algebra ----------------------------------------------------------------------------------


def test_the_wind_axis_load_factor_is_the_normal_force_over_the_weight():
    # Level at alpha 0: the wing carries the weight, f_z = -g. At alpha 90 deg the thrust alone (f_x) is normal.
    assert envelope.wind_normal_load_factor(3.0, -G, 0.0, G) == pytest.approx(1.0)
    assert envelope.wind_normal_load_factor(G, 0.0, math.pi / 2, G) == pytest.approx(1.0)


def test_at_the_alpha_limit_in_a_steady_pull_the_limit_is_the_pitch_rate_that_holds_alpha():
    # alpha_dot = q - (n_w - cos(gamma) cos(mu)) g / V: at the limit the cut leaves the q of alpha_dot = 0.
    n_w, speed = 3.0, 150.0
    omega_c = np.array([0.0, 1.0, 0.0])
    limits = np.array([ALPHA_MAX, math.inf])
    cuts = envelope.pitch_rate_limit(omega_c, ALPHA_MAX, n_w, n_w, 0.0, 0.0, speed, limits, BANDWIDTH, 1.0, G)
    assert cuts == interface.PROTECT_ALPHA
    assert omega_c[1] == pytest.approx((n_w - 1.0) * G / speed)
    # 5 deg past it: alpha_dot = -bandwidth x 5 deg, the first-order return.
    omega_c[1] = 1.0
    envelope.pitch_rate_limit(
        omega_c, ALPHA_MAX + math.radians(5.0), 1.0, 1.0, 0.0, 0.0, speed, limits, BANDWIDTH, 1.0, G
    )
    assert omega_c[1] == pytest.approx(-BANDWIDTH * math.radians(5.0))


def test_past_minus_the_alpha_limit_the_cut_raises_q_c_back():
    # The lift curve is odd in alpha: inverted past -alpha_max, alpha is flown back up at the same bandwidth.
    omega_c = np.array([0.0, -1.0, 0.0])
    limits = np.array([ALPHA_MAX, NZ_MAX])
    alpha = -ALPHA_MAX - math.radians(10.0)
    cuts = envelope.pitch_rate_limit(omega_c, alpha, 1.0, -1.0, 0.0, 0.0, 80.0, limits, BANDWIDTH, 5.0, G)
    assert cuts == interface.PROTECT_ALPHA
    assert omega_c[1] == pytest.approx(BANDWIDTH * math.radians(10.0))
    assert spin.spin_phase(alpha, ALPHA_MAX, 0.0) == spin.PHASE_NOSE_DOWN


def test_the_load_factor_term_cuts_by_the_measured_excess_over_the_slope():
    omega_c = np.array([0.0, 1.0, 0.0])
    limits = np.array([math.inf, NZ_MAX])
    n_alpha = 8.0  # g/rad
    cuts = envelope.pitch_rate_limit(
        omega_c, 0.1, NZ_MAX + 1.0, NZ_MAX + 1.0, 0.0, 0.0, 200.0, limits, BANDWIDTH, n_alpha, G
    )
    assert cuts == interface.PROTECT_LOAD_FACTOR
    assert omega_c[1] == pytest.approx(NZ_MAX * G / 200.0 - BANDWIDTH / n_alpha)


def test_a_lifted_limit_cuts_nothing():
    omega_c = np.array([0.0, 2.0, 0.0])
    limits = np.array([math.inf, math.inf])
    assert envelope.pitch_rate_limit(omega_c, 1.2, 9.0, 9.0, 0.0, 0.0, 100.0, limits, BANDWIDTH, 1.0, G) == 0
    assert omega_c[1] == 2.0


def test_the_protections_own_pitch_rate_is_defined_only_while_it_is_active():
    """protection_pitch_rate: what the allocation's nose-down priority takes as the protection's share of the pitch
    demand. Within the limits with q_c below the bound, the protection asks for nothing (NaN); past alpha_max, past
    nz_max or with q_c at the bound, it is the bound; inverted past -alpha_max, the inverted bound."""
    limits = np.array([ALPHA_MAX, NZ_MAX])
    args = (1.0, 1.0, 0.0, 0.0, 150.0, limits, BANDWIDTH, 5.0, G)  # n_w, n_z, gamma, mu, V, ..., n_alpha, g
    q_min, q_max, q_load = envelope.pitch_rate_bounds(ALPHA_MAX - 0.1, *args)
    assert math.isnan(envelope.protection_pitch_rate(q_max - 0.01, ALPHA_MAX - 0.1, *args))
    assert envelope.protection_pitch_rate(q_max + 0.01, ALPHA_MAX - 0.1, *args) == pytest.approx(min(q_max, q_load))
    q_min, q_max, q_load = envelope.pitch_rate_bounds(ALPHA_MAX + 0.1, *args)
    assert envelope.protection_pitch_rate(-1.0, ALPHA_MAX + 0.1, *args) == pytest.approx(min(q_max, q_load))
    q_min, _, _ = envelope.pitch_rate_bounds(-ALPHA_MAX - 0.1, *args)
    assert envelope.protection_pitch_rate(0.0, -ALPHA_MAX - 0.1, *args) == pytest.approx(q_min)
    over = (1.0, NZ_MAX + 1.0, 0.0, 0.0, 150.0, limits, BANDWIDTH, 5.0, G)
    _, _, q_load = envelope.pitch_rate_bounds(0.1, *over)
    assert envelope.protection_pitch_rate(-1.0, 0.1, *over) == pytest.approx(q_load)
    lifted = (1.0, 1.0, 0.0, 0.0, 150.0, np.array([math.inf, math.inf]), BANDWIDTH, 5.0, G)
    assert math.isnan(envelope.protection_pitch_rate(5.0, 1.5, *lifted))


# --- in closed loop, measured on the truth plant ----------------------------------------------------------------

AERO_ANGLES_PULL = """
name = "aero-angles-pull"
description = "issue 24's aero-angles --alpha 20 at about 150 m/s, held while the speed bleeds to 46 m/s"
vehicle = "full-scale"
mode = "aero-angles"
duration_s = 30.0
[initial]
speed_m_s = 150.0
altitude_m = 3000.0
[[segment]]
start_s = 0.0
throttle = "trim"
[[segment]]
start_s = 1.0
alpha_deg = 20.0
"""


# Before the closed-loop limit (main at c4fef02, truth plant): ndi reached alpha 82 deg and ndi-do 67 deg with
# beta 42-50 deg in this flight, the feedforward cut holding n at 4.0 g. With it, ndi still departed at 46 m/s and
# ndi-do overshot (both strict xfails: "the lateral priority starves the nose-down", docs/control-laws.md, Control
# allocation). With the sideslip vane moved to the CG (ADC_VANE_ARM_MAC, docs/control-laws.md "Stability margins":
# the 9.4 m arm had fed r into the sideslip loop) both hold: alpha after capture 49.2 -> 25.6 deg (ndi) and
# 36.6 -> 25.9 deg (ndi-do), against the 36 deg goal.
@pytest.mark.parametrize("law", ["ndi", "ndi-do"])
def test_an_aero_angles_pull_held_as_the_speed_bleeds_stays_within_the_goal_as_measured(law):
    result = run_scenario(parse_scenario(AERO_ANGLES_PULL), law, plant="truth")
    assert not result.diverged, result.divergence_reason
    _, alpha_deg, nz = envelope_after_capture(result.truth, ALPHA_MAX, NZ_MAX)
    assert alpha_deg <= math.degrees(ALPHA_MAX) + ENVELOPE_ALPHA_MARGIN_DEG
    assert nz <= NZ_MAX + ENVELOPE_NZ_MARGIN_G
    assert np.nanmax(result.truth[:, T_NZ]) >= NZ_MAX - 1.0  # pulled toward the limit, not far short of it


def test_the_capture_starts_after_a_second_inside_both_limits():
    t = np.arange(0.0, 5.0, 0.01)
    truth = np.zeros((t.size, T_NZ + 1))
    truth[:, 0] = t
    truth[:, T_ALPHA] = np.where(t < 2.0, ALPHA_MAX + 0.5, 0.1)  # the initial condition's excursion
    truth[:, T_NZ] = 1.0
    truth[400, T_NZ] = NZ_MAX + 1.0  # after capture: counted
    captured, alpha_deg, nz = envelope_after_capture(truth, ALPHA_MAX, NZ_MAX)
    assert captured == pytest.approx(2.0)
    assert alpha_deg == pytest.approx(math.degrees(0.1))
    assert nz == pytest.approx(NZ_MAX + 1.0)


# --- spin and deep stall ---------------------------------------------------------------------------------------


def test_the_phases_follow_the_measured_alpha_and_the_filtered_rotation():
    fast = spin.SPIN_RATE_RAD_S * 2.0
    assert spin.spin_phase(ALPHA_MAX + 0.1, ALPHA_MAX, fast) == spin.PHASE_SPIN
    assert spin.spin_phase(ALPHA_MAX + 0.1, ALPHA_MAX, -fast) == spin.PHASE_SPIN
    assert spin.spin_phase(ALPHA_MAX + 0.1, ALPHA_MAX, 0.0) == spin.PHASE_NOSE_DOWN  # deep stall
    assert spin.spin_phase(ALPHA_MAX - 0.1, ALPHA_MAX, fast) == spin.PHASE_RECOVER
    # Sustained: a rotation must last about SPIN_FILTER_S to count.
    value = 0.0
    for _ in range(10):  # 0.1 s of a 40 deg/s rotation about the flight path
        value = spin.filter_rotation(value, 0.0, math.radians(40.0), 0.0, 0.01)
    assert abs(value) < spin.SPIN_RATE_RAD_S
    for _ in range(200):
        value = spin.filter_rotation(value, 0.0, math.radians(40.0), 0.0, 0.01)
    assert abs(value) > spin.SPIN_RATE_RAD_S


SPIN_SPEED_M_S = 52.0  # issue 24's departure: alpha 67-82 deg, gamma -70..-81 deg, V 49-55 m/s
SPIN_GAMMA_DEG = -75.0
SPIN_ALTITUDE_M = 5000.0
SPIN_EXIT_S = 60.0  # the spin is left (alpha within the limit, rotation stopped) within this


def spin_scenario(alpha_deg: float, rotation_deg_s: float) -> str:
    """A steep spin in the vertical plane, rotating about the velocity vector at `rotation_deg_s`: erect (wings
    level) for alpha > 0, inverted (on its back, roll 180 deg) for alpha < 0. Either way theta = gamma + |alpha|,
    and at beta = 0 the rotation is p = Omega cos(alpha), r = Omega sin(alpha) (inverted, yaw and roll disagree,
    the cue the FAA's and Stowell's procedures warn about)."""
    a = math.radians(alpha_deg)
    return f"""
name = "spin"
vehicle = "full-scale"
mode = "recover"
duration_s = {SPIN_EXIT_S}
[initial]
speed_m_s = {SPIN_SPEED_M_S}
altitude_m = {SPIN_ALTITUDE_M}
alpha_deg = {alpha_deg}
roll_deg = {180.0 if alpha_deg < 0.0 else 0.0}
pitch_deg = {SPIN_GAMMA_DEG + abs(alpha_deg)}
p_deg_s = {rotation_deg_s * math.cos(a)}
r_deg_s = {rotation_deg_s * math.sin(a)}
[[segment]]
start_s = 0.0
"""


def spin_left(truth: np.ndarray) -> bool:
    """Whether |alpha| came within the limit (the spin phases' own test, erect or inverted) with the rotation about
    the flight path below SPIN_RATE_RAD_S, and stayed so for a second (the recovery's own sequence then takes over)."""
    alpha = truth[:, T_ALPHA]
    rotation = np.abs(truth[:, T_P] * np.cos(alpha) + truth[:, T_R] * np.sin(alpha))
    out = (np.abs(alpha) <= ALPHA_MAX) & (rotation <= spin.SPIN_RATE_RAD_S)
    return bool(np.any(np.convolve(out, np.ones(100), mode="valid") >= 100))


def spin_balance(alpha_deg: float, rotation_deg_s: float) -> dict:
    return spin.moment_balance(
        math.radians(alpha_deg),
        math.radians(rotation_deg_s),
        SPIN_SPEED_M_S,
        density(SPIN_ALTITUDE_M),
        load_airframe("full-scale").parameters(),
        load_aero_database().as_tuple(),
        ALPHA_MAX,
    )


# The allocator's lateral-first priority (the default ALLOC_PRIORITY) starves the nose-down of the slow spin: with the
# nose-down priority both laws leave it (ndi at 16 s, ndi-do at 20 s), but that priority cut the upsets campaign
# (`sweep upsets --runs 50 --seed 0`) from 39 to 29 (ndi) and from 45 to 29 (ndi-do) of 50, so the default stays
# and this spin under it is a finding (docs/control-laws.md, "Control allocation").
LATERAL_PRIORITY_HOLDS_THE_SPIN = pytest.mark.xfail(
    strict=True, reason="the lateral priority starves the nose-down (docs/control-laws.md, Control allocation)"
)
SPINS = [
    pytest.param(70.0, 40.0, "lateral-first", marks=LATERAL_PRIORITY_HOLDS_THE_SPIN),
    (70.0, 40.0, "nose-down"),
    (80.0, 60.0, "lateral-first"),
    (70.0, 90.0, "lateral-first"),
]


@pytest.mark.parametrize("law", ["ndi", "ndi-do"])
@pytest.mark.parametrize(("alpha_deg", "rotation_deg_s", "priority"), SPINS)
def test_a_spin_is_left_or_declared_unrecoverable_by_the_moment_balance(alpha_deg, rotation_deg_s, priority, law):
    """Either the recover mode leaves the spin, or the moment balance says why it cannot: no nose-down authority
    against the inertial pitching moment on the way down to ENV_ALPHA_MAX. The balance holds the rotation, which
    a real nose-down slows, so it is sufficient for authority, not necessary: a spin it declares unrecoverable
    may still be left, but one it calls recoverable must be."""
    balance = spin_balance(alpha_deg, rotation_deg_s)
    parameters = ParameterSet({"ALLOC_PRIORITY": PRIORITIES.index(priority)})
    scenario = parse_scenario(spin_scenario(alpha_deg, rotation_deg_s))
    result = run_scenario(scenario, law, plant="truth", parameters=parameters)
    flags = np.bitwise_or.reduce(result.telemetry[:, TL_ENVELOPE].astype(int))
    assert flags & interface.PROTECT_ALPHA  # the nose-down is the alpha limit's
    if spin_left(result.truth):
        return
    assert not balance["nose_down_authority"], (
        f"not left within {SPIN_EXIT_S:g} s although the balance gives nose-down authority: {balance}"
    )


def test_the_moment_balance_loses_nose_down_authority_at_a_fast_enough_rotation():
    """(Izz - Ixx) p r grows with the square of the rotation; the elevons' nose-down moment does not: some rate
    outweighs it, and the balance must say so."""
    slow, fast = spin_balance(70.0, 20.0), spin_balance(70.0, 90.0)
    assert slow["nose_down_authority"] and not fast["nose_down_authority"]
    assert slow["net_n_m"] < 0.0 < fast["net_n_m"]
