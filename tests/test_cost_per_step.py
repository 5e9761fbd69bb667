"""Issue 25's cost per step: what was taken out of the hot paths leaves every result as it was.

Each saving here either remembers a value that was computed again with the same inputs (so the result is the
very same array) or computes the same quantity another way (so it agrees to round-off); docs/model.md, "Cost per
step", gives the figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from flight_model.aero.aero_database import active_tables, load_aero_database
from flight_model.aero.lateral_tolerances import DERIVATIVES, perturbed_tables, shipped_bands
from ndido_sim.studies import reproduce
from sitl_plant import turbulence


def test_remembered_dryden_discretisation_gives_the_same_wind_bit_for_bit():
    turbulence._DISCRETISED.clear()
    fresh = turbulence.dryden_wind(5.0, 0.01, 200.0, 3000.0, 1.7, seed=3)
    assert turbulence._DISCRETISED, "the discretisation was not remembered"
    for intensity, seed in ((1.7, 3), (0.4, 9)):  # the second intensity reuses the first one's matrices
        remembered = turbulence.dryden_wind(5.0, 0.01, 200.0, 3000.0, intensity, seed=seed)
        turbulence._DISCRETISED.clear()
        again = turbulence.dryden_wind(5.0, 0.01, 200.0, 3000.0, intensity, seed=seed)
        assert np.array_equal(remembered, again)
    assert np.array_equal(fresh, turbulence.dryden_wind(5.0, 0.01, 200.0, 3000.0, 1.7, seed=3))


def test_remembered_discretisation_is_read_only_and_keyed_by_the_period():
    a, b, _ = turbulence._shaping_filter(1.0, 533.0, 200.0, second_order=True)
    ad, _, _ = turbulence._discretise(a, b, 0.01)
    with pytest.raises(ValueError):
        ad[0, 0] = 0.0  # shared by every later caller: never changed in place
    assert not np.array_equal(ad, turbulence._discretise(a, b, 0.02)[0])


@pytest.mark.parametrize("u", [-1.0, -0.3, 0.6, 1.0])
def test_perturbed_tables_active_is_that_of_its_own_arrays(u):
    tables = perturbed_tables(load_aero_database(), shipped_bands(), {name: u for name in DERIVATIVES})
    assert np.array_equal(tables.active, active_tables(tables.control, tables.damping))


def test_reproduce_flies_every_section_once():
    # The sections whose flights are tasks of their own, fed to the pool by reproduce's threads.
    pool_sections = {
        "Monte Carlo",
        "tunnel test",
        "aero-moment sweeps",
        "attribution",
        "trajectory steps and upsets",
        "seven laws",
    }
    assert set(reproduce.SERIAL_SECTIONS) | pool_sections == set(reproduce.SECTION_ORDER)
    assert not set(reproduce.SERIAL_SECTIONS) & pool_sections
    assert reproduce.SECTION_ORDER[4] == "Monte Carlo"  # reproduce() moves the fifth section before the last
