"""The search space of VIC tuning: every real vector maps inside the admissible box.

Each tuned VIC field x lives in a bounded interval [lo, hi] and is written as
x = lo + (hi - lo) sigmoid(u), u real, so an optimiser that moves u anywhere
never leaves the box (docs/model.md section 12). The base values M_base,
C_base, K_base take the VIC's own ranges M_range, C_range, K_range; the
adaptation gains take [0, GAIN_BOUNDS[key]] (a jaxsus choice: ten times the
untuned default, the gains' sign fixed as the paper's laws write them).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import JaxsusError
from ..controllers import VIC
from ..controllers.vic import DEFAULT_M_MAX

BASE_KEYS = ("M_base", "C_base", "K_base")
GAIN_KEYS = ("alpha", "beta", "gamma", "lambda", "epsilon")
_FIELD = {"lambda": "lambda_"}  # VIC field names where a JSON key is a Python keyword

# Upper bounds of the adaptation gains (SI, docs/model.md section 4): 10x the defaults.
GAIN_BOUNDS = {"alpha": 1e6, "beta": 600.0, "gamma": 2e5, "lambda": 1e6, "epsilon": 3000.0}
REF_BOUNDS = {"delta_ref": (0.0, 0.05), "a_ref": (0.0, 10.0)}  # m, m/s^2
# Keep iterates strictly inside: the sigmoid never reaches 0 or 1, and neither does
# from_vic's inverse for a value on a bound.
_EDGE = 1e-6


def _field(key: str) -> str:
    return _FIELD.get(key, key)


class VICSpace(eqx.Module):
    """Which VIC fields are tuned, within which bounds (static configuration).

    **Fields:**
    - `keys`: tuned keys (JSON names, e.g. "M_base", "lambda").
    - `lo`, `hi`: their bounds, SI, tuples of floats.
    """

    keys: tuple[str, ...] = eqx.field(static=True)
    lo: tuple[float, ...] = eqx.field(static=True)
    hi: tuple[float, ...] = eqx.field(static=True)

    @classmethod
    def for_vic(cls, vic: VIC, m_s: float, *, fixed_impedance: bool = False,
                refs: bool = False) -> "VICSpace":
        """The default space around `vic` for body mass `m_s` (kg): bases in the VIC's
        ranges, gains in [0, GAIN_BOUNDS]; `fixed_impedance` tunes the bases only (the
        gains are then set to 0 by `to_vic`); `refs` adds delta_ref and a_ref."""
        M_lo, M_hi = (float(m_s), DEFAULT_M_MAX) if vic.M_range is None else (
            float(vic.M_range[0]), float(vic.M_range[1]))
        bounds = {"M_base": (M_lo, M_hi),
                  "C_base": tuple(float(x) for x in np.asarray(vic.C_range)),
                  "K_base": tuple(float(x) for x in np.asarray(vic.K_range))}
        if not fixed_impedance:
            bounds.update({k: (0.0, GAIN_BOUNDS[k]) for k in GAIN_KEYS})
            if refs:
                bounds.update(REF_BOUNDS)
        for k, (lo, hi) in bounds.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise JaxsusError(f"tuning bounds of {k} must be finite with lo < hi, got "
                                  f"[{lo:g}, {hi:g}] (set the VIC's range to a non-empty interval)")
        return cls(keys=tuple(bounds), lo=tuple(b[0] for b in bounds.values()),
                   hi=tuple(b[1] for b in bounds.values()))

    @property
    def fixed_impedance(self) -> bool:
        return not any(k in self.keys for k in GAIN_KEYS)

    @property
    def size(self) -> int:
        return len(self.keys)

    def values(self, u) -> jax.Array:
        """Field values (SI) for unconstrained `u` (shape `(size,)`): strictly inside the box."""
        lo, hi = jnp.asarray(self.lo), jnp.asarray(self.hi)
        s = jax.nn.sigmoid(jnp.asarray(u))
        return lo + (hi - lo) * (_EDGE + (1.0 - 2.0 * _EDGE) * s)

    def to_vic(self, u, template: VIC) -> VIC:
        """`template` with the tuned fields set from `u` (and, for a fixed impedance, every
        adaptation gain 0). Differentiable in `u`."""
        x = self.values(u)
        names = [_field(k) for k in self.keys]
        vals = [x[i] for i in range(self.size)]
        if self.fixed_impedance:
            names += [_field(k) for k in GAIN_KEYS]
            vals += [jnp.zeros((), x.dtype)] * len(GAIN_KEYS)
        return eqx.tree_at(lambda v: tuple(getattr(v, n) for n in names), template, tuple(vals))

    def from_vic(self, vic: VIC) -> np.ndarray:
        """The `u` whose `to_vic` reproduces `vic`'s tuned fields (values on or past a bound
        are moved just inside it)."""
        return self.from_values([float(getattr(vic, _field(k))) for k in self.keys])

    def from_values(self, x) -> np.ndarray:
        """The `u` whose `values` are `x` (SI, shape `(size,)`; values on or past a bound are
        moved just inside it)."""
        x = np.asarray(x, np.float64)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        s = (np.clip((x - lo) / (hi - lo), 0.0, 1.0) - _EDGE) / (1.0 - 2.0 * _EDGE)
        s = np.clip(s, _EDGE, 1.0 - _EDGE)
        return np.log(s) - np.log1p(-s)
