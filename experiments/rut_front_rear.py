"""The half car's front and rear wheels on the soil with memory: ride, sinkage, pitch attitude,
compaction resistance against the steady soil bin, and the rear arc's damping against speed.

    python experiments/rut_front_rear.py [--n-roads 16] [--duration 2.5] [--quick]
                                         [--out experiments/out]

The default half car (`HalfCar()`, 20 m/s) on ISO C roads (seed 0, the same roads for every
ground and law) on rigid ground, the memoryless soil (`get_soil()`) and the rut soil
(`RutTerrain(RutSoil(), speed=20, dt=1e-3)`: the rear wheel rolls in the front's rut),
passive and with the per-corner LQR (`LQR.design(hc)`). Per ground and law: the metrics
front / rear (mean and standard deviation over the roads), the body's mean pitch attitude
relative to the rigid-ground run on the same roads, the static sinkage of each wheel
against `jaxsus.multipass` (pass 1 front, pass 2 rear), and the dynamic compaction
resistance against the steady soil bin's at the corner's static load and at W (1 +- 10 %)
(convexity in W). Study 3: the rear arc's equivalent damper c_eq of the quarter car's
linearisation (`frf.linearise`, the soil impedance at small frequency) against the closed
form b D p0 / (2 v) at 2-30 m/s.

Writes rut_front_rear.json, rut_front_rear.md (the tables) and rut_front_rear.png;
`--quick` (2 roads x 0.4 s, passive, two speeds) writes them with the suffix `_quick`;
`--plot-only` writes the tables and the figure again from the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64

import jax.numpy as jnp  # noqa: E402

import jaxsus as js  # noqa: E402
from jaxsus import frf  # noqa: E402
from jaxsus.multipass import default_steps, multipass, soil_bin_at_loads  # noqa: E402

SEED = 0
ROAD_CLASS = "C"
TERRAINS = ("rigid", "memoryless", "rut")
LOAD_STEP = 0.1  # the +-10 % of the convexity check (multipass's secant stiffness step)
SPEEDS = (2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0)  # m/s, study 3
QUICK_SPEEDS = (5.0, 20.0)
HOP_HZ = 8.0  # Hz: about the wheel-hop frequency on soft soil, where c_eq is also read
# (key, scale, unit, per corner): the rows of the ride table
ROWS = (("rms_acc_cg", 1.0, "m/s^2", False), ("rms_acc_pitch", 1.0, "rad/s^2", False),
        ("rms_tire_defl", 1e3, "mm", True), ("rms_susp_defl", 1e3, "mm", True),
        ("mean_sink", 1e3, "mm", True), ("rms_dyn_sink", 1e3, "mm", True),
        ("vertical_hysteresis_power", 1.0, "W", True), ("damper_power", 1.0, "W", True),
        ("compaction_resistance", 1.0, "N", True), ("compaction_power", 1e-3, "kW", True),
        ("rut_depth", 1e3, "mm", True), ("pitch_attitude", 1e3, "mrad", False),
        ("liftoff_fraction", 100.0, "% of periods", True))
# A one-road reference implementation of the same model (passive, class C, 20 m/s, 2.5 s,
# one road of its own generator): (front, rear) or a scalar, in the table's units.
REFERENCE = {
    "rigid": {"rms_acc_cg": 0.941, "rms_acc_pitch": 1.227, "rms_tire_defl": (4.01, 4.20),
              "rms_susp_defl": (6.02, 7.78), "mean_sink": (0.0, 0.0),
              "rms_dyn_sink": (0.0, 0.0), "damper_power": (100, 111)},
    "memoryless": {"rms_acc_cg": 0.673, "rms_acc_pitch": 0.934, "rms_tire_defl": (2.24, 2.57),
                   "rms_susp_defl": (5.53, 7.65), "mean_sink": (28.3, 28.2),
                   "rms_dyn_sink": (2.62, 2.99), "damper_power": (41.4, 51.1)},
    "rut": {"rms_acc_cg": 0.638, "rms_acc_pitch": 0.919, "rms_tire_defl": (2.45, 2.57),
            "rms_susp_defl": (5.50, 7.44), "mean_sink": (26.2, 35.7),
            "rms_dyn_sink": (2.34, 3.10), "vertical_hysteresis_power": (51.5, 34.3),
            "damper_power": (41.2, 44.4)},
}
REFERENCE_RC = {"front": (579.7, 576.3), "rear": (398.9, 406.3)}  # (dynamic, steady) N


def grounds(hc) -> dict:
    return {"rigid": js.Rigid(), "memoryless": js.get_soil(),
            "rut": js.RutTerrain(js.RutSoil(), speed=hc.speed, dt=hc.dt)}


def road_batch(hc, n_roads: int, duration: float):
    """The ISO C roads of every run (seed 0), m: one profile serves both wheels."""
    n = js.n_steps_for(duration, hc.dt) + hc.delay_steps
    return js.generate_roads(SEED, js.iso_road(ROAD_CLASS, hc.speed), n_roads, n, hc.dt)


def pitch_angle(hc, z_s):
    """Body pitch (rad, nose up) from the corners' body displacements (..., steps, 2)."""
    return (z_s[..., 0] - z_s[..., 1]) / (hc.l_f_eff + hc.l_r_eff)


def run(hc, terrain, controller, roads) -> dict:
    """Per-road metrics (numpy) and the trajectory's pitch and load statistics."""
    model = js.Model(vehicle=hc, terrain=terrain, controller=controller)
    r = js.simulate(model, roads, trajectory=True)
    out = {k: np.asarray(v) for k, v in r.metrics.as_dict().items() if v is not None}
    tr = r.trajectory
    theta = np.asarray(pitch_angle(hc, tr.z_s))
    out["pitch_mean"] = theta.mean(axis=1)  # rad, per road
    out["pitch_trace"] = theta[0, ::5]  # road 0, every 5th period (the figure)
    W = np.asarray(tr.W)
    out["load_mean"] = W.mean(axis=1)  # N, per road and wheel
    out["load_var"] = W.var(axis=1)  # N^2
    z = np.asarray(tr.sinkage)
    out["sink_rate_ms"] = (np.diff(z, axis=1) ** 2).mean(axis=1) / hc.dt ** 2  # (m/s)^2
    out["static_sinkage"] = np.asarray(model.contact_strategy.static_sinkage(hc, terrain))
    return out


def steady(hc, rut) -> dict:
    """The steady soil bin at each corner's static load: the front's first pass on virgin
    ground and the rear's pass over the front's steady rut, at W and W (1 +- 10 %)."""
    W_f, W_r = (float(w) for w in hc.static_load)
    t_f, t_r = hc.corner(0).tire, hc.corner(1).tire
    front = [multipass(rut, t_f, W_f * (1 + s * LOAD_STEP), 1).passes[0] for s in (-1, 0, 1)]
    two = multipass(rut, t_f, W_f, 2).passes  # identical wheels: the rear's pass 2 if W_r = W_f
    zeta_1 = front[1].max_depth_m
    loads = jnp.asarray([W_r * (1 - LOAD_STEP), W_r, W_r * (1 + LOAD_STEP)])
    rear = soil_bin_at_loads(rut, t_r, loads, zeta_1, default_steps(rut))
    rear_rc = np.asarray(rear.energy)[:, -1] / rut.cell_size
    rear_z = np.asarray(rear.z)[:, -1]
    return {"load_n": [W_f, W_r],
            "front": {"sinkage_m": front[1].sinkage_m, "rut_depth_m": front[1].rut_depth_m,
                      "max_depth_m": zeta_1,
                      "R_c_n": [p.compaction_resistance_n for p in front]},
            "rear": {"sinkage_m": float(rear_z[1]),
                     "rut_depth_m": float(rut.rebound_depth(rear_z[1], t_r.width)),
                     "R_c_n": rear_rc.tolist()},
            "multipass_pass2": {"sinkage_m": two[1].sinkage_m,
                                "R_c_n": two[1].compaction_resistance_n,
                                "rut_depth_m": two[1].rut_depth_m}}


def rear_over(rut, tire, load, zeta_met) -> float:
    """The steady rear R_c (N) over a flat rut of past maximum `zeta_met` (m)."""
    b = soil_bin_at_loads(rut, tire, jnp.asarray([load]), zeta_met, default_steps(rut))
    return float(np.asarray(b.energy)[0, -1] / rut.cell_size)


def max_depth_for(rut, width, s) -> float:
    """The past maximum (m) whose rebound depth is `s` (m): the rebound s(zeta) is monotone."""
    zeta = np.linspace(s, s + 2e-3, 4001)
    return float(np.interp(s, np.asarray(rut.rebound_depth(jnp.asarray(zeta), width)), zeta))


def damping_vs_speed(speeds) -> list:
    """Study 3: the quarter car's soil impedance about the steady first pass at each speed."""
    rows = []
    rut = js.RutSoil()
    tire = js.Vehicle().tire
    z1 = multipass(rut, tire, float(js.Vehicle().static_load), 1).passes[0].sinkage_m
    k_w = float(rut.column_modulus(tire.width))
    p0 = k_w * z1 ** float(rut.soil.n)  # Pa: the steady first pass's pressure at the BDC
    for v in speeds:
        lin = frf.linearise(js.Model(terrain=js.RutTerrain(rut=rut, speed=v, dt=1e-3)))
        K = lin.soil
        w_low = 1e-3 * v / float(K.x_r)  # rad/s: omega x_r / v = 1e-3, the small-frequency end
        w_hop = 2 * np.pi * HOP_HZ
        rows.append({"speed_m_s": v,
                     "c_low_n_s_per_m": float(jnp.imag(K(1j * w_low))) / w_low,
                     "c_hop_n_s_per_m": float(jnp.imag(K(1j * w_hop))) / w_hop,
                     "c_closed_n_s_per_m": float(tire.width * tire.diameter * p0 / (2 * v)),
                     "rear_spring_n_per_m": float(K.spring),
                     "hop_phase": w_hop * float(K.x_r) / v})
    return rows


def stats(x) -> dict:
    x = np.asarray(x, float)
    sd = x.std(axis=0, ddof=1) if x.shape[0] > 1 else np.zeros(x.shape[1:])
    return {"mean": x.mean(axis=0).tolist(), "sd": sd.tolist()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n-roads", type=int, default=16)
    p.add_argument("--duration", type=float, default=2.5, help="s per road")
    p.add_argument("--quick", action="store_true", help="2 roads x 0.4 s, passive, 2 speeds")
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                 "out"))
    p.add_argument("--plot-only", action="store_true",
                   help="write the tables and the figure again from the JSON")
    a = p.parse_args(argv)
    if a.quick:
        a.n_roads, a.duration = 2, 0.4
    stem = "rut_front_rear" + ("_quick" if a.quick else "")
    if a.plot_only:
        with open(os.path.join(a.out, stem + ".json")) as fh:
            write(json.load(fh), a.out, stem, a.quick)
        return 0
    hc = js.HalfCar()
    roads = road_batch(hc, a.n_roads, a.duration)
    ground = grounds(hc)
    laws = {"passive": js.Passive()}
    if not a.quick:
        laws["lqr"] = js.LQR.design(hc)
    runs = {}
    for law, ctrl in laws.items():
        for name in TERRAINS:
            r = run(hc, ground[name], ctrl, roads)
            print(f"{law} on {name}: done", flush=True)
            runs[(law, name)] = r
        for name in TERRAINS:  # the attitude the soil causes: against rigid, road by road
            runs[(law, name)]["pitch_attitude"] = (runs[(law, name)]["pitch_mean"]
                                                   - runs[(law, "rigid")]["pitch_mean"])
    rut = ground["rut"].rut
    st = steady(hc, rut)
    res = {"seed": SEED, "road_class": ROAD_CLASS, "speed_m_s": hc.speed, "dt_s": hc.dt,
           "n_roads": a.n_roads, "duration_s": a.duration, "wheelbase_eff_m":
           float(hc.l_f_eff + hc.l_r_eff), "soil": ground["memoryless"].name,
           "unloading_stiffness_pa_per_m": float(rut.k_0), "cell_size_m": rut.cell_size,
           "laws": list(laws), "steady": st, "runs": {}}
    for (law, name), r in runs.items():
        d = {k: stats(r[k]) for k in (*(row[0] for row in ROWS), "load_var", "sink_rate_ms",
                                      "pitch_mean") if k in r}
        d["per_road"] = {k: r[k].tolist() for k in (*(row[0] for row in ROWS), "pitch_mean",
                                                    "load_var") if k in r}
        d["static_sinkage_m"] = np.broadcast_to(r["static_sinkage"], (2,)).tolist()
        d["static_pitch_rad"] = float((d["static_sinkage_m"][1] - d["static_sinkage_m"][0])
                                      / res["wheelbase_eff_m"])
        d["pitch_trace_rad"] = r["pitch_trace"].tolist()
        res["runs"][f"{law}/{name}"] = d
    res["compaction"] = compaction(hc, rut, res)
    res["damping"] = damping_vs_speed(QUICK_SPEEDS if a.quick else SPEEDS)
    res["hysteresis_linear"] = hysteresis_linear(hc, res)
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, stem + ".json"), "w") as fh:
        json.dump(res, fh, indent=1)
    write(res, a.out, stem, a.quick)
    return 0


def write(res, out, stem, quick) -> None:
    md = tables(res, quick)
    with open(os.path.join(out, stem + ".md"), "w") as fh:
        fh.write(md + "\n")
    plot(res, os.path.join(out, stem + ".png"))
    print(md)


def compaction(hc, rut, res) -> dict:
    """Study 4: the dynamic R_c against the steady one, and two estimates of the gap: the
    convexity term (1/2) R_c''(W) var(W) (R_c'' from the steady values at W (1 +- 10 %),
    var(W) the run's tire-force variance) and, for the rear, the steady R_c over a flat rut
    at the depth the front actually left. The plastic work of flat ruts at the wheels' mean
    dynamic past maxima, b e(zeta_in, zeta_out), shows how much of the gap the ruts' depths
    carry: each cell keeps the deepest penetration the passing wheel gave it."""
    st, out = res["steady"], {}
    for law in res["laws"]:
        r = res["runs"][f"{law}/rut"]
        rows = {}
        for i, corner in enumerate(("front", "rear")):
            W = st["load_n"][i]
            R = np.asarray(st[corner]["R_c_n"])
            curv = (R[0] - 2 * R[1] + R[2]) / (LOAD_STEP * W) ** 2  # N / N^2
            var = r["load_var"]["mean"][i]
            rows[corner] = {"dynamic_n": r["compaction_resistance"]["mean"][i],
                            "dynamic_sd_n": r["compaction_resistance"]["sd"][i],
                            "steady_n": float(R[1]), "curvature_n_per_n2": float(curv),
                            "load_sd_n": float(np.sqrt(var)),
                            "convexity_term_n": float(0.5 * curv * var)}
        # the ruts the wheels left, as flat ruts of their mean depths (past maxima, m)
        zeta = [max_depth_for(rut, hc.corner(i).tire.width, r["rut_depth"]["mean"][i])
                for i in range(2)]
        for i, (corner, z_in) in enumerate((("front", 0.0), ("rear", zeta[0]))):
            b = float(hc.corner(i).tire.width)
            rows[corner]["flat_rut_n"] = b * float(rut.plastic_work(z_in, zeta[i], b))
            rows[corner]["max_depth_m"] = zeta[i]
        rows["rear"]["front_rut_m"] = r["rut_depth"]["mean"][0]
        rows["rear"]["steady_over_front_rut_n"] = rear_over(rut, hc.corner(1).tire,
                                                            st["load_n"][1], zeta[0])
        out[law] = rows
    return out


def hysteresis_linear(hc, res) -> dict:
    """The vertical hysteresis a linear rear-arc damper would take at 20 m/s, c_eq <dz/dt^2>
    (c_eq = b D p0 / (2 v), p0 at each wheel's steady sinkage), against the simulated one."""
    rut = js.RutSoil()
    out = {}
    for law in res["laws"]:
        r = res["runs"][f"{law}/rut"]
        rows = []
        for i, corner in enumerate(("front", "rear")):
            tire = hc.corner(i).tire
            z = res["steady"][corner]["sinkage_m"]
            p0 = float(rut.column_modulus(tire.width)) * z ** float(rut.soil.n)
            c = float(tire.width * tire.diameter) * p0 / (2 * hc.speed)
            rows.append({"c_eq_n_s_per_m": c, "rms_sink_rate_m_s":
                         float(np.sqrt(r["sink_rate_ms"]["mean"][i])),
                         "linear_w": c * r["sink_rate_ms"]["mean"][i],
                         "simulated_w": r["vertical_hysteresis_power"]["mean"][i]})
        out[law] = rows
    return out


def _cell(d, k, scale, per_corner, fmt, sd_fmt="{:.2g}"):
    if d is None or k not in d:
        return "-"
    m, s = np.asarray(d[k]["mean"]) * scale, np.asarray(d[k]["sd"]) * scale
    if per_corner:
        return " / ".join(f"{fmt.format(m[i])} ± {sd_fmt.format(s[i])}" for i in range(2))
    return f"{fmt.format(float(m))} ± {sd_fmt.format(float(s))}"


def _ref(name, k):
    v = REFERENCE.get(name, {}).get(k)
    if v is None:
        return "-"
    return " / ".join(f"{x:g}" for x in v) if isinstance(v, tuple) else f"{v:g}"


def _fmt(k):
    return "{:.3f}" if k in ("rms_acc_cg", "rms_acc_pitch", "pitch_attitude") else "{:.4g}"


def tables(res, quick) -> str:
    cmd = f"python experiments/rut_front_rear.py{' --quick' if quick else ''}"
    runs, st = res["runs"], res["steady"]
    L = []
    L += [f"Generated by `{cmd}`: the default half car at {res['speed_m_s']:g} m/s on ISO "
          f"{res['road_class']} roads (seed {res['seed']}), {res['n_roads']} roads x "
          f"{res['duration_s']:g} s, the same roads on every ground and for every law; rigid "
          f"ground, the memoryless soil ({res['soil']}) and the rut soil (k_0 = "
          f"{res['unloading_stiffness_pa_per_m']:g} Pa/m, {res['cell_size_m'] * 1e3:g} mm "
          "cells; the rear wheel rolls in the front's rut). Each cell: mean ± standard "
          "deviation over the roads, front / rear where the metric is per wheel. Pitch "
          "attitude: the body's mean pitch angle (nose up) minus that of the rigid-ground run "
          "on the same road. '-': not computed on that ground (the memoryless soil has no "
          "rut metrics)."]
    for law in res["laws"]:
        ref = law == "passive"
        head = "| metric [unit] | " + " | ".join(
            f"{n} F / R" + (f" | one-road ref. {n}" if ref else "") for n in TERRAINS) + " |"
        L += ["", f"**{law}**", "", head,
              "|---|" + "---|" * (len(TERRAINS) * (2 if ref else 1))]
        for k, scale, unit, pc in ROWS:
            cells = []
            for n in TERRAINS:
                cells.append(_cell(runs.get(f"{law}/{n}"), k, scale, pc, _fmt(k)))
                if ref:
                    cells.append(_ref(n, k))
            L.append(f"| {k} [{unit}] | " + " | ".join(cells) + " |")
    if "passive/rut" in runs:
        L += ["", "One-road ref.: a reference implementation of the same model on one road of "
              "its own generator (2.5 s, passive), for trends only: one road's values differ "
              "from a mean over other roads by about the spread shown, and the first tenths "
              "of a second (the start from rest on flat ground) weigh more on short roads."]
    # static sinkage and attitude
    L += ["", "**Static sinkage and pitch attitude** (the simulator's start: steady rolling on "
          "flat ground; the steady soil bin `jaxsus.multipass` at each corner's static load "
          f"{st['load_n'][0]:.2f} / {st['load_n'][1]:.2f} N: pass 1 for the front, pass 2 "
          "over the front's steady rut for the rear)", "",
          "| ground | static sinkage F / R [mm] | soil bin F (pass 1) / R (pass 2) [mm] | "
          "static pitch [mrad] | law | mean sinkage F / R [mm] | pitch attitude [mrad] |",
          "|---|---|---|---|---|---|---|"]
    for n in TERRAINS:
        for law in res["laws"]:
            d = runs[f"{law}/{n}"]
            zs = " / ".join(f"{1e3 * z:.3f}" for z in d["static_sinkage_m"])
            sb = (f"{1e3 * st['front']['sinkage_m']:.3f} / {1e3 * st['rear']['sinkage_m']:.3f}"
                  if n == "rut" else "-")
            L.append(f"| {n} | {zs} | {sb} | {1e3 * d['static_pitch_rad']:.3f} | {law} | "
                     f"{_cell(d, 'mean_sink', 1e3, True, '{:.2f}')} | "
                     f"{_cell(d, 'pitch_attitude', 1e3, False, '{:.3f}')} |")
    # compaction
    L += ["", "**Compaction resistance on random roads against the steady soil bin** (study "
          "4). Steady R_c at the corner's static load W and at W (1 ± 10 %) (front: pass 1, "
          "`multipass`; rear: the pass over the front's steady rut, `soil_bin_at_loads`); "
          "convexity term (1/2) R_c''(W) var(W) with R_c'' the second difference of the "
          "steady values and var(W) the run's tire-force variance; for the rear also the "
          "steady R_c over a flat rut as deep as the mean rut the front left on the roads. "
          "Flat-rut work: b e(zeta_in, zeta_out) with the wheels' mean dynamic past maxima "
          "(zeta_in = 0 for the front, the front's for the rear): the resistance the mean "
          "rut depths alone imply.",
          "", "| law | wheel | dynamic R_c [N] | steady R_c [N] | steady at 0.9 / 1 / 1.1 W [N] "
          "| R_c'' [N/kN^2] | sd(W) [N] | convexity term [N] | steady over the front's "
          "dynamic rut [N] | flat-rut work [N] | one-road ref. dynamic / steady [N] |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for law, rows in res["compaction"].items():
        for corner in ("front", "rear"):
            c = rows[corner]
            R = st[corner]["R_c_n"]
            over = (f"{c['steady_over_front_rut_n']:.1f} (rut {1e3 * c['front_rut_m']:.2f} mm)"
                    if corner == "rear" else "-")
            L.append(f"| {law} | {corner} | {c['dynamic_n']:.1f} ± {c['dynamic_sd_n']:.1f} | "
                     f"{c['steady_n']:.1f} | {R[0]:.1f} / {R[1]:.1f} / {R[2]:.1f} | "
                     f"{1e6 * c['curvature_n_per_n2']:.2f} | {c['load_sd_n']:.0f} | "
                     f"{c['convexity_term_n']:+.1f} | {over} | {c['flat_rut_n']:.1f} | "
                     + (" / ".join(f"{x:g}" for x in REFERENCE_RC[corner])
                        if law == "passive" else "-") + " |")
    L += ["", f"Front steady rut depth {1e3 * st['front']['rut_depth_m']:.2f} mm (pass 1); "
          f"`multipass` pass 2 of identical wheels: {1e3 * st['multipass_pass2']['sinkage_m']:.3f}"
          f" mm, {st['multipass_pass2']['R_c_n']:.1f} N."]
    # linear hysteresis
    L += ["", "**Vertical hysteresis against a linear rear-arc damper** at "
          f"{res['speed_m_s']:g} m/s: c_eq = b D p0 / (2 v) (p0 = k_w z^n at each wheel's "
          "steady sinkage) times the mean square sinkage rate of the run, against the "
          "simulated vertical hysteresis power. For the rear this applies the first pass's "
          "formula at the rear's steady sinkage: in a rut its front arc reloads too, which "
          "the linearisation (virgin ground only) does not cover.", "",
          "| law | wheel | c_eq [N s/m] | RMS dz/dt [m/s] | c_eq <dz/dt^2> [W] | simulated [W] |",
          "|---|---|---|---|---|---|"]
    for law, rows in res["hysteresis_linear"].items():
        for corner, h in zip(("front", "rear"), rows):
            L.append(f"| {law} | {corner} | {h['c_eq_n_s_per_m']:.0f} | "
                     f"{h['rms_sink_rate_m_s']:.3f} | {h['linear_w']:.1f} | "
                     f"{h['simulated_w']:.1f} |")
    # study 3
    L += ["", "**The rear arc's damping against speed** (study 3; the default quarter car, "
          "whose wheel load equals each corner's): c_eq = Im K_soil(i w) / w of the library's "
          "soil impedance (`frf.linearise(model).soil`) at w x_r / v = 1e-3 and at "
          f"{HOP_HZ:g} Hz, against the closed form b D p0 / (2 v) (p0 = k_w z1^n at the "
          "steady first pass); the wheel-hop peak against speed is in rut_frf.md.", "",
          "| v [m/s] | c_eq library, small w [N s/m] | closed form [N s/m] | library / closed "
          f"| c_eq at {HOP_HZ:g} Hz [N s/m] | w x_r / v at {HOP_HZ:g} Hz | rear-arc spring "
          "[kN/m] |", "|---|---|---|---|---|---|---|"]
    for r in res["damping"]:
        L.append(f"| {r['speed_m_s']:g} | {r['c_low_n_s_per_m']:.1f} | "
                 f"{r['c_closed_n_s_per_m']:.1f} | "
                 f"{r['c_low_n_s_per_m'] / r['c_closed_n_s_per_m']:.4f} | "
                 f"{r['c_hop_n_s_per_m']:.1f} | {r['hop_phase']:.3f} | "
                 f"{r['rear_spring_n_per_m'] / 1e3:.1f} |")
    return "\n".join(L)


FRONT, REAR = "tab:blue", "tab:orange"


def plot(res, path) -> str:
    import matplotlib.ticker
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 4)
    runs, laws = res["runs"], res["laws"]
    keys = [f"{law}/{n}" for law in laws for n in TERRAINS]
    x = np.arange(len(keys))
    labels = [k.replace("/", "\n") for k in keys]
    for ax, (k, scale, title) in zip(axes[0], (
            ("rms_tire_defl", 1e3, "RMS tire deflection [mm]"),
            ("mean_sink", 1e3, "mean sinkage [mm]"),
            ("rms_dyn_sink", 1e3, "RMS dynamic sinkage [mm]"),
            ("damper_power", 1.0, "damper power [W]")), strict=True):
        for i, (c, lab, dx) in enumerate(((FRONT, "front", -0.2), (REAR, "rear", 0.2))):
            m = [runs[kk][k]["mean"][i] * scale for kk in keys]
            s = [runs[kk][k]["sd"][i] * scale for kk in keys]
            ax.bar(x + dx, m, 0.4, yerr=s, color=c, label=lab, capsize=2)
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    # pitch on road 0
    ax = axes[1, 0]
    t = np.arange(len(runs[f"{laws[0]}/rigid"]["pitch_trace_rad"])) * 5 * res["dt_s"]
    for n, c in zip(TERRAINS, ("tab:gray", "tab:green", "tab:red"), strict=True):
        ax.plot(t, 1e3 * np.asarray(runs[f"{laws[0]}/{n}"]["pitch_trace_rad"]), color=c,
                lw=1, label=n)
    ax.set(xlabel="t [s]", ylabel="pitch, nose up [mrad]",
           title=f"body pitch, road 0, {laws[0]}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    # pitch attitude
    ax = axes[1, 1]
    soft = [f"{law}/{n}" for law in laws for n in TERRAINS[1:]]
    xs = np.arange(len(soft))
    ax.bar(xs - 0.2, [1e3 * runs[k]["static_pitch_rad"] for k in soft], 0.4,
           color="tab:purple", label="static (start)")
    ax.bar(xs + 0.2, [1e3 * runs[k]["pitch_attitude"]["mean"] for k in soft], 0.4,
           yerr=[1e3 * runs[k]["pitch_attitude"]["sd"] for k in soft], color="tab:red",
           capsize=3, label="mean on the roads, vs rigid")
    ax.set_xticks(xs, [k.replace("/", "\n") for k in soft], fontsize=7)
    ax.set_title("pitch attitude caused by the soil [mrad]", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    # R_c dynamic against steady
    ax = axes[1, 2]
    st = res["steady"]
    for i, (corner, c) in enumerate((("front", FRONT), ("rear", REAR))):
        W = st["load_n"][i]
        ax.plot(np.array([1 - LOAD_STEP, 1, 1 + LOAD_STEP]) * W / 1e3, st[corner]["R_c_n"],
                "s--", color=c, label=f"{corner}: steady soil bin")
        for j, law in enumerate(laws):
            d = res["compaction"][law][corner]
            ax.errorbar(W / 1e3 + 0.03 * (j - 0.5), d["dynamic_n"], yerr=d["dynamic_sd_n"],
                        fmt="o" if j == 0 else "^", color=c, capsize=3,
                        label=f"{corner}: {law} on the roads")
    ax.set(xlabel="wheel load W [kN]", ylabel="compaction resistance R_c [N]",
           title="R_c: random roads vs steady")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    # c_eq against speed
    ax = axes[1, 3]
    v = [r["speed_m_s"] for r in res["damping"]]
    ax.loglog(v, [r["c_closed_n_s_per_m"] for r in res["damping"]], "k-", lw=1,
              label="b D p0 / (2 v)")
    ax.loglog(v, [r["c_low_n_s_per_m"] for r in res["damping"]], "o", color="tab:green",
              label="library, small w")
    ax.loglog(v, [r["c_hop_n_s_per_m"] for r in res["damping"]], "x", color="tab:red",
              label=f"library, {HOP_HZ:g} Hz")
    ax.set_xticks(v, [f"{s:g}" for s in v], minor=False)
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set(xlabel="speed [m/s]", ylabel="c_eq [N s/m]", title="rear-arc damping vs speed")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"half car, front vs rear on the soil with memory: ISO {res['road_class']} at "
                 f"{res['speed_m_s']:g} m/s, {res['n_roads']} roads x {res['duration_s']:g} s "
                 "(bars: mean ± sd over roads)", fontsize=11)
    fig.savefig(path, dpi=100)
    return path


if __name__ == "__main__":
    sys.exit(main())
