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

Long runs draw a road segment by segment: `road_stream` / `road_stream_next`
(an init/step pair carrying the key, the sample index and the last sample) and
`road_segment` give samples k0..k1 of realisation i bit for bit as
`generate_roads` does, in memory O(k1 - k0).
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from typing import NamedTuple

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


def _ou_step(road: Road, dt):
    """`(phi, step_sd)` of the exact OU step z_{k+1} = phi z_k + step_sd xi_k."""
    a = 2.0 * math.pi * road.f_min
    phi = jnp.exp(-a * dt)
    return phi, road.sigma * jnp.sqrt((1.0 - phi**2) / (2.0 * a))


def _filter(phi, step_sd, z, xi):
    """The OU recursion from z over the draws xi: `(last sample, the samples after z)`."""

    def body(z, x):
        z_next = phi * z + step_sd * x
        return z_next, z_next

    return jax.lax.scan(body, z, xi)


# The road's white noise in blocks: xi_k (k = 0, 1, ...) is element k % NOISE_BLOCK of
# `jax.random.normal(fold_in(road key, k // NOISE_BLOCK), (NOISE_BLOCK,))`. Any window of
# the noise is then drawn from the few blocks it touches, with public jax.random calls only,
# and a realisation does not depend on the road length, the batch or the segment lengths.
NOISE_BLOCK = 256


def _noise_blocks(key, first, n_blocks: int, dtype):
    """Noise blocks `first .. first + n_blocks - 1` of a realisation, flattened."""
    blocks = jax.vmap(lambda b: jax.random.normal(jax.random.fold_in(key, b), (NOISE_BLOCK,),
                                                  dtype=dtype))(first + jnp.arange(n_blocks))
    return blocks.reshape(-1)


def _one_road(key, road: Road, n_steps: int, dt, dtype):
    phi, step_sd = _ou_step(road, dt)
    # Draw and filter in the widest float available, then cast: float32 and float64
    # runs of the same seed see the same road (to rounding).
    wide = jnp.result_type(float)
    xi = _noise_blocks(key, 0, -(-(n_steps - 1) // NOISE_BLOCK), wide)[:n_steps - 1]
    z0 = jnp.zeros((), wide)
    _, rest = _filter(phi, step_sd, z0, xi)
    return jnp.concatenate([z0[None], rest]).astype(dtype)


def generate_roads(key, road: Road, n_roads: int, n_steps: int, dt: float,
                   dtype=None) -> Float[Array, "roads steps"]:
    """`n_roads` realisations of `n_steps` samples (one per period dt, m), starting at 0.

    Realisation i uses `jax.random.fold_in(key, i)`, its white noise drawn in blocks of
    `NOISE_BLOCK` samples (each from its own `fold_in` of that key), so it is the same
    whatever the batch size or the road length. `key` may be an int seed or any JAX key.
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


class RoadStream(NamedTuple):
    """Where one realisation of `generate_roads` stands, for drawing it segment by segment.

    **Fields:**
    - `key`: the realisation's key, `fold_in(key, i)`.
    - `k`: index of the next sample.
    - `z`: the last sample drawn (widest float), m; 0 before the first.
    """

    key: Array
    k: Array
    z: Float[Array, ""]


def _as_key(key):
    if isinstance(key, (int, np.integer)):
        return jax.random.PRNGKey(int(key))
    return key


def road_stream(key, i) -> RoadStream:
    """Realisation `i` of `generate_roads(key, ...)`, at its first sample (jittable in `i`)."""
    wide = jnp.result_type(float)
    return RoadStream(key=jax.random.fold_in(_as_key(key), i), k=jnp.zeros((), jnp.uint32),
                      z=jnp.zeros((), wide))


def road_stream_next(stream: RoadStream, road: Road, n: int,
                     dt) -> tuple[RoadStream, Float[Array, " n"]]:
    """The next `n` samples (m, widest float) of the stream's realisation, and the stream after.

    Samples k..k+n-1 equal `generate_roads(key, road, N, n_steps, dt)[i, k:k+n]` bit for
    bit, for any `N > i` and `n_steps >= k + n` (realisation i does not depend on N or
    n_steps). Memory and work are O(n): a road of any length is drawn segment by segment,
    each segment from the noise blocks it touches.
    Pure, so it can be scanned and vmapped over streams.
    """
    wide = stream.z.dtype
    phi, step_sd = _ou_step(road, jnp.asarray(dt, wide))
    idx = stream.k + jnp.arange(n, dtype=jnp.uint32)
    # Sample k >= 1 is phi z_{k-1} + step_sd xi_{k-1}; sample 0 is 0 (= phi 0 + step_sd 0).
    j = jnp.where(idx == 0, 0, idx - 1)  # the noise index of each sample
    first = j[0] // NOISE_BLOCK
    noise = _noise_blocks(stream.key, first, (n - 1) // NOISE_BLOCK + 2, wide)
    xi = jnp.where(idx == 0, 0.0, noise[j - first * NOISE_BLOCK])
    z, out = _filter(phi, step_sd, stream.z, xi)
    return RoadStream(key=stream.key, k=stream.k + n, z=z), out


_SKIP_CHUNK = 4096  # samples drawn at a time while skipping to a segment's start


def road_segment(key, road: Road, i: int, start: int, stop: int, dt: float,
                 dtype=None) -> Float[Array, " samples"]:
    """Samples `start..stop-1` of realisation `i`, m: `generate_roads(key, road, N, n_steps,
    dt)[i, start:stop]` for any `N > i`, `n_steps >= stop`, in O(stop - start) memory."""
    if int(i) < 0:
        raise JaxsusError(f"road index must be >= 0, got {i}")
    if not 0 <= int(start) < int(stop):
        raise JaxsusError(f"need 0 <= start < stop, got start={start}, stop={stop}")
    check_positive("dt", dt, "s")
    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    return _segment(_as_key(key), road, jnp.asarray(int(i), jnp.uint32), int(start),
                    int(stop), jnp.asarray(dt, float), dtype)


@functools.partial(jax.jit, static_argnums=(3, 4, 6))
def _segment(key, road, i, start, stop, dt, dtype):
    stream = road_stream(key, i)
    n_chunks, rest = divmod(start, _SKIP_CHUNK)
    if n_chunks:  # skip ahead carrying only the stream: memory of one chunk
        stream, _ = jax.lax.scan(
            lambda s, _: (road_stream_next(s, road, _SKIP_CHUNK, dt)[0], None), stream, None,
            length=n_chunks)
    if rest:
        stream, _ = road_stream_next(stream, road, rest, dt)
    return road_stream_next(stream, road, stop - start, dt)[1].astype(dtype)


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
            with warnings.catch_warnings():  # an empty file: the shape check below says so
                warnings.filterwarnings("ignore", "loadtxt: input contained no data")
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
