"""The half car's wheelbase preview: a tuned coupled law against its analytic optimum.

On a rigid road (ISO C, 20 m/s) with the LQ objective summed over both corners, the
coupled half-car LQ law with wheelbase preview (`jaxsus.half_car_preview_lqr`: 2 x 8
state gains and 2 x 169 road gains on the profile between the axles, no sensor) is the
exact optimum of the loss. A law of the same structure (`jaxsus.CoupledPreview`) is
tuned by gradient (Adam on `jax.grad` of `simulate`, fresh training roads every step),
starting from the coupled LQR without preview (road gains 0), and scored on held-out
roads against the analytic law and the no-preview law.

    python experiments/half_car_preview.py [--steps 150] [--quick] [--out experiments/out]

Writes half_car_preview.json (the history and the final scores), half_car_preview.md
(the table) and half_car_preview.png (the held-out gap against the step; the tuned
road kernel against the analytic one).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import jaxsus  # noqa: E402

jaxsus.configure()  # as the CLI: float64, one XLA device per core

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

import jaxsus as js  # noqa: E402

Q = (1.0, 3e4, 3e4)
NAMES = ("rms_body_acc", "rms_susp_defl", "rms_tire_defl")


def lq_cost(metrics):
    """Mean over roads of the sum over both corners of q1 ms(a_s) + q2 ms(d) + q3 ms(tire)."""
    J = (Q[0] * metrics.rms_body_acc**2 + Q[1] * metrics.rms_susp_defl**2
         + Q[2] * metrics.rms_tire_defl**2)
    return jnp.mean(jnp.sum(J, axis=-1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--n-roads", type=int, default=16, help="training roads per step")
    p.add_argument("--duration", type=float, default=2.0, help="s per training road")
    p.add_argument("--held-roads", type=int, default=16)
    p.add_argument("--held-duration", type=float, default=10.0)
    p.add_argument("--lr", type=float, default=0.05)
    p.add_argument("--quick", action="store_true", help="a smoke run (few steps, short roads)")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    a = p.parse_args(argv)
    if a.quick:
        a.steps, a.n_roads, a.duration, a.held_roads, a.held_duration = 4, 2, 0.5, 2, 1.0
    hc = js.HalfCar()
    road = js.iso_road("C", hc.speed)
    n_l = hc.delay_steps
    analytic = js.half_car_preview_lqr(hc, *Q).controller()
    no_prev = js.half_car_preview_lqr(hc, *Q, wheelbase=False).controller()
    K0 = jnp.asarray(no_prev.K_state)
    s_state = jnp.maximum(jnp.abs(K0), 1.0)  # relative steps on the state gains
    s_road = 1e3  # N/m per unit of the road-gain parameters

    def law(theta):
        return js.CoupledPreview(K_state=K0 + theta["state"] * s_state,
                                 K_road=theta["road"] * s_road, dt=hc.dt)

    def loss(theta, roads):
        m = js.simulate(js.Model(vehicle=hc, controller=law(theta)), roads, metrics=NAMES,
                        remat_segment=500, devices=None).metrics
        return lq_cost(m)

    n_train = js.n_steps_for(a.duration, hc.dt) + n_l
    n_held = js.n_steps_for(a.held_duration, hc.dt) + n_l
    held = js.generate_roads(10_000, road, a.held_roads, n_held, hc.dt)

    def score(ctrl):
        return float(lq_cost(js.simulate(js.Model(vehicle=hc, controller=ctrl), held,
                                         metrics=NAMES).metrics))

    J_analytic, J_none = score(analytic), score(no_prev)
    theta = {"state": jnp.zeros((2, 8)), "road": jnp.zeros((2, n_l))}
    opt = optax.adam(optax.cosine_decay_schedule(a.lr, a.steps))
    state = opt.init(theta)
    grad = jax.jit(jax.value_and_grad(loss))
    history = []
    t0 = time.perf_counter()
    for k in range(a.steps):
        roads = js.generate_roads(k, road, a.n_roads, n_train, hc.dt)
        val, g = grad(theta, roads)
        upd, state = opt.update(g, state, theta)
        theta = optax.apply_updates(theta, upd)
        row = {"step": k + 1, "train_loss": float(val), "wall_s": time.perf_counter() - t0}
        if (k + 1) % max(1, a.steps // 6) == 0 or k + 1 == a.steps:
            row["heldout_J"] = score(law(theta))
            print(f"step {k + 1}: train {val:.4f}, held-out {row['heldout_J']:.4f} "
                  f"(analytic {J_analytic:.4f}, no preview {J_none:.4f})", flush=True)
        history.append(row)
    J_tuned = score(law(theta))
    res = {"weights": Q, "delay_steps": n_l, "held_roads": a.held_roads,
           "held_duration_s": a.held_duration, "steps": a.steps, "n_roads": a.n_roads,
           "duration_s": a.duration, "J_analytic": J_analytic, "J_no_preview": J_none,
           "J_tuned": J_tuned, "gap_to_analytic": J_tuned / J_analytic - 1,
           "history": history}
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "half_car_preview.json"), "w") as fh:
        json.dump(res, fh, indent=1)
    table = ("| law | held-out LQ cost (both corners) | vs analytic |\n|---|---|---|\n"
             f"| coupled LQR, no preview | {J_none:.4f} | {J_none / J_analytic - 1:+.1%} |\n"
             f"| tuned coupled law ({a.steps} Adam steps from it) | {J_tuned:.4f} | "
             f"{J_tuned / J_analytic - 1:+.1%} |\n"
             f"| analytic coupled law with wheelbase preview | {J_analytic:.4f} | 0 |\n")
    with open(os.path.join(a.out, "half_car_preview.md"), "w") as fh:
        fh.write(f"ISO C at 20 m/s, rigid road, q = {Q}; {a.held_roads} held-out roads of "
                 f"{a.held_duration:g} s.\n\n" + table)
    print(table)

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    held_rows = [h for h in history if "heldout_J" in h]
    ax1.plot([h["step"] for h in held_rows],
             [100 * (h["heldout_J"] / J_analytic - 1) for h in held_rows], "o-",
             label="tuned coupled law")
    ax1.axhline(100 * (J_none / J_analytic - 1), color="0.5", ls="--", label="no preview")
    ax1.axhline(0, color="k", lw=0.8)
    ax1.set(xlabel="Adam step", ylabel="held-out LQ cost over the analytic law's [%]",
            title="half car, wheelbase preview: the tuned law's gap")
    ax1.legend()
    ax1.grid(alpha=0.3)
    # j = 1 .. N_L - 1: between the axles (j = N_L, the front wheel's own road, is the
    # tire-deflection gain of the state feedback, off this scale)
    j = np.arange(1, n_l) * hc.dt * 1e3
    for i, (name, c) in enumerate((("front", "tab:blue"), ("rear", "tab:orange"))):
        ax2.plot(j, np.asarray(analytic.K_road)[i, :-1] / 1e3, color=c,
                 label=f"analytic, {name} actuator")
        ax2.plot(j, np.asarray(law(theta).K_road)[i, :-1] / 1e3, color=c, ls=":",
                 label=f"tuned, {name} actuator")
    ax2.set(xlabel="j dt [ms] ahead of the rear wheel", ylabel="road gain [kN/m]",
            title="road gains on the profile between the axles")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.savefig(os.path.join(a.out, "half_car_preview.png"), dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
