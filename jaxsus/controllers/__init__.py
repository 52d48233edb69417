"""Controllers: one file each over a common base (`_base.py`)."""

from .._validate import JaxsusError
from ._base import (AbstractController as AbstractController,
                    AbstractMemorylessController as AbstractMemorylessController,
                    Deviation as Deviation)
from .lqr import LQR as LQR, LQRDesign as LQRDesign, lqr_design as lqr_design
from .lqr import PAPER_WEIGHTS as PAPER_WEIGHTS, rigid_state_space as rigid_state_space
from .passive import Passive as Passive
from .preview import (Preview as Preview, PreviewDesign as PreviewDesign,
                      preview_lqr as preview_lqr, wheelbase_preview as wheelbase_preview)
from .skyhook import DEFAULT_C_SKY as DEFAULT_C_SKY, Skyhook as Skyhook
from .vic import VIC as VIC

CONTROLLERS = {"passive": Passive, "lqr": LQR, "vic": VIC, "skyhook": Skyhook, "preview": Preview}


def make_controller(name: str, vehicle=None, *, vic: VIC | None = None,
                    lqr_weights=PAPER_WEIGHTS, skyhook_c=DEFAULT_C_SKY,
                    preview: Preview | None = None, dt: float = 1e-3) -> AbstractController:
    """The controller called `name` (a key of `CONTROLLERS`), the one rule every command
    uses: "passive"; "lqr" designed for `vehicle` (default `Vehicle()`) with `lqr_weights`
    (q1, q2, q3); "vic" the given `vic` or the untuned default; "skyhook" with `skyhook_c`
    (N s/m); "preview" the given `preview` law or, without one, the LQ-optimal preview
    law for `lqr_weights` over 0.2 s at the period `dt` (s) (`preview_lqr`)."""
    if name not in CONTROLLERS:
        raise JaxsusError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    if name == "passive":
        return Passive()
    if name == "lqr":
        return LQR.design(vehicle, *lqr_weights)
    if name == "vic":
        return VIC() if vic is None else vic
    if name == "preview":
        if preview is not None:
            return preview
        return preview_lqr(vehicle, *lqr_weights, dt=dt).controller()
    return Skyhook(c_sky=skyhook_c)
