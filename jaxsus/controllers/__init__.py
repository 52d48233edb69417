"""Controllers: one file each over a common base (`_base.py`)."""

from ._base import AbstractController as AbstractController, Deviation as Deviation
from .lqr import LQR as LQR, LQRDesign as LQRDesign, lqr_design as lqr_design
from .lqr import PAPER_WEIGHTS as PAPER_WEIGHTS, rigid_state_space as rigid_state_space
from .passive import Passive as Passive
from .skyhook import DEFAULT_C_SKY as DEFAULT_C_SKY, Skyhook as Skyhook
from .vic import VIC as VIC

CONTROLLERS = {"passive": Passive, "lqr": LQR, "vic": VIC, "skyhook": Skyhook}
