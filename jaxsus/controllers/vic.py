"""Variable impedance control (paper sec. 4, docs/model.md section 4).

Environmental force F_e = k_s (z_s - z_u) + c_s (v_s - v_u), position error
x_e = z_s - z_s0. The target impedance M_d x_e'' + C_d x_e' + K_d x_e = -F_e,
with the plant m_s z_s'' = F - F_e, gives

    F = (1 - m_s / M_d) F_e - (m_s / M_d) (C_d v_s + K_d x_e),

where, with d = |z_s - z_u| and a = |a_s| of the previous period,

    K_d = K_base + alpha d
    M_d = M_base + beta a - gamma (d - delta_ref)
    C_d = C_base - lambda (d - delta_ref) + epsilon (a - a_ref)

each clipped to its admissible range.

Position reference (`reference`): "absolute" (default, the paper's) x_e = z_s - z_s0;
"tracked" x_e = z_s - z_ref, with z_ref a first-order low pass (corner `f_ref` Hz) of
the wheel's displacement z_u - z_u0, updated once per period by its exact
discretisation z_ref[k+1] = z_ref[k] + (1 - exp(-2 pi f_ref dt)) ((z_u - z_u0)[k] -
z_ref[k]), z_ref[0] = 0. On a real road the absolute reference pulls the body towards a
fixed height in space, so the suspension must absorb the road's slow rise and fall;
the tracked one follows it (measurable with the suspension's own sensors).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._select import at_most, clip
from .._validate import JaxsusError, check_nonnegative, check_positive, is_concrete, read_json
from ._base import AbstractController, Deviation

# JSON keys (docs/model.md) -> field names ("lambda" is a Python keyword).
VIC_KEYS = {"M_base": "M_base", "C_base": "C_base", "K_base": "K_base", "alpha": "alpha",
            "beta": "beta", "gamma": "gamma", "lambda": "lambda_", "epsilon": "epsilon",
            "delta_ref": "delta_ref", "a_ref": "a_ref", "M_range": "M_range",
            "C_range": "C_range", "K_range": "K_range", "f_ref": "f_ref"}
REFERENCES = ("absolute", "tracked")  # the "reference" key: x_e's position reference
# Their units (SI), the same keys.
VIC_UNITS = {"M_base": "kg", "C_base": "N s/m", "K_base": "N/m", "alpha": "N/m^2",
             "beta": "kg s^2/m", "gamma": "kg/m", "lambda": "N s/m^2", "epsilon": "kg s/m",
             "delta_ref": "m", "a_ref": "m/s^2", "M_range": "kg", "C_range": "N s/m",
             "K_range": "N/m", "f_ref": "Hz"}


DEFAULT_M_MAX = 3000.0  # kg: upper end of the default M_range [m_s, 3000]
MAX_DEFLECTION = 1e3  # m: input bound of the impedance laws (never reached by a real run)
MAX_ACCELERATION = 1e6  # m/s^2: likewise


def _range(x):
    return None if x is None else jnp.asarray(x)


class VIC(AbstractController):
    """Variable impedance controller. Defaults are docs/model.md's initial untuned values.

    **Fields (SI):** `M_base` kg, `C_base` N s/m, `K_base` N/m, `alpha` N/m^2,
    `beta` kg s^2/m, `gamma` kg/m, `lambda_` N s/m^2, `epsilon` kg s/m,
    `delta_ref` m, `a_ref` m/s^2, and the admissible ranges `M_range` (kg, lo > 0;
    default None = `[m_s, 3000]` with the vehicle's own m_s, docs/model.md),
    `C_range` (N s/m), `K_range` (N/m), each `[lo, hi]` with lo <= hi; `reference`
    "absolute" (default) or "tracked" (module docstring) and `f_ref` Hz (> 0, default
    0.5), the tracked reference's corner frequency.
    """

    M_base: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=900.0)
    C_base: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=2500.0)
    K_base: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=3000.0)
    alpha: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=1e5)
    beta: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=60.0)
    gamma: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=2e4)
    lambda_: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=1e5)
    epsilon: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=300.0)
    delta_ref: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.005)
    a_ref: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=2.5)
    M_range: Float[Array, "2"] | None = eqx.field(converter=_range, default=None)
    C_range: Float[Array, "2"] = eqx.field(converter=_range, default=(0.0, 8000.0))
    K_range: Float[Array, "2"] = eqx.field(converter=_range, default=(0.0, 30000.0))
    f_ref: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.5)
    reference: str = eqx.field(static=True, default="absolute")

    def __check_init__(self):
        if self.reference not in REFERENCES:
            raise JaxsusError(f"vic.reference must be one of {', '.join(REFERENCES)}, got "
                              f"{self.reference!r}")
        for key, field in VIC_KEYS.items():
            v = getattr(self, field)
            if key.endswith("_range"):
                if v is None:
                    continue
                _check_range_pair(key, v, VIC_UNITS[key], positive=(key == "M_range"))
            elif key in ("M_base", "f_ref"):
                check_positive(f"vic.{key}", v, VIC_UNITS[key])
            elif key in ("delta_ref", "a_ref", "C_base", "K_base"):
                check_nonnegative(f"vic.{key}", v, VIC_UNITS[key])
            else:
                _check_finite(f"vic.{key}", v)

    def impedance(self, d, a, m_s):
        """(M_d kg, C_d N s/m, K_d N/m) for deflection magnitude d (m), |a_s| a (m/s^2)
        and body mass m_s (kg, the lower end of the default M_range)."""
        # Bound the inputs far beyond any physical run (1 km, 1e6 m/s^2): the products
        # with the gains then stay finite, so inf - inf never turns an impedance into NaN.
        d = at_most(d, MAX_DEFLECTION)
        a = at_most(a, MAX_ACCELERATION)
        dd = d - self.delta_ref  # once, for M_d and C_d
        K_d = self.K_base + self.alpha * d
        M_d = self.M_base + self.beta * a - self.gamma * dd
        C_d = self.C_base - self.lambda_ * dd + self.epsilon * (a - self.a_ref)
        M_lo, M_hi = (m_s, DEFAULT_M_MAX) if self.M_range is None else self.M_range
        # One select per limit (`_select.py`): its derivative is a mask, not tie weights.
        M_d = clip(M_d, M_lo, M_hi)
        C_d = clip(C_d, self.C_range[0], self.C_range[1])
        K_d = clip(K_d, self.K_range[0], self.K_range[1])
        return M_d, C_d, K_d

    def law(self, F_e, d, x_e, v, a, m):
        """The impedance law on one coordinate: the force (N; a moment, N m, for a rotation)
        that gives the mass `m` (kg; an inertia, kg m^2) driven by the environmental force
        `F_e` the target impedance M_d x_e'' + C_d x_e' + K_d x_e = -F_e, for position
        error `x_e`, velocity `v`, deflection magnitude `d` and last period's |acceleration|
        `a` (module docstring; `ModalVIC` applies it to the half car's heave and pitch)."""
        M_d, C_d, K_d = self.impedance(d, a, m)
        ratio = m / M_d
        return (1.0 - ratio) * F_e - ratio * (C_d * v + K_d * x_e)

    def force(self, vehicle, x: Deviation, memory):
        defl = x.z_s - x.z_u
        F_e = vehicle.k_s * defl + vehicle.c_s * (x.v_s - x.v_u)
        if self.reference == "absolute":
            a_prev, x_e = memory, x.z_s
        else:
            a_prev, z_ref = memory
            x_e = x.z_s - z_ref
        return self.law(F_e, jnp.abs(defl), x_e, x.v_s, a_prev, vehicle.m_s)

    def init_memory(self, dtype):
        zero = jnp.zeros((), dtype)  # |a_s| before the first period (and z_ref[0], m)
        return zero if self.reference == "absolute" else (zero, zero)

    def update_memory(self, memory, body_acc, x, dt):
        if self.reference == "absolute":
            return jnp.abs(body_acc)
        _, z_ref = memory
        return jnp.abs(body_acc), self.track(z_ref, x.z_u, dt)

    def track(self, z_ref, target, dt):
        """The tracked reference's next value: the first-order low pass (corner `f_ref` Hz)
        of `target` over one period `dt` (s), by its exact discretisation."""
        gain = -jnp.expm1(-2.0 * jnp.pi * self.f_ref * dt)  # 1 - exp(-2 pi f_ref dt)
        return z_ref + gain * (target - z_ref)

    # --- parameter files -------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON layout of docs/model.md (keys M_base ... K_range, SI units)."""
        out = {}
        for key, field in VIC_KEYS.items():
            v = getattr(self, field)
            out[key] = None if v is None else np.asarray(v).tolist()
        out["reference"] = self.reference
        return out

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "VIC parameters") -> "VIC":
        if not isinstance(d, dict):
            raise JaxsusError(f"{source}: expected a JSON object with keys "
                              f"{', '.join(VIC_KEYS)}")
        unknown = sorted(set(d) - set(VIC_KEYS) - {"reference"})
        if unknown:
            raise JaxsusError(f"{source}: unknown key(s) {', '.join(unknown)}; "
                              f"valid keys: {', '.join(VIC_KEYS)}, reference")
        kwargs = {}
        d = dict(d)
        if "reference" in d:
            ref = d.pop("reference")
            if ref not in REFERENCES:
                raise JaxsusError(f"{source}: reference must be one of "
                                  f"{', '.join(REFERENCES)}, got {ref!r}")
            kwargs["reference"] = ref
        for key, val in d.items():
            if val is None and key == "M_range":
                continue  # null: the default [m_s, 3000]
            try:
                arr = np.asarray(val, dtype=float)
            except (TypeError, ValueError):
                raise JaxsusError(f"{source}: {key} must be a number"
                                  + (" pair [lo, hi]" if key.endswith("_range") else "")) from None
            want = (2,) if key.endswith("_range") else ()
            # the half car's per-corner VIC: one number per corner [front, rear]
            if arr.shape != want and (want or arr.shape != (2,)):
                raise JaxsusError(f"{source}: {key} must be "
                                  + ("[lo, hi]" if want else "a number or [front, rear]")
                                  + f" ({VIC_UNITS[key]}), got {val!r}")
            kwargs[VIC_KEYS[key]] = arr
        return cls(**kwargs)

    @classmethod
    def from_json(cls, path: str) -> "VIC":
        return cls.from_dict(read_json(path, "VIC parameter file"), source=path)


def _check_finite(name, v):
    if is_concrete(v) and not np.all(np.isfinite(np.asarray(v))):
        raise JaxsusError(f"{name} must be finite, got {v}")


def _check_range_pair(key, v, unit, positive):
    if not is_concrete(v):
        return
    arr = np.asarray(v, dtype=float)
    if arr.shape[-1:] != (2,):
        raise JaxsusError(f"vic.{key} must be [lo, hi] ({unit}), got {arr.tolist()}")
    lo, hi = arr[..., 0], arr[..., 1]
    if not (np.all(np.isfinite(arr)) and np.all(lo <= hi)):
        raise JaxsusError(f"vic.{key} must be finite with lo <= hi ({unit}), got {arr.tolist()}")
    if positive and not np.all(lo > 0):
        raise JaxsusError(f"vic.{key} lower bound must be > 0 {unit} (M_d divides), "
                          f"got {arr.tolist()}")

