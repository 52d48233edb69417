"""What the tuning experiments share: the default scenario, its held-out roads, the tuned VICs.

The default scenario is `jaxsus tune`'s (ISO C, 20 m/s, sandy loam 15 %); the
held-out roads are `jaxsus tune`'s for seed 0, so every experiment's numbers
are on the same 64 roads x 10 s as the README's held-out table.
"""

from __future__ import annotations

import json
import os

import equinox as eqx
import numpy as np

import jaxsus as js
from jaxsus.tuning import VICSpace, heldout_roads, tune

HELD_ROADS, HELD_DURATION, SEED = 64, 10.0, 0
TRAIN_ROADS, TRAIN_DURATION = 64, 10.0  # jaxsus tune's defaults


def default_model(actuator=None) -> js.Model:
    return js.Model(vehicle=js.Vehicle(), terrain=js.load_soil(js.DEFAULT_SOIL),
                    controller=js.VIC(), actuator=js.Actuator() if actuator is None else actuator)


def default_road():
    return js.iso_road(js.DEFAULT_ROAD_CLASS, js.DEFAULT_SPEED)


def heldout(model, n_roads=HELD_ROADS, duration=HELD_DURATION):
    return heldout_roads(SEED, default_road(), n_roads, js.n_steps_for(duration, model.dt),
                         model.dt)


def with_controller(model, controller):
    return eqx.tree_at(lambda m: m.controller, model, controller)


def tuned_vic(out: str, *, fixed: bool = False, actuator=None, tag: str = "") -> js.VIC:
    """The VIC `jaxsus tune` (defaults, seed 0) gives for `actuator`, cached as JSON in `out`."""
    path = os.path.join(out, f"vic_tuned{'_fixed' if fixed else ''}{tag}.json")
    if not os.path.exists(path):
        model = default_model(actuator)
        space = VICSpace.for_vic(model.controller, float(model.vehicle.m_s),
                                 fixed_impedance=fixed)
        res = tune(model, default_road(), space=space, n_roads=TRAIN_ROADS,
                   n_steps=js.n_steps_for(TRAIN_DURATION, model.dt), seed=SEED)
        os.makedirs(out, exist_ok=True)
        with open(path, "w") as fh:
            json.dump(res.vic.to_dict(), fh, indent=1)
    return js.VIC.from_json(path)


def relative(m, p) -> dict:
    """Mean per-road ratios to passive, mean |power| (W), the largest peak (m), and the
    actuator figures where the metrics have them."""
    out = {"rel_acc": float(np.mean(m.rms_body_acc / p.rms_body_acc)),
           "rel_tire": float(np.mean(m.rms_tire_defl / p.rms_tire_defl)),
           "rel_defl": float(np.mean(m.rms_susp_defl / p.rms_susp_defl)),
           "power_w": float(np.mean(m.mean_abs_power)),
           "max_peak_m": float(np.max(m.peak_susp_defl))}
    for k in ("rms_force", "saturation_fraction"):
        if hasattr(m, k):
            out[k] = float(np.mean(getattr(m, k)))
    return out
