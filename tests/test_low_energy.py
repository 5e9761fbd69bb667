"""Issue 24, low-energy guided flight: the allocation's lateral null space and the stall-margin load factor.

The +20 deg climb with a 90 deg course change from 120 m/s (the trajectory-steps campaign's step) is flown on the
design plant, where the law's model is exact: what is left is the law's own behaviour (docs/control-laws.md,
"Outer loop" > "Low energy (issue 24)").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.law.envelope_protection import stall_margin_load_factor, stall_speed
from autopilot.law.parameters import ParameterSet
from autopilot.tracking_metrics import T_BETA, T_NZ, T_P, T_R, T_SPEED, T_TIME
from flight_model.aero.aero_database import load_aero_database
from flight_model.airframe import load_airframe
from flight_model.atmosphere import density
from ndido_sim.run import run_scenario
from ndido_sim.studies.trajectory_campaign import STEP_ALTITUDE_M, step_scenario

PAIRS = ((0, 1), (2, 3), (4, 5))  # left/right: inner elevons, outer elevons, tip rudders


@pytest.fixture(scope="module")
def climbing_turn():
    """The step (120 m/s, dV 0, dgamma +20 deg, dchi 90 deg) under ndi-do on the design plant."""
    return run_scenario(step_scenario(120.0, 0.0, 20.0, 90.0), "ndi-do", plant="design")


def test_stall_margin_load_factor_is_the_speed_ratio_squared() -> None:
    assert stall_margin_load_factor(136.0, 68.0) == pytest.approx(4.0)
    assert stall_margin_load_factor(34.0, 68.0) == pytest.approx(0.25)  # below V_min: under 1 g, the path bends down
    assert math.isinf(stall_margin_load_factor(120.0, 0.0))  # no floor (speed protection lifted): no limit


def test_climbing_turn_leaves_no_antisymmetric_surface_pattern(climbing_turn) -> None:
    """After the turn, wings level at zero rates, each left/right pair is symmetric: on main the lateral null space
    had drifted to inner elevons -14/+11 deg and outer elevons +12/-1 deg, and the tip rudders to -2/+2 deg."""
    r = climbing_turn
    assert not r.diverged
    t = r.truth[: r.periods, T_TIME]
    settled = (t > 16.0) & (t < 21.0)  # rolled out by 14 s; the climb ends at 22 s
    rows = r.truth[: r.periods][settled]
    assert np.max(np.abs(rows[:, [T_P, T_R]])) < math.radians(1.0)  # wings level, not turning
    surfaces = r.commands[: r.periods, :6][settled]
    for left, right in PAIRS:
        differential = np.max(np.abs(surfaces[:, left] - surfaces[:, right]))
        assert differential < math.radians(1.0), f"pair {left},{right}: {math.degrees(differential):.1f} deg apart"


def test_climbing_turn_holds_the_stall_margin_and_sideslip(climbing_turn) -> None:
    """The measured load factor stays within (V / V_min)^2 (+0.2 g for the lag of the loops), beta within 2 deg."""
    r = climbing_turn
    airframe = load_airframe("full-scale")
    params = ParameterSet()
    rho = density(STEP_ALTITUDE_M)
    u_trim = r.commands[0, :6]
    v_min = params.get("ENV_VS_FACTOR") * stall_speed(
        rho, u_trim, airframe.parameters(), load_aero_database().as_tuple(), np.zeros(6)
    )
    rows = r.truth[: r.periods]
    allowed = np.minimum((rows[:, T_SPEED] / v_min) ** 2, params.get("ENV_NZ_MAX"))
    assert np.max(rows[:, T_NZ] - allowed) < 0.2
    assert np.max(np.abs(rows[:, T_BETA])) < math.radians(2.0)
