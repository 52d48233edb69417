"""Gain tuning of the VIC and the preview law: the search spaces, the objectives, the
gradient loop and baselines.

`VICSpace` maps any real vector inside the admissible box of the VIC's fields;
`Objective` is the loss of docs/model.md section 12 (metrics relative to
passive on the same roads, constraint penalties). Both are thin layers over
`jaxsus.simulate`: the loss of a parameter vector is

    objective(simulate(model_with(space.to_vic(u, vic)), roads).metrics, passive_metrics)

and `jax.grad` of it is the tuning gradient (`tune`: Adam, fresh roads per step,
held-out roads from a separate key, checkpoints). `random_search` and `cma_es`
minimise the same loss without gradients, in the same budget unit (controller
road-seconds simulated for training).
"""

from .baselines import cma_es as cma_es, random_search as random_search
from .loss import (
    DEFAULT_PENALTY as DEFAULT_PENALTY,
    DEFAULT_RATTLE as DEFAULT_RATTLE,
    POWER_REF_W as POWER_REF_W,
    LQObjective as LQObjective,
    Objective as Objective,
)
from .optimise import (
    HeldOut as HeldOut,
    TuneResult as TuneResult,
    batched_terms as batched_terms,
    heldout_roads as heldout_roads,
    train_roads as train_roads,
    tune as tune,
)
from .space import (
    BASE_KEYS as BASE_KEYS,
    GAIN_BOUNDS as GAIN_BOUNDS,
    GAIN_KEYS as GAIN_KEYS,
    PreviewSpace as PreviewSpace,
    VICSpace as VICSpace,
)
