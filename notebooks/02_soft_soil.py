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
# # 2. Soft-soil physics
#
# How the Bekker soil under the tire changes the quarter car:
#
# 1. the sinkage curves z_0 = f(W) of the built-in soil library (paper eq. 18);
# 2. the tire-soil contact loop: tire force and sinkage solved together, and the
#    soil acting as a spring in series with the tire;
# 3. rigid versus soft frequency response (the paper's Fig. 10) and the
#    series-spring effect across the library;
# 4. why the paper's unit-delay shortcut diverges when the soil is softer than
#    the tire.
#
# Every number comes from the library (`jaxsus.sinkage`, `jaxsus.soft_contact`,
# `jaxsus.frf.linearise`, `jaxsus.simulate`); the notebook only plots. SI units.
# `SMOKE_TEST=1` shrinks the sizes for CI.

# %%
import os
import warnings

import matplotlib
import numpy as np

SMOKE = os.environ.get("SMOKE_TEST") == "1"
if SMOKE:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus
from jaxsus import frf

jaxsus.configure()  # float64, one XLA device per core: before any computation

vehicle = jaxsus.Vehicle()
tire = vehicle.tire
W_s = float((vehicle.m_s + vehicle.m_u) * jaxsus.G)  # static wheel load, N
SOILS = jaxsus.soil_names()[:5] if SMOKE else jaxsus.soil_names()
print(f"static wheel load W_s = {W_s:.0f} N, tire k_t = {float(tire.k_t) / 1e3:.0f} kN/m")
print(f"{len(SOILS)} soils:", ", ".join(SOILS))

# %% [markdown]
# ## 1. Sinkage curves of the soil library
# The rigid-wheel sinkage z_0 = f(W) for each soil, with the static sinkage
# under this car's load marked. The snow soils sink by a large fraction of the
# wheel diameter, where eq. 18 (a small-sinkage approximation) is stretched.

# %%
W = np.linspace(0.0, 2.0 * W_s, 200)
fig, ax = plt.subplots(figsize=(9, 5))
for name in SOILS:
    soil = jaxsus.get_soil(name)
    z = np.asarray(jaxsus.sinkage(soil, W, tire.width, tire.diameter))
    line, = ax.plot(W / 1e3, 1e3 * z, lw=1.0, label=name)
    ax.plot(W_s / 1e3, 1e3 * float(jaxsus.static_sinkage(vehicle, soil)), "o",
            color=line.get_color(), ms=4)
ax.axvline(W_s / 1e3, color="k", ls="--", lw=0.8, label="static load W_s")
ax.set_yscale("log")
ax.set_ylim(0.1, 2000)
ax.set_xlabel("wheel load W [kN]")
ax.set_ylabel("sinkage z$_0$ [mm]")
ax.set_title("Rigid-wheel sinkage of the built-in soils (dots: static sinkage)")
ax.legend(fontsize=7, ncol=2, loc="lower right")
plt.show()

# %% [markdown]
# ## The soil's stiffness under the static load
# `jaxsus.static_soil_stiffness` is dW/dz_0 at W_s. Where it is below the
# tire's k_t the soil is the softer of the two springs in series.

# %%
k_soil = np.array([float(jaxsus.static_soil_stiffness(vehicle, jaxsus.get_soil(n)))
                   for n in SOILS])
z_static = np.array([float(jaxsus.static_sinkage(vehicle, jaxsus.get_soil(n))) for n in SOILS])
for name, k, z in zip(SOILS, k_soil, z_static):
    print(f"{name:28s} static sinkage {1e3 * z:7.1f} mm   k_soil {k / 1e3:8.1f} kN/m   "
          f"{'softer' if k < float(tire.k_t) else 'stiffer'} than the tire")

fig, ax = plt.subplots(figsize=(9, 4))
colors = ["tab:red" if k < float(tire.k_t) else "tab:green" for k in k_soil]
ax.bar(SOILS, k_soil / 1e3, color=colors)
ax.axhline(float(tire.k_t) / 1e3, color="k", ls="--", label="tire k$_t$")
ax.bar([], [], color="tab:red", label="softer than the tire (unit delay diverges)")
ax.bar([], [], color="tab:green", label="stiffer than the tire")
ax.set_yscale("log")
ax.set_ylabel("soil stiffness at W$_s$ [kN/m]")
ax.set_xlabel("soil")
ax.set_title("Tangent soil stiffness under the static load")
ax.tick_params(axis="x", rotation=75, labelsize=7)
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## 2. The contact loop
# With q the tire compression against the undisturbed surface, the tire force
# W = k_t max(0, q - z_0) depends on the sinkage, and the sinkage z_0 = f(W) on
# the force: an algebraic loop that `jaxsus.soft_contact` solves exactly. On
# soil, part of q goes into the ground, so the same compression gives less
# force: the soil is a spring in series with the tire.

# %%
q = np.linspace(0.0, 0.12, 300)
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
ax[0].plot(1e3 * q, float(tire.k_t) * q / 1e3, "k", lw=1.2, label="rigid road (W = k_t q)")
for name in ("sandy_loam_15", "dry_sand", "sandy_loam_23"):
    soil = jaxsus.get_soil(name)
    Wq, z0 = jaxsus.soft_contact(q, tire, soil)
    ax[0].plot(1e3 * q, np.asarray(Wq) / 1e3, lw=1.0, label=name)
    ax[1].plot(1e3 * q, 1e3 * np.asarray(z0), lw=1.0, label=name)
for a in ax:
    a.set_xlabel("tire compression q [mm]")
    a.legend(fontsize=8)
ax[0].axhline(W_s / 1e3, color="gray", ls=":", lw=0.8)
ax[0].set_ylabel("tire force W [kN]")
ax[0].set_title("Contact force: soil in series with the tire")
ax[1].set_ylabel("sinkage z$_0$ [mm]")
ax[1].set_title("Sinkage from the same solve")
plt.show()

# %% [markdown]
# ## 3. Rigid versus soft frequency response
# `frf.linearise(model)` linearises the car about its static equilibrium on the
# terrain in use (`jax.jacfwd` of the library's right-hand side, the contact
# solved exactly), and `.gain_db(f)` is |a_s / z_r| in dB re 1 s^-2.
# `k_eq` is the equivalent contact stiffness at rest: k_t on a rigid road,
# k_t k_soil / (k_t + k_soil) on soil.

# %%
f_hz = frf.frequency_grid(0.3, 30.0, 200 if SMOKE else 2000)
soil = jaxsus.get_soil("sandy_loam_15")
cases = {"rigid": jaxsus.Rigid(), "soft (sandy_loam_15)": soil}
fig, ax = plt.subplots(figsize=(9, 4.5))
for label, terrain in cases.items():
    lin = frf.linearise(jaxsus.Model(vehicle=vehicle, terrain=terrain))
    gain = np.asarray(lin.gain_db(f_hz))
    peaks_hz, peaks_db = frf.find_peaks(f_hz, gain)
    line, = ax.semilogx(f_hz, gain, label=f"{label}: k_eq = {float(lin.k_eq) / 1e3:.0f} kN/m")
    ax.plot(peaks_hz, peaks_db, "v", color=line.get_color())
    print(f"{label:22s} k_eq {float(lin.k_eq) / 1e3:6.1f} kN/m, peaks "
          + ", ".join(f"{f:.2f} Hz / {g:.1f} dB" for f, g in zip(peaks_hz, peaks_db)))
k_s0 = float(jaxsus.static_soil_stiffness(vehicle, soil))
k_t = float(tire.k_t)
print(f"series springs: k_t k_soil / (k_t + k_soil) = {k_t * k_s0 / (k_t + k_s0) / 1e3:.1f} kN/m")
ax.set_xlabel("frequency [Hz]")
ax.set_ylabel("|a$_s$ / z$_r$| [dB re 1 s$^{-2}$]")
ax.set_title("Passive car, road to body acceleration: rigid vs soft soil (triangles: peaks)")
ax.grid(True, which="both", alpha=0.3)
ax.legend()
plt.show()

# %% [markdown]
# ## The series-spring effect across the library
# The softer the soil, the lower k_eq, and the lower the wheel-hop mode (the
# wheel bounces on a softer spring); the body mode moves much less. Each point
# is one soil's linearisation (`Linearisation.modes()`).

# %%
k_eq, f_body, f_wheel = [], [], []
for name in SOILS:
    with warnings.catch_warnings(record=True) as caught:  # the snow soils: deep sinkage
        warnings.simplefilter("always")
        lin = frf.linearise(jaxsus.Model(vehicle=vehicle, terrain=jaxsus.get_soil(name)))
    for w in caught:
        print(f"{name}: warning: {w.message}")
    modes = lin.modes()
    k_eq.append(float(lin.k_eq))
    f_body.append(modes[0]["f_hz"])
    f_wheel.append(modes[-1]["f_hz"])
rigid_modes = frf.linearise(jaxsus.Model(vehicle=vehicle, terrain=jaxsus.Rigid())).modes()
k_eq = np.array(k_eq)

fig, ax = plt.subplots(figsize=(9, 4))
ax.semilogx(k_eq / 1e3, f_wheel, "o", label="wheel-hop mode (soils)")
ax.semilogx(k_eq / 1e3, f_body, "s", label="body mode (soils)")
ax.axhline(rigid_modes[-1]["f_hz"], color="tab:blue", ls="--", lw=0.8,
           label="wheel hop, rigid road")
ax.axhline(rigid_modes[0]["f_hz"], color="tab:orange", ls="--", lw=0.8,
           label="body, rigid road")
ax.axvline(k_t / 1e3, color="k", ls=":", lw=0.8, label="tire k$_t$")
ax.set_xlabel("equivalent contact stiffness k$_{eq}$ [kN/m]")
ax.set_ylabel("mode frequency [Hz]")
ax.set_title("Soil in series with the tire lowers the wheel-hop frequency")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## 4. Why the unit delay diverges
# The paper's ECU shortcut (`Model(contact="unit_delay")`) takes the sinkage
# from the previous control period: W_k = k_t (q - z_0,k-1), z_0,k = f(W_k).
# Near equilibrium that is a fixed-point iteration with slope -k_t / k_soil, so
# it oscillates with period 2 and grows whenever the soil is softer than the
# tire (k_soil < k_t: sandy_loam_15, 197 vs 230 kN/m). jaxsus warns when you
# build such a model; the exact contact (the default) has no such limit. On a
# soil stiffer than the tire (sandy_loam_23, 287 kN/m) the delay converges.

# %%
n_steps = 100 if SMOKE else 300
road_1 = jaxsus.generate_roads(0, jaxsus.iso_road("C", 20.0), 1, n_steps, 1e-3)
fig, ax = plt.subplots(1, 2, figsize=(11, 4), sharey=False)
for a, name in zip(ax, ("sandy_loam_15", "sandy_loam_23")):
    s = jaxsus.get_soil(name)
    for contact in ("exact", "unit_delay"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = jaxsus.Model(vehicle=vehicle, terrain=s, contact=contact)
        for w in caught:
            print(f"{name}, {contact}: warning: {w.message}")
        res = jaxsus.simulate(model, road_1, trajectory=True, throw=False)
        a.plot(1e3 * np.asarray(res.t), 1e3 * np.asarray(res.trajectory.sinkage[0]),
               lw=0.9, marker="." if contact == "unit_delay" else None, ms=3, label=contact)
    k = float(jaxsus.static_soil_stiffness(vehicle, s))
    a.set_title(f"{name}: k_soil {k / 1e3:.0f} kN/m vs k_t {k_t / 1e3:.0f} kN/m")
    a.set_xlabel("time [ms]")
    a.set_ylabel("sinkage z$_0$ [mm]")
    a.legend()
plt.show()
