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
from ..controllers import VIC, Preview
from ..controllers.vic import DEFAULT_M_MAX

BASE_KEYS = ("M_base", "C_base", "K_base")
GAIN_KEYS = ("alpha", "beta", "gamma", "lambda", "epsilon")
_FIELD = {"lambda": "lambda_"}  # VIC field names where a JSON key is a Python keyword

# Upper bounds of the adaptation gains (SI, docs/model.md section 4): 10x the defaults.
GAIN_BOUNDS = {"alpha": 1e6, "beta": 600.0, "gamma": 2e5, "lambda": 1e6, "epsilon": 3000.0}
REF_BOUNDS = {"delta_ref": (0.0, 0.05), "a_ref": (0.0, 10.0)}  # m, m/s^2
F_REF_BOUNDS = (0.01, 5.0)  # Hz: the tracked reference's corner (a jaxsus choice)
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
        if vic.reference == "tracked":  # the tracked reference's corner is tuned too
            bounds["f_ref"] = F_REF_BOUNDS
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
        return _box_values(self.lo, self.hi, u)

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

    # The interface every tuning space has (`tune`, the baselines): a controller from a
    # vector and back.
    def to_controller(self, u, template: VIC) -> VIC:
        return self.to_vic(u, template)

    def from_controller(self, vic: VIC) -> np.ndarray:
        return self.from_vic(vic)

    def from_vic(self, vic: VIC) -> np.ndarray:
        """The `u` whose `to_vic` reproduces `vic`'s tuned fields (values on or past a bound
        are moved just inside it)."""
        return self.from_values([float(getattr(vic, _field(k))) for k in self.keys])

    def from_values(self, x) -> np.ndarray:
        """The `u` whose `values` are `x` (SI, shape `(size,)`; values on or past a bound are
        moved just inside it)."""
        return _box_inverse(self.lo, self.hi, x)


def _box_values(lo, hi, u) -> jax.Array:
    """lo + (hi - lo) sigmoid(u), kept strictly inside the box."""
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)
    s = jax.nn.sigmoid(jnp.asarray(u))
    return lo + (hi - lo) * (_EDGE + (1.0 - 2.0 * _EDGE) * s)


def _box_inverse(lo, hi, x) -> np.ndarray:
    """The u of `_box_values` for x (values on or past a bound moved just inside it)."""
    x = np.asarray(x, np.float64)
    lo, hi = np.asarray(lo), np.asarray(hi)
    s = (np.clip((x - lo) / (hi - lo), 0.0, 1.0) - _EDGE) / (1.0 - 2.0 * _EDGE)
    s = np.clip(s, _EDGE, 1.0 - _EDGE)
    return np.log(s) - np.log1p(-s)


class PreviewSpace(eqx.Module):
    """The search space of a `Preview` law: all 4 + N gains, unbounded, each scaled.

    K = `scale_K` * u[:4] and K_j = `scale_preview` * u[4:] (SI): the scales make one
    unit of u a comparable change in every gain, so one learning rate serves them all
    (default: the start's own state gains, and 1000 N/m per preview sample).
    """

    n: int = eqx.field(static=True)
    scale_K: tuple[float, ...] = eqx.field(static=True)
    scale_preview: float = eqx.field(static=True, default=1000.0)

    @classmethod
    def for_preview(cls, ctrl: Preview, scale_K=None, scale_preview: float = 1000.0
                    ) -> "PreviewSpace":
        """The space of `ctrl`'s gains; `scale_K` default: |K| of `ctrl` itself (N/m, N s/m,
        N/m, N s/m; where an entry is 0, that of the paper-weight LQR), so the start is
        u = +-1 there and a learning rate is a relative change of each gain."""
        if scale_K is None:
            from ..controllers import LQR

            own = np.abs(np.asarray(ctrl.K, np.float64))
            scale_K = np.where(own > 0, own, np.abs(np.asarray(LQR.design().K, np.float64)))
        scale_K = tuple(float(x) for x in np.asarray(scale_K, np.float64))
        if len(scale_K) != 4 or not all(math.isfinite(x) and x > 0 for x in scale_K):
            raise JaxsusError(f"scale_K must be 4 numbers > 0, got {scale_K}")
        if not (math.isfinite(scale_preview) and scale_preview > 0):
            raise JaxsusError(f"scale_preview must be > 0 N/m, got {scale_preview}")
        return cls(n=ctrl.preview_steps, scale_K=scale_K, scale_preview=float(scale_preview))

    @property
    def size(self) -> int:
        return 4 + self.n

    def to_controller(self, u, template: Preview) -> Preview:
        u = jnp.asarray(u)
        K = jnp.asarray(self.scale_K, u.dtype) * u[:4]
        return eqx.tree_at(lambda c: (c.K, c.K_preview), template,
                           (K, self.scale_preview * u[4:]))

    def from_controller(self, ctrl: Preview) -> np.ndarray:
        if ctrl.preview_steps != self.n:
            raise JaxsusError(f"the Preview law has {ctrl.preview_steps} preview gains, the "
                              f"space {self.n}")
        return np.concatenate([np.asarray(ctrl.K, np.float64) / np.asarray(self.scale_K),
                               np.asarray(ctrl.K_preview, np.float64) / self.scale_preview])


SKYHOOK_BOUNDS = (0.0, 20000.0)  # N s/m: c_sky, up to about 2.4 x critical for the body mode


class SkyhookSpace(eqx.Module):
    """The search space of a `Skyhook` law: c_sky in [lo, hi] N s/m (default
    `SKYHOOK_BOUNDS`), written c_sky = lo + (hi - lo) sigmoid(u) as `VICSpace` writes its
    fields (static configuration)."""

    keys: tuple[str, ...] = eqx.field(static=True, default=("c_sky",))
    lo: tuple[float, ...] = eqx.field(static=True, default=(SKYHOOK_BOUNDS[0],))
    hi: tuple[float, ...] = eqx.field(static=True, default=(SKYHOOK_BOUNDS[1],))

    def __check_init__(self):
        if not (self.keys == ("c_sky",) and len(self.lo) == len(self.hi) == 1
                and math.isfinite(self.lo[0]) and math.isfinite(self.hi[0])
                and 0.0 <= self.lo[0] < self.hi[0]):
            raise JaxsusError(f"skyhook tuning bounds must be 0 <= lo < hi N s/m, got "
                              f"[{self.lo}, {self.hi}]")

    @property
    def size(self) -> int:
        """1: c_sky."""
        return 1

    def values(self, u) -> jax.Array:
        """c_sky (N s/m) for unconstrained `u` (shape (1,)): strictly inside the box."""
        return _box_values(self.lo, self.hi, u)

    def from_values(self, x) -> np.ndarray:
        """The `u` whose `values` are `x` (N s/m, shape (1,))."""
        return _box_inverse(self.lo, self.hi, x)

    def to_controller(self, u, template):
        """`template` (a `Skyhook`) with c_sky from `u`."""
        return eqx.tree_at(lambda c: c.c_sky, template, self.values(u)[0])

    def from_controller(self, ctrl) -> np.ndarray:
        """The `u` of `ctrl`'s c_sky."""
        return self.from_values([float(ctrl.c_sky)])


class MLPSpace(eqx.Module):
    """The search space of an `MLP` policy: every weight and bias (its linear part and its
    layers), unbounded, flattened in pytree order and divided by `scale` (default 0.01), so
    that one unit of u is a small change of a weight (the inputs are scaled to order one,
    the MLP's weights are of order 1 / sqrt(width)) and one learning rate serves all."""

    size: int = eqx.field(static=True)
    scale: float = eqx.field(static=True, default=0.01)

    @classmethod
    def for_mlp(cls, ctrl, scale: float = 0.01) -> "MLPSpace":
        """The space of `ctrl`'s parameters."""
        if not (math.isfinite(scale) and scale > 0):
            raise JaxsusError(f"scale must be > 0, got {scale}")
        flat, _ = _ravel(ctrl)
        return cls(size=int(flat.shape[0]), scale=float(scale))

    def to_controller(self, u, template):
        """`template` with its parameters set from `u` (shape (size,)). Differentiable."""
        params, static = eqx.partition(template, eqx.is_inexact_array)
        _, unravel = jax.flatten_util.ravel_pytree(params)
        return eqx.combine(unravel(self.scale * jnp.asarray(u)), static)

    def from_controller(self, ctrl) -> np.ndarray:
        """The `u` of `ctrl`'s parameters."""
        flat, _ = _ravel(ctrl)
        if flat.shape[0] != self.size:
            raise JaxsusError(f"the MLP has {flat.shape[0]} parameters, the space {self.size}")
        return np.asarray(flat, np.float64) / self.scale


def _ravel(ctrl):
    import jax.flatten_util  # noqa: F401 - registers the submodule

    return jax.flatten_util.ravel_pytree(eqx.filter(ctrl, eqx.is_inexact_array))


def default_space(model, *, fixed_impedance: bool = False):
    """The tuning space of `model.controller`: `VICSpace.for_vic` (bases and gains, or the
    bases only with `fixed_impedance`), `PreviewSpace.for_preview`, `SkyhookSpace()` or
    `MLPSpace.for_mlp`; `JaxsusError` for a controller with nothing to tune."""
    from ..controllers import MLP, Skyhook

    c = model.controller
    if isinstance(c, VIC):
        return VICSpace.for_vic(c, float(model.vehicle.m_s), fixed_impedance=fixed_impedance)
    if isinstance(c, Preview):
        return PreviewSpace.for_preview(c)
    if isinstance(c, Skyhook):
        return SkyhookSpace()
    if isinstance(c, MLP):
        return MLPSpace.for_mlp(c)
    raise JaxsusError("tuning needs a model whose controller is a VIC, a Preview law, a "
                      f"Skyhook or an MLP, got {type(c).__name__}")
