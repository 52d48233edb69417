"""Controllers: one file each over a common base (`_base.py`)."""

from .._validate import JaxsusError
from ._base import (AbstractController as AbstractController,
                    AbstractMemorylessController as AbstractMemorylessController,
                    Deviation as Deviation)
from .lqr import LQR as LQR, LQRDesign as LQRDesign, lqr_design as lqr_design
from .lqr import PAPER_WEIGHTS as PAPER_WEIGHTS, rigid_state_space as rigid_state_space
from .mlp import MLP as MLP
from .passive import Passive as Passive
from .preview import DEFAULT_HORIZON
from .preview import (Preview as Preview, PreviewDesign as PreviewDesign,
                      preview_lqr as preview_lqr, wheelbase_preview as wheelbase_preview)
from .half_car_lq import (CoupledPreview as CoupledPreview,
                          CoupledPreviewDesign as CoupledPreviewDesign,
                          half_car_preview_lqr as half_car_preview_lqr,
                          half_car_state_space as half_car_state_space)
from .skyhook import DEFAULT_C_SKY as DEFAULT_C_SKY, Skyhook as Skyhook
from .vic import VIC as VIC
from .modal_vic import ModalVIC as ModalVIC, is_modal_dict as is_modal_dict

CONTROLLERS = {"passive": Passive, "lqr": LQR, "vic": VIC, "skyhook": Skyhook, "preview": Preview,
               "mlp": MLP, "wheelbase": Preview, "coupled": CoupledPreview, "modal": ModalVIC}
# the half car's: the rear's preview comes from its front; the modal VIC acts on its heave
# and pitch
HALF_CAR_ONLY = ("wheelbase", "coupled", "modal")


def make_controller(name: str, vehicle=None, *, vic: VIC | None = None,
                    lqr_weights=PAPER_WEIGHTS, skyhook_c=DEFAULT_C_SKY,
                    preview: Preview | None = None, dt: float = 1e-3,
                    mlp: MLP | None = None, modal: ModalVIC | None = None
                    ) -> AbstractController:
    """The controller called `name` (a key of `CONTROLLERS`), the one rule every command
    uses: "passive"; "lqr" designed for `vehicle` (default `Vehicle()`) with `lqr_weights`
    (q1, q2, q3); "vic" the given `vic` or the untuned default; "skyhook" with `skyhook_c`
    (N s/m); "preview" the given `preview` law or, without one, the LQ-optimal preview
    law for `lqr_weights` over 0.2 s at the period `dt` (s) (`preview_lqr`; on a
    `HalfCar` per corner, the front's from a 0.2 s sensor, the rear's over the wheelbase
    and that sensor's 0.2 s: `wheelbase_preview`). The half car's own: "wheelbase" the
    per-corner LQ laws, the rear's previewing the road between the axles (no sensor);
    "coupled" the coupled half-car LQ law with that wheelbase preview
    (`half_car_preview_lqr`); for either a given `preview` law (a `Preview`, or a
    `CoupledPreview` for "coupled") replaces the design; "modal" the modal (heave and
    pitch) VIC: the given `modal` law, or the one the per-corner `vic` (default the
    untuned `VIC()`) amounts to (`ModalVIC.from_corner_vic`); "mlp" the given `mlp`
    policy (required: a tuned one, e.g. `MLP.from_json`)."""
    if name not in CONTROLLERS:
        raise JaxsusError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
    half = vehicle is not None and vehicle.n_corners > 1
    if name in HALF_CAR_ONLY and not half:
        why = ("it acts on the body's heave and pitch" if name == "modal" else
               "its rear corner previews the road the front wheel has met")
        raise JaxsusError(f"controller {name!r} needs the half car (--vehicle half): {why}")
    if name == "modal":
        return modal if modal is not None else ModalVIC.from_corner_vic(vic, vehicle)
    if name == "wheelbase":
        if isinstance(preview, Preview):  # a tuned per-corner law
            return preview
        return wheelbase_preview(vehicle, *lqr_weights)
    if name == "coupled":
        if isinstance(preview, CoupledPreview):  # a tuned coupled law
            return preview
        return half_car_preview_lqr(vehicle, *lqr_weights).controller()
    if name == "preview" and half and preview is None:
        return wheelbase_preview(vehicle, *lqr_weights,
                                 horizon=vehicle.delay_steps * vehicle.dt + DEFAULT_HORIZON,
                                 front_horizon=DEFAULT_HORIZON)
    if name == "passive":
        return Passive()
    if name == "lqr":
        return LQR.design(vehicle, *lqr_weights)
    if name == "mlp":
        if mlp is None:
            raise JaxsusError("--controller mlp needs its parameters: --mlp-params FILE (as "
                              "written by jaxsus tune --controller mlp)")
        return mlp
    if name == "vic":
        return VIC() if vic is None else vic
    if name == "preview":
        if preview is not None:
            return preview
        return preview_lqr(vehicle, *lqr_weights, dt=dt).controller()
    return Skyhook(c_sky=skyhook_c)
