"""ISO 8608 random roads (docs/model.md section 3) and road files.

Spatial one-sided PSD G_d(n) = G_d(n0) (n / n0)^-2, n0 = 0.1 cycles/m. In time
at speed v the profile is filtered white noise,

    z_r' = -2 pi f_min z_r + sigma w(t),

discretised exactly (an Ornstein-Uhlenbeck step), so the sampled sequence has
the continuous process's statistics at any dt:

    z_{k+1} = phi z_k + sigma sqrt((1 - phi^2) / (2 a)) xi_k,  a = 2 pi f_min, phi = exp(-a dt).

gain="iso" uses sigma = pi n0 sqrt(2 G_d(n0) v), which reproduces the ISO PSD
above f_min; gain="paper" uses the paper's literal 2 pi n0 sqrt(G_d(n0) v),
which doubles the PSD (kept only to reproduce the paper).
"""

from __future__ import annotations

import functools
import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._io import check_suffix, ensure_parent
from ._validate import JaxsusError, check_positive

N0 = 0.1  # reference spatial frequency, cycles/m

# Geometric-mean class values G_d(n0), m^3 (ISO 8608); bounds are half and double.
ISO_CLASSES = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}

GAINS = ("iso", "paper")

# The paper's scenario (docs/model.md section 7).
DEFAULT_ROAD_CLASS = "C"
DEFAULT_SPEED = 20.0  # m/s
DEFAULT_F_MIN = 0.01  # Hz


class Road(eqx.Module):
    """A stochastic road scenario.

    **Fields:**
    - `roughness`: G_d(n0), one-sided displacement PSD at n0 = 0.1 cycles/m, m^3 (> 0).
    - `speed`: forward speed v, m/s (> 0).
    - `f_min`: lower cut-off frequency of the shaping filter, Hz (> 0). Default 0.01 Hz.
    - `gain`: "iso" (default) or "paper" (static).
    """

    roughness: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    speed: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_SPEED)
    f_min: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_F_MIN)
    gain: str = eqx.field(static=True, default="iso")

    def __check_init__(self):
        check_positive("road.roughness", self.roughness, "m^3")
        check_positive("road.speed", self.speed, "m/s")
        check_positive("road.f_min", self.f_min, "Hz")
        if self.gain not in GAINS:
            raise JaxsusError(f"road.gain must be one of {GAINS}, got {self.gain!r}")

    @property
    def sigma(self) -> Float[Array, ""]:
        """White-noise gain of the shaping filter, m/s^0.5."""
        if self.gain == "iso":
            return math.pi * N0 * jnp.sqrt(2.0 * self.roughness * self.speed)
        return 2.0 * math.pi * N0 * jnp.sqrt(self.roughness * self.speed)

    def spatial_psd(self, n) -> Float[Array, "..."]:
        """The ISO 8608 target G_d(n), m^3, at spatial frequencies n in cycles/m."""
        return self.roughness * (jnp.asarray(n) / N0) ** -2.0


def iso_road(road_class: str = DEFAULT_ROAD_CLASS, speed: float = DEFAULT_SPEED,
             f_min: float = DEFAULT_F_MIN, gain: str = "iso") -> Road:
    """A `Road` for an ISO 8608 class A-H (geometric-mean roughness)."""
    key = str(road_class).upper()
    if key not in ISO_CLASSES:
        raise JaxsusError(f"road class must be one of A-H, got {road_class!r}")
    return Road(roughness=ISO_CLASSES[key], speed=speed, f_min=f_min, gain=gain)


def n_steps_for(duration: float, dt: float) -> int:
    """Number of control periods in `duration` s at period `dt` s."""
    check_positive("duration", duration, "s")
    check_positive("dt", dt, "s")
    return int(round(duration / dt))


def _one_road(key, road: Road, n_steps: int, dt, dtype):
    a = 2.0 * math.pi * road.f_min
    phi = jnp.exp(-a * dt)
    step_sd = road.sigma * jnp.sqrt((1.0 - phi**2) / (2.0 * a))
    # Draw and filter in the widest float available, then cast: float32 and float64
    # runs of the same seed see the same road (to rounding).
    wide = jnp.result_type(float)
    xi = jax.random.normal(key, (n_steps - 1,), dtype=wide)

    def body(z, x):
        z_next = phi * z + step_sd * x
        return z_next, z_next

    z0 = jnp.zeros((), wide)
    _, rest = jax.lax.scan(body, z0, xi)
    return jnp.concatenate([z0[None], rest]).astype(dtype)


def generate_roads(key, road: Road, n_roads: int, n_steps: int, dt: float,
                   dtype=None) -> Float[Array, "roads steps"]:
    """`n_roads` realisations of `n_steps` samples (one per period dt, m), starting at 0.

    Realisation i uses `jax.random.fold_in(key, i)`, so it is the same whatever
    the batch size. `key` may be an int seed.
    """
    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    if int(n_roads) < 1:
        raise JaxsusError(f"n_roads must be >= 1, got {n_roads}")
    if int(n_steps) < 2:
        raise JaxsusError(f"n_steps must be >= 2, got {n_steps}")
    check_positive("dt", dt, "s")
    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    return _generate(key, road, int(n_roads), int(n_steps), jnp.asarray(dt, float), dtype)


@functools.partial(jax.jit, static_argnums=(2, 3, 5))
def _generate(key, road: Road, n_roads: int, n_steps: int, dt, dtype):
    # Module-level and jitted once per (shapes, dtype, gain): tuning and Monte Carlo call
    # this with fresh keys every step, which must not recompile.
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_roads))
    return jax.vmap(_one_road, in_axes=(0, None, None, None, None))(keys, road, n_steps, dt,
                                                                     dtype)


def load_roads(path: str) -> np.ndarray:
    """Road elevations from `.npy` or `.csv`, m, shape `(n_roads, n_steps)`.

    A 1-D file is one road. CSV: one road per row, comma separated, no header.
    """
    if not os.path.exists(path):
        raise JaxsusError(f"road file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif ext in ROAD_FILE_SUFFIXES:
            arr = np.loadtxt(path, delimiter=",", ndmin=1)
        else:
            raise JaxsusError(f"road file {path}: expected a .npy or .csv file")
    except JaxsusError:
        raise
    except Exception as e:  # numpy's parse errors are many types
        raise JaxsusError(f"road file {path} could not be read: {e}") from None
    arr = np.asarray(arr)
    if not np.issubdtype(arr.dtype, np.number):
        raise JaxsusError(f"road file {path}: expected numbers, got dtype {arr.dtype}")
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise JaxsusError(
            f"road file {path}: expected shape (n_steps,) or (n_roads, n_steps), got {arr.shape}"
        )
    if arr.shape[1] < 2 or arr.shape[0] < 1:
        raise JaxsusError(f"road file {path}: need at least 1 road of >= 2 samples, "
                          f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise JaxsusError(f"road file {path}: non-finite value (NaN/inf) at row {bad[0]}, "
                          f"sample {bad[-1]}")
    return arr.astype(np.float64)


ROAD_FILE_SUFFIXES = (".npy", ".csv", ".txt")  # .txt: the CSV layout


def save_roads(path: str, roads) -> None:
    """Write roads to `.npy` or `.csv`/`.txt` (one road per row, comma separated), m.
    A missing folder is created."""
    ext = check_suffix(path, ROAD_FILE_SUFFIXES, "road file")
    arr = np.asarray(roads, dtype=np.float64)
    ensure_parent(path)
    if ext == ".npy":
        np.save(path, arr)
    else:
        np.savetxt(path, np.atleast_2d(arr), delimiter=",", fmt="%.17g")
