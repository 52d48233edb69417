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
    - `lo`, `hi`: their bounds, SI, tuples of floats (one per key; with `corners` = 2, one
      per key and corner, key-major: key 0 front, key 0 rear, key 1 front, ...).
    - `corners`: 1 (default: every field one number, the quarter car's, or shared by the
      half car's corners) or 2 (the half car, each corner its own gains: every tuned
      field an array (front, rear)).
    """

    keys: tuple[str, ...] = eqx.field(static=True)
    lo: tuple[float, ...] = eqx.field(static=True)
    hi: tuple[float, ...] = eqx.field(static=True)
    corners: int = eqx.field(static=True, default=1)

    def __check_init__(self):
        if self.corners not in (1, 2):
            raise JaxsusError(f"VICSpace.corners must be 1 or 2, got {self.corners!r}")
        if not len(self.lo) == len(self.hi) == len(self.keys) * self.corners:
            raise JaxsusError(f"VICSpace: lo and hi need {len(self.keys) * self.corners} "
                              f"bounds ({len(self.keys)} keys x {self.corners} corner(s)), got "
                              f"{len(self.lo)} and {len(self.hi)}")

    @classmethod
    def for_vic(cls, vic: VIC, m_s, *, fixed_impedance: bool = False,
                refs: bool = False, corners: int = 1,
                gain_bounds: dict | None = None) -> "VICSpace":
        """The default space around `vic` for body mass `m_s` (kg; the half car's: one per
        corner): bases in the VIC's ranges, gains in [0, GAIN_BOUNDS]; `fixed_impedance`
        tunes the bases only (the gains are then set to 0 by `to_vic`); `refs` adds
        delta_ref and a_ref. `corners` 2: each of the half car's corners its own values
        (M_base from that corner's m_s); 1 with several m_s: shared values, M_base from
        the largest m_s (within every corner's range). `gain_bounds`: the gains' upper
        bounds (default `GAIN_BOUNDS`; the modal VIC's pitch law has its own units)."""
        m_s = np.atleast_1d(np.asarray(m_s, np.float64))
        if corners not in (1, 2) or (corners == 2 and m_s.size not in (1, 2)):
            raise JaxsusError(f"corners must be 1 or 2 (one m_s or one per corner), got "
                              f"{corners!r} with {m_s.size} m_s")
        m_c = np.broadcast_to(m_s, (corners,)) if corners == 2 else np.array([m_s.max()])
        M_lo, M_hi = (float(m_c.max()), DEFAULT_M_MAX) if vic.M_range is None else (
            float(vic.M_range[0]), float(vic.M_range[1]))
        bounds = {"M_base": (M_lo, M_hi),
                  "C_base": tuple(float(x) for x in np.asarray(vic.C_range)),
                  "K_base": tuple(float(x) for x in np.asarray(vic.K_range))}
        if not fixed_impedance:
            gb = GAIN_BOUNDS if gain_bounds is None else gain_bounds
            bounds.update({k: (0.0, float(gb[k])) for k in GAIN_KEYS})
            if refs:
                bounds.update(REF_BOUNDS)
        if vic.reference == "tracked":  # the tracked reference's corner is tuned too
            bounds["f_ref"] = F_REF_BOUNDS
        for k, (lo, hi) in bounds.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise JaxsusError(f"tuning bounds of {k} must be finite with lo < hi, got "
                                  f"[{lo:g}, {hi:g}] (set the VIC's range to a non-empty interval)")
        lo = [b[0] for b in bounds.values()]
        hi = [b[1] for b in bounds.values()]
        if corners == 2:  # key-major: (key, corner)
            lo = [float(m) if (k == "M_base" and vic.M_range is None) else v
                  for k, v in zip(bounds, lo) for m in m_c]
            hi = [v for v in hi for _ in range(2)]
        return cls(keys=tuple(bounds), lo=tuple(lo), hi=tuple(hi), corners=corners)

    @property
    def fixed_impedance(self) -> bool:
        return not any(k in self.keys for k in GAIN_KEYS)

    @property
    def size(self) -> int:
        return len(self.keys) * self.corners

    def values(self, u) -> jax.Array:
        """Field values (SI) for unconstrained `u` (shape `(size,)`): strictly inside the box
        (with 2 corners key-major: key 0 front, key 0 rear, ...)."""
        return _box_values(self.lo, self.hi, u)

    def to_vic(self, u, template: VIC) -> VIC:
        """`template` with the tuned fields set from `u` (and, for a fixed impedance, every
        adaptation gain 0; with 2 corners each tuned field an array (front, rear)).
        Differentiable in `u`."""
        x = self.values(u)
        names = [_field(k) for k in self.keys]
        if self.corners == 1:
            vals = [x[i] for i in range(self.size)]
        else:
            xs = x.reshape(len(self.keys), self.corners)
            vals = [xs[i] for i in range(len(self.keys))]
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
        if self.corners == 1:
            vals = []
            for k in self.keys:
                v = np.ravel(np.asarray(getattr(vic, _field(k)), np.float64))
                if np.any(v != v[0]):
                    raise JaxsusError(f"the VIC's {k} differs between corners; tune it with "
                                      "one value per corner (VICSpace corners=2)")
                vals.append(float(v[0]))
            return self.from_values(vals)
        return self.from_values(np.concatenate([np.broadcast_to(np.asarray(
            getattr(vic, _field(k)), np.float64), (self.corners,)) for k in self.keys]))

    def from_values(self, x) -> np.ndarray:
        """The `u` whose `values` are `x` (SI, shape `(size,)`; values on or past a bound are
        moved just inside it)."""
        return _box_inverse(self.lo, self.hi, x)


class ModalSpace(eqx.Module):
    """The search space of a `ModalVIC`: a `VICSpace` per mode, `heave` then `pitch` (u is
    the two spaces' vectors, concatenated). `for_modal` bounds the bases by each law's
    ranges and the gains by `GAIN_BOUNDS` carried to each mode as the modal VIC carries a
    per-corner VIC's gains (`corner_to_modal`: 10 x the untuned VIC's, in modal units)."""

    heave: VICSpace
    pitch: VICSpace

    @classmethod
    def for_modal(cls, ctrl, vehicle, *, fixed_impedance: bool = False) -> "ModalSpace":
        from ..controllers.modal_vic import corner_to_modal

        heave_gb, pitch_gb = corner_to_modal(GAIN_BOUNDS, vehicle)
        return cls(heave=VICSpace.for_vic(ctrl.heave, float(vehicle.M),
                                          fixed_impedance=fixed_impedance, gain_bounds=heave_gb),
                   pitch=VICSpace.for_vic(ctrl.pitch, float(vehicle.I_y),
                                          fixed_impedance=fixed_impedance, gain_bounds=pitch_gb))

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(f"{m}.{k}" for m in ("heave", "pitch") for k in getattr(self, m).keys)

    @property
    def lo(self) -> tuple[float, ...]:
        return self.heave.lo + self.pitch.lo

    @property
    def hi(self) -> tuple[float, ...]:
        return self.heave.hi + self.pitch.hi

    @property
    def size(self) -> int:
        return self.heave.size + self.pitch.size

    @property
    def fixed_impedance(self) -> bool:
        return self.heave.fixed_impedance

    def values(self, u) -> jax.Array:
        return _box_values(self.lo, self.hi, u)

    def to_controller(self, u, template):
        n = self.heave.size
        return type(template)(heave=self.heave.to_vic(u[:n], template.heave),
                              pitch=self.pitch.to_vic(u[n:], template.pitch))

    def from_controller(self, ctrl) -> np.ndarray:
        return np.concatenate([self.heave.from_vic(ctrl.heave), self.pitch.from_vic(ctrl.pitch)])

    def from_values(self, x) -> np.ndarray:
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

    On the half car (`corner_steps` set: the preview gains each corner may use, front and
    rear) the law's K is (4, 2) and K_preview (n, 2): u holds the 8 state gains (K's
    entries row-major, scaled by `scale_K`, 8 numbers) and then each corner's first
    `corner_steps[c]` preview gains (front, then rear); the window's other entries stay 0
    (a front corner without a sensor previews nothing; the rear's window is the road
    between the axles and the front's sensor range).
    """

    n: int = eqx.field(static=True)
    scale_K: tuple[float, ...] = eqx.field(static=True)
    scale_preview: float = eqx.field(static=True, default=1000.0)
    corner_steps: tuple[int, ...] | None = eqx.field(static=True, default=None)

    @classmethod
    def for_preview(cls, ctrl: Preview, scale_K=None, scale_preview: float = 1000.0,
                    corner_steps=None) -> "PreviewSpace":
        """The space of `ctrl`'s gains; `scale_K` default: |K| of `ctrl` itself (N/m, N s/m,
        N/m, N s/m; where an entry is 0, that of the paper-weight LQR), so the start is
        u = +-1 there and a learning rate is a relative change of each gain. A per-corner
        law (the half car's: K (4, 2), K_preview (n, 2)) tunes each corner's first
        `corner_steps` (front, rear) preview gains (default: each column up to its last
        non-zero gain)."""
        from ..controllers import LQR

        K = np.asarray(ctrl.K, np.float64)
        Kp = np.asarray(ctrl.K_preview, np.float64)
        half = K.ndim == 2 or Kp.ndim == 2
        if half:
            if K.ndim == 1:
                K = np.stack([K, K], axis=-1)
            if corner_steps is None:
                cols = Kp if Kp.ndim == 2 else np.stack([Kp, Kp], axis=-1)
                corner_steps = tuple(int(np.flatnonzero(cols[:, c]).max() + 1)
                                     if np.any(cols[:, c]) else 0 for c in range(2))
            corner_steps = tuple(int(x) for x in corner_steps)
            n = int(Kp.shape[0])
            if len(corner_steps) != 2 or not all(0 <= x <= n for x in corner_steps):
                raise JaxsusError(f"corner_steps must be two counts in [0, {n}] (front, rear), "
                                  f"got {corner_steps}")
        if scale_K is None:
            lqr = np.abs(np.asarray(LQR.design().K, np.float64))
            own = np.abs(K)
            scale_K = np.where(own > 0, own, lqr[:, None] if half else lqr)
        scale_K = tuple(float(x) for x in np.ravel(np.asarray(scale_K, np.float64)))
        want = 8 if half else 4
        if len(scale_K) != want or not all(math.isfinite(x) and x > 0 for x in scale_K):
            raise JaxsusError(f"scale_K must be {want} numbers > 0, got {scale_K}")
        if not (math.isfinite(scale_preview) and scale_preview > 0):
            raise JaxsusError(f"scale_preview must be > 0 N/m, got {scale_preview}")
        return cls(n=ctrl.preview_steps, scale_K=scale_K, scale_preview=float(scale_preview),
                   corner_steps=corner_steps if half else None)

    @property
    def size(self) -> int:
        if self.corner_steps is None:
            return 4 + self.n
        return 8 + sum(self.corner_steps)

    def to_controller(self, u, template: Preview) -> Preview:
        u = jnp.asarray(u)
        if self.corner_steps is None:
            K = jnp.asarray(self.scale_K, u.dtype) * u[:4]
            return eqx.tree_at(lambda c: (c.K, c.K_preview), template,
                               (K, self.scale_preview * u[4:]))
        K = (jnp.asarray(self.scale_K, u.dtype) * u[:8]).reshape(4, 2)
        cols, at = [], 8
        for m in self.corner_steps:
            cols.append(jnp.concatenate([u[at:at + m], jnp.zeros(self.n - m, u.dtype)]))
            at += m
        return eqx.tree_at(lambda c: (c.K, c.K_preview), template,
                           (K, self.scale_preview * jnp.stack(cols, axis=-1)))

    def from_controller(self, ctrl: Preview) -> np.ndarray:
        if ctrl.preview_steps != self.n:
            raise JaxsusError(f"the Preview law has {ctrl.preview_steps} preview gains, the "
                              f"space {self.n}")
        K = np.asarray(ctrl.K, np.float64)
        Kp = np.asarray(ctrl.K_preview, np.float64)
        if self.corner_steps is None:
            return np.concatenate([K / np.asarray(self.scale_K), Kp / self.scale_preview])
        K = np.broadcast_to(K[:, None] if K.ndim == 1 else K, (4, 2))
        Kp = np.broadcast_to(Kp[:, None] if Kp.ndim == 1 else Kp, (self.n, 2))
        return np.concatenate([K.ravel() / np.asarray(self.scale_K)]
                              + [Kp[:m, c] / self.scale_preview
                                 for c, m in enumerate(self.corner_steps)])


class CoupledSpace(eqx.Module):
    """The search space of the half car's coupled law (`CoupledPreview`): all 2 x 8 state
    gains and 2 x n road gains, unbounded, scaled: K_state = `scale_state` * u[:16] (row-
    major, default |K_state| of the start, 1 where it is 0) and K_road = `scale_road` *
    u[16:] (default 1000 N/m), so one learning rate serves them all."""

    n: int = eqx.field(static=True)
    scale_state: tuple[float, ...] = eqx.field(static=True)
    scale_road: float = eqx.field(static=True, default=1000.0)

    @classmethod
    def for_coupled(cls, ctrl, scale_road: float = 1000.0) -> "CoupledSpace":
        """The space of `ctrl`'s gains (a `CoupledPreview`)."""
        if not (math.isfinite(scale_road) and scale_road > 0):
            raise JaxsusError(f"scale_road must be > 0 N/m, got {scale_road}")
        own = np.abs(np.asarray(ctrl.K_state, np.float64)).ravel()
        return cls(n=ctrl.preview_steps, scale_state=tuple(float(x) for x in
                                                            np.where(own > 0, own, 1.0)),
                   scale_road=float(scale_road))

    @property
    def size(self) -> int:
        return 16 + 2 * self.n

    def to_controller(self, u, template):
        u = jnp.asarray(u)
        Ks = (jnp.asarray(self.scale_state, u.dtype) * u[:16]).reshape(2, 8)
        return eqx.tree_at(lambda c: (c.K_state, c.K_road), template,
                           (Ks, self.scale_road * u[16:].reshape(2, self.n)))

    def from_controller(self, ctrl) -> np.ndarray:
        if ctrl.preview_steps != self.n:
            raise JaxsusError(f"the coupled law reads {ctrl.preview_steps} road samples, the "
                              f"space {self.n}")
        return np.concatenate([np.asarray(ctrl.K_state, np.float64).ravel()
                               / np.asarray(self.scale_state),
                               np.asarray(ctrl.K_road, np.float64).ravel() / self.scale_road])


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


def default_space(model, *, fixed_impedance: bool = False, shared: bool = False):
    """The tuning space of `model.controller`: `VICSpace.for_vic` (bases and gains, or the
    bases only with `fixed_impedance`), `PreviewSpace.for_preview`, `SkyhookSpace()` or
    `MLPSpace.for_mlp`; on the half car also `CoupledSpace.for_coupled` and
    `ModalSpace.for_modal`, and the VIC's
    fields one per corner (`shared`: one set for both corners). `JaxsusError` for a
    controller with nothing to tune (or, on the half car, one of no per-corner form)."""
    from ..controllers import MLP, CoupledPreview, ModalVIC, Skyhook

    c = model.controller
    half = model.vehicle.n_corners > 1
    if half and not isinstance(c, (VIC, ModalVIC, Preview, CoupledPreview, Skyhook)):
        raise JaxsusError("tuning on the half car needs a VIC, a ModalVIC, a Preview law (per "
                          f"corner), a CoupledPreview or a Skyhook, got {type(c).__name__}")
    if isinstance(c, ModalVIC):
        return ModalSpace.for_modal(c, model.vehicle, fixed_impedance=fixed_impedance)
    if shared and not (half and isinstance(c, VIC)):
        raise JaxsusError("shared gains apply to the half car's VIC only")
    if isinstance(c, VIC):
        m_s = np.asarray(model.vehicle.m_s, np.float64)
        return VICSpace.for_vic(c, m_s, fixed_impedance=fixed_impedance,
                                corners=1 if (shared or not half) else 2)
    if isinstance(c, Preview):
        return PreviewSpace.for_preview(c)
    if isinstance(c, CoupledPreview):
        return CoupledSpace.for_coupled(c)
    if isinstance(c, Skyhook):
        return SkyhookSpace()
    if isinstance(c, MLP):
        return MLPSpace.for_mlp(c)
    raise JaxsusError("tuning needs a model whose controller is a VIC, a Preview law, a "
                      f"Skyhook or an MLP, got {type(c).__name__}")
