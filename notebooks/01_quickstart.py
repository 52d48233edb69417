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
# # 1. jaxsus quickstart
#
# A quarter car on sandy loam over ISO 8608 class C roads at 20 m/s: passive,
# LQR and VIC side by side, their metrics (including the ISO 2631-1
# Wk-weighted RMS), then the gradient of the RMS body acceleration with respect
# to every VIC gain. SI units throughout.
#
# This file is a jupytext `py:percent` notebook paired with `01_quickstart.ipynb`
# (`make notebooks` regenerates and executes the `.ipynb`). It also runs as a
# script. `SMOKE_TEST=1` shrinks every size for CI.

# %%
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

SMOKE = os.environ.get("SMOKE_TEST") == "1" or bool(os.environ.get("JAXSUS_SMOKE"))
if SMOKE:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus

# One XLA device per CPU core, so batches of roads shard across all cores.
# Must run before the first JAX computation (the `jaxsus` command does it itself).
jaxsus.configure()  # float64, one XLA device per core: before any computation

N_ROADS, DURATION, DT = (4, 1.0, 1e-3) if SMOKE else (32, 10.0, 1e-3)

# %% [markdown]
# ## Vehicle, soil and roads
# The default quarter car (masses, springs, tire) and one of the built-in Bekker
# soils. A road is a batch of ISO 8608 realisations, one elevation sample per
# control period dt; realisation i depends only on the seed and i.

# %%
vehicle = jaxsus.Vehicle()
soil = jaxsus.get_soil("sandy_loam_15")
print(f"m_s {float(vehicle.m_s):.0f} kg, m_u {float(vehicle.m_u):.0f} kg, "
      f"k_s {float(vehicle.k_s) / 1e3:.0f} kN/m, k_t {float(vehicle.tire.k_t) / 1e3:.0f} kN/m")
print(f"soil {soil.name}: n {float(soil.n)}, k_c {float(soil.k_c) / 1e3:.2f} kN/m^(n+1), "
      f"k_phi {float(soil.k_phi) / 1e3:.1f} kN/m^(n+2); "
      f"static sinkage {1e3 * float(jaxsus.static_sinkage(vehicle, soil)):.1f} mm")

road = jaxsus.iso_road("C", speed=20.0)
roads = jaxsus.generate_roads(0, road, N_ROADS, jaxsus.n_steps_for(DURATION, DT), DT)
print("roads:", roads.shape, "(roads, steps)")

fig, ax = plt.subplots(figsize=(9, 3))
t_road = np.arange(roads.shape[1]) * DT
for i in range(min(3, N_ROADS)):
    ax.plot(t_road, 1e3 * np.asarray(roads[i]), lw=0.8, label=f"road {i}")
ax.set_xlabel("time [s]")
ax.set_ylabel("road elevation [mm]")
ax.set_title("ISO 8608 class C roads at 20 m/s")
ax.legend()
plt.show()

# %% [markdown]
# ## Passive, LQR and VIC on the same roads

# %%
controllers = {"passive": jaxsus.Passive(), "LQR": jaxsus.LQR.design(vehicle),
               "VIC": jaxsus.VIC()}
results = {name: jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c),
                                 roads, trajectory=True)
           for name, c in controllers.items()}
passive = results["passive"].metrics
for name, r in results.items():
    mean = r.metrics.mean()
    rel = r.metrics.relative_to(passive).mean()
    print(f"{name:8s} RMS body acc {float(mean.rms_body_acc):.3f} m/s^2 "
          f"({100 * float(rel.rms_body_acc):.0f} % of passive), "
          f"Wk RMS {float(mean.wk_rms_body_acc):.3f} m/s^2 "
          f"({jaxsus.comfort_band(float(mean.wk_rms_body_acc))}), "
          f"mean |power| {float(mean.mean_abs_power):.1f} W")

# %% [markdown]
# ## Time histories of road 0

# %%
fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
t = results["passive"].t
for name, r in results.items():
    tr = r.trajectory
    ax[0].plot(t, tr.a_s[0], lw=0.8, label=name)
    ax[1].plot(t, 1e3 * tr.susp_defl[0], lw=0.8, label=name)
    ax[2].plot(t, tr.F[0], lw=0.8, label=name)
ax[0].set_ylabel("body acc. [m/s$^2$]")
ax[1].set_ylabel("susp. deflection [mm]")
ax[2].set_ylabel("actuator force [N]")
ax[2].set_xlabel("time [s]")
ax[0].set_title("Road 0: passive, LQR and VIC on sandy loam")
for a in ax:
    a.legend(loc="upper right")
plt.show()

# %% [markdown]
# ## Metrics relative to passive
# Each bar is the mean over the roads of the per-road ratio to the passive car
# on the same road. `wk_rms_body_acc` is the ISO 2631-1 Wk-weighted RMS: Wk
# passes 4-10 Hz (where people are most sensitive) and halves the 1-2 Hz body
# mode, so it ranks controllers by how the vibration feels.

# %%
shown = ("rms_body_acc", "wk_rms_body_acc", "rms_susp_defl", "rms_tire_defl")
fig, ax = plt.subplots(figsize=(9, 3.5))
width = 0.35
x = np.arange(len(shown))
for k, name in enumerate(("LQR", "VIC")):
    rel = results[name].metrics.relative_to(passive).mean()
    ax.bar(x + (k - 0.5) * width, [100 * float(getattr(rel, m)) for m in shown], width,
           label=name)
ax.axhline(100, color="k", lw=0.8, ls="--", label="passive")
ax.set_xticks(x, shown)
ax.set_ylabel("% of passive")
ax.set_title(f"Metrics relative to passive ({N_ROADS} roads x {DURATION:g} s, ISO C, 20 m/s)")
ax.legend()
plt.show()

# %% [markdown]
# ## The Wk-weighted acceleration
# The trajectory carries the weighted signal `a_w` beside `a_s`.

# %%
tr = results["passive"].trajectory
fig, ax = plt.subplots(figsize=(9, 3))
ax.plot(t, tr.a_s[0], lw=0.7, label="a_s (unweighted)")
ax.plot(t, tr.a_w[0], lw=0.7, label="a_w (ISO 2631-1 Wk)")
ax.set_xlabel("time [s]")
ax.set_ylabel("body acceleration [m/s$^2$]")
ax.set_title("Passive car, road 0: body acceleration and its Wk-weighted version")
ax.legend(loc="upper right")
plt.show()

# %% [markdown]
# ## Gradients of the RMS body acceleration with respect to the VIC gains
# One reverse pass through `simulate` over the whole batch gives the derivative
# with respect to all eight gains at once.

# %%
names = ("M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")
model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())


def mean_rms_acc(theta):
    m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in names), model, tuple(theta))
    return jnp.mean(jaxsus.simulate(m, roads, remat_segment=500).metrics.rms_body_acc)


theta0 = jnp.array([float(getattr(model.controller, n)) for n in names])
value, grad = jax.value_and_grad(mean_rms_acc)(theta0)
rel_sens = np.asarray(grad * theta0 / value)
print(f"mean RMS body acceleration {float(value):.4f} m/s^2")
for n, g, s in zip(names, grad, rel_sens):
    print(f"  d/d{n:8s} = {float(g): .3e}   (relative sensitivity {float(s): .3f})")

fig, ax = plt.subplots(figsize=(9, 3))
ax.bar(names, rel_sens, label="d ln(RMS acc) / d ln(gain)")
ax.axhline(0, color="k", lw=0.8)
ax.set_xlabel("VIC gain")
ax.set_ylabel("relative sensitivity [-]")
ax.set_title("Elasticity of the mean RMS body acceleration to each VIC gain")
ax.legend()
plt.show()
