"""Ideal (active) skyhook damping: the classic baseline."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._validate import JaxsusError, check_nonnegative, read_json
from ._base import AbstractMemorylessController


DEFAULT_C_SKY = 5000.0  # N s/m, about 0.6 of critical for the default body mode


class Skyhook(AbstractMemorylessController):
    """F = -c_sky v_s: a damper from the body to an inertial 'sky'.

    **Fields:** `c_sky`: skyhook damping, N s/m (>= 0). Default 5000 N s/m
    (about 0.6 of critical for the default body mode).
    """

    c_sky: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_C_SKY)

    def __check_init__(self):
        check_nonnegative("skyhook.c_sky", self.c_sky, "N s/m")

    def force(self, vehicle, x, memory):
        return -self.c_sky * x.v_s

    def to_dict(self) -> dict:
        """The parameter file: `{"c_sky": N s/m}`."""
        return {"c_sky": float(self.c_sky)}

    @classmethod
    def from_json(cls, path: str) -> "Skyhook":
        """The law of a parameter file `{"c_sky": N s/m}` (as `jaxsus tune --controller
        skyhook` writes)."""
        d = read_json(path, "skyhook parameter file")
        if not isinstance(d, dict) or set(d) != {"c_sky"}:
            raise JaxsusError(f"{path}: expected a JSON object with the one key c_sky (N s/m)")
        try:
            return cls(c_sky=float(d["c_sky"]))
        except (TypeError, ValueError):
            raise JaxsusError(f"{path}: c_sky must be a number (N s/m)") from None
