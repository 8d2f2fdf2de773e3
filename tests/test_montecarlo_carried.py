"""A campaign on a vehicle that carries fitted effects (``[[effect]]``, e.g. from ``--write-fitted``)."""
import pytest

import tailsitter_opt as tso
from tailsitter_opt.campaign.montecarlo import montecarlo
from tailsitter_opt.campaign.perturbations import check_carried, parse_perturb
from tailsitter_opt.model.effects_library import BatterySag, MotorLag


@pytest.fixture(scope="module")
def lagged():
    v = tso.load_vehicle()
    return v.with_effects([MotorLag(time_constant=0.03, n_rotors=v.n_rotors)])


def test_carried_lag_clashes_with_drawn_lag(lagged):
    with pytest.raises(ValueError, match=r"carries 'motor_lag' \(\[\[effect\]\] 0\).*key 'lag'.*lag=0"):
        check_carried(parse_perturb("default"), lagged)
    with pytest.raises(ValueError, match="carries 'motor_lag'"):
        montecarlo(lagged, "hover", runs=1, perturb="default", turbulence="none", wind_max=0.0)


def test_carried_lag_without_drawn_lag_is_accepted(lagged):
    check_carried(parse_perturb("lag=0"), lagged)       # no lag drawn: the carried one is flown
    check_carried(parse_perturb("none"), lagged)


def test_carried_battery_sag_names_remedy():
    v = tso.load_vehicle()
    v = v.with_effects([BatterySag(internal_resistance=0.03)])
    with pytest.raises(ValueError, match=r"carries 'battery_sag'.*key 'sag'.*--perturb none"):
        check_carried(parse_perturb("lag=0"), v)
