"""The half car (docs/model.md, "The half car"): body heave and pitch, two corners.

States (z_b, v_b, theta, omega, z_u, v_u): body heave at the centre of mass (m, up) and
its velocity (m/s), pitch (rad, nose up) and pitch rate (rad/s), and the two wheels'
displacements and velocities, arrays with a trailing corner axis (front, rear). Every
per-corner quantity (the corners' suspension states, tire forces, actuator forces,
controller memories, metrics) has that trailing axis of length 2, so the contact,
actuator and controller code runs on both corners elementwise.

One road profile serves both wheels: at period k the rear wheel is on sample k and the
front on sample k + N_L, N_L = round(L / (v dt)) (`delay_steps`); the geometry uses the
wheelbase in whole samples, L_eff = N_L v dt (`wheelbase_eff`), l_f and l_r scaled by
L_eff / L.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._params import G, Tire
from .._validate import JaxsusError, check_positive, is_concrete
from ._base import AbstractVehicle
from .quarter_car import DEFAULT_TRAVEL, EndStop, Vehicle

DEFAULT_WHEELBASE = 3.378  # m: L (a HMMWV-sized vehicle)
DEFAULT_BODY_MASS = 840.0  # kg: M, twice the quarter car's m_s (one side of the body)
DEFAULT_PITCH_INERTIA = 1190.0  # kg m^2: I_y = M k_y^2, k_y = 1.19 m
DEFAULT_HALF_CAR_SPEED = 20.0  # m/s
MIN_DELAY_STEPS = 3  # N_L below this is refused: the wheelbase must span a few samples
CORNERS = ("front", "rear")


def flatten_corners(metrics: dict) -> dict:
    """Per-road metrics with a trailing corner axis (the half car's) as two entries each,
    `NAME_front` and `NAME_rear`; the others as they are (numpy arrays)."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v)
        if v.ndim == 2:
            out.update({f"{k}_{c}": v[:, i] for i, c in enumerate(CORNERS)})
        else:
            out[k] = v
    return out
# The parameter file's keys and their units; those one may give per corner.
HALF_CAR_KEYS = {"M": "kg", "I_y": "kg m^2", "l_f": "m", "l_r": "m", "m_u": "kg", "k_s": "N/m",
                 "c_s": "N s/m", "k_t": "N/m", "b": "m", "D": "m"}
PER_CORNER_KEYS = ("m_u", "k_s", "c_s", "k_t", "b", "D")
# The per-corner parameters (scalars: both corners alike; or one value per corner).
CORNER_FIELDS = {"m_u": "kg", "k_s": "N/m", "c_s": "N s/m"}
TIRE_FIELDS = {"k_t": "N/m", "width": "m", "diameter": "m"}


def _corner_array(name: str, x, unit: str):
    arr = jnp.asarray(x)
    if is_concrete(arr) and arr.shape not in ((), (2,)):
        raise JaxsusError(f"{name} must be one number or one per corner (front, rear) {unit}, "
                          f"got shape {arr.shape}")
    return arr


class HalfCar(AbstractVehicle):
    """Half-car parameters (pitch plane, corners front and rear), SI units.

    **Arguments (fields):**
    - `M`: body mass of the half car, kg (> 0). Default 840 kg.
    - `I_y`: pitch moment of inertia, kg m^2 (> 0). Default 1190 kg m^2.
    - `l_f`, `l_r`: centre of mass to the front and rear axle, m (> 0, l_f + l_r = L).
      Default L/2 each.
    - `L`: wheelbase, m (> 0). Default 3.378 m. Static (it sets the wheelbase delay).
    - `m_u`, `k_s`, `c_s`: unsprung mass (kg), suspension stiffness (N/m) and damping
      (N s/m) per corner: one number for both corners or an array (front, rear).
      Defaults: the quarter car's (55 kg, 40 kN/m, 2.5 kN s/m).
    - `tire`: a `Tire` (its fields one number or one per corner). Default `Tire()`.
    - `end_stop`: an `EndStop` (the same at both corners) or None (default).
    - `speed`: forward speed v, m/s (> 0), and `dt` the control period, s (> 0): static;
      they set the wheelbase delay N_L = round(L / (v dt)) samples (at least
      `MIN_DELAY_STEPS`). The model's dt must equal `dt`. Defaults 20 m/s and 1 ms
      (N_L = 169, L_eff = 3.380 m).

    The dynamics use L_eff = N_L v dt with l_f and l_r scaled by L_eff / L
    (`l_f_eff`, `l_r_eff`). Each corner's sprung mass is M l_r / L (front) and
    M l_f / L (rear) (`m_s`); `corner(i)` is corner i as a quarter car `Vehicle`.
    """

    state_names: ClassVar[tuple[str, ...]] = ("z_b", "v_b", "theta", "omega", "z_u", "v_u")
    n_corners: ClassVar[int] = 2

    M: Float[Array, ""]
    I_y: Float[Array, ""]
    l_f: Float[Array, ""]
    l_r: Float[Array, ""]
    m_u: Float[Array, "..."]
    k_s: Float[Array, "..."]
    c_s: Float[Array, "..."]
    tire: Tire
    end_stop: EndStop | None
    L: float = eqx.field(static=True)
    speed: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)

    def __init__(self, M=DEFAULT_BODY_MASS, I_y=DEFAULT_PITCH_INERTIA, l_f=None, l_r=None,
                 L=DEFAULT_WHEELBASE, m_u=55.0, k_s=40e3, c_s=2.5e3, tire: Tire | None = None,
                 end_stop: EndStop | None = None, speed=DEFAULT_HALF_CAR_SPEED, dt=1e-3):
        try:
            L, speed, dt = float(L), float(speed), float(dt)
        except (TypeError, ValueError):
            raise JaxsusError("half_car.L, speed and dt must be numbers (m, m/s, s), got "
                              f"{L!r}, {speed!r}, {dt!r}") from None
        for name, v, unit in (("L", L, "m"), ("speed", speed, "m/s"), ("dt", dt, "s")):
            if not (math.isfinite(v) and v > 0):
                raise JaxsusError(f"half_car.{name} must be in (0, inf) {unit}, got {v:g}")
        self.L, self.speed, self.dt = L, speed, dt
        self.M = jnp.asarray(M)
        self.I_y = jnp.asarray(I_y)
        self.l_f = jnp.asarray(0.5 * L if l_f is None else l_f)
        self.l_r = jnp.asarray(L - self.l_f if l_r is None else l_r)
        self.m_u = _corner_array("half_car.m_u", m_u, "kg")
        self.k_s = _corner_array("half_car.k_s", k_s, "N/m")
        self.c_s = _corner_array("half_car.c_s", c_s, "N s/m")
        self.tire = Tire() if tire is None else tire
        self.end_stop = end_stop

    def __check_init__(self):
        check_positive("half_car.M", self.M, "kg")
        check_positive("half_car.I_y", self.I_y, "kg m^2")
        check_positive("half_car.l_f", self.l_f, "m")
        check_positive("half_car.l_r", self.l_r, "m")
        for name, unit in CORNER_FIELDS.items():
            check_positive(f"half_car.{name}", getattr(self, name), unit)
        if not isinstance(self.tire, Tire):
            raise JaxsusError(f"half_car.tire must be a Tire, got {type(self.tire).__name__}")
        for name, unit in TIRE_FIELDS.items():
            _corner_array(f"half_car.tire.{name}", getattr(self.tire, name), unit)
        if self.end_stop is not None and not isinstance(self.end_stop, EndStop):
            raise JaxsusError("half_car.end_stop must be None or an EndStop, got "
                              f"{type(self.end_stop).__name__}")
        if is_concrete(self.l_f) and is_concrete(self.l_r) and np.ndim(self.l_f) == 0 \
                and np.ndim(self.l_r) == 0:
            s = float(self.l_f) + float(self.l_r)
            if abs(s - self.L) > 1e-9 * self.L:
                raise JaxsusError(f"half_car.l_f + l_r must equal L = {self.L:g} m, got "
                                  f"{float(self.l_f):g} + {float(self.l_r):g} = {s:g} m")
        n = self.delay_steps
        if n < MIN_DELAY_STEPS:
            raise JaxsusError(
                f"half_car.L = {self.L:g} m spans {self.L / (self.speed * self.dt):.3g} road "
                f"samples at speed {self.speed:g} m/s and dt {self.dt:g} s: the wheelbase "
                f"delay N_L = round(L / (v dt)) must be in [{MIN_DELAY_STEPS}, inf) samples")

    # --- geometry ------------------------------------------------------------------------
    @property
    def delay_steps(self) -> int:
        """N_L = round(L / (v dt)): the periods by which the rear wheel follows the front."""
        return int(round(self.L / (self.speed * self.dt)))

    @property
    def wheelbase_eff(self) -> float:
        """L_eff = N_L v dt, m: the wheelbase the dynamics use (a whole number of samples)."""
        return self.delay_steps * self.speed * self.dt

    @property
    def l_f_eff(self):
        """l_f L_eff / L, m."""
        return self.l_f * (self.wheelbase_eff / self.L)

    @property
    def l_r_eff(self):
        """l_r L_eff / L, m."""
        return self.l_r * (self.wheelbase_eff / self.L)

    @property
    def arms(self) -> Float[Array, "2"]:
        """Signed arms (l_f_eff, -l_r_eff), m: z_s = z_b + arms theta at each corner."""
        return jnp.stack([self.l_f_eff, -self.l_r_eff])

    @property
    def dynamic_index(self):
        """I_y / (M l_f l_r), dimensionless (1: the corners' body motions decouple)."""
        return self.I_y / (self.M * self.l_f_eff * self.l_r_eff)

    # --- per-corner quantities (front, rear) -------------------------------------------
    @property
    def m_s(self) -> Float[Array, "2"]:
        """The corners' sprung masses M l_r / L (front), M l_f / L (rear), kg."""
        return self.M * jnp.stack([self.l_r, self.l_f]) / (self.l_f + self.l_r)

    @property
    def static_load(self) -> Float[Array, "2"]:
        """W_s per corner, N: M g l_r / L + m_u g (front), M g l_f / L + m_u g (rear)."""
        return (self.m_s + self.m_u) * G

    @property
    def static_tire_deflection(self) -> Float[Array, "2"]:
        """q_s = W_s / k_t per corner, m."""
        return self.static_load / self.tire.k_t

    @property
    def travel(self) -> Float[Array, ""]:
        """The suspension travel s_max, m (the end stops' or `DEFAULT_TRAVEL`)."""
        if self.end_stop is None:
            return jnp.asarray(DEFAULT_TRAVEL)
        return self.end_stop.travel

    def corner(self, i: int) -> Vehicle:
        """Corner `i` (0 front, 1 rear) as a quarter car: its sprung mass, wheel, spring,
        damper, tire and end stop."""
        if i not in (0, 1):
            raise JaxsusError(f"corner must be 0 (front) or 1 (rear), got {i!r}")

        def pick(x):
            x = jnp.asarray(x)
            return x if x.ndim == 0 else x[i]

        tire = Tire(k_t=pick(self.tire.k_t), width=pick(self.tire.width),
                    diameter=pick(self.tire.diameter))
        return Vehicle(m_s=self.m_s[i], m_u=pick(self.m_u), k_s=pick(self.k_s),
                       c_s=pick(self.c_s), tire=tire, end_stop=self.end_stop)

    # --- the vehicle interface ---------------------------------------------------------
    def rest_state(self, z_static, z_r0):
        # Each wheel z_static below its own road; the body level with the wheels.
        z_u = z_r0 - z_static * jnp.ones(2, jnp.result_type(z_r0))
        z_uf, z_ur = z_u[..., 0], z_u[..., 1]
        L = self.l_f_eff + self.l_r_eff
        theta = (z_uf - z_ur) / L
        z_b = (self.l_r_eff * z_uf + self.l_f_eff * z_ur) / L
        zero = jnp.zeros_like(z_b)
        return (z_b, zero, theta, zero, z_u, jnp.zeros_like(z_u))

    def tire_compression(self, y, z_r):
        return self.static_tire_deflection + z_r - y[4]

    def _corner_body(self, y):
        arms = self.arms
        return y[0][..., None] + arms * y[2][..., None], y[1][..., None] + arms * y[3][..., None]

    def vector_field(self, y, F, W):
        z_s, v_s = self._corner_body(y)
        z_u, v_u = y[4], y[5]
        f_susp = self.k_s * (z_s - z_u) + self.c_s * (v_s - v_u)
        if self.end_stop is not None:
            f_susp = f_susp - self.end_stop.force(z_s - z_u, self.k_s)
        f = F - f_susp  # on the body at each corner
        a_b = (f[..., 0] + f[..., 1]) / self.M
        alpha = (self.l_f_eff * f[..., 0] - self.l_r_eff * f[..., 1]) / self.I_y
        a_u = (f_susp - F + W - self.static_load) / self.m_u
        return (y[1], a_b, y[3], alpha, v_u, a_u)

    def corner_signals(self, y):
        z_s, v_s = self._corner_body(y)
        return z_s, v_s, y[4], y[5]

    def corner_states(self, y, rest):
        z_s, v_s, z_u, v_u = self.corner_signals(y)
        z_s0, _, z_u0, _ = self.corner_signals(rest)
        return ((z_s - z_s0, v_s, z_u - z_u0, v_u),)

    def end_stop_force(self, y):
        z_s, _, z_u, _ = self.corner_signals(y)
        if self.end_stop is None:
            return jnp.zeros_like(z_s)
        return self.end_stop.force(z_s - z_u, self.k_s)

    def body_acceleration(self, dy):
        return dy[1][..., None] + self.arms * dy[3][..., None]

    def road_at_corners(self, z_r, ahead, n_preview: int):
        # ahead: the profile's samples k+1 .. k+N_L+N; the front wheel is on k + N_L
        n = self.delay_steps
        z_c = jnp.stack([ahead[n - 1], z_r], axis=-1)
        if n_preview == 0:
            return z_c, None
        return z_c, jnp.stack([ahead[n:n + n_preview], ahead[:n_preview]], axis=-1)

    def road_start(self, z_r):
        return jnp.stack([z_r[..., self.delay_steps], z_r[..., 0]], axis=-1)

    # --- parameter files ------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, *, speed=DEFAULT_HALF_CAR_SPEED, dt=1e-3,
                  end_stop: EndStop | None = None, source: str = "half-car parameters"
                  ) -> "HalfCar":
        """A half car from a JSON object with keys `M`, `I_y`, `l_f`, `l_r` (L = l_f + l_r)
        and per corner (a number or [front, rear]) `m_u`, `k_s`, `c_s`, `k_t`, `b` (tire
        width), `D` (wheel diameter); SI units; missing keys keep the defaults."""
        if not isinstance(d, dict):
            raise JaxsusError(f"{source}: expected a JSON object with keys "
                              f"{', '.join(HALF_CAR_KEYS)}")
        unknown = sorted(set(d) - set(HALF_CAR_KEYS))
        if unknown:
            raise JaxsusError(f"{source}: unknown key(s) {', '.join(unknown)}; valid keys: "
                              f"{', '.join(HALF_CAR_KEYS)}")
        vals = {}
        for k, v in d.items():
            try:
                arr = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise JaxsusError(f"{source}: {k} must be a number ({HALF_CAR_KEYS[k]})"
                                  ) from None
            if arr.shape != () and not (k in PER_CORNER_KEYS and arr.shape == (2,)):
                what = "a number or [front, rear]" if k in PER_CORNER_KEYS else "a number"
                raise JaxsusError(f"{source}: {k} must be {what} ({HALF_CAR_KEYS[k]}), got {v!r}")
            vals[k] = arr
        l_f = float(vals.get("l_f", 0.5 * DEFAULT_WHEELBASE))
        l_r = float(vals.get("l_r", 0.5 * DEFAULT_WHEELBASE))
        tire = Tire(k_t=vals.get("k_t", 230e3), width=vals.get("b", 0.30),
                    diameter=vals.get("D", 0.90))
        return cls(M=vals.get("M", DEFAULT_BODY_MASS), I_y=vals.get("I_y", DEFAULT_PITCH_INERTIA),
                   l_f=l_f, l_r=l_r, L=l_f + l_r, m_u=vals.get("m_u", 55.0),
                   k_s=vals.get("k_s", 40e3), c_s=vals.get("c_s", 2.5e3), tire=tire,
                   end_stop=end_stop, speed=speed, dt=dt)

    @classmethod
    def from_json(cls, path: str, **kwargs) -> "HalfCar":
        """`from_dict` of the JSON file `path` (`speed`, `dt`, `end_stop` as there)."""
        from .._validate import read_json

        return cls.from_dict(read_json(path, "half-car parameter file"), source=path, **kwargs)

    def describe(self) -> str:
        """One line: the geometry and the wheelbase delay."""
        return (f"half car: M {float(self.M):g} kg, I_y {float(self.I_y):g} kg m^2, "
                f"l_f {float(self.l_f):g} m, l_r {float(self.l_r):g} m, L {self.L:g} m; "
                f"at {self.speed:g} m/s N_L = {self.delay_steps} samples, "
                f"L_eff = {self.wheelbase_eff:.4g} m")
