"""Soil with memory ("rut soil"): ground columns that remember their deepest penetration.

Every ground cell along the wheel track is an independent vertical soil column whose
state `zeta` (m) is the deepest penetration it has ever had below the undisturbed
surface. Loading past `zeta` follows Bekker's virgin curve `p = k_w d^n`; below it the
column unloads and reloads along Wong's straight line of slope `k_u(zeta)`; the rut a
wheel leaves is the rebound surface `s = zeta - p_max / k_u`. docs/rut-soil.md states
the model; this module holds its primitives:

- the column law `RutSoil.pressure`, the unloading stiffness `RutSoil.unloading_stiffness`,
  the plastic work `RutSoil.plastic_work` and the rebound depth `RutSoil.rebound_depth`;
- the column modulus `k_w = c_B (k_c / b + k_phi)` calibrated so that a wheel rolling on
  virgin ground carries exactly the memoryless model's eq. 18 (`column_calibration`);
- the vertical soil force on a rigid wheel over a window of cells around its bottom
  dead centre, with its analytic slope (`RutSoil.window_force`);
- the contact solve with the tire in series (`RutSoil.contact`) and under a given load
  (`RutSoil.sinkage_under_load`): a safeguarded Newton iteration with a fixed iteration
  count and implicit gradients;
- the column update `RutSoil.update_window` (`zeta <- max(zeta, d)`).

Every primitive is a pure `jax.numpy` function of arrays with fixed shapes (the window
has `RutSoil.n_cells` cells, a static number), so it can run inside a jitted
`lax.scan`. The steady soil bin and the multi-pass study built on them are
`jaxsus.multipass`.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaln
from jaxtyping import Array, Float

from ._params import Tire
from ._soil import AbstractTerrain, Soil, get_soil, sinkage, wheel_coefficient
from ._validate import JaxsusError, check_nonnegative, check_positive

DEFAULT_UNLOADING_STIFFNESS = 4e8  # k_0, Pa/m
DEFAULT_UNLOADING_SLOPE = 0.0  # A_u, Pa/m^2
DEFAULT_DAMPING = 0.0  # R, Pa s/m (the viscous term is off)
DEFAULT_CELL_SIZE = 5e-3  # m
DEFAULT_WINDOW_FRONT = 0.30  # m ahead of the bottom dead centre
DEFAULT_WINDOW_REAR = 0.10  # m behind it
NEWTON_ITERATIONS = 20  # safeguarded Newton steps of every contact solve (a fixed count)
# The Newton stop (a Newton step below sqrt(rtol) times z) assumes quadratic convergence,
# which W_soil's kinks (a column reaching its past maximum: the slope jumps tenfold) break.
# In float64 sqrt(rtol) is 1.2e-7; in float32 it would be 2.8e-3 and leave errors of 1e-4
# in the metrics (tests/test_rut_float32.py): capped here, float64 is unchanged.
_NEWTON_RTOL_MAX = 1e-6


def _pow(x, n):
    """x^n for x > 0 and 0 elsewhere, with a finite gradient everywhere (double where)."""
    pos = x > 0
    xs = jnp.where(pos, x, 1.0)
    return jnp.where(pos, jnp.exp(n * jnp.log(xs)), 0.0)


def column_calibration(n) -> tuple[Array, Array]:
    """`(B, c_B)`: the beta function B(n+1, 1/2) = Gamma(n+1) Gamma(1/2) / Gamma(n+3/2) and
    the column-modulus factor c_B = 2 (3 - n) / (3 B) that makes a rigid wheel rolling on
    virgin ground (no rear contact) carry exactly eq. 18 (dimensionless; n the Bekker
    exponent)."""
    n = jnp.asarray(n)
    B = jnp.exp(gammaln(n + 1.0) + gammaln(0.5) - gammaln(n + 1.5))
    return B, 2.0 * (3.0 - n) / (3.0 * B)


def column_modulus(soil: Soil, width) -> Float[Array, ""]:
    """k_w = c_B (k_c / b + k_phi), N/m^(n+2): the modulus of one soil column under a
    wheel of width b (m), see `column_calibration`."""
    return column_calibration(soil.n)[1] * soil.modulus(width)


def _line_integral(A, B, xa, xb, dA, dB):
    """`(I, dI/dz)` with I = int_xa^xb max(0, A - B x^2) dx (0 <= xa <= xb, B > 0), and dA,
    dB the slopes of A and B in z. The edge h where the integrand reaches 0 moves with z,
    but the integrand vanishes there (or h sits on a fixed bound): its derivative drops out,
    so h is held constant (also for autodiff, which would see sqrt(A) at A = 0)."""
    pos = A > 0
    x0 = jnp.where(pos, jnp.sqrt(jnp.where(pos, A, 1.0) / B), 0.0)
    h = jax.lax.stop_gradient(jnp.clip(x0, xa, xb))
    span, cube = h - xa, (h ** 3 - xa ** 3) / 3.0
    return A * span - B * cube, dA * span - dB * cube


class RutSoil(eqx.Module):
    """A soil with memory: Bekker soil columns with Wong's unloading line (SI units).

    **Fields:**
    - `soil`: the Bekker `Soil` (n, k_c, k_phi); default the library's default soil.
    - `k_0`: unloading stiffness per unit area, Pa/m (> 0). Default 4e8.
    - `A_u`: growth of the unloading stiffness with the past maximum sinkage, Pa/m^2 (>= 0):
      k_u = k_0 + A_u zeta. Default 0 (a constant unloading stiffness).
    - `cell_size`: ground cell length along the track, m (> 0; static: it fixes the window's
      shape). Default 5 mm.
    - `window_front`, `window_rear`: how far ahead of and behind the wheel's bottom dead
      centre the contact window reaches, m (> 0; static). Defaults 0.30 and 0.10.
    - `damping`: the soil's viscous coefficient R, Pa s/m (>= 0): every loaded cell's pressure
      gains R dz/dt, dz/dt the wheel's sinkage rate, and the sinkage becomes a state of the
      simulation (`RutTerrain.damped`). Default 0: no viscous term, today's contact.

    The window has `n_rear` cells behind the bottom dead centre, one at it and `n_front`
    ahead (`n_cells` in all, offsets `offsets()`); a window state `zeta` is an array of
    `n_cells` past maxima, rear first.

    **Methods** (pure `jnp`, widths and diameters in m, a `Tire` for the wheel's geometry
    and k_t): `column_modulus(width)`, `unloading_stiffness(zeta, width)`,
    `pressure(d, zeta, width)` (the column law), `rebound_depth(zeta, width)`,
    `plastic_work(zeta_in, zeta_out, width)`, `penetration(z, diameter)`,
    `update_window(zeta, z, tire)`, `window_force(z, zeta, tire)` -> (W_soil, dW_soil/dz),
    `contact(q, zeta, tire, z_guess)` -> (W, z) with the tire in series,
    `sinkage_under_load(load, zeta, tire, z_guess)` -> z, `loaded_length(z, zeta, tire)` -> l
    (the viscous term's contact length). docs/rut-soil.md states each.
    """

    soil: Soil = eqx.field(default_factory=get_soil)
    k_0: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_UNLOADING_STIFFNESS)
    A_u: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_UNLOADING_SLOPE)
    cell_size: float = eqx.field(static=True, converter=float, default=DEFAULT_CELL_SIZE)
    window_front: float = eqx.field(static=True, converter=float, default=DEFAULT_WINDOW_FRONT)
    window_rear: float = eqx.field(static=True, converter=float, default=DEFAULT_WINDOW_REAR)
    damping: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=DEFAULT_DAMPING)

    def __check_init__(self):
        if not isinstance(self.soil, Soil):
            raise JaxsusError(f"rut_soil.soil must be a Soil, got {type(self.soil).__name__}")
        check_positive("rut_soil.k_0", self.k_0, "Pa/m")
        check_nonnegative("rut_soil.A_u", self.A_u, "Pa/m^2")
        check_positive("rut_soil.cell_size", self.cell_size, "m")
        check_positive("rut_soil.window_front", self.window_front, "m")
        check_positive("rut_soil.window_rear", self.window_rear, "m")
        check_nonnegative("rut_soil.damping", self.damping, "Pa s/m")

    # -- the window's shape (static) ----------------------------------------------------
    @property
    def n_front(self) -> int:
        """Cells ahead of the bottom dead centre: ceil(window_front / cell_size)."""
        return max(1, math.ceil(round(self.window_front / self.cell_size, 9)))

    @property
    def n_rear(self) -> int:
        """Cells behind the bottom dead centre: ceil(window_rear / cell_size)."""
        return max(1, math.ceil(round(self.window_rear / self.cell_size, 9)))

    @property
    def n_cells(self) -> int:
        """Cells in the window: n_rear + 1 + n_front."""
        return self.n_rear + 1 + self.n_front

    def offsets(self) -> np.ndarray:
        """Cell centres relative to the bottom dead centre, m, rear (negative) first."""
        return (np.arange(self.n_cells) - self.n_rear) * self.cell_size

    # -- one column -----------------------------------------------------------------------
    def column_modulus(self, width) -> Float[Array, ""]:
        """k_w = c_B (k_c / b + k_phi), N/m^(n+2), for a wheel of width b (m)."""
        return column_modulus(self.soil, width)

    def unloading_stiffness(self, zeta, width) -> Float[Array, "..."]:
        """k_u(zeta) = max(k_0 + A_u zeta, p_max / zeta) for zeta > 0, k_0 at zeta = 0, Pa/m.
        The guard keeps the rebound surface at or below the undisturbed one."""
        return self._k_u(jnp.asarray(zeta), self.column_modulus(width))[0]

    def _k_u(self, zeta, k_w):
        """`(k_u, dk_u/dzeta)` at past maxima `zeta`."""
        n = self.soil.n
        pos = zeta > 0
        zs = jnp.where(pos, zeta, 1.0)
        lin = self.k_0 + self.A_u * zeta
        guard = k_w * jnp.exp((n - 1.0) * jnp.log(zs))  # p_max / zeta
        use_lin = lin >= guard
        k_u = jnp.where(pos & ~use_lin, guard, lin)
        dk_u = jnp.where(pos & ~use_lin, (n - 1.0) * guard / zs, self.A_u)
        return k_u, dk_u

    def pressure(self, d, zeta, width) -> Float[Array, "..."]:
        """The column law p(d; zeta), Pa, at penetration `d` (m) of a column whose past
        maximum is `zeta` (m): k_w d^n on the virgin curve (d >= zeta); else the unloading
        line min(k_w d^n, max(0, p_max - k_u (zeta - d))), p_max = k_w zeta^n."""
        d, zeta = jnp.asarray(d), jnp.asarray(zeta)
        k_w = self.column_modulus(width)
        p_max = k_w * _pow(zeta, self.soil.n)
        k_u = self._k_u(zeta, k_w)[0]
        virgin = k_w * _pow(d, self.soil.n)
        line = jnp.maximum(p_max - k_u * (zeta - d), 0.0)
        return jnp.where(d >= zeta, virgin, jnp.minimum(virgin, line))

    def rebound_depth(self, zeta, width) -> Float[Array, "..."]:
        """s = zeta - p_max / k_u(zeta), m: the permanent rut depth of a column with past
        maximum `zeta` (m) once unloaded (0 for zeta = 0; never above the undisturbed
        surface, also not by rounding where the guard k_u = p_max / zeta acts)."""
        zeta = jnp.asarray(zeta)
        k_w = self.column_modulus(width)
        s = zeta - k_w * _pow(zeta, self.soil.n) / self._k_u(zeta, k_w)[0]
        return jnp.maximum(s, 0.0)

    def plastic_work(self, zeta_in, zeta_out, width) -> Float[Array, "..."]:
        """e(zeta_in, zeta_out), J/m^2: the work per unit area to take a column from the rest
        state of past maximum `zeta_in` to that of `zeta_out` (both at zero stress, m):
        k_w (zeta_out^(n+1) - zeta_in^(n+1)) / (n+1) + p_in^2 / (2 k_u,in)
        - p_out^2 / (2 k_u,out); 0 when zeta_out = zeta_in."""
        zi, zo = jnp.asarray(zeta_in), jnp.asarray(zeta_out)
        n = self.soil.n
        k_w = self.column_modulus(width)

        def stored(z):  # k_w z^(n+1)/(n+1) - p^2 / (2 k_u): work in, minus the elastic rebound
            p = k_w * _pow(z, n)
            return k_w * _pow(z, n + 1.0) / (n + 1.0) - p * p / (2.0 * self._k_u(z, k_w)[0])
        return stored(zo) - stored(zi)

    # -- the window -----------------------------------------------------------------------
    def penetration(self, z, diameter, heights=None) -> Float[Array, "n_cells"]:
        """d_m = z + h_m - x_m^2 / D, m: how deep the wheel's lowest point at sinkage `z` (m)
        reaches into each window cell (the wheel surface as the parabola x^2 / D). `heights`:
        each cell's road height above the bottom dead centre's, h_m (m, `n_cells`; the
        enveloping contact), None: 0 (the point road)."""
        x = jnp.asarray(self.offsets(), dtype=jnp.result_type(z, float))
        zc = z if heights is None else z + heights
        return zc - x * x / diameter

    def update_window(self, zeta, z, tire: Tire, heights=None) -> Float[Array, "n_cells"]:
        """The window's past maxima after the wheel has been at sinkage `z` (m):
        zeta <- max(zeta, d_m) (`heights` as `penetration`)."""
        return jnp.maximum(zeta, self.penetration(z, tire.diameter, heights))

    def lowest_contact(self, heights, diameter) -> Float[Array, ""]:
        """min_m (x_m^2 / D - h_m), m (<= 0): the sinkage below which no cell of the window
        with road heights `heights` (m, as `penetration`) is touched, W_soil = 0 (every
        d_m <= 0). 0 on a flat window."""
        x = jnp.asarray(self.offsets(), dtype=jnp.result_type(heights, float))
        return jnp.min(x * x / diameter - heights)

    def window_constants(self, zeta, width, diameter=None) -> tuple:
        """`(p_max, k_u, offset, k_w, C)` from the window's past maxima `zeta` (m): every
        cell's p_max, k_u and `offset = p_max - k_u zeta` (Pa, Pa/m, Pa; the unloading line
        is `offset + k_u d`), the column modulus k_w and eq. 18's wheel coefficient C (for
        a wheel of `diameter`, m; None when not at hand: computed where needed). What
        `window_force` needs of the columns and the soil, held constant while the window
        does not change (a simulator's sub-step): the soil's scalars (a beta function among
        them) are then computed once per sub-step, not in every Newton iteration."""
        zeta = jnp.asarray(zeta)
        k_w = self.column_modulus(width)
        p_max = k_w * _pow(zeta, self.soil.n)
        k_u, _ = self._k_u(zeta, k_w)
        C = None if diameter is None else wheel_coefficient(self.soil, width, diameter)[0]
        return p_max, k_u, p_max - k_u * zeta, k_w, C

    def window_force(self, z, zeta, tire: Tire, constants=None, heights=None
                     ) -> tuple[Array, Array]:
        """`(W_soil, dW_soil/dz)`: the vertical soil force on a rigid wheel at sinkage `z`
        (m) over a window of past maxima `zeta` (`n_cells`, m), N, and its analytic slope,
        N/m (docs/rut-soil.md):

        - front arc (cells at and ahead of the bottom dead centre): g(z) S_f / S_0, with
          g(z) eq. 18's load, S_f the trapezoid sum of the column pressures and S_0 the
          same sum on virgin ground (so a virgin front arc carries exactly g(z));
        - the rear half of the bottom-dead-centre cell: the analytic integral of the
          unloading line from the current maximum max(zeta_0, z);
        - every rear cell: the analytic integral of its unloading line over the cell
          (from the line through its centre where it is loaded past its maximum), at most
          the cell length times the virgin pressure at its centre.

        `constants`: `window_constants(zeta, tire.width, tire.diameter)` when at hand (the same
        values; default: computed here). `heights`: each cell's road height above the bottom
        dead centre's (m, `n_cells`; the enveloping contact: cell m's penetration is
        z + h_m - x_m^2 / D wherever it enters; the front arc's normaliser g / S_0 stays the
        flat ground's, taken at max(z, (2 dx)^2 / D): z may be <= 0 where a raised cell
        ahead carries the wheel); None: the point road (h = 0).
        """
        z = jnp.asarray(z)
        zeta = jnp.asarray(zeta)
        n, b, D, dx = self.soil.n, tire.width, tire.diameter, self.cell_size
        x = jnp.asarray(self.offsets(), dtype=jnp.result_type(z, zeta))
        d = z - x * x / D if heights is None else (z + heights) - x * x / D
        if constants is None:
            constants = self.window_constants(zeta, b, D)
        # The line as p_max - k_u (zeta - d): zeta - d is exact where the two are close
        # (Sterbenz), so its rounding is eps p_max; offset + k_u d would cancel two terms of
        # size k_u zeta ~ 100 p_max (an error of ~100 eps p_max, 1e-5 p_max in float32).
        p_max, k_u, _, k_w, C = constants
        m = (2.0 * n + 1.0) / 2.0  # eq. 18's exponent (`wheel_coefficient`)
        if C is None:
            C = wheel_coefficient(self.soil, b, D)[0]
        virgin = k_w * _pow(d, n)
        # n k_w d^(n-1) = n virgin / d: one power per cell, not two (they are the costly ops)
        pos = d > 0
        dvirgin = jnp.where(pos, n * virgin / jnp.where(pos, d, 1.0), 0.0)
        is_rear = np.arange(self.n_cells) < self.n_rear  # static masks
        w = np.where(is_rear, 0.0, 1.0)
        w[self.n_rear] = 0.5
        w = jnp.asarray(w, dtype=x.dtype)  # a float64 numpy array would promote float32 runs

        # Front arc.
        line_raw = p_max - k_u * (zeta - d)
        line = jnp.maximum(line_raw, 0.0)
        reload = d < zeta
        on_line = reload & (line < virgin)
        p = jnp.where(reload, jnp.minimum(virgin, line), virgin)
        dp = jnp.where(on_line, jnp.where(line_raw > 0, k_u, 0.0), dvirgin)
        S_f, dS_f = jnp.sum(w * p), jnp.sum(w * dp)
        if heights is None:
            S_0, dS_0 = jnp.sum(w * virgin), jnp.sum(w * dvirgin)
            g, dg = C * _pow(z, m), m * C * _pow(z, m - 1.0)
        else:  # a Python branch: the point road's program is unchanged
            # The normaliser g(z) / S_0(z) stays the flat ground's, the quadrature correction
            # of the trapezoid sum. It vanishes with z (S_0 -> k_w z^n / 2, g ~ z^(n + 1/2)),
            # and a wheel riding on a raised cell ahead has z <= 0: taken at
            # max(z, z_c), z_c = (2 dx)^2 / D (the flat contact two cells long), so that the
            # front arc stays b dx S_f times a bounded factor. z >= z_c: exactly g S_f / S_0.
            above = z >= 4.0 * dx * dx / D
            z_n = jnp.maximum(z, 4.0 * dx * dx / D)
            d_0 = z_n - x * x / D
            virgin_0 = k_w * _pow(d_0, n)
            pos_0 = d_0 > 0
            dvirgin_0 = jnp.where(pos_0, n * virgin_0 / jnp.where(pos_0, d_0, 1.0), 0.0)
            S_0 = jnp.sum(w * virgin_0)
            dS_0 = jnp.where(above, jnp.sum(w * dvirgin_0), 0.0)
            g, dg = C * _pow(z_n, m), jnp.where(above, m * C * _pow(z_n, m - 1.0), 0.0)
        has = S_0 > 0
        S_0s = jnp.where(has, S_0, 1.0)
        front = jnp.where(has, g * S_f / S_0s, 0.0)
        dfront = jnp.where(has, dg * S_f / S_0s + g * (dS_f * S_0 - S_f * dS_0) / (S_0s * S_0s),
                           0.0)

        # Rear half of the bottom-dead-centre cell: the line from the current maximum.
        i0 = self.n_rear
        zeta_0 = zeta[i0]
        z0 = z if heights is None else z + heights[i0]  # heights[i0] is 0 in the simulator
        past = z0 > zeta_0
        top = jnp.maximum(zeta_0, z0)
        k_u0, dk_u0 = self._k_u(top, k_w)
        A0 = k_w * _pow(top, n) - k_u0 * (top - z0)
        dA0 = jnp.where(past, n * k_w * _pow(z0, n - 1.0), k_u0)
        dB0 = jnp.where(past, dk_u0 / D, 0.0)
        zero = jnp.zeros_like(z)
        I0, dI0 = _line_integral(A0, k_u0 / D, zero, zero + 0.5 * dx, dA0, dB0)

        # Rear cells: each one's line over the cell, capped by the virgin pressure.
        r = slice(0, self.n_rear)
        xr = jnp.abs(x[r])
        past_r = d[r] > zeta[r]
        z_r = z if heights is None else z + heights[r]  # the cells' own surface
        A = jnp.where(past_r, virgin[r] + k_u[r] * xr * xr / D,
                      p_max[r] - k_u[r] * (zeta[r] - z_r))
        dA = jnp.where(past_r, dvirgin[r], k_u[r])
        line_int, dline = _line_integral(A, k_u[r] / D, xr - 0.5 * dx, xr + 0.5 * dx, dA, 0.0)
        cap = dx * virgin[r]
        under = line_int <= cap
        I_r = jnp.where(under, line_int, cap)
        dI_r = jnp.where(under, dline, dx * dvirgin[r])

        W = front + b * (I0 + jnp.sum(I_r))
        dW = dfront + b * (dI0 + jnp.sum(dI_r))
        return W, dW

    def loaded_length(self, z, zeta, tire: Tire, constants=None, heights=None
                      ) -> Float[Array, ""]:
        """l(z), m: the length of the window over which the wheel at sinkage `z` (m) presses
        its cells (`zeta`, `constants`, `heights` as `window_force`). Cell m carries pressure
        where the wheel's surface lies below the cell's rebound surface, d(x) = z + h_m -
        x^2 / D > t_m, t_m = max(0, s(zeta_m)) (s the rebound depth of the cell's past
        maximum: 0 on virgin ground, the rut a past pass left elsewhere); over the cell's
        span [x_a, x_b] of |x| (the bottom-dead-centre cell: two half-cells [0, dx/2]) the
        loaded part is clip(sqrt(D (z + h_m - t_m)), x_a, x_b) - x_a.
        l is the sum over the cells: continuous in z; sqrt(D z) ahead of the wheel plus the
        rear arc's reach on a first pass. The viscous term's area per unit width."""
        z = jnp.asarray(z)
        zeta = jnp.asarray(zeta)
        b, D, dx = tire.width, tire.diameter, self.cell_size
        x = jnp.asarray(self.offsets(), dtype=jnp.result_type(z, zeta))
        zc = z if heights is None else z + heights
        if constants is None:
            constants = self.window_constants(zeta, b, D)
        p_max, k_u = constants[0], constants[1]
        # the cells' rebound surfaces, held over the sub-step with the constants (0 on virgin
        # ground): exact on a virgin front arc (loaded out to sqrt(D z)) and behind the wheel
        t = jnp.maximum(zeta - p_max / k_u, 0.0)
        reach2 = D * (zc - t)
        pos = reach2 > 0
        reach = jnp.where(pos, jnp.sqrt(jnp.where(pos, reach2, 1.0)), 0.0)
        ax = np.abs(self.offsets())
        lo, hi = np.maximum(ax - 0.5 * dx, 0.0), ax + 0.5 * dx
        lo[self.n_rear], hi[self.n_rear] = 0.0, 0.5 * dx  # one half-cell each side of BDC
        span = np.where(np.arange(self.n_cells) == self.n_rear, 2.0, 1.0)  # BDC: both halves
        lo, hi = jnp.asarray(lo, x.dtype), jnp.asarray(hi, x.dtype)
        return jnp.sum(jnp.asarray(span, x.dtype) * (jnp.clip(reach, lo, hi) - lo))

    # -- the contact solves ---------------------------------------------------------------
    def contact(self, q, zeta, tire: Tire, z_guess=None, *,
                iterations: int = NEWTON_ITERATIONS, constants=None,
                rtol: float | None = None, heights=None) -> tuple[Array, Array]:
        """`(W, z)`: tire force (N) and sinkage (m) with the tire in series, at tire
        compression `q` against the undisturbed surface (m) over the window `zeta`.

        z solves k_t (q - z) = W_soil(z; zeta) on [0, q] (a safeguarded Newton iteration,
        `iterations` steps from `z_guess`, default q; the answer does not depend on the
        guess); W = k_t (q - z). q <= 0 is lift-off: W = 0, z = 0. Gradients by implicit
        differentiation (in q, the tire, the soil and the window). `constants`: the
        window's `window_constants`, when at hand (the iteration then also starts without
        evaluating the bracket's ends: the simulator's fast path). `rtol`: stop early once a
        step is below `rtol` times the sinkage, or a Newton step below min(sqrt(rtol), 1e-6)
        times it (at most `iterations` steps, a `lax.while_loop`); None (default): always
        `iterations` steps.

        `heights`: the cells' road heights above the bottom dead centre's (m, the enveloping
        contact, see `window_force`); the wheel may then ride on a cell ahead with its lowest
        point above the bottom dead centre's surface: z lies in [z_lo, q] with z_lo =
        `lowest_contact(heights, D)` <= 0, and q <= z_lo is lift-off."""
        q = jnp.asarray(q)
        zeta = jnp.asarray(zeta)
        if heights is None:
            zero = jnp.zeros_like(q)
        else:  # a Python branch: the point road's program is unchanged (z_lo = 0 there)
            heights = jnp.asarray(heights)
            zero = jax.lax.stop_gradient(
                jnp.broadcast_to(self.lowest_contact(heights, tire.diameter), q.shape)
            ).astype(q.dtype)
        pos = q > zero
        q_safe = jnp.where(pos, q, zero + 1.0)
        guess = q_safe if z_guess is None else jax.lax.stop_gradient(jnp.asarray(z_guess))
        guess = jnp.clip(guess, zero, q_safe)
        hi = jax.lax.stop_gradient(q_safe)
        if constants is None:
            z = _root(_tire_residual, (q_safe, self, zeta, tire, heights), zero, hi, guess,
                      None, iterations, rtol)
        else:
            # The end residuals without evaluating the window: h(z_lo) = k_t (q - z_lo)
            # exactly (the soil carries nothing where no cell is touched, every rebound
            # surface being at or below the undisturbed one), and h(q) = -W_soil(q)
            # estimated as -k_t (q - z_lo) (a soil as stiff as the tire): they only place the
            # regula falsi points.
            f_lo = jax.lax.stop_gradient(tire.k_t * (q_safe - zero))
            z = _root(_tire_residual_held,
                      (q_safe, self, zeta, tire, tuple(constants), heights), zero, hi, guess,
                      (f_lo, -f_lo), iterations, rtol)
        W = tire.k_t * (q_safe - z)
        return jnp.where(pos, W, 0.0), jnp.where(pos, z, 0.0)

    def sinkage_under_load(self, load, zeta, tire: Tire, z_guess=None, *,
                           iterations: int = NEWTON_ITERATIONS) -> Float[Array, ""]:
        """Sinkage z, m, of a rigid wheel carrying the vertical load `load` (N) over the
        window `zeta`: the root of W_soil(z; zeta) = load (a safeguarded Newton iteration
        in a bracket found on a fixed grid above the window's deepest cell; implicit
        gradients). A load <= 0 gives 0."""
        load = jnp.asarray(load)
        zeta = jnp.asarray(zeta)
        pos = load > 0
        W = jnp.where(pos, load, 1.0)
        sg = jax.lax.stop_gradient
        z_e = sg(sinkage(self.soil, W, tire.width, tire.diameter))  # eq. 18's sinkage
        cand = sg(jnp.max(zeta)) + z_e * 2.0 ** jnp.arange(-2.0, 6.0, dtype=z_e.dtype)
        Wc = sg(jax.vmap(lambda c: self.window_force(c, zeta, tire)[0])(cand))
        above = Wc >= sg(W)
        hi = jnp.where(jnp.any(above), jnp.min(jnp.where(above, cand, jnp.inf)), cand[-1])
        lo = jnp.maximum(jnp.max(jnp.where(above, 0.0, cand)), 0.0)
        guess = 0.5 * (lo + hi) if z_guess is None else sg(jnp.asarray(z_guess))
        guess = jnp.clip(guess, lo, hi)
        z = _root(_load_residual, (W, self, zeta, tire), lo, hi, guess, None, iterations, None)
        return jnp.where(pos, z, 0.0)


def _tire_residual(z, theta):
    q, rut, zeta, tire, heights = theta
    W, dW = rut.window_force(z, zeta, tire, heights=heights)
    return tire.k_t * (q - z) - W, -tire.k_t - dW


def _tire_residual_held(z, theta):
    q, rut, zeta, tire, constants, heights = theta
    W, dW = rut.window_force(z, zeta, tire, constants, heights=heights)
    return tire.k_t * (q - z) - W, -tire.k_t - dW


def _load_residual(z, theta):
    load, rut, zeta, tire = theta
    W, dW = rut.window_force(z, zeta, tire)
    return load - W, -dW


def _rtsafe(residual, theta, lo, hi, guess, iterations, rtol=None, f_ends=None):
    """Root of a decreasing `residual(z, theta) -> (f, df/dz)` with f(lo) >= 0 >= f(hi), for
    a fixed number of iterations: Newton's step where it stays in the bracket and at least
    halves the step before last (Numerical Recipes' rtsafe), else the Illinois regula falsi
    point of the bracket (not bisection: W_soil's slope jumps by an order of magnitude where
    a column reaches its past maximum, and a bracket straddling such a kink keeps failing
    Newton's test; regula falsi with the Illinois halving leaves the kink behind in a few
    steps and converges superlinearly on the smooth piece). `rtol` not None: stop once a
    step is below rtol |z|, or a Newton step below min(sqrt(rtol), 1e-6) |z| (Newton's
    error is then of order rtol where it converges quadratically; the cap for float32's
    large rtol, see `_NEWTON_RTOL_MAX`), in a `lax.while_loop` of at most
    `iterations` steps. `f_ends`: the residuals at lo and hi, or estimates of them (they
    only place the regula falsi points, not the root), instead of two evaluations."""
    if f_ends is None:
        f_lo, f_hi = residual(lo, theta)[0], residual(hi, theta)[0]
    else:
        f_lo, f_hi = f_ends
    eps = jnp.finfo(jnp.result_type(guess)).eps

    def step(c):
        z, lo, hi, f_lo, f_hi, last, dx_old, dx = c
        f, s = residual(z, theta)
        up = f > 0  # the root lies above z
        # Illinois: an end kept twice in a row has its residual halved.
        f_lo = jnp.where(up, f, jnp.where(last < 0, 0.5 * f_lo, f_lo))
        f_hi = jnp.where(up, jnp.where(last > 0, 0.5 * f_hi, f_hi), f)
        lo, hi = jnp.where(up, z, lo), jnp.where(up, hi, z)
        last = jnp.where(up, 1, -1).astype(jnp.int32)
        falling = s < 0
        zn = z - jnp.where(falling, f / jnp.where(falling, s, -1.0), 0.0)
        # A converged iterate stays put (its Newton step is at rounding level), so the fixed
        # count never moves it away again.
        settled = jnp.abs(zn - z) <= 4.0 * eps * jnp.abs(z)
        ok = falling & (zn >= lo) & (zn <= hi) & (
            settled | (jnp.abs(2.0 * f) <= jnp.abs(dx_old * s)))
        span = f_lo - f_hi
        falsi = jnp.where(span > 0, lo + (hi - lo) * f_lo / jnp.where(span > 0, span, 1.0),
                          0.5 * (lo + hi))
        z_new = jnp.where(ok, zn, jnp.clip(falsi, lo, hi))
        return (z_new, lo, hi, f_lo, f_hi, last, dx, z_new - z), ok

    width = hi - lo
    start = (guess, lo, hi, f_lo, f_hi, jnp.zeros((), jnp.int32), width, width)
    if rtol is None:
        return jax.lax.fori_loop(0, iterations, lambda _, c: step(c)[0], start)[0]
    newton_rtol = min(math.sqrt(rtol), _NEWTON_RTOL_MAX)

    def more(c):
        it, c, newton = c
        small = jnp.abs(c[7]) <= jnp.where(newton, newton_rtol, rtol) * jnp.abs(c[0])
        return (it < iterations) & ~small

    def body(c):
        it, c, _ = c
        c, ok = step(c)
        return it + 1, c, ok
    return jax.lax.while_loop(more, body, (0, start, jnp.zeros(jnp.shape(guess), bool)))[1][0]


@partial(jax.custom_jvp, nondiff_argnums=(0, 6, 7))
def _root(residual, theta, lo, hi, guess, f_ends, iterations, rtol):
    return _rtsafe(residual, theta, lo, hi, guess, iterations, rtol, f_ends)


@_root.defjvp
def _root_jvp(residual, iterations, rtol, primals, tangents):
    # Implicit function theorem: f(z(theta), theta) = 0 gives dz = -(df/dtheta . dtheta) / f'.
    # The bracket, the guess and the end residuals change the iteration, not the root: their
    # tangents drop.
    theta, lo, hi, guess, f_ends = primals
    z = _root(residual, theta, lo, hi, guess, f_ends, iterations, rtol)
    slope = residual(z, theta)[1]
    _, df = jax.jvp(lambda th: residual(z, th)[0], (theta,), (tangents[0],))
    ok = slope != 0
    return z, jnp.where(ok, -df / jnp.where(ok, slope, 1.0), 0.0)


DEFAULT_RUT_SPEED = 20.0  # m/s (the road generator's default speed)


def default_substeps(speed: float, dt: float, cell_size: float = DEFAULT_CELL_SIZE) -> int:
    """n_sub = ceil(v dt / cell_size): sub-steps per control period so that the ground cells,
    v dt / n_sub long, are at most `cell_size` (m; v in m/s, dt in s). 4 at 20 m/s and 1 ms."""
    return max(1, math.ceil(round(speed * dt / cell_size, 9)))


class RutTerrain(AbstractTerrain):
    """The rut soil as the terrain of a simulation: `Model(terrain=RutTerrain(...))`.

    The ground along the wheel track is cut into cells of length dx_s = v dt / n_sub: the
    wheel crosses one cell per sub-step, n_sub sub-steps per control period (the road
    elevation stays one sample per period). docs/rut-soil.md, "Time stepping".

    **Arguments:**
    - `rut`: a `RutSoil` (soil, k_0, A_u, window lengths); its `cell_size` is the largest
      cell wanted (default `RutSoil()`: 5 mm). The terrain keeps a copy whose `cell_size`
      is dx_s.
    - `speed`: forward speed v, m/s (> 0). Default 20 m/s.
    - `dt`: the control period, s (> 0): the model's dt must equal it. Default 1 ms.
    - `n_sub`: sub-steps per period (an integer >= 1), or None (default):
      ceil(v dt / rut.cell_size) (`default_substeps`), so dx_s <= rut.cell_size.

    - `memory`: True (default). False switches the memory off: every solve is the
      memoryless soil's eq. 18 (the exact contact, on `rut.soil`), run through the same
      sub-steps, window updates and metrics (a check of the time stepping against the
      memoryless model, and the memoryless reference of the rut metrics).

    - `enveloping`: False (default): the window is flat, every cell at the road height of
      the sample held over the period (the point road). True: each cell has its own road
      height, that of the road sample held over the period in which the wheel crosses it
      (cell c of the ground, counted from the start, lies on sample floor(c / n_sub)), so
      cell m's penetration is z + (h_m - z_r) - x_m^2 / D. The contact then reads
      `road_ahead` samples past the wheel's own; on a road of constant height it is the
      point road's exactly. Needs `memory=True` (the memoryless soil has no window).

    `damped`: whether the soil's viscous term runs (static, from `rut.damping` > 0 at
    construction; a traced `rut.damping` counts as damped). Damped, the sinkage is a state
    of the simulation, integrated with the vehicle's RK4 stages (docs/rut-soil.md); the
    explicit stages are stable while h = dt / n_sub stays below about 2.8 times the time
    constant R b l / (k_t + k_soil) (`RutContact.check` warns). Needs `memory=True` and
    `enveloping=False`.

    `speed`, `dt`, `n_sub`, `memory`, `enveloping` and `damped` are static (they fix the
    window's shape, the sub-step count and the program). The ground ahead of the (front)
    wheel is virgin (zeta = 0); a half car's rear wheel rolls in the front's rut.
    """

    rut: RutSoil
    speed: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    n_sub: int = eqx.field(static=True)
    memory: bool = eqx.field(static=True)
    enveloping: bool = eqx.field(static=True)
    damped: bool = eqx.field(static=True)

    def __init__(self, rut: RutSoil | None = None, *, speed=DEFAULT_RUT_SPEED, dt=1e-3,
                 n_sub=None, memory: bool = True, enveloping: bool = False):
        rut = RutSoil() if rut is None else rut
        if not isinstance(rut, RutSoil):
            raise JaxsusError(f"rut_terrain.rut must be a RutSoil, got {type(rut).__name__}")
        try:
            speed, dt = float(speed), float(dt)
        except (TypeError, ValueError):
            raise JaxsusError("rut_terrain.speed and dt must be numbers (m/s, s), got "
                              f"{speed!r}, {dt!r}") from None
        for name, v, unit in (("speed", speed, "m/s"), ("dt", dt, "s")):
            if not (math.isfinite(v) and v > 0):
                raise JaxsusError(f"rut_terrain.{name} must be in (0, inf) {unit}, got {v:g}")
        if n_sub is None:
            n_sub = default_substeps(speed, dt, rut.cell_size)
        if isinstance(n_sub, bool) or not isinstance(n_sub, (int, np.integer)) or n_sub < 1:
            raise JaxsusError(f"rut_terrain.n_sub must be an integer >= 1, got {n_sub!r}")
        if not isinstance(enveloping, (bool, np.bool_)):
            raise JaxsusError(f"rut_terrain.enveloping must be True or False, got "
                              f"{enveloping!r}")
        if enveloping and not memory:
            raise JaxsusError("rut_terrain.enveloping=True needs memory=True (the memoryless "
                              "soil has no window of cells)")
        # A Python-level flag: R = 0 runs exactly the undamped program (no state z). A traced
        # R (a gradient in it) is taken as R > 0.
        try:
            damped = bool(np.any(np.asarray(rut.damping) > 0.0))
        except (TypeError, jax.errors.ConcretizationTypeError,
                jax.errors.TracerArrayConversionError):
            damped = True
        if damped and not memory:
            raise JaxsusError("rut_soil.damping > 0 needs rut_terrain.memory=True (the "
                              "memoryless soil has no window of cells)")
        if damped and enveloping:
            # A rough enveloping window can carry the wheel on one raised cell: a contact a
            # cell long on a stiff unloading line, whose time constant falls below the
            # sub-step (the explicit stages diverge there).
            raise JaxsusError("rut_soil.damping > 0 needs rut_terrain.enveloping=False (the "
                              "viscous soil runs on the point road)")
        self.damped = damped
        self.n_sub = int(n_sub)
        self.speed, self.dt, self.memory = speed, dt, bool(memory)
        self.enveloping = bool(enveloping)
        self.rut = dataclasses.replace(rut, cell_size=speed * dt / self.n_sub)

    @property
    def road_behind(self) -> int:
        """Road samples behind the wheel's own that the window's cells lie on (enveloping;
        else 0): ceil(n_rear / n_sub)."""
        return -((-self.rut.n_rear) // self.n_sub) if self.enveloping else 0

    @property
    def road_ahead(self) -> int:
        """Road samples after the wheel's own that the window's cells lie on in some
        sub-step (enveloping; else 0): floor((n_sub - 1 + n_front) / n_sub)."""
        return (self.n_sub - 1 + self.rut.n_front) // self.n_sub if self.enveloping else 0

    def cell_heights(self, road) -> Float[Array, "... n_sub n_cells"]:
        """Each window cell's road height above the bottom dead centre's, m, at every
        sub-step of a period: `road` holds the samples k - `road_behind` .. k + `road_ahead`
        around the wheel's own k (m, last axis). In sub-step i the cell at offset m lies on
        sample k + floor((i + m) / n_sub) (piecewise constant: the sample held while the
        wheel crosses it); the bottom dead centre's (m = 0) is sample k, so its height is
        0 and a road of constant height gives 0 everywhere."""
        n_b = self.road_behind
        m = np.arange(self.rut.n_cells) - self.rut.n_rear
        idx = n_b + (np.arange(self.n_sub)[:, None] + m[None, :]) // self.n_sub  # static
        road = jnp.asarray(road)
        return road[..., idx] - road[..., n_b, None, None]

    @property
    def name(self) -> str:
        """The Bekker soil's name (what the command line prints)."""
        return self.rut.soil.name

    @property
    def cell_size(self) -> float:
        """dx_s = v dt / n_sub, m: the ground cell, crossed in one sub-step."""
        return self.rut.cell_size
