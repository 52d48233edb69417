# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # jaxsus quickstart
#
# A quarter car on sandy loam over ISO 8608 class C roads at 20 m/s: passive,
# LQR and VIC side by side, then the gradient of the RMS body acceleration with
# respect to every VIC gain. SI units throughout.
#
# This file is a jupytext `py:percent` notebook: open it in Jupyter with
# jupytext, or run it as a script (`python notebooks/01_quickstart.py`).
# `JAXSUS_SMOKE=1` shrinks it for CI.

# %%
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib

if os.environ.get("JAXSUS_SMOKE"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus

# One XLA device per CPU core, so batches of roads shard across all cores.
# Must run before the first JAX computation (the `jaxsus` command does it itself).
jaxsus.use_host_devices()

SMOKE = bool(os.environ.get("JAXSUS_SMOKE"))
N_ROADS, DURATION, DT = (4, 1.0, 1e-3) if SMOKE else (64, 10.0, 1e-3)

# %% [markdown]
# ## Roads and models
# Realisation i of a batch depends only on the seed and i.

# %%
roads = jaxsus.generate_roads(0, jaxsus.iso_road("C", speed=20.0), N_ROADS,
                              jaxsus.n_steps_for(DURATION, DT), DT)
vehicle = jaxsus.Vehicle()
soil = jaxsus.get_soil("sandy_loam_15")
controllers = {"passive": jaxsus.Passive(), "LQR": jaxsus.LQR.design(vehicle),
               "VIC": jaxsus.VIC()}
results = {name: jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil, controller=c),
                                 roads, trajectory=True)
           for name, c in controllers.items()}
passive = results["passive"].metrics
for name, r in results.items():
    rel = r.metrics.relative_to(passive).mean()
    print(f"{name:8s} RMS body acc {float(r.metrics.mean().rms_body_acc):.3f} m/s^2 "
          f"({100 * float(rel.rms_body_acc):.0f} % of passive), "
          f"mean |power| {float(r.metrics.mean().mean_abs_power):.1f} W")

# %% [markdown]
# ## Time histories of road 0

# %%
fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
t = results["passive"].t
for name, r in results.items():
    ax[0].plot(t, r.trajectory.a_s[0], lw=0.8, label=name)
    ax[1].plot(t, 1e3 * (r.trajectory.z_s[0] - r.trajectory.z_u[0]), lw=0.8, label=name)
ax[0].set_ylabel("body acceleration [m/s$^2$]")
ax[1].set_ylabel("suspension deflection [mm]")
ax[1].set_xlabel("time [s]")
ax[0].legend()
if not SMOKE:
    plt.show()

# %% [markdown]
# ## Gradients of the RMS body acceleration with respect to the VIC gains
# One reverse pass through 'simulate' over the whole batch.

# %%
names = ("M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")
model = jaxsus.Model(vehicle=vehicle, terrain=soil, controller=jaxsus.VIC())


def mean_rms_acc(theta):
    m = eqx.tree_at(lambda m: tuple(getattr(m.controller, n) for n in names), model, tuple(theta))
    return jnp.mean(jaxsus.simulate(m, roads, remat_segment=500).metrics.rms_body_acc)


theta0 = jnp.array([float(getattr(model.controller, n)) for n in names])
value, grad = jax.value_and_grad(mean_rms_acc)(theta0)
print(f"mean RMS body acceleration {float(value):.4f} m/s^2")
for n, g, x in zip(names, grad, theta0):
    print(f"  d/d{n:8s} = {float(g): .3e}   (relative sensitivity {float(g * x / value): .3f})")
