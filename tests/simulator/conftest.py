"""Shared, session-scoped simulations: each is a few seconds of numba time once compiled
(the first run of a fresh checkout also compiles the kernel, ~20-40 s, cached afterwards)."""
import pytest

from flexid.simulator.aircraft import Aircraft, pack_parameters
from flexid.simulator.campaign import SortieSpec, simulate_sorties
from flexid.simulator.structure import DEFAULT_MODES, build_structure
from flexid.simulator.trim import linear_modes, solve_trim


class Nominal:
    def __init__(self):
        self.aircraft = Aircraft()
        self.structure = build_structure(self.aircraft, DEFAULT_MODES)
        self.params = pack_parameters(self.aircraft, self.structure.flap_lift_per_rad, flexible=True)
        self.params_rigid = pack_parameters(self.aircraft, self.structure.flap_lift_per_rad, flexible=False)


@pytest.fixture(scope="session")
def nominal():
    return Nominal()


@pytest.fixture(scope="session")
def linear_20(nominal):
    trim = solve_trim(20.0, 100.0, nominal.params, nominal.structure)
    return linear_modes(trim, nominal.params, nominal.structure)


@pytest.fixture(scope="session")
def turbulent_pair():
    """Four minutes of straight flight at 22 m/s in moderate turbulence, no maneuvers, flown
    flexible and rigid through the same gusts."""
    common = dict(duration_s=240.0, airspeed_mps=22.0, altitude_m=150.0, turbulence="moderate", seed=3, maneuvers=())
    specs = [SortieSpec("turbulent", flexible=True, **common), SortieSpec("turbulent_rigid", flexible=False, **common)]
    return simulate_sorties(specs, return_records=True)


@pytest.fixture(scope="session")
def turbulent_flight(turbulent_pair):
    sorties, records, prepared = turbulent_pair
    return sorties[0], records[0], prepared[0]


@pytest.fixture(scope="session")
def doublet_pair():
    """The same calm-air elevator doublet flown flexible and rigid."""
    common = dict(duration_s=40.0, airspeed_mps=20.0, altitude_m=120.0, turbulence="calm", seed=11,
                  maneuvers=("elevator_doublet",))
    specs = [SortieSpec("flexible", flexible=True, **common), SortieSpec("rigid", flexible=False, **common)]
    return simulate_sorties(specs, return_records=True)


@pytest.fixture(scope="session")
def short_sortie():
    spec = SortieSpec("short", 90.0, 18.0, 100.0, turbulence="light", seed=5,
                      dropouts=((20.0, 0.5), (50.0, 1.2)))
    sorties, records, prepared = simulate_sorties([spec], return_records=True)
    return sorties[0], records[0], prepared[0], spec

