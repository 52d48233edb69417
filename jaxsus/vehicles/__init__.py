"""Vehicle models: `_base.py` the interface, one file per model (`quarter_car.py`,
`half_car.py`); `convoy.py` (`Convoy`, vehicles in line on the rut soil)."""

from ._base import AbstractVehicle as AbstractVehicle
from .quarter_car import (DEFAULT_TRAVEL as DEFAULT_TRAVEL, EndStop as EndStop,
                          QuarterCar as QuarterCar, Vehicle as Vehicle)
from .half_car import HalfCar as HalfCar
from .convoy import Convoy as Convoy
