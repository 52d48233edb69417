"""A small neural policy: an equinox MLP from the scaled state, the road ahead and a memory.

Once per period the law reads n = 5 + M inputs, each divided by a fixed scale
(SI, so every input is of order one on an ISO C road at 20 m/s; measured there:
RMS deflection 9-15 mm, v_s 0.05-0.11 m/s, tire deflection 5-9 mm, v_u 0.13-0.37
m/s, 0.2 s road increments 15 mm, a_s 0.4-1.2 m/s^2 for passive and the LQR):

| input | scale |
|---|---|
| z_s - z_u (suspension deflection) | 0.01 m |
| v_s (body velocity) | 0.1 m/s |
| (z_u - z_u0) - (z_r - z_r0) (tire deflection, as the LQR state) | 0.005 m |
| v_u (wheel velocity) | 0.2 m/s |
| z_r[k+jd] - z_r[k], j = 1..M (every d-th previewed sample; M = N / d) | 0.01 m |
| a_s of the previous period (the memory) | 1 m/s^2 |

and commands

    F = F_scale tanh(w . s + mlp(s)),

s the scaled inputs, w a linear part (one weight per input) and mlp an
`equinox.nn.MLP` (`depth` hidden layers of `width` units, tanh by default,
scalar output). The force is bounded smoothly by F_scale (`jaxsus tune`: the
actuator's force limit, else 10 kN, about three times the paper-weight LQR's
largest force on that road, 3.4 kN, so that tanh bends a linear start by at most
4 %). The linear part lets the law start from a linear one
(`MLP.from_linear`: the LQR, or the analytic preview law with its kernel summed
over each block of d samples) with the MLP's last layer zero, so the start *is*
that law up to the tanh's saturation and tuning can only add to it.
"""

from __future__ import annotations

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._validate import JaxsusError, is_concrete, read_json
from ._base import AbstractController, Deviation

DEFAULT_WIDTH = 32
DEFAULT_DEPTH = 2
DEFAULT_DECIMATION = 10  # periods between the previewed samples the MLP reads (10 ms at 1 ms)
DEFAULT_FORCE_SCALE = 10000.0  # N, without an actuator force limit
STATE_SCALE = (0.01, 0.1, 0.005, 0.2)  # m, m/s, m, m/s: the LQR state
PREVIEW_SCALE = 0.01  # m: road increments ahead
ACC_SCALE = 1.0  # m/s^2: the remembered body acceleration
ACTIVATIONS = {"tanh": jax.nn.tanh, "softplus": jax.nn.softplus, "relu": jax.nn.relu}
STATE_NAMES = ("z_s - z_u", "v_s", "z_u - z_r", "v_u")


def check_structure(width, depth, decimation, preview_steps, activation="tanh", *,
                    prefix: str = "MLP.") -> None:
    """`JaxsusError` naming the option and its valid range for a structure that cannot be
    built (`prefix` the option's prefix, e.g. "--mlp-" on the command line)."""
    def integer(name, v, lo):
        if isinstance(v, bool) or int(v) != v or v < lo:
            raise JaxsusError(f"{prefix}{name} must be an integer >= {lo}, got {v!r}")

    integer("width", width, 1)
    integer("depth", depth, 1)
    integer("decimation", decimation, 1)
    if activation not in ACTIVATIONS:
        raise JaxsusError(f"{prefix}activation must be one of {', '.join(ACTIVATIONS)}, got "
                          f"{activation!r}")
    if preview_steps and preview_steps % decimation:
        raise JaxsusError(f"{prefix}decimation must divide the {preview_steps} previewed "
                          f"periods (1 to {preview_steps}), got {decimation}")


class MLP(AbstractController):
    """The neural policy of the module docstring; memory: the previous period's a_s (m/s^2).

    **Fields:**
    - `linear`: the linear part w, shape (n_inputs,), dimensionless (per scaled input, in
      units of F_scale).
    - `layers`: the MLP's `equinox.nn.Linear` layers (those of an `equinox.nn.MLP`
      n_inputs -> scalar; kept as layers so that every leaf is an array: the activation,
      a function, is the static `activation`).
    - `force_scale`: F_scale, N (> 0).
    - `dt`: the control period the law was made for, s (the model's must match).
    - `n_preview`: N, the road samples ahead it reads (0: none); `decimation` d (the MLP
      sees every d-th one, N / d in all).
    - `width`, `depth`, `activation`: the MLP's structure (static).
    """

    linear: Float[Array, " n"] = eqx.field(converter=jnp.asarray)
    layers: tuple[eqx.nn.Linear, ...]
    force_scale: float = eqx.field(static=True, default=DEFAULT_FORCE_SCALE, converter=float)
    dt: float = eqx.field(static=True, default=1e-3, converter=float)
    n_preview: int = eqx.field(static=True, default=0)
    decimation: int = eqx.field(static=True, default=1)
    width: int = eqx.field(static=True, default=DEFAULT_WIDTH)
    depth: int = eqx.field(static=True, default=DEFAULT_DEPTH)
    activation: str = eqx.field(static=True, default="tanh")

    def __check_init__(self):
        check_structure(self.width, self.depth, self.decimation, self.n_preview,
                        self.activation)
        if not (math.isfinite(self.force_scale) and self.force_scale > 0):
            raise JaxsusError(f"MLP.force_scale must be > 0 N, got {self.force_scale}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise JaxsusError(f"MLP.dt must be > 0 s, got {self.dt}")
        if is_concrete(self.linear) and np.shape(self.linear) != (self.n_inputs,):
            raise JaxsusError(f"MLP.linear must have {self.n_inputs} entries (4 state, "
                              f"{self.n_inputs - 5} preview, 1 memory), got shape "
                              f"{np.shape(self.linear)}")

    @property
    def preview_steps(self) -> int:
        """N, the number of road samples ahead the law reads."""
        return self.n_preview

    @property
    def horizon_s(self) -> float:
        """The preview horizon N dt, s."""
        return self.n_preview * self.dt

    @property
    def n_inputs(self) -> int:
        """4 state inputs, N / d preview inputs, 1 memory input."""
        return 5 + (self.n_preview // self.decimation if self.n_preview else 0)

    def input_scales(self) -> np.ndarray:
        """The scale (SI) each input is divided by, in input order."""
        m = self.n_inputs - 5
        return np.asarray(STATE_SCALE + (PREVIEW_SCALE,) * m + (ACC_SCALE,), np.float64)

    def inputs(self, x: Deviation, memory) -> Float[Array, " n"]:
        """The scaled input vector s (module docstring) at a period start."""
        state = jnp.stack([x.z_s - x.z_u, x.v_s, x.z_u - x.z_r, x.v_u])
        parts = [state / jnp.asarray(STATE_SCALE, state.dtype)]
        if self.n_preview:
            if x.preview is None:
                raise JaxsusError("the MLP controller with preview needs the road ahead: run "
                                  "it through jaxsus.simulate (the step serves the window)")
            ahead = x.preview[self.decimation - 1::self.decimation] - x.z_r
            parts.append(ahead / PREVIEW_SCALE)
        parts.append(jnp.reshape(memory / ACC_SCALE, (1,)).astype(state.dtype))
        return jnp.concatenate(parts)

    def force(self, vehicle, x: Deviation, memory):
        s = self.inputs(x, memory)
        return self.force_scale * jnp.tanh(jnp.dot(self.linear, s) + self.mlp(s))

    def mlp(self, s) -> Float[Array, ""]:
        """The MLP's output for scaled inputs `s` (what `equinox.nn.MLP` computes: the
        activation after every hidden layer, none after the last)."""
        act = ACTIVATIONS[self.activation]
        for layer in self.layers[:-1]:
            s = act(layer(s))
        return self.layers[-1](s)[0]

    def init_memory(self, dtype):
        return jnp.zeros((), dtype)  # a_s before the first period: 0

    def update_memory(self, memory, body_acc, x, dt):
        return jnp.asarray(body_acc, jnp.result_type(memory))

    # --- construction ---------------------------------------------------------------------

    @classmethod
    def from_linear(cls, K, K_preview=None, *, dt: float = 1e-3, decimation: int = 1,
                    width: int = DEFAULT_WIDTH, depth: int = DEFAULT_DEPTH,
                    activation: str = "tanh", force_scale: float = DEFAULT_FORCE_SCALE,
                    seed: int = 0) -> "MLP":
        """The policy whose linear part is the linear law u = -K . x - sum_j K_j (z_r[k+j] -
        z_r[k]) (K: 4 gains, [N/m, N s/m, N/m, N s/m]; `K_preview`: N gains, N/m, or None
        for no preview), each block of `decimation` preview gains summed onto the sample
        that ends it; the MLP's hidden layers drawn by equinox's default initialisation from
        `seed`, its last layer zero. So `force` is F_scale tanh(-(linear law) / F_scale)."""
        K = np.asarray(K, np.float64)
        Kp = np.zeros(0) if K_preview is None else np.asarray(K_preview, np.float64)
        n = int(Kp.shape[0])
        check_structure(width, depth, decimation, n, activation)
        if K.shape != (4,) or Kp.ndim != 1:
            raise JaxsusError(f"K must hold 4 gains and K_preview N, got shapes {K.shape}, "
                              f"{Kp.shape}")
        blocks = Kp.reshape(-1, decimation).sum(axis=1) if n else np.zeros(0)
        lin = np.concatenate([-K * np.asarray(STATE_SCALE), -blocks * PREVIEW_SCALE, [0.0]])
        layers = _zero_last(_make_layers(lin.size, width, depth, activation, seed))
        return cls(linear=lin / float(force_scale), layers=layers, force_scale=force_scale, dt=dt,
                   n_preview=n, decimation=int(decimation) if n else 1, width=int(width),
                   depth=int(depth), activation=activation)

    # --- the parameter file ---------------------------------------------------------------

    def to_dict(self) -> dict:
        """The parameter file (JSON-ready): the structure, the input names and scales (SI),
        the linear part and every layer's weight (out x in) and bias, as plain numbers."""
        names = (list(STATE_NAMES) + [f"z_r[k+{(j + 1) * self.decimation}] - z_r[k]"
                                      for j in range(self.n_inputs - 5)] + ["a_s[k-1]"])
        units = ["m", "m/s", "m", "m/s"] + ["m"] * (self.n_inputs - 5) + ["m/s^2"]
        return {"controller": "mlp", "dt": self.dt, "horizon_s": self.horizon_s,
                "preview_steps": self.n_preview, "decimation": self.decimation,
                "width": self.width, "depth": self.depth, "activation": self.activation,
                "force_scale_n": self.force_scale,
                "force": "force_scale_n * tanh(linear . s + mlp(s)), s = inputs / input_scale",
                "input_names": names, "input_units": units,
                "input_scale": self.input_scales().tolist(),
                "linear": np.asarray(self.linear).tolist(),
                "layers": [{"weight": np.asarray(layer.weight).tolist(),
                            "bias": np.asarray(layer.bias).reshape(-1).tolist()}
                           for layer in self.layers]}

    def to_json(self) -> str:
        """`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), indent=1)

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "MLP parameters") -> "MLP":
        """The policy of a parameter file's dict (`to_dict`'s keys; the names, units, scales
        and `force` description are informative and checked against this version's)."""
        if not isinstance(d, dict) or d.get("controller") != "mlp":
            raise JaxsusError(f"{source}: expected an MLP parameter file (a JSON object with "
                              "\"controller\": \"mlp\", written by jaxsus tune --controller mlp)")
        need = ("dt", "preview_steps", "decimation", "width", "depth", "activation",
                "force_scale_n", "linear", "layers")
        missing = [k for k in need if k not in d]
        if missing:
            raise JaxsusError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            width, depth, dec, n = (int(d[k]) for k in ("width", "depth", "decimation",
                                                           "preview_steps"))
            dt, fs = float(d["dt"]), float(d["force_scale_n"])
            lin = np.asarray(d["linear"], np.float64)
            layers = [(np.asarray(lay["weight"], np.float64),
                       np.asarray(lay["bias"], np.float64)) for lay in d["layers"]]
        except (TypeError, ValueError, KeyError):
            raise JaxsusError(f"{source}: the structure must be numbers and each layer a "
                              "weight matrix and a bias list") from None
        check_structure(width, depth, dec, n, d["activation"], prefix=f"{source}: ")
        n_in = 5 + (n // dec if n else 0)
        shapes = ([(width, n_in)] + [(width, width)] * (depth - 1) + [(1, width)])
        if len(layers) != depth + 1 or any(w.shape != s or b.shape != (s[0],)
                                           for (w, b), s in zip(layers, shapes)):
            raise JaxsusError(f"{source}: the layers do not match width {width}, depth "
                              f"{depth} and {n_in} inputs")
        if "input_scale" in d and not np.allclose(d["input_scale"], np.concatenate(
                [STATE_SCALE, [PREVIEW_SCALE] * (n_in - 5), [ACC_SCALE]])):
            raise JaxsusError(f"{source}: input_scale differs from this version's")
        net = eqx.tree_at(lambda ls: [x for lay in ls for x in (lay.weight, lay.bias)],
                          _make_layers(n_in, width, depth, d["activation"], 0),
                          [jnp.asarray(a) for wb in layers for a in wb])
        return cls(linear=lin, layers=net, force_scale=fs, dt=dt, n_preview=n,
                   decimation=dec if n else 1, width=width, depth=depth,
                   activation=d["activation"])

    @classmethod
    def from_json(cls, path: str) -> "MLP":
        """`from_dict` of a JSON file."""
        return cls.from_dict(read_json(path, "MLP parameter file"), source=path)


def _make_layers(n_in, width, depth, activation, seed) -> tuple[eqx.nn.Linear, ...]:
    """The layers of `equinox.nn.MLP(n_in, 1, width, depth)` at equinox's default
    initialisation from `seed`."""
    return tuple(eqx.nn.MLP(n_in, 1, int(width), int(depth), activation=ACTIVATIONS[activation],
                            key=jax.random.PRNGKey(int(seed))).layers)


def _zero_last(layers):
    last = layers[-1]
    return layers[:-1] + (eqx.tree_at(lambda lay: (lay.weight, lay.bias), last,
                                      (jnp.zeros_like(last.weight),
                                       jnp.zeros_like(last.bias))),)
