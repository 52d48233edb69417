"""The actuator between the controller's command and the force applied (docs/model.md section 10).

`Actuator()` (every limit None) is the ideal actuator, the default: the applied
force is the command, held over the period. A real one clips the command to a
force limit, scales it down to a positive-power limit at the period start, and
follows it through a first-order lag solved exactly for the held command. The
step (`_step.py`) calls `limit` once per period and `force_at` at every RK4
stage time.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._validate import JaxsusError, check_positive


def _optional(name: str, unit: str):
    """Converter: None stays None (absent); anything else must be a positive number."""
    def conv(x):
        if x is None:
            return None
        try:
            arr = jnp.asarray(x)
        except TypeError:
            arr = None
        if arr is None or not jnp.issubdtype(arr.dtype, jnp.number) or jnp.issubdtype(
                arr.dtype, jnp.bool_):
            raise JaxsusError(f"actuator.{name} must be a number in (0, inf) {unit} or None "
                              f"(absent), got {x!r}")
        return arr
    return conv


_UNITS = {"bandwidth_hz": "Hz", "force_limit": "N", "power_limit": "W"}


class Actuator(eqx.Module):
    """Actuator bandwidth, force and power limits; each None means that limit is absent.

    **Fields:**
    - `bandwidth_hz`: first-order lag bandwidth f_bw, Hz (> 0), time constant
      tau = 1/(2 pi f_bw). None: no lag (the applied force is the limited command).
    - `force_limit`: F_max, N (> 0): the command is clipped to [-F_max, F_max].
    - `power_limit`: P_max, W (> 0): where the limited command would deliver more than
      P_max at the period start it is scaled to P_max / |v_s - v_u| (only positive
      power is limited).

    All None (the default) is the ideal actuator: every result is that of the command
    applied directly. The values are pytree leaves (differentiable, batchable); which
    of them are None is structure (a change recompiles).
    """

    bandwidth_hz: Float[Array, ""] | None = eqx.field(
        converter=_optional("bandwidth_hz", "Hz"), default=None)
    force_limit: Float[Array, ""] | None = eqx.field(
        converter=_optional("force_limit", "N"), default=None)
    power_limit: Float[Array, ""] | None = eqx.field(
        converter=_optional("power_limit", "W"), default=None)

    def __check_init__(self):
        for name, unit in _UNITS.items():
            if getattr(self, name) is not None:
                check_positive(f"actuator.{name}", getattr(self, name), unit)

    @property
    def is_ideal(self) -> bool:
        """True when no limit is set: the applied force is exactly the command."""
        return self.bandwidth_hz is None and self.force_limit is None and self.power_limit is None

    def init(self, dtype) -> Float[Array, ""]:
        """The actuator's carry at k = 0: the applied force, N (0: the run starts at rest)."""
        return jnp.zeros((), dtype)

    def limit(self, u, v_rel) -> tuple[Float[Array, ""], Bool[Array, ""]]:
        """The command the actuator tracks over the period, and whether a limit cut it.

        `u`: the controller's command at the period start, N; `v_rel`: v_s - v_u
        there, m/s. Returns `(u_s, saturated)`.
        """
        u_s, saturated = u, jnp.zeros(jnp.shape(u), bool)
        if self.force_limit is not None:
            saturated = jnp.abs(u) > self.force_limit
            u_s = jnp.clip(u_s, -self.force_limit, self.force_limit)
        if self.power_limit is not None:
            over = u_s * v_rel > self.power_limit
            # Double where: P/v is only taken where the power is over the limit (v != 0
            # there), so neither branch's gradient sees a division by zero. P/v has the
            # sign of v, which is that of u_s wherever the power is positive.
            safe_v = jnp.where(over, v_rel, 1.0)
            u_s = jnp.where(over, self.power_limit / safe_v, u_s)
            saturated = saturated | over
        return u_s, saturated

    def force_at(self, F_start, u_s, t):
        """Applied force `t` s after the period start, from `F_start` there, for the held
        command `u_s`: the lag's exact solution (u_s itself when there is no lag)."""
        if self.bandwidth_hz is None:
            return u_s
        x = 2.0 * math.pi * self.bandwidth_hz * t  # (t - t_k) / tau
        # u_s + (F_start - u_s) e^-x as a weighted sum: exactly F_start at t = 0 (the state
        # carried in), no cancellation in 1 - e^-x for short times.
        return F_start * jnp.exp(-x) - u_s * jnp.expm1(-x)

    def to_dict(self) -> dict:
        """The three fields as floats (SI units), None where absent: JSON-ready."""
        return {k: None if getattr(self, k) is None else float(getattr(self, k)) for k in _UNITS}

    def describe(self) -> str:
        """One line for a report header, e.g. 'actuator: bandwidth 10 Hz, force limit 1500 N'."""
        if self.is_ideal:
            return "actuator: ideal (the applied force is the command)"
        d = self.to_dict()
        bw, fl, pl = d["bandwidth_hz"], d["force_limit"], d["power_limit"]
        parts = [f"bandwidth {bw:g} Hz" if bw is not None else "no lag",
                 f"force limit {fl:g} N" if fl is not None else "no force limit",
                 f"power limit {pl:g} W" if pl is not None else "no power limit"]
        return "actuator: " + ", ".join(parts)
