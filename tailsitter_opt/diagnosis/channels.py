"""The residual channels of the diagnosis and the flight regimes (leaf constants).

A channel is one component of the equation-error residual expressed as a physical force or
moment: ``F_x, F_y, F_z`` [N] body-axis force, ``M_x, M_y, M_z`` [N m] body-axis moment, and
``Q_1 .. Q_n`` [N m] the unexplained torque on each of the vehicle's ``n`` rotors.

>>> channels_for(2)
['F_x', 'F_y', 'F_z', 'M_x', 'M_y', 'M_z', 'Q_1', 'Q_2']
"""
from __future__ import annotations

__all__ = ["CHANNELS", "CHANNEL_UNITS", "REGIMES", "channels_for", "channel_units", "rotor_channel"]

_RIGID = ("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")
_RIGID_UNITS = {"F_x": "N", "F_y": "N", "F_z": "N", "M_x": "N m", "M_y": "N m", "M_z": "N m"}

#: the flight regimes the gap is broken down by (from the pitch angle; see ``DiagnosisSettings``)
REGIMES = ("hover", "transition", "cruise")


def rotor_channel(i: int) -> str:
    """Name of the torque channel of rotor ``i`` (1-based)."""
    return f"Q_{i}"


def channels_for(n_rotors: int) -> list:
    """The residual channels of a vehicle with ``n_rotors`` rotors, in residual-column order."""
    return list(_RIGID) + [rotor_channel(i + 1) for i in range(int(n_rotors))]


def channel_units(n_rotors: int) -> dict:
    """Unit of every channel of :func:`channels_for` ``(n_rotors)``."""
    return {**_RIGID_UNITS, **{rotor_channel(i + 1): "N m" for i in range(int(n_rotors))}}


#: the channels of the built-in (four-rotor) vehicle; a diagnosis uses ``channels_for(n_rotors)``
CHANNELS = channels_for(4)
#: units of :data:`CHANNELS`
CHANNEL_UNITS = channel_units(4)
