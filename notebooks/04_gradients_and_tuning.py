# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 4. Gradients, sensitivity and tuning
#
# `jaxsus.simulate` is a pure JAX function, so every metric is differentiable
# with respect to every parameter of the model:
#
# - `jax.grad` (reverse mode): one metric, many parameters (gains, the whole
#   vehicle, the soil);
# - `jax.jvp` (forward mode): every metric along one parameter direction;
# - `jaxsus.sweep.sweep`: a vmapped sweep of one parameter with its derivative;
# - `jaxsus.tuning.tune`: gradient-based tuning of the VIC gains (small sizes
#   here; `jaxsus tune` runs the full job).
#
# SI units. `SMOKE_TEST=1` shrinks the sizes for CI.

# %%
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

SMOKE = os.environ.get("SMOKE_TEST") == "1"
if SMOKE:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus
from jaxsus import sweep as jsweep
from jaxsus import tuning

jaxsus.configure()  # float64, one XLA device per core: before any computation

N_ROADS, N_STEPS, DT = (2, 1000, 1e-3) if SMOKE else (16, 5000, 1e-3)
road = jaxsus.iso_road("C", speed=20.0)
roads = jaxsus.generate_roads(0, road, N_ROADS, N_STEPS, DT)
soil = jaxsus.get_soil("sandy_loam_15")
model = jaxsus.Model(terrain=soil, controller=jaxsus.VIC())
print(f"{N_ROADS} ISO C roads x {N_STEPS * DT:g} s, VIC on {soil.name}")

# %% [markdown]
# ## Reverse mode (`jax.grad`, `jax.jacrev`) with respect to one gain
# Replace a leaf with `eqx.tree_at`, simulate, reduce to a scalar, differentiate.
# Here: the mean RMS body acceleration and the mean ISO 2631-1 Wk-weighted RMS
# with respect to the VIC base damping C_base (`jax.jacrev`, reverse mode, for two
# outputs at once).

# %%
def comfort_of_c_base(c_base):
    m = eqx.tree_at(lambda m: m.controller.C_base, model, c_base)
    metrics = jaxsus.simulate(m, roads).metrics
    return jnp.stack([jnp.mean(metrics.rms_body_acc), jnp.mean(metrics.wk_rms_body_acc)])


# Two metrics, one parameter: jax.jacrev gives both derivatives from one compiled pass
# (jax.grad is the same for a scalar function).
c0 = float(model.controller.C_base)
values_c = comfort_of_c_base(c0)
grads_c = jax.jacrev(comfort_of_c_base)(c0)
for name, v, g in zip(("rms_body_acc", "wk_rms_body_acc"), values_c, grads_c):
    print(f"{name:16s} = {float(v):.4f} m/s^2, d/dC_base = {float(g):.3e} (m/s^2)/(N s/m)")


# %% [markdown]
# ## `jax.grad` with respect to the whole vehicle and the soil
# The gradient of a pytree is a pytree of the same shape: one reverse pass gives
# the derivative with respect to every mass, spring, damper and tire field, or
# every Bekker parameter. Shown as elasticities d ln(metric) / d ln(parameter),
# so parameters with different units can be compared.

# %%
def rms_acc_of(vehicle, soil_):
    m = eqx.tree_at(lambda m: (m.vehicle, m.terrain), model, (vehicle, soil_))
    return jnp.mean(jaxsus.simulate(m, roads).metrics.rms_body_acc)


value, (g_veh, g_soil) = jax.value_and_grad(rms_acc_of, argnums=(0, 1))(model.vehicle,
                                                                         model.terrain)
params = {
    "m_s": (model.vehicle.m_s, g_veh.m_s), "m_u": (model.vehicle.m_u, g_veh.m_u),
    "k_s": (model.vehicle.k_s, g_veh.k_s), "c_s": (model.vehicle.c_s, g_veh.c_s),
    "k_t": (model.vehicle.tire.k_t, g_veh.tire.k_t),
    "soil n": (model.terrain.n, g_soil.n), "soil k_c": (model.terrain.k_c, g_soil.k_c),
    "soil k_phi": (model.terrain.k_phi, g_soil.k_phi),
}
elasticity = {k: float(g * x / value) for k, (x, g) in params.items()}
for k, (x, g) in params.items():
    print(f"{k:10s} = {float(x):12.5g}   d/d = {float(g): .3e}   elasticity {elasticity[k]: .3f}")

fig, ax = plt.subplots(figsize=(9, 3.5))
ax.bar(list(elasticity), list(elasticity.values()), color=["tab:blue"] * 5 + ["tab:brown"] * 3)
ax.bar([], [], color="tab:blue", label="vehicle and tire")
ax.bar([], [], color="tab:brown", label="soil (Bekker)")
ax.axhline(0, color="k", lw=0.8)
ax.set_xlabel("parameter")
ax.set_ylabel("d ln(RMS acc) / d ln(param) [-]")
ax.set_title("Elasticity of the mean RMS body acceleration (VIC, sandy loam), jax.grad")
ax.legend()
plt.show()

# %% [markdown]
# ## `jax.jvp`: every metric along one direction, in one forward pass
# Forward mode pushes a tangent through the simulation: here the soil's
# frictional modulus k_phi. The result is checked against a central finite
# difference.

# %%
def metrics_of_kphi(k_phi):
    m = eqx.tree_at(lambda m: m.terrain.k_phi, model, k_phi)
    return jaxsus.simulate(m, roads).metrics.mean()


k_phi0 = float(soil.k_phi)
primal, tangent = jax.jvp(metrics_of_kphi, (k_phi0,), (1.0,))
h = 1e-4 * k_phi0
fd_plus, fd_minus = metrics_of_kphi(k_phi0 + h), metrics_of_kphi(k_phi0 - h)
names = ("rms_body_acc", "wk_rms_body_acc", "rms_susp_defl", "rms_tire_defl", "mean_abs_power")
rel_jvp, rel_fd = [], []
for n in names:
    d = float(getattr(tangent, n))
    fd = (float(getattr(fd_plus, n)) - float(getattr(fd_minus, n))) / (2 * h)
    p = float(getattr(primal, n))
    rel_jvp.append(d * k_phi0 / p)
    rel_fd.append(fd * k_phi0 / p)
    print(f"{n:16s} jvp {d: .4e}   finite difference {fd: .4e}   "
          f"{jaxsus.METRIC_UNITS[n]} per N/m^(n+2)")

fig, ax = plt.subplots(figsize=(9, 3.5))
x = np.arange(len(names))
ax.bar(x - 0.2, rel_jvp, 0.4, label="jax.jvp")
ax.bar(x + 0.2, rel_fd, 0.4, label="central finite difference")
ax.axhline(0, color="k", lw=0.8)
ax.set_xticks(x, names)
ax.set_xlabel("metric")
ax.set_ylabel("d ln(metric) / d ln(k_phi) [-]")
ax.set_title("Sensitivity of every metric to the soil's k_phi (one forward pass)")
ax.legend()
plt.show()

# %% [markdown]
# ## A vmapped sweep with tangents
# `jaxsus.sweep.sweep(model, roads, param, values, fixed=True)` runs every value
# on every road as one compiled batch (`jax.vmap`) and, from the same pass,
# the derivative of every metric (`jax.jvp`). `fixed=True` sets the VIC's
# adaptation gains to 0, as in the paper's Figs 7-9. The short lines are the
# tangents from the derivative.

# %%
values = np.linspace(500.0, 7500.0, 4 if SMOKE else 11)
res = jsweep.sweep(model, roads, "C_base", values, fixed=True)
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
for a, metric, scale, unit in zip(ax, ("rms_body_acc", "rms_susp_defl"), (1.0, 1e3),
                                  ("m/s$^2$", "mm")):
    mean = scale * res.metrics[metric].mean(axis=1)
    slope = scale * res.gradient[metric].mean(axis=1)
    a.plot(res.values, mean, "o-", label="mean over roads")
    half = 0.3 * (values[1] - values[0])
    for j, (v, y, s) in enumerate(zip(res.values, mean, slope)):
        a.plot([v - half, v + half], [y - s * half, y + s * half], "r-", lw=1.5,
               label="derivative (jvp)" if j == 0 else None)
    a.axhline(scale * res.passive[metric].mean(), color="k", ls="--", lw=0.8, label="passive")
    a.set_xlabel(f"C_base [{res.unit}]")
    a.set_ylabel(f"{metric} [{unit}]")
    a.set_title(f"Fixed-impedance sweep of C_base: {metric}")
    a.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## A small tuning run
# `jaxsus.tuning.tune` runs Adam on an unconstrained vector that maps into the
# admissible box of the VIC's gains (`VICSpace`), with fresh training roads each
# step. The default objective is comfort (RMS body acceleration relative to
# passive) with rattle-space and road-holding penalties. Sizes here are tiny
# next to `jaxsus tune`'s defaults (64 roads x 10 s, 100 steps), so the tuned
# gains are only illustrative.

# %%
TUNE_ROADS, TUNE_STEPS, STEPS = (2, 500, 3) if SMOKE else (16, 2000, 30)
result = tuning.tune(model, road, n_roads=TUNE_ROADS, n_steps=TUNE_STEPS, steps=STEPS,
                     lr=0.1, seed=0, progress=False)
hist = result.history
print("history keys:", ", ".join(hist[0]))
for key in ("M_base", "C_base", "K_base"):
    print(f"{key}: {float(getattr(model.controller, key)):.1f} -> "
          f"{float(getattr(result.vic, key)):.1f}")

held = tuning.heldout_roads(0, road, N_ROADS, N_STEPS, DT)
before = jaxsus.simulate(model, held).metrics
after = jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, result.vic), held).metrics
passive = jaxsus.simulate(eqx.tree_at(lambda m: m.controller, model, jaxsus.Passive()),
                          held).metrics
rel_before = float(before.relative_to(passive).mean().rms_body_acc)
rel_after = float(after.relative_to(passive).mean().rms_body_acc)
print(f"held-out RMS body acc: untuned {100 * rel_before:.1f} %, tuned {100 * rel_after:.1f} % "
      "of passive")

fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
steps = [r["step"] for r in hist]
ax[0].plot(steps, [r["loss"] for r in hist], "o-", label="training loss")
ax[0].plot(steps, [r["rel_rms_body_acc"] for r in hist], "s--",
           label="RMS acc / passive (training roads)")
ax[0].set_xlabel("tuning step")
ax[0].set_ylabel("loss [-]")
ax[0].set_title("Adam on the VIC gains (fresh roads every step)")
ax[0].legend()
ax[1].bar(["untuned VIC", "tuned VIC"], [100 * rel_before, 100 * rel_after],
          color=["tab:gray", "tab:green"], label="held-out roads")
ax[1].axhline(100, color="k", ls="--", lw=0.8, label="passive")
ax[1].set_xlabel("controller")
ax[1].set_ylabel("RMS body acc. [% of passive]")
ax[1].set_title("Before and after tuning, on held-out roads")
ax[1].legend()
fig.tight_layout()
plt.show()
