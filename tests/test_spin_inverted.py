"""Issue 24 item 6 for the inverted spin (alpha -50 to -85 deg): detected, and recovered or declared unrecoverable.

The aero database is odd in alpha, so the inverted spin mirrors the erect one: the recovery toward alpha = 0 is a
positive (nose-up, stick aft) pitching moment in body axes, and the inertial (Izz - Ixx) p r has the sign of alpha,
pro-spin in both (docs/control-laws.md, "Spin recovery", the inverted spin).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_closed_loop_protection import SPIN_EXIT_S, spin_balance, spin_left, spin_scenario

from autopilot.law import interface, spin
from autopilot.law.interface import TL_ENVELOPE, TL_THRUST_C
from autopilot.law.parameters import ParameterSet
from autopilot.scenario import parse_scenario
from flight_model.airframe import P_THRUST_MIN, load_airframe
from ndido_sim.run import run_scenario

PARAMS = ParameterSet()
PRIORITIES = PARAMS.spec("ALLOC_PRIORITY").values
ALPHA_MAX = PARAMS.get("ENV_ALPHA_MAX")
AIRFRAME = load_airframe("full-scale")


def test_an_inverted_spin_is_detected_from_its_sustained_rotation():
    a, omega = math.radians(-60.0), math.radians(40.0)
    p, r = omega * math.cos(a), omega * math.sin(a)
    assert p * r < 0.0  # inverted: roll and yaw rates of opposite sign, one rotation about the velocity vector
    filtered = 0.0
    for _ in range(300):  # 3 s of it through the 1 s low-pass
        filtered = spin.filter_rotation(filtered, a, p, r, 0.01)
    assert filtered == pytest.approx(omega, rel=0.06)
    assert spin.spin_phase(a, ALPHA_MAX, filtered) == spin.PHASE_SPIN
    assert spin.spin_phase(a, ALPHA_MAX, 0.0) == spin.PHASE_NOSE_DOWN  # the inverted deep stall
    assert spin.spin_phase(-ALPHA_MAX + 0.05, ALPHA_MAX, filtered) == spin.PHASE_RECOVER


def test_the_inverted_recovery_deflection_pitches_toward_alpha_zero():
    """Inverted, toward alpha = 0 is M > 0: the surfaces at their limits that way give a positive pitching moment,
    the erect ones a negative one, at the mirrored alpha."""
    inverted, erect = spin_balance(-60.0, 0.0), spin_balance(60.0, 0.0)
    assert inverted["pitching_moment_recovery_n_m"] > 0.0 > erect["pitching_moment_recovery_n_m"]
    assert inverted["worst_alpha_deg"] < -ALPHA_MAX * 180.0 / math.pi  # the path checked is on the inverted side


@pytest.mark.parametrize("rotation_deg_s", [20.0, 40.0, 80.0])
def test_the_inverted_balance_mirrors_the_erect_one(rotation_deg_s):
    """The database is odd in alpha and (Izz - Ixx) Omega^2 sin(alpha) cos(alpha) is odd too: the authority against
    the spin is the same figure, so the rotation above which there is none is the same erect and inverted."""
    inverted, erect = spin_balance(-70.0, rotation_deg_s), spin_balance(70.0, rotation_deg_s)
    assert inverted["net_against_recovery_n_m"] == pytest.approx(erect["net_against_recovery_n_m"], rel=1e-6)
    assert inverted["inertial_pitching_moment_n_m"] < 0.0 < erect["inertial_pitching_moment_n_m"]
    assert inverted["nose_down_authority"] == erect["nose_down_authority"]
    assert inverted["nose_down_authority"] == (rotation_deg_s < 53.0)  # 52 m/s, 5000 m: lost above 53 deg/s


# The lateral-first allocation (the default) spends the saturating elevons on a roll and yaw demand they cannot meet
# past the limit and starves the pitch toward alpha = 0: the rotation grows from 40 to 110 deg/s in 50 s, as the erect
# slow spin's does (test_closed_loop_protection). The nose-down priority leaves it, but costs the upsets campaign
# (docs/control-laws.md, "Spin recovery", the inverted spin), so the default stays.
LATERAL_FIRST_HOLDS_IT = pytest.mark.xfail(strict=True, reason="lateral-first starves the pitch toward alpha = 0")
INVERTED_SPINS = [
    pytest.param("ndi-do", "lateral-first", -60.0, 40.0, marks=LATERAL_FIRST_HOLDS_IT),
    ("ndi", "nose-down", -60.0, 40.0),
    ("ndi-do", "nose-down", -60.0, 40.0),
    ("ndi", "lateral-first", -80.0, 60.0),  # past the balance's 53 deg/s: left, or declared unrecoverable
    ("ndi-do", "lateral-first", -80.0, 60.0),
]


@pytest.mark.parametrize(("law", "priority", "alpha_deg", "rotation_deg_s"), INVERTED_SPINS)
def test_an_inverted_spin_is_flown_by_the_spin_phases_and_left_or_declared_unrecoverable(
    law, priority, alpha_deg, rotation_deg_s
):
    """From an inverted spin the recover mode enters the spin phase (idle thrust, the alpha limit's bound toward
    alpha = 0 flagged) and leaves the spin within SPIN_EXIT_S, or the balance says it cannot (alpha -60 deg at 40 deg/s:
    recoverable; -80 deg at 60 deg/s: not)."""
    verdict = spin_balance(alpha_deg, rotation_deg_s)
    parameters = ParameterSet({"ALLOC_PRIORITY": PRIORITIES.index(priority)})
    scenario = parse_scenario(spin_scenario(alpha_deg, rotation_deg_s))
    result = run_scenario(scenario, law, plant="truth", parameters=parameters)
    # PHASE_SPIN's idle thrust, once the 1 s low-pass has the rotation past SPIN_RATE_RAD_S (0.3 s at 40 deg/s)
    assert np.any(result.telemetry[:200, TL_THRUST_C] == AIRFRAME.parameters()[P_THRUST_MIN])
    flags = np.bitwise_or.reduce(result.telemetry[:200, TL_ENVELOPE].astype(int))
    assert flags & interface.PROTECT_ALPHA  # q_c >= q_hold + bw (-alpha_max - alpha): the push toward alpha = 0
    if spin_left(result.truth):
        return
    assert not verdict["nose_down_authority"], (
        f"not left within {SPIN_EXIT_S:g} s, the balance gives authority: {verdict}"
    )
