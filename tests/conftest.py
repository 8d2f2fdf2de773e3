"""Shared fixtures: the default vehicle and its nominal model, built once per test session."""
import pytest

import tailsitter_opt as tso


@pytest.fixture(scope="session")
def veh():
    """The built-in default vehicle (the reference paper's)."""
    return tso.load_vehicle()


@pytest.fixture(scope="session")
def model(veh):
    """``tso.Model(veh)`` without effects."""
    return tso.Model(veh)
