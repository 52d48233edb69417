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
# # 5. Monte Carlo over road realisations
#
# A random road gives a random RMS acceleration: one realisation says little.
# `jaxsus.montecarlo.montecarlo` runs every (class, speed, terrain, controller)
# on the same N realisations (common random numbers: road i is road i of
# `generate_roads(seed, ...)` for every class and speed), streaming the roads
# segment by segment so memory does not grow with N or duration. This notebook
# looks at
#
# - the **distributions** of the metrics over realisations, not only their means;
# - how they move with road class and speed;
# - **how many roads** a stated confidence needs, for absolute metrics and for
#   metrics relative to passive on the same roads.
#
# SI units. `SMOKE_TEST=1` shrinks the sizes for CI.

# %%
import os

import matplotlib
import numpy as np
from scipy import stats

SMOKE = os.environ.get("SMOKE_TEST") == "1"
if SMOKE:
    matplotlib.use("Agg")
import matplotlib.pyplot as plt

import jaxsus
from jaxsus.montecarlo import montecarlo

jaxsus.configure()  # float64, one XLA device per core: before any computation

if SMOKE:
    CLASSES, SPEEDS, N_ROADS, DURATION, N_CONV = ("C",), (20.0,), 4, 1.0, 8
else:
    CLASSES, SPEEDS, N_ROADS, DURATION, N_CONV = ("B", "C", "D"), (10.0, 20.0, 30.0), 64, 10.0, 256
CONTROLLERS = ("passive", "lqr", "vic")
print(f"classes {CLASSES}, speeds {SPEEDS} m/s, {N_ROADS} roads x {DURATION:g} s, soft soil")

# %%
mc = montecarlo(CLASSES, SPEEDS, ["soft"], list(CONTROLLERS), n_roads=N_ROADS,
                duration=DURATION, seed=0, progress=False)
print(f"{len(mc.rows)} rows; e.g.")
for row in mc.rows[:3]:
    lo, hi = row["ci95"]["rms_body_acc"] or (np.nan, np.nan)
    print(f"  class {row['class']} {row['speed']:g} m/s {row['controller']:8s} RMS body acc "
          f"{row['mean']['rms_body_acc']:.3f} m/s^2 [{lo:.3f}, {hi:.3f}]")

# %% [markdown]
# ## Distributions over road realisations (class C, 20 m/s)
# Histograms of the per-road metrics (`MonteCarloResult.metrics`). The peak
# suspension deflection is an extreme value: its spread is wide, and the share
# of roads beyond a rattle-space bound is itself a random quantity.

# %%
key_c = "C" if "C" in CLASSES else CLASSES[0]
speed_c = 20.0 if 20.0 in SPEEDS else SPEEDS[0]
per_road = {c: mc.metrics[(key_c, speed_c, "soft", c)] for c in CONTROLLERS}
shown = (("rms_body_acc", 1.0, "RMS body acceleration [m/s$^2$]"),
         ("wk_rms_body_acc", 1.0, "Wk-weighted RMS body acc. [m/s$^2$]"),
         ("rms_susp_defl", 1e3, "RMS suspension deflection [mm]"),
         ("peak_susp_defl", 1e3, "peak suspension deflection [mm]"))
fig, axes = plt.subplots(2, 2, figsize=(11, 7))
for ax, (metric, scale, label) in zip(axes.flat, shown):
    for c in CONTROLLERS:
        ax.hist(scale * per_road[c][metric], bins=max(4, N_ROADS // 4), alpha=0.5, label=c)
    ax.set_xlabel(label)
    ax.set_ylabel("roads")
    ax.set_title(f"{metric}: {N_ROADS} roads, class {key_c}, {speed_c:g} m/s")
    ax.legend(fontsize=8)
axes[1, 1].axvline(30.0, color="k", ls="--", lw=0.8)
fig.tight_layout()
plt.show()
for c in CONTROLLERS:
    frac = np.mean(per_road[c]["peak_susp_defl"] > 0.030)
    print(f"{c:8s} roads with a peak deflection beyond 30 mm: {100 * frac:.0f} %")

# %% [markdown]
# ## Class and speed
# One box per (class, speed, controller): the median, quartiles and whiskers of
# the RMS body acceleration over the same roads. A rougher class or a faster
# speed scales the road; the linear LQR scales with it, the nonlinear VIC does
# not quite.

# %%
fig, ax = plt.subplots(figsize=(11, 4))
pos, labels, data, colors = [], [], [], []
palette = {"passive": "tab:gray", "lqr": "tab:blue", "vic": "tab:green"}
x = 0
for cls in CLASSES:
    for v in SPEEDS:
        for c in CONTROLLERS:
            data.append(mc.metrics[(cls, v, "soft", c)]["rms_body_acc"])
            pos.append(x)
            colors.append(palette[c])
            x += 1
        labels.append((x - 2, f"{cls}\n{v:g} m/s"))
        x += 1
bp = ax.boxplot(data, positions=pos, widths=0.8, patch_artist=True, showfliers=False)
for patch, col in zip(bp["boxes"], colors):
    patch.set_facecolor(col)
for c, col in palette.items():
    ax.plot([], [], "s", color=col, label=c)
ax.set_xticks([p for p, _ in labels], [s for _, s in labels])
ax.set_yscale("log")
ax.set_xlabel("ISO 8608 class and speed")
ax.set_ylabel("RMS body acceleration [m/s$^2$]")
ax.set_title("Distribution over roads of the RMS body acceleration, soft soil")
ax.legend()
plt.show()

# %% [markdown]
# ## How many roads does a stated confidence need?
# The half-width of the 95 % Student-t interval of a mean over N roads is
# t(0.975, N-1) s / sqrt(N): it shrinks as 1/sqrt(N). For a target half-width
# of e (as a fraction of the mean) about N = (1.96 s / (e mean))^2 roads are
# needed. Relative metrics are far cheaper: on the same roads the VIC's and the
# passive car's RMS accelerations are strongly correlated, so the per-road ratio
# varies much less than either.

# %%
conv = montecarlo([key_c], [speed_c], ["soft"], ["vic"], n_roads=N_CONV, duration=DURATION,
                  seed=1, progress=False)
vic = conv.metrics[(key_c, speed_c, "soft", "vic")]["rms_body_acc"]
pas = conv.metrics[(key_c, speed_c, "soft", "passive")]["rms_body_acc"]
series = {"VIC RMS body acc (absolute)": vic, "VIC / passive, same roads": vic / pas}
Ns = np.unique(np.round(np.geomspace(3, N_CONV, 20)).astype(int))

fig, ax = plt.subplots(figsize=(9, 4.5))
for label, x in series.items():
    hw = np.array([stats.t.ppf(0.975, n - 1) * np.std(x[:n], ddof=1) / np.sqrt(n)
                   / np.mean(x[:n]) for n in Ns])
    line, = ax.loglog(Ns, 100 * hw, "o-", label=f"{label}: measured")
    cv = np.std(x, ddof=1) / np.mean(x)
    ax.loglog(Ns, 100 * 1.96 * cv / np.sqrt(Ns), "--", color=line.get_color(),
              label=f"{label}: 1.96 CV / sqrt(N), CV = {100 * cv:.1f} %")
    for target in (0.01, 0.005):
        need = int(np.ceil((1.96 * cv / target) ** 2))
        print(f"{label:30s} +-{100 * target:.1f} % at 95 %: about {need} roads "
              f"of {DURATION:g} s")
ax.axhline(1.0, color="k", ls=":", lw=0.8, label="target: +-1 % of the mean")
ax.set_xlabel("number of roads N")
ax.set_ylabel("95 % CI half-width [% of the mean]")
ax.set_title(f"Confidence of the mean against the number of roads (class {key_c}, "
             f"{speed_c:g} m/s, {DURATION:g} s roads)")
ax.legend(fontsize=8)
plt.show()
