"""The modal (pitch-aware) VIC of the half car: the impedance law on heave and on pitch.

The per-corner VIC gives each corner of the half car its own target impedance, each corner
seeing the body as its own sprung mass. The modal VIC instead shapes the body's two modes:
with the heave z_b at the centre of mass and the pitch theta (nose up), both from the
corners' deviations (l_f, l_r the effective arms, L = l_f + l_r),

    z_b = (l_r z_f + l_f z_r) / L,        theta = (z_f - z_r) / L,

and the environmental force and moment the suspensions put on the body,

    F_e = F_e,f + F_e,r,                  M_e = l_f F_e,f - l_r F_e,r,
    F_e,c = k_s,c (z_s,c - z_u,c) + c_s,c (v_s,c - v_u,c),

the heave law asks M_d z_b'' + C_d z_b' + K_d z_b = -F_e of the body mass M and the pitch
law J_d theta'' + C_theta theta' + K_theta theta = -M_e of the pitch inertia I_y, each
with the VIC's variable impedance (`VIC.law`): the heave law's deflection d and
acceleration a are the suspension deflection and the body acceleration at the centre of
mass, the pitch law's the pitch deflection (d_f - d_r) / L (rad) and the pitch
acceleration (rad/s^2), both unit-delayed as in the VIC. The heave force F_h and the
pitch moment M_u go to the corners as the unique pair with F_f + F_r = F_h and
l_f F_f - l_r F_r = M_u:

    F_f = (l_r F_h + M_u) / L,            F_r = (l_f F_h - M_u) / L.

Each mode is a `VIC` whose fields are read in that mode's units: the heave law's as the
VIC's (kg, N s/m, N/m, ...), the pitch law's in rotational ones (M_base kg m^2, C_base
N m s/rad, K_base N m/rad, alpha N m/rad^2, beta kg m^2 s^2/rad, gamma kg m^2/rad, lambda
N m s/rad^2, epsilon kg m^2 s/rad, delta_ref rad, a_ref rad/s^2, ranges likewise).

`ModalVIC.from_corner_vic` gives the modal law that a per-corner VIC amounts to in pure
heave and in pure pitch (corner gains summed for heave; summed with the squared, or for
the deflection- and acceleration-scheduled gains the cubed, arms for pitch; inertias
scaled by M and I_y). On a car with equal corners and l_f = l_r, with constant impedance
(every adaptation gain 0), the two laws give the same forces in any motion; with
adaptation they differ (the corners' |d| and |a| are not the modes').
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._validate import JaxsusError, is_concrete, read_json
from ._base import AbstractController, Deviation
from .vic import DEFAULT_M_MAX, VIC, VIC_KEYS

MODES = ("heave", "pitch")
# The pitch law's units (SI), the VIC's keys.
PITCH_UNITS = {"M_base": "kg m^2", "C_base": "N m s/rad", "K_base": "N m/rad",
               "alpha": "N m/rad^2", "beta": "kg m^2 s^2/rad", "gamma": "kg m^2/rad",
               "lambda": "N m s/rad^2", "epsilon": "kg m^2 s/rad", "delta_ref": "rad",
               "a_ref": "rad/s^2", "M_range": "kg m^2", "C_range": "N m s/rad",
               "K_range": "N m/rad", "f_ref": "Hz"}


def _modes(vehicle, per_corner):
    """(heave, pitch) of a per-corner quantity (trailing axis front, rear)."""
    lf, lr = vehicle.l_f_eff, vehicle.l_r_eff
    L = lf + lr
    return ((lr * per_corner[..., 0] + lf * per_corner[..., 1]) / L,
            (per_corner[..., 0] - per_corner[..., 1]) / L)


def corner_to_modal(values: dict, vehicle) -> tuple[dict, dict]:
    """The heave and pitch values (dicts of the VIC's keys, SI) that the per-corner VIC
    values `values` (each a number or (front, rear); a range [lo, hi] or one per corner)
    amount to in pure heave and pure pitch of the half car `vehicle` (module docstring).
    Keys absent from `values` are absent from the result."""
    arms = np.array([float(vehicle.l_f_eff), float(vehicle.l_r_eff)])
    inertia = np.full(2, float(vehicle.I_y) / float(vehicle.M))  # J_d / M_d as I_y / M
    # Pitch: a corner's stiffness or damping acts at its arm (x l^2); a gain scheduled on
    # the corner's deflection or acceleration (l times the pitch's) once more (x l^3); the
    # inertia terms keep the heave's ratio I_y / M, those scheduled once more (x l).
    weight = {"M_base": inertia, "M_range": inertia, "C_base": arms ** 2, "K_base": arms ** 2,
              "C_range": arms ** 2, "K_range": arms ** 2, "alpha": arms ** 3,
              "lambda": arms ** 3, "epsilon": arms ** 3, "beta": inertia * arms,
              "gamma": inertia * arms}
    heave, pitch = {}, {}
    for key, v in values.items():
        v = np.asarray(v, np.float64)
        if key in ("delta_ref", "a_ref", "f_ref"):  # levels: the corners' mean
            c = np.broadcast_to(v, (2,))
            heave[key] = float(c.mean())
            pitch[key] = float(c.mean() if key == "f_ref" else (c / arms).mean())
            continue
        if key not in weight:
            raise JaxsusError(f"corner_to_modal: unknown VIC key {key!r}")
        if key.endswith("_range"):  # (corner, [lo, hi])
            c = np.broadcast_to(v, (2, 2))
            heave[key] = c.sum(axis=0).tolist()
            pitch[key] = (weight[key][:, None] * c).sum(axis=0).tolist()
        else:
            c = np.broadcast_to(v, (2,))
            heave[key] = float(c.sum())
            pitch[key] = float((weight[key] * c).sum())
    return heave, pitch


class ModalVIC(AbstractController):
    """The half car's modal VIC (module docstring): `heave` and `pitch`, each a `VIC`
    (scalar fields; the pitch law's in rotational units, `PITCH_UNITS`, with its `M_range`
    given: the VIC's default [m_s, 3000] is a mass range). Their `reference` ("absolute"
    or "tracked") may differ. Built from a per-corner VIC by `from_corner_vic`."""

    heave: VIC
    pitch: VIC

    def __check_init__(self):
        for mode in MODES:
            law = getattr(self, mode)
            if not isinstance(law, VIC):
                raise JaxsusError(f"ModalVIC.{mode} must be a VIC, got {type(law).__name__}")
            for key, field in VIC_KEYS.items():
                v = getattr(law, field)
                want = (2,) if key.endswith("_range") else ()
                if v is not None and is_concrete(v) and np.shape(v) != want:
                    raise JaxsusError(f"ModalVIC.{mode}.{key} must be "
                                      + ("[lo, hi]" if want else "one number")
                                      + f", got shape {np.shape(v)}")
        if self.pitch.M_range is None:
            raise JaxsusError("ModalVIC.pitch.M_range must be given ([lo, hi] kg m^2, lo > 0): "
                              "the VIC's default is a mass range")

    @classmethod
    def from_corner_vic(cls, vic: VIC | None = None, vehicle=None) -> "ModalVIC":
        """The modal law a per-corner `vic` (default the untuned `VIC()`) amounts to on the
        `HalfCar` `vehicle` (default `HalfCar()`) in pure heave and pure pitch (module
        docstring); a default M_range ([m_s, 3000] kg per corner) becomes
        [M, 2 x 3000] kg for heave and I_y / M times that for pitch."""
        from ..vehicles import HalfCar

        vic = VIC() if vic is None else vic
        vehicle = HalfCar() if vehicle is None else vehicle
        if getattr(vehicle, "n_corners", 1) != 2:
            raise JaxsusError("ModalVIC runs on a HalfCar")
        values = {}
        for key, field in VIC_KEYS.items():
            v = getattr(vic, field)
            if v is None:  # the default M_range: [m_s, M_max] at each corner
                m_s = np.broadcast_to(np.asarray(vehicle.m_s, np.float64), (2,))
                v = np.stack([m_s, np.full(2, DEFAULT_M_MAX)], axis=-1)
            values[key] = np.asarray(v, np.float64)
        heave, pitch = corner_to_modal(values, vehicle)
        return cls(heave=VIC(**_fields(heave), reference=vic.reference),
                   pitch=VIC(**_fields(pitch), reference=vic.reference))

    def force(self, vehicle, x: Deviation, memory):
        if getattr(vehicle, "n_corners", 1) != 2:
            raise JaxsusError("ModalVIC runs on a HalfCar")
        defl = x.z_s - x.z_u
        F_e = vehicle.k_s * defl + vehicle.c_s * (x.v_s - x.v_u)
        lf, lr = vehicle.l_f_eff, vehicle.l_r_eff
        L = lf + lr
        F_eh = F_e[..., 0] + F_e[..., 1]
        M_e = lf * F_e[..., 0] - lr * F_e[..., 1]
        z_h, theta = _modes(vehicle, x.z_s)
        v_h, omega = _modes(vehicle, x.v_s)
        d_h, d_p = _modes(vehicle, defl)
        acc = memory if self._absolute else memory[0]
        a_h, a_p = _modes(vehicle, acc)  # last period's body accelerations at the corners
        # each mode's position error: from rest, or from its low-passed wheel motion
        e_h = z_h if self.heave.reference == "absolute" else z_h - _modes(vehicle, memory[1])[0]
        e_p = theta if self.pitch.reference == "absolute" else (
            theta - _modes(vehicle, memory[2])[1])
        F_h = self.heave.law(F_eh, jnp.abs(d_h), e_h, v_h, jnp.abs(a_h), vehicle.M)
        M_u = self.pitch.law(M_e, jnp.abs(d_p), e_p, omega, jnp.abs(a_p), vehicle.I_y)
        return jnp.stack([(lr * F_h + M_u) / L, (lf * F_h - M_u) / L], axis=-1)

    @property
    def _absolute(self) -> bool:
        return self.heave.reference == self.pitch.reference == "absolute"

    # The memory, per corner (the step gives it a trailing corner axis): the last period's
    # signed body accelerations, and with a tracked reference the wheels' displacements
    # low-passed at the heave law's and at the pitch law's corner frequency (the low pass
    # is linear: its heave and pitch are those of the corners' filtered values).
    def init_memory(self, dtype):
        zero = jnp.zeros((), dtype)
        return zero if self._absolute else (zero, zero, zero)

    def update_memory(self, memory, body_acc, x, dt):
        if self._absolute:
            return body_acc
        _, zh, zp = memory
        return body_acc, self.heave.track(zh, x.z_u, dt), self.pitch.track(zp, x.z_u, dt)

    # --- parameter files -------------------------------------------------
    def to_dict(self) -> dict:
        """{"heave": VIC.to_dict, "pitch": VIC.to_dict} (the pitch law's in `PITCH_UNITS`)."""
        return {"heave": self.heave.to_dict(), "pitch": self.pitch.to_dict()}

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "modal VIC parameters") -> "ModalVIC":
        """The law of a JSON object with keys "heave" and "pitch", each a VIC parameter
        object (`VIC.from_dict`; the pitch law's M_range given)."""
        if not isinstance(d, dict) or set(d) != set(MODES):
            raise JaxsusError(f"{source}: expected a JSON object with keys heave and pitch "
                              "(each a VIC parameter object)")
        return cls(**{m: VIC.from_dict(d[m], source=f"{source} ({m})") for m in MODES})

    @classmethod
    def from_json(cls, path: str) -> "ModalVIC":
        """`from_dict` of the JSON file `path`."""
        return cls.from_dict(read_json(path, "modal VIC parameter file"), source=path)


def is_modal_dict(d) -> bool:
    """Whether a parameter object is a modal VIC's (keys heave and pitch)."""
    return isinstance(d, dict) and set(d) == set(MODES)


def _fields(values: dict) -> dict:
    return {VIC_KEYS[k]: np.asarray(v) for k, v in values.items()}
