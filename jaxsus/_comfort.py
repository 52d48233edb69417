"""Ride comfort per ISO 2631-1: the Wk weighting of the body acceleration (docs/model.md section 9).

**What Wk means.** People do not feel vertical vibration equally at all
frequencies. Wk, the standard's weighting for vertical vibration of a seated
person, passes 4-10 Hz (where the trunk and organs resonate) at about unit
gain, reduces 1-2 Hz to about half, falls off roughly as 1/f above 10 Hz
(acceleration becomes velocity) and is band-limited to 0.4-100 Hz. The
weighted acceleration a_w is a_s filtered by Wk; its RMS `wk_rms_body_acc`
(m/s^2) is the standard's basic comfort figure, and the vibration dose value
`vdv_body_acc = (sum a_w^4 dt)^(1/4)` (m/s^1.75) weights shocks more strongly
(the standard prefers it when the crest factor max|a_w| / RMS exceeds 9).

**Comfort bands.** The standard gives approximate likely reactions to the
weighted RMS in public transport. The ranges overlap on purpose; `comfort_band`
names every band a value falls in:

| wk RMS, m/s^2 | reaction |
|---|---|
| < 0.315 | not uncomfortable |
| 0.315 - 0.63 | a little uncomfortable |
| 0.5 - 1 | fairly uncomfortable |
| 0.8 - 1.6 | uncomfortable |
| 1.25 - 2.5 | very uncomfortable |
| > 2 | extremely uncomfortable |

The standard applies them to the total value over all axes at the seat; a
quarter car has only the vertical body acceleration, so here they are an
indication, not a seat measurement.

**Realisation.** `wk_response` is the analog product of four filters (band
limit, acceleration-velocity transition, upward step). The scan uses a cascade
of four second-order sections (transposed direct form II), each the bilinear
transform of one analog factor, prewarped at its own corner frequency (the
step at sqrt(f5 f6)) so the corners land where the analog ones are; a corner
above half the Nyquist frequency 1/(4 dt) is prewarped there instead (the tan
of the prewarp stays finite and the coefficients stay smooth in dt).
`wk_init(dt)` / `wk_update(state, a_s)` are the pure (init, step) pair the scan
carries: memory is O(1) in road length and everything is differentiable
(also in dt). `weighted_metrics` is the independent reference: the exact analog
weighting applied to a whole record by FFT.

**Accuracy against the analog Wk** (|H(e^{j 2 pi f dt})| / |Wk(f)| - 1):
- dt = 1 ms (the default): within 0.03 % up to 16 Hz, 0.23 % at 31.5 Hz,
  -1.4 % at 80 Hz, -14 % at 150 Hz (where |Wk| < 0.06);
- dt = 2 ms: 0.9 % at 31.5 Hz, -5.7 % at 80 Hz;
- the bilinear transform puts zeros at the Nyquist frequency, so the error
  grows near 1/(2 dt) whatever dt is.
A simulated body acceleration carries little weighted power above 30 Hz, so
the in-scan RMS agrees with exact FFT weighting much better than the 2 % bar
(at dt = 1 ms on ISO C roads: within 1e-5 for 20 s passive runs, 1.1e-4 for 2 s
VIC runs on rigid ground, see tests/test_comfort.py).

**Precision.** The coefficients are computed in float64 and rounded once to the
run's dtype. The 0.4 Hz high pass has poles 1.8e-3 from z = 1 at dt = 1 ms, so
the filter amplifies rounding: float32 runs agree with float64 to ~1e-4 on the
comfort metrics (1e-6 on the others), and float64 runs computed in different
layouts (batched or one road) to ~1e-13 (1e-15 on the others).

**Sample period.** The 100 Hz band limit exists only if it is below the
Nyquist frequency: dt < 1/(2 f2) = 5 ms. A coarser dt still gives a stable
filter (the band is then cut by the sampling itself, and the response near
Nyquist is wrong), and `wk_init` warns (`warn_if_dt_too_coarse`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float

from ._validate import JaxsusError, check_positive, is_concrete, warn

# The four analog filters of ISO 2631-1 Wk (Hz; Q dimensionless).
WK_F1 = 0.4  # band-limit high pass
WK_F2 = 100.0  # band-limit low pass
WK_F3 = 12.5  # acceleration-velocity transition, numerator
WK_F4 = 12.5  # acceleration-velocity transition, denominator
WK_Q4 = 0.63
WK_F5 = 2.37  # upward step, numerator
WK_Q5 = 0.91
WK_F6 = 3.35  # upward step, denominator
WK_Q6 = 0.91

# dt below which the 100 Hz band limit is under the Nyquist frequency.
WK_MAX_DT = 1.0 / (2.0 * WK_F2)

# Time for the slowest Wk mode (the 0.4 Hz Butterworth high pass, decay rate
# 2 pi f1 / sqrt 2 = 1.78 /s) to fall below 1e-15: the FFT reference pads this much.
_SETTLE_S = 20.0

COMFORT_BANDS = (
    (0.0, 0.315, "not uncomfortable"),
    (0.315, 0.63, "a little uncomfortable"),
    (0.5, 1.0, "fairly uncomfortable"),
    (0.8, 1.6, "uncomfortable"),
    (1.25, 2.5, "very uncomfortable"),
    (2.0, math.inf, "extremely uncomfortable"),
)
"""ISO 2631-1 comfort reactions: (lower, upper, label), m/s^2, lower <= a_w RMS < upper."""


def _w(f):
    return 2.0 * math.pi * f


def _sections():
    """The four analog factors as ((b2, b1, b0), (a2, a1, a0), prewarp Hz), in s (rad/s)."""
    w1, w2, w3, w4, w5, w6 = map(_w, (WK_F1, WK_F2, WK_F3, WK_F4, WK_F5, WK_F6))
    r2 = math.sqrt(2.0)
    return (
        ((1.0, 0.0, 0.0), (1.0, r2 * w1, w1**2), WK_F1),  # band limit, high pass
        ((0.0, 0.0, w2**2), (1.0, r2 * w2, w2**2), WK_F2),  # band limit, low pass
        ((0.0, 1.0 / w3, 1.0), (1.0 / w4**2, 1.0 / (WK_Q4 * w4), 1.0), WK_F4),  # transition
        ((1.0, w5 / WK_Q5, w5**2), (1.0, w6 / WK_Q6, w6**2), math.sqrt(WK_F5 * WK_F6)),  # step
    )


def _analog(s):
    """Wk(s) by plain arithmetic, so numpy and JAX arrays both work."""
    h = 1.0
    for (b2, b1, b0), (a2, a1, a0), _ in _sections():
        h = h * (b2 * s**2 + b1 * s + b0) / (a2 * s**2 + a1 * s + a0)
    return h


def wk_response(f_hz: ArrayLike) -> Complex[Array, "..."]:
    """The analog ISO 2631-1 Wk weighting at frequencies `f_hz` (Hz, any shape).

    **Returns:** the complex response Wk(j 2 pi f) (dimensionless); its `abs` is the
    gain the standard tabulates (0.418 at 0.5 Hz, 1.054 at 6.3 Hz, ...).
    """
    f = jnp.asarray(f_hz)
    return _analog(2j * jnp.pi * f)


def wk_gain(f_hz: ArrayLike) -> Float[Array, "..."]:
    """|Wk(f)|, dimensionless, at frequencies `f_hz` (Hz)."""
    return jnp.abs(wk_response(f_hz))


def warn_if_dt_too_coarse(dt) -> None:
    """Warn when the 100 Hz band limit is not below the Nyquist frequency (dt >= 5 ms).

    Runs only on a concrete dt (inside `jit` it is a tracer and nothing happens),
    so a `Model` may call it at construction.
    """
    if not is_concrete(dt) or np.asarray(dt).shape != ():
        return
    dt = float(np.asarray(dt))
    if dt >= WK_MAX_DT:
        warn(f"dt = {dt:g} s puts the Nyquist frequency 1/(2 dt) = {0.5 / dt:g} Hz at or below "
             f"the ISO 2631-1 Wk band limit f2 = {WK_F2:g} Hz: the weighted comfort metrics "
             f"lose the band limit and are inaccurate near Nyquist. Use dt < {WK_MAX_DT:g} s.")


def _bilinear(b, a, K):
    """Bilinear transform s = K (1 - 1/z) / (1 + 1/z) of one biquad: (b0, b1, b2, a1, a2)."""
    (b2, b1, b0), (a2, a1, a0) = b, a
    K2 = K * K
    n = (b2 * K2 + b1 * K + b0, 2.0 * (b0 - b2 * K2), b2 * K2 - b1 * K + b0)
    d0, d1, d2 = (a2 * K2 + a1 * K + a0, 2.0 * (a0 - a2 * K2), a2 * K2 - a1 * K + a0)
    return (n[0] / d0, n[1] / d0, n[2] / d0, d1 / d0, d2 / d0)


def _coefficients(dt, dtype):
    """Per section (b0, b1, b2, a1, a2) (a0 = 1) at sample period dt, prewarped.

    Computed in the widest float JAX has (float64 under jaxsus) and rounded once to `dtype`:
    the 0.4 Hz high pass has poles 1.8e-3 from z = 1 at dt = 1 ms, so every float32 rounding
    of its coefficients moves its gain (computed in float32 they cost ~1e-4 in a float32
    run's weighted RMS; rounded once, ~3e-5).
    """
    dt = jnp.asarray(dt).astype(jnp.result_type(float))
    out = []
    for b, a, f_warp in _sections():
        # Prewarp at the section's corner, or at half Nyquist if the corner is above it
        # (keeps w T / 2 <= pi / 4, so the tan is finite).
        wp = 2.0 * jnp.pi * jnp.minimum(f_warp, 0.25 / dt)
        K = wp / jnp.tan(0.5 * wp * dt)
        out.append(tuple(c.astype(dtype) for c in _bilinear(b, a, K)))
    return tuple(out)


def wk_sos(dt, dtype=None) -> Float[Array, "4 6"]:
    """The discrete Wk at sample period `dt` (s) in scipy's `sos` layout.

    Rows are second-order sections (b0, b1, b2, 1, a1, a2), cascaded in order:
    `scipy.signal.sosfilt(wk_sos(dt), a_s)` filters like `wk_update` does.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    rows = [jnp.stack([c[0], c[1], c[2], jnp.ones((), dtype), c[3], c[4]])
            for c in _coefficients(dt, dtype)]
    return jnp.stack(rows)


class WkState(NamedTuple):
    """What the scan carries for the Wk filter: coefficients and delays (small pytree).

    Scalars in tuples, not stacked arrays, so a batched scan never slices columns.
    """

    coef: tuple  # 4 sections x (b0, b1, b2, a1, a2), dimensionless
    z: tuple  # 4 sections x 2 delays (transposed direct form II), m/s^2


def wk_init(dt, dtype=None, shape: tuple[int, ...] = (), *, check_dt: bool = True) -> WkState:
    """The Wk filter at rest, for samples every `dt` s (> 0; warns if dt >= 5 ms).

    **Arguments:**
    - `dt`: sample period, s (may be traced; the coefficients are differentiable in it).
    - `dtype`: float dtype of coefficients and state (default: JAX's default float).
    - `shape`: shape of the samples `wk_update` will get (default: scalars, as under `vmap`).
    - `check_dt`: call `warn_if_dt_too_coarse` (False where the caller already did, e.g. the
      step's `init_state`, whose `Model` warned at construction).
    """
    check_positive("dt", dt, "s")
    if check_dt:
        warn_if_dt_too_coarse(dt)
    dtype = jnp.result_type(float) if dtype is None else dtype
    zero = jnp.zeros(shape, dtype)
    return WkState(coef=_coefficients(dt, dtype), z=(zero,) * 8)


def wk_update(state: WkState, a_s) -> tuple[WkState, Float[Array, "..."]]:
    """Filter one sample: body acceleration `a_s` (m/s^2) to weighted `a_w` (m/s^2).

    Pure; `a_w` at sample k depends on a_s at samples <= k (direct feedthrough).

    **Returns:** `(new_state, a_w)`.
    """
    x = a_s
    z = []
    for (b0, b1, b2, a1, a2), s1, s2 in zip(state.coef, state.z[0::2], state.z[1::2],
                                            strict=True):
        y = b0 * x + s1
        z += [b1 * x - a1 * y + s2, b2 * x - a2 * y]
        x = y
    return WkState(state.coef, tuple(z)), x


def wk_filter(a_s: Float[ArrayLike, "... n"], dt) -> Float[Array, "... n"]:
    """Weight a whole record (time on the last axis) with the in-scan filter, from rest."""
    a_s = jnp.asarray(a_s)
    state = wk_init(dt, a_s.dtype, a_s.shape[:-1])
    _, a_w = jax.lax.scan(wk_update, state, jnp.moveaxis(a_s, -1, 0))
    return jnp.moveaxis(a_w, 0, -1)


class ComfortSums(NamedTuple):
    """Running sums of the weighted acceleration over periods (the scan carries these)."""

    aw2: Array  # sum a_w^2, (m/s^2)^2
    aw4: Array  # sum a_w^4, (m/s^2)^4 (times dt at the end gives the dose)

    @classmethod
    def zeros(cls, dtype, shape: tuple[int, ...] = ()):
        z = jnp.zeros(shape, dtype)
        return cls(z, z)

    def add(self, a_w, weight=1.0):
        """Add one period (weight 0 masks a padded period)."""
        a2 = a_w * a_w
        return ComfortSums(self.aw2 + weight * a2, self.aw4 + weight * a2 * a2)


class ComfortMetrics(NamedTuple):
    """The two ISO 2631-1 figures (arrays: one value per road when batched)."""

    wk_rms_body_acc: Array  # RMS of a_w, m/s^2
    vdv_body_acc: Array  # (sum a_w^4 dt)^(1/4), m/s^1.75


def _root(x, p):
    """x**p with a finite gradient at x = 0 (a flat road); NaN/inf pass through."""
    zero = x == 0
    return jnp.where(zero, 0.0, jnp.where(zero, 1.0, x) ** p)


def comfort_metrics(sums: ComfortSums, n_periods, dt) -> ComfortMetrics:
    """`wk_rms_body_acc` and `vdv_body_acc` from the running sums of `n_periods` periods of dt s."""
    return ComfortMetrics(_root(sums.aw2 / n_periods, 0.5), _root(sums.aw4 * dt, 0.25))


def weighted_metrics(a_s: Float[ArrayLike, "... n"], dt, *, pad: bool = True,
                     return_signal: bool = False):
    """Reference: exact analog Wk weighting of whole records by FFT (numpy, float64).

    **Arguments:**
    - `a_s`: body acceleration, m/s^2, time on the last axis, one sample every `dt` s.
    - `pad`: zero-pad by 20 s before the FFT (default), so the product with Wk(f) is
      the linear convolution with the analog impulse response: the analog filter
      started at rest, as the in-scan filter is. `pad=False` weights the record as
      one period of a periodic signal (the textbook FFT weighting; the two differ
      by the start-up transient: up to 0.3 % on 20 s of simulated a_s).
    - `return_signal`: also return a_w.

    **Returns:** `ComfortMetrics` of numpy arrays (`(..., )`), and a_w `(..., n)` if asked.
    """
    a = np.asarray(a_s, dtype=np.float64)
    dt = float(dt)
    if a.ndim < 1 or a.shape[-1] < 1:
        raise JaxsusError(f"a_s must hold at least one sample on its last axis, got {a.shape}")
    n = a.shape[-1]
    n_fft = n + (math.ceil(_SETTLE_S / dt) if pad else 0)
    if pad:
        n_fft = 1 << (n_fft - 1).bit_length()  # a power of two: fast FFT, more padding
    f = np.fft.rfftfreq(n_fft, dt)
    a_w = np.fft.irfft(np.fft.rfft(a, n_fft, axis=-1) * _analog(2j * np.pi * f), n_fft,
                       axis=-1)[..., :n]
    out = ComfortMetrics(np.sqrt(np.mean(a_w**2, axis=-1)), (np.sum(a_w**4, axis=-1) * dt) ** 0.25)
    return (out, a_w) if return_signal else out


def comfort_band(wk_rms: float) -> str:
    """The ISO 2631-1 comfort reaction to a weighted RMS acceleration `wk_rms` (m/s^2).

    Where the standard's ranges overlap, both labels are named, joined by " to "
    (e.g. 0.55 m/s^2 gives "a little uncomfortable to fairly uncomfortable").
    """
    v = float(np.asarray(wk_rms))
    if not (math.isfinite(v) and v >= 0.0):
        raise JaxsusError(f"wk_rms must be a finite number >= 0 m/s^2, got {v!r}")
    return " to ".join(label for lo, hi, label in COMFORT_BANDS if lo <= v < hi)
