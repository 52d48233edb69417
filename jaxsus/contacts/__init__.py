"""Tire-soil contact strategies: one file each over a common base (`_base.py`).

`ExactContact` (default) solves the algebraic loop exactly, `UnitDelayContact`
is the paper's ECU shortcut, `RigidContact` is used on `Rigid()` ground, `RutContact`
on a `RutTerrain` (the soil with memory, sub-stepped).
"""

from .._soil import Rigid
from ._base import (
    AbstractContact as AbstractContact,
    AbstractSoilContact as AbstractSoilContact,
    AbstractSubsteppedContact as AbstractSubsteppedContact,
    static_sinkage as static_sinkage,
    static_soil_stiffness as static_soil_stiffness,
)
from .exact import (
    ExactContact as ExactContact,
    Predictor as Predictor,
    soft_contact as soft_contact,
)
from .rigid import RigidContact as RigidContact, rigid_contact as rigid_contact
from .rut import RutContact as RutContact, SoilSignals as SoilSignals
from .unit_delay import (
    UnitDelayContact as UnitDelayContact,
    unit_delay_contact as unit_delay_contact,
    warn_if_unit_delay_diverges as warn_if_unit_delay_diverges,
)

#: `Model(contact=...)` names -> strategies (on `Rigid()` ground both act as `RigidContact`).
CONTACTS = {"exact": ExactContact, "unit_delay": UnitDelayContact}
CONTACT_MODES = tuple(CONTACTS)


def contact(q, tire, terrain, z_guess=None):
    """`(W, z_0)` for either terrain (`Rigid()` or a `Soil`), the exact solve on soil."""
    if isinstance(terrain, Rigid):
        return rigid_contact(q, tire)
    return soft_contact(q, tire, terrain, z_guess)
