"""Performance metrics (docs/model.md section 6).

Per road, over periods k = 0..N-1 sampled at the start of each period:
rms_body_acc (m/s^2), rms_susp_defl (m), peak_susp_defl (m), rms_tire_defl (m,
dynamic: (W - W_s)/k_t), mean_abs_power (W, mean |F (v_s - v_u)|) and
mean_pos_power (W, mean max(F (v_s - v_u), 0)).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

METRIC_NAMES = ("rms_body_acc", "rms_susp_defl", "peak_susp_defl", "rms_tire_defl",
                "mean_abs_power", "mean_pos_power")
METRIC_UNITS = {"rms_body_acc": "m/s^2", "rms_susp_defl": "m", "peak_susp_defl": "m",
                "rms_tire_defl": "m", "mean_abs_power": "W", "mean_pos_power": "W"}


class Sums(NamedTuple):
    """Running sums over periods; the scan carries these, not the time history."""

    acc2: Array
    defl2: Array
    defl_max: Array
    tire2: Array
    p_abs: Array
    p_pos: Array

    @classmethod
    def zeros(cls, dtype):
        z = jnp.zeros((), dtype)
        return cls(z, z, z, z, z, z)

    def add(self, a_s, defl, tire_defl, power, weight=1.0):
        """Add one period (weight 0 masks a padded period)."""
        w = weight
        return Sums(
            self.acc2 + w * a_s**2,
            self.defl2 + w * defl**2,
            jnp.maximum(self.defl_max, w * jnp.abs(defl)),
            self.tire2 + w * tire_defl**2,
            self.p_abs + w * jnp.abs(power),
            self.p_pos + w * jnp.maximum(power, 0.0),
        )


class Metrics(eqx.Module):
    """The six metrics of docs/model.md section 6 (arrays: one value per road when batched)."""

    rms_body_acc: Float[Array, "..."]
    rms_susp_defl: Float[Array, "..."]
    peak_susp_defl: Float[Array, "..."]
    rms_tire_defl: Float[Array, "..."]
    mean_abs_power: Float[Array, "..."]
    mean_pos_power: Float[Array, "..."]

    @classmethod
    def from_sums(cls, s: Sums, n_periods) -> "Metrics":
        n = n_periods
        # sqrt has an infinite slope at 0 (a flat road): guard it so grads stay finite.
        def rms(x):
            zero = x == 0  # NaN/inf must pass through, not be masked to 0
            return jnp.where(zero, 0.0, jnp.sqrt(jnp.where(zero, 1.0, x) / n))

        return cls(rms(s.acc2), rms(s.defl2), s.defl_max, rms(s.tire2), s.p_abs / n, s.p_pos / n)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in METRIC_NAMES}

    def relative_to(self, reference: "Metrics") -> "Metrics":
        """Ratios to a reference run on the same roads (e.g. passive), dimensionless."""
        return Metrics(*(getattr(self, k) / getattr(reference, k) for k in METRIC_NAMES))

    def mean(self) -> "Metrics":
        """Average over the road axis."""
        return Metrics(*(jnp.mean(getattr(self, k)) for k in METRIC_NAMES))

    def all_finite(self) -> Array:
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(getattr(self, k))) for k in METRIC_NAMES]))
