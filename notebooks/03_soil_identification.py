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
# # 3. Soil identification from plate tests
#
# A Bevameter presses circular plates of two or more radii into the soil and
# records pressure against sinkage. From those readings jaxsus identifies the
# Bekker parameters n, k_c and k_phi of sigma = (k_c/b + k_phi) z^n:
#
# - **WLS**, the paper's weighted least squares on the log-linearised law;
# - **OLS**, the same with unit weights;
# - **NLS**, a direct nonlinear least-squares fit (Levenberg-Marquardt in JAX);
#
# with percentile bootstrap intervals. Then: why k_c is poorly identifiable, and
# why that hardly matters for the simulation. The data,
# `jaxsus/data/plate_test_example.csv`, are synthetic (sandy loam 15 %, plates of 50 and
# 100 mm, default noise). `SMOKE_TEST=1` shrinks the sizes for CI.

# %%
import os

import matplotlib
import numpy as np

SMOKE = os.environ.get("SMOKE_TEST") == "1"
if SMOKE:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus

jaxsus.configure()  # float64, one XLA device per core: before any computation

N_BOOT = 50 if SMOKE else 1000          # bootstrap resamples
N_REPLICATES = 20 if SMOKE else 500     # synthetic plate tests in the estimator study
EXAMPLE = jaxsus.identification.example_plate_test_path()  # shipped inside the package
TRUE = jaxsus.get_soil("sandy_loam_15")
print(f"true soil {TRUE.name}: n {float(TRUE.n)}, k_c {float(TRUE.k_c) / 1e3:.2f} kN/m^(n+1), "
      f"k_phi {float(TRUE.k_phi) / 1e3:.2f} kN/m^(n+2)")

# %% [markdown]
# ## The plate test
# `jaxsus.read_plate_test` reads the CSV (columns `plate_radius_m, sinkage_m,
# pressure_pa`) into a validated `PlateTest`.

# %%
test = jaxsus.read_plate_test(os.path.relpath(EXAMPLE))
radii = np.unique(test.radius)
print(f"{len(test.radius)} readings on plates of radius", ", ".join(f"{b * 1e3:.0f} mm"
                                                               for b in radii))
fig, ax = plt.subplots(figsize=(7, 4))
for b in radii:
    sel = test.radius == b
    ax.plot(1e3 * test.sinkage[sel], test.pressure[sel] / 1e3, "o", ms=4,
            label=f"plate b = {b * 1e3:.0f} mm")
ax.set_xlabel("sinkage z [mm]")
ax.set_ylabel("pressure $\\sigma$ [kPa]")
ax.set_title("Plate-sinkage readings (synthetic Bevameter test)")
ax.legend()
plt.show()

# %% [markdown]
# ## WLS, OLS and NLS
# `jaxsus.identify(test, method)` runs one estimator; `format_table1` prints the
# paper's Table 1 layout (k_c in kN/m^(n+1), k_phi in kN/m^(n+2)).

# %%
fits = {m: jaxsus.identify(test, m) for m in jaxsus.IDENTIFY_METHODS}
for method, fit in fits.items():
    print(f"--- {method.upper()} (RMS residual {fit.rms_residual / 1e3:.2f} kPa)")
    print(jaxsus.format_table1(fit))

# %% [markdown]
# The library draws the paper's Fig. 2: points per plate and the fitted curves
# (here for the NLS fit).

# %%
fig2 = jaxsus.plot_identification(test, fits["nls"], title="NLS fit of the plate test")
fig2  # noqa: B018 (the last expression of a cell is displayed)

# %% [markdown]
# ## Bootstrap intervals
# Readings are resampled with replacement within each plate and the estimator
# rerun on every resample; the 2.5 % and 97.5 % quantiles are the 95 % interval.

# %%
boot = {m: jaxsus.identify(test, m, bootstrap=N_BOOT, seed=0) for m in ("wls", "nls")}
true_vals = {"n": float(TRUE.n), "k_c": float(TRUE.k_c), "k_phi": float(TRUE.k_phi)}
for method, fit in boot.items():
    ci = fit.ci
    print(f"{method.upper()}: {ci['n_failed']} of {N_BOOT} resamples failed")
    for p in ("n", "k_c", "k_phi"):
        lo, hi = ci[p]
        print(f"  {p:6s} {getattr(fit, p):12.5g}  [{lo:.5g}, {hi:.5g}]   true {true_vals[p]:.5g}"
              f"  {'(inside)' if lo <= true_vals[p] <= hi else '(OUTSIDE)'}")

fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
for method, fit in boot.items():
    s = fit.samples[np.all(np.isfinite(fit.samples), axis=1)]
    for a, j, scale in zip(ax, range(3), (1.0, 1e-3, 1e-3)):
        a.hist(s[:, j] * scale, bins=30, alpha=0.5, label=f"{method.upper()} bootstrap")
for a, p, scale, unit in zip(ax, ("n", "k_c", "k_phi"), (1.0, 1e-3, 1e-3),
                             ("[-]", "[kN/m$^{n+1}$]", "[kN/m$^{n+2}$]")):
    a.axvline(true_vals[p] * scale, color="k", ls="--", label="true")
    a.set_xlabel(f"{p} {unit}")
    a.set_ylabel("resamples")
    a.set_title(f"bootstrap distribution of {p}")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The estimators over many noisy tests
# `jaxsus.synthetic_plate_test` is a synthetic Bevameter with a stated noise
# model; `jaxsus.identify_many` runs one estimator on many tests at once
# (vmapped). The spread of each estimator is its accuracy on this noise.

# %%
noise = jaxsus.DEFAULT_BEVAMETER_NOISE
tests = [jaxsus.synthetic_plate_test(TRUE, (0.05, 0.1), noise=noise, seed=i)
         for i in range(N_REPLICATES)]
study = {m: jaxsus.identify_many(tests, m) for m in jaxsus.IDENTIFY_METHODS}
fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
for method, est in study.items():
    ok = ~est["failed"]
    for a, p in zip(ax, ("n", "k_c", "k_phi")):
        err = 100 * (est[p][ok] / true_vals[p] - 1)
        a.hist(err, bins=30, alpha=0.5, label=f"{method.upper()} (RMSE "
               f"{np.sqrt(np.mean(err ** 2)):.1f} %)")
for a, p in zip(ax, ("n", "k_c", "k_phi")):
    a.axvline(0, color="k", ls="--", lw=0.8)
    a.set_xlabel(f"error in {p} [% of true]")
    a.set_ylabel("plate tests")
    a.set_title(f"{p}: {N_REPLICATES} noisy tests")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## k_c is poorly identifiable, and it hardly matters
# k_c and k_phi are separated only by the plate-size dependence of the modulus
# k_c/b + k_phi; with two plates `plate_identifiability` gives the factor by
# which a relative modulus error is amplified into k_c and k_phi. But the
# simulator needs the sinkage under the wheel, which depends on the modulus
# itself: propagated through `jaxsus.static_sinkage`, the bootstrap cloud of
# k_c gives a narrow band of static sinkage.

# %%
ident = jaxsus.plate_identifiability(TRUE, (0.05, 0.1))
print(f"error amplification: k_c x{ident['kappa_c']:.0f}, k_phi x{ident['kappa_phi']:.1f}")

vehicle = jaxsus.Vehicle()
s = boot["nls"].samples
s = s[np.all(np.isfinite(s), axis=1)]
z_boot = np.array([float(jaxsus.static_sinkage(vehicle, jaxsus.Soil(n=a, k_c=max(b, 0.0),
                                                                    k_phi=c)))
                   for a, b, c in s])
z_true = float(jaxsus.static_sinkage(vehicle, TRUE))
kc_spread = 100 * np.std(s[:, 1]) / true_vals["k_c"]
z_spread = 100 * np.std(z_boot) / z_true
print(f"bootstrap spread: k_c {kc_spread:.1f} %, static sinkage {z_spread:.2f} %")

fig, ax = plt.subplots(1, 2, figsize=(11, 4))
ax[0].scatter(s[:, 1] / 1e3, s[:, 2] / 1e3, s=6, alpha=0.5, label="NLS bootstrap")
ax[0].plot(true_vals["k_c"] / 1e3, true_vals["k_phi"] / 1e3, "r*", ms=12, label="true")
ax[0].set_xlabel("k$_c$ [kN/m$^{n+1}$]")
ax[0].set_ylabel("k$_\\phi$ [kN/m$^{n+2}$]")
ax[0].set_title("k_c and k_phi trade off against each other")
ax[0].legend()
ax[1].hist(1e3 * z_boot, bins=30, alpha=0.7, label="from bootstrap soils")
ax[1].axvline(1e3 * z_true, color="r", ls="--", label="true soil")
ax[1].set_xlabel("static sinkage of the quarter car [mm]")
ax[1].set_ylabel("resamples")
ax[1].set_title(f"k_c spread {kc_spread:.0f} % -> sinkage spread {z_spread:.1f} %")
ax[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Simulating on the identified soil
# The identified `Soil` goes straight into a `Model`: the metrics on the
# identified and the true soil agree closely.

# %%
N_ROADS, N_STEPS = (2, 1000) if SMOKE else (16, 5000)
roads = jaxsus.generate_roads(0, jaxsus.iso_road("C", 20.0), N_ROADS, N_STEPS, 1e-3)
soils = {"true": TRUE, **{m.upper(): jaxsus.Soil(n=f.n, k_c=f.k_c, k_phi=f.k_phi, name=m)
                          for m, f in fits.items()}}
rms = {k: np.asarray(jaxsus.simulate(jaxsus.Model(terrain=v, controller=jaxsus.VIC()),
                                     roads).metrics.rms_body_acc) for k, v in soils.items()}
for k, v in rms.items():
    print(f"{k:5s} mean RMS body acc {v.mean():.4f} m/s^2 "
          f"({100 * (v.mean() / rms['true'].mean() - 1):+.2f} % vs true soil)")
fig, ax = plt.subplots(figsize=(7, 3.5))
ax.bar(list(rms), [v.mean() for v in rms.values()], label="VIC, mean over roads")
ax.set_ylim(0.95 * min(v.mean() for v in rms.values()), 1.02 * max(v.mean() for v in rms.values()))
ax.set_xlabel("soil used in the model")
ax.set_ylabel("RMS body acceleration [m/s$^2$]")
ax.set_title("VIC on ISO C roads: true vs identified soil")
ax.legend()
plt.show()
