"""Tuning any controller (VIC, preview law, linear feedback, skyhook, MLP policy): the
search spaces, the objectives, the gradient loop and baselines.

`VICSpace` maps any real vector inside the admissible box of the VIC's fields
(`PreviewSpace`, `SkyhookSpace`, `MLPSpace` those of the other controllers;
`default_space` picks one); `Objective` is the loss of docs/model.md section 12
(metrics relative to passive on the same roads, constraints by an augmented
Lagrangian). Both are thin layers over
`jaxsus.simulate`: the loss of a parameter vector is

    objective(simulate(model_with(space.to_vic(u, vic)), roads).metrics, passive_metrics)

and `jax.grad` of it is the tuning gradient (`tune`: Adam, fresh roads per step,
held-out roads from a separate key, checkpoints). The half car (`HalfCar`) tunes the
same way: per-corner VIC, preview and skyhook laws, the coupled law (`CoupledSpace`),
with `half_car_objective` (heave and pitch, per-corner constraints) as its default
loss. `random_search` and `cma_es`
minimise the same loss without gradients, in the same budget unit (controller
road-seconds simulated for training).
"""

from .baselines import cma_es as cma_es, random_search as random_search
from .loss import (
    CONSTRAINTS as CONSTRAINTS,
    DEFAULT_MARGIN_SE as DEFAULT_MARGIN_SE,
    DEFAULT_PENALTY as DEFAULT_PENALTY,
    DEFAULT_RATTLE as DEFAULT_RATTLE,
    HALF_CAR_WEIGHTS as HALF_CAR_WEIGHTS,
    POWER_REF_W as POWER_REF_W,
    LQObjective as LQObjective,
    Objective as Objective,
    half_car_objective as half_car_objective,
)
from .optimise import (
    HeldOut as HeldOut,
    TuneResult as TuneResult,
    batched_terms as batched_terms,
    default_objective as default_objective,
    heldout_roads as heldout_roads,
    train_roads as train_roads,
    tune as tune,
)
from .space import (
    BASE_KEYS as BASE_KEYS,
    CoupledSpace as CoupledSpace,
    GAIN_BOUNDS as GAIN_BOUNDS,
    GAIN_KEYS as GAIN_KEYS,
    MLPSpace as MLPSpace,
    ModalSpace as ModalSpace,
    PreviewSpace as PreviewSpace,
    SkyhookSpace as SkyhookSpace,
    VICSpace as VICSpace,
    default_space as default_space,
)
