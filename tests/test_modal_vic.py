"""The modal (heave and pitch) VIC of the half car, each against an independent reference:
the target impedances written out in numpy and checked on the simulated trajectory, the
per-corner VIC where the two laws coincide (a symmetric car, constant impedance; pure heave
and pure pitch with adaptation), the force and moment balance, central differences of the
tuning loss, and the CLI against the library.

Small: rigid ground, 2 roads x 200 periods plus the wheelbase.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsus
from cli_check import assert_usage_error
from fd_check import assert_directional_derivative
from jaxsus import HalfCar, Model, ModalVIC, VIC
from jaxsus.controllers import Deviation
from jaxsus.controllers.modal_vic import corner_to_modal
from jaxsus.tuning import ModalSpace, default_space, half_car_objective
from jaxsus.tuning.optimise import _loss

DT = 1e-3
N_STEPS = 200
RIGID = jaxsus.Rigid()
# an asymmetric car: the modes' coordinates and the force split are not the corners' mean
ASYM = HalfCar(l_f=1.45, l_r=1.928, m_u=(50.0, 62.0), k_s=(38e3, 44e3), c_s=(2.3e3, 2.8e3))
CONSTANT = dict(alpha=0.0, beta=0.0, gamma=0.0, lambda_=0.0, epsilon=0.0)


def _roads(hc, n=2, seed=3):
    return np.asarray(jaxsus.generate_roads(seed, jaxsus.iso_road("C", hc.speed), n,
                                            N_STEPS + hc.delay_steps, DT))


def _impedance(law, d, a, m):
    """numpy: the VIC's (M_d, C_d, K_d), clipped to its ranges (M_range given)."""
    g = {k: float(np.asarray(getattr(law, k))) for k in
         ("M_base", "C_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon",
          "delta_ref", "a_ref")}
    M = g["M_base"] + g["beta"] * a - g["gamma"] * (d - g["delta_ref"])
    C = g["C_base"] - g["lambda_"] * (d - g["delta_ref"]) + g["epsilon"] * (a - g["a_ref"])
    K = g["K_base"] + g["alpha"] * d
    rng = lambda r: np.asarray(r, float)  # noqa: E731
    return (np.clip(M, *rng(law.M_range)), np.clip(C, *rng(law.C_range)),
            np.clip(K, *rng(law.K_range)))


@pytest.mark.parametrize("reference", ["absolute", "tracked"])
def test_the_body_obeys_both_target_impedances_at_every_period_start(reference):
    """On the simulated trajectory of the asymmetric car, at every period start:
    M_d z_b'' + C_d z_b' + K_d x_h = -F_e and J_d theta'' + C_t theta' + K_t x_p = -M_e,
    with the impedances from last period's |heave| and |pitch| accelerations (numpy), the
    position errors from rest (or from the low-passed wheel motion, computed here), and
    F_e, M_e the suspensions' force and moment on the body."""
    start = ModalVIC.from_corner_vic(VIC(reference=reference, f_ref=0.8), ASYM)
    ctrl = eqx_replace(start, pitch_f_ref=2.0)  # the modes' own corner frequencies
    roads = _roads(ASYM)
    traj = jaxsus.simulate(Model(vehicle=ASYM, terrain=RIGID, controller=ctrl), roads,
                           trajectory=True).trajectory
    z_s, v_s, z_u, v_u, a_s = (np.asarray(getattr(traj, k))[0] for k in
                               ("z_s", "v_s", "z_u", "v_u", "a_s"))  # road 0: (n, 2)
    assert z_s.shape == (N_STEPS, 2)
    lf, lr = float(ASYM.l_f_eff), float(ASYM.l_r_eff)
    L = lf + lr
    heave = lambda x: (lr * x[:, 0] + lf * x[:, 1]) / L  # noqa: E731
    pitch = lambda x: (x[:, 0] - x[:, 1]) / L  # noqa: E731
    zs, zu = z_s - z_s[0], z_u - z_u[0]  # from rest (k = 0 is the static equilibrium)
    defl = z_s - z_u
    k_s, c_s = np.asarray(ASYM.k_s), np.asarray(ASYM.c_s)
    F_e = k_s * defl + c_s * (v_s - v_u)
    Fe_h, Me = F_e[:, 0] + F_e[:, 1], lf * F_e[:, 0] - lr * F_e[:, 1]
    a_prev = np.vstack([np.zeros((1, 2)), a_s[:-1]])  # unit-delayed, 0 at k = 0
    e_h, e_p = heave(zs), pitch(zs)
    if reference == "tracked":
        def lowpass(f):
            g = -np.expm1(-2 * np.pi * f * DT)
            ref = np.zeros_like(zu)
            for k in range(1, len(zu)):
                ref[k] = ref[k - 1] + g * (zu[k - 1] - ref[k - 1])
            return ref
        e_h = e_h - heave(lowpass(0.8))
        e_p = e_p - pitch(lowpass(2.0))
    M_d, C_d, K_d = _impedance(ctrl.heave, np.abs(heave(defl)), np.abs(heave(a_prev)),
                               float(ASYM.M))
    J_d, C_t, K_t = _impedance(ctrl.pitch, np.abs(pitch(defl)), np.abs(pitch(a_prev)),
                               float(ASYM.I_y))
    res_h = M_d * heave(a_s) + C_d * heave(v_s) + K_d * e_h + Fe_h
    res_p = J_d * pitch(a_s) + C_t * pitch(v_s) + K_t * e_p + Me
    assert np.abs(Fe_h).max() > 100 and np.abs(Me).max() > 100  # the road excites both modes
    np.testing.assert_allclose(res_h, 0.0, atol=1e-9 * np.abs(Fe_h).max())
    np.testing.assert_allclose(res_p, 0.0, atol=1e-9 * np.abs(Me).max())
    # the variable impedance varies on this road (not the constant law)
    assert np.ptp(M_d) > 10 and np.ptp(K_t) > 10


def eqx_replace(ctrl: ModalVIC, pitch_f_ref: float) -> ModalVIC:
    d = ctrl.to_dict()
    d["pitch"]["f_ref"] = pitch_f_ref
    return ModalVIC.from_dict(d)


def test_on_a_symmetric_car_with_constant_impedance_it_is_the_per_corner_vic():
    """Equal corners, l_f = l_r, every adaptation gain 0: the per-corner law's forces sum
    to a heave force and a pitch moment of exactly the modal law's form (the derivation in
    jaxsus/controllers/modal_vic.py), so the two runs agree to rounding on soft soil."""
    hc = HalfCar()
    assert float(hc.l_f) == float(hc.l_r)
    corner = VIC(**CONSTANT, K_base=9000.0, C_base=1500.0, M_base=1100.0)
    roads = _roads(hc)
    runs = [jaxsus.simulate(Model(vehicle=hc, terrain=jaxsus.get_soil(), controller=c), roads,
                            trajectory=True)
            for c in (corner, ModalVIC.from_corner_vic(corner, hc))]
    F = [np.asarray(r.trajectory.F) for r in runs]
    assert np.abs(F[0]).max() > 100
    np.testing.assert_allclose(F[1], F[0], atol=1e-10 * np.abs(F[0]).max())
    np.testing.assert_allclose(runs[1].metrics.rms_acc_pitch, runs[0].metrics.rms_acc_pitch,
                               rtol=1e-10)


@pytest.mark.parametrize("mode", ["heave", "pitch"])
def test_in_pure_heave_and_pure_pitch_the_mapped_law_is_the_per_corner_one(mode):
    """With adaptation: a symmetric car in pure heave (both corners alike) or pure pitch
    (the corners opposite) and last period's accelerations of the same shape: the per-corner
    VIC's total force, and its moment, equal the mapped modal law's."""
    hc = HalfCar()
    corner = VIC(M_base=700.0, K_base=5000.0, alpha=3e5, beta=90.0, gamma=4e4, lambda_=2e5,
                 epsilon=500.0)
    modal = ModalVIC.from_corner_vic(corner, hc)
    s = np.array([1.0, 1.0 if mode == "heave" else -1.0])
    dev = Deviation(z_s=jnp.asarray(0.012 * s), v_s=jnp.asarray(0.21 * s),
                    z_u=jnp.asarray(0.004 * s), v_u=jnp.asarray(-0.35 * s),
                    z_r=jnp.zeros(2))
    acc = jnp.asarray(1.7 * s)
    F_c = np.asarray(corner.force(hc, dev, jnp.abs(acc)))
    F_m = np.asarray(modal.force(hc, dev, acc))
    lf, lr = float(hc.l_f_eff), float(hc.l_r_eff)
    for F, name in ((F_c, "corner"), (F_m, "modal")):
        assert np.all(np.isfinite(F)), name
    np.testing.assert_allclose(F_m.sum(), F_c.sum(), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(lf * F_m[0] - lr * F_m[1], lf * F_c[0] - lr * F_c[1],
                               rtol=1e-12, atol=1e-9)
    assert abs(F_c[0]) > 50  # the adaptive terms are in play, not a zero force


def test_the_force_split_gives_the_heave_force_and_the_pitch_moment():
    """F_f + F_r = F_h and l_f F_f - l_r F_r = M_u, with F_h and M_u the two laws written
    out in numpy (asymmetric car, adaptation on, absolute reference)."""
    ctrl = ModalVIC.from_corner_vic(VIC(), ASYM)
    rng = np.random.default_rng(0)
    z_s, v_s, z_u, v_u, acc = (rng.normal(0, sc, 2) for sc in (0.01, 0.2, 0.005, 0.3, 2.0))
    dev = Deviation(*(jnp.asarray(x) for x in (z_s, v_s, z_u, v_u)), z_r=jnp.zeros(2))
    F = np.asarray(ctrl.force(ASYM, dev, jnp.asarray(acc)))
    lf, lr = float(ASYM.l_f_eff), float(ASYM.l_r_eff)
    L = lf + lr
    h = lambda x: (lr * x[0] + lf * x[1]) / L  # noqa: E731
    p = lambda x: (x[0] - x[1]) / L  # noqa: E731
    F_e = np.asarray(ASYM.k_s) * (z_s - z_u) + np.asarray(ASYM.c_s) * (v_s - v_u)
    out = []
    for law, m, proj, Fe in ((ctrl.heave, float(ASYM.M), h, F_e.sum()),
                             (ctrl.pitch, float(ASYM.I_y), p, lf * F_e[0] - lr * F_e[1])):
        M_d, C_d, K_d = _impedance(law, abs(proj(z_s - z_u)), abs(proj(acc)), m)
        out.append((1 - m / M_d) * Fe - (m / M_d) * (C_d * proj(v_s) + K_d * proj(z_s)))
    np.testing.assert_allclose(F.sum(), out[0], rtol=1e-12)
    np.testing.assert_allclose(lf * F[0] - lr * F[1], out[1], rtol=1e-12)


def test_the_mapping_of_a_corner_vic_to_the_modes():
    """`corner_to_modal` against the sums written out: heave adds the corners; pitch weighs
    stiffness and damping by l^2, deflection- and acceleration-scheduled gains by l^3,
    inertias by I_y / M (and l for the scheduled ones); levels divide by the arm."""
    lf, lr = float(ASYM.l_f_eff), float(ASYM.l_r_eff)
    r = float(ASYM.I_y) / float(ASYM.M)
    vals = {"K_base": [3000.0, 5000.0], "alpha": 1e5, "beta": 60.0, "M_base": [400.0, 500.0],
            "delta_ref": 0.005, "C_range": [0.0, 8000.0]}
    heave, pitch = corner_to_modal(vals, ASYM)
    assert heave["K_base"] == pytest.approx(8000.0)
    assert pitch["K_base"] == pytest.approx(3000.0 * lf ** 2 + 5000.0 * lr ** 2)
    assert pitch["alpha"] == pytest.approx(1e5 * (lf ** 3 + lr ** 3))
    assert pitch["beta"] == pytest.approx(r * 60.0 * (lf + lr))
    assert pitch["M_base"] == pytest.approx(r * 900.0)
    assert pitch["delta_ref"] == pytest.approx(0.005 * (1 / lf + 1 / lr) / 2)
    assert heave["C_range"] == pytest.approx([0.0, 16000.0])
    assert pitch["C_range"] == pytest.approx([0.0, 8000.0 * (lf ** 2 + lr ** 2)])


def test_the_tuning_gradient_is_the_central_difference_and_the_space_round_trips():
    hc = HalfCar()
    model = Model(vehicle=hc, terrain=RIGID, controller=ModalVIC.from_corner_vic(vehicle=hc))
    space = default_space(model)
    assert isinstance(space, ModalSpace) and space.size == 16
    assert space.keys[0] == "heave.M_base" and space.keys[8] == "pitch.M_base"
    u0 = jnp.asarray(space.from_controller(model.controller))
    back = space.to_controller(u0, model.controller)
    for mode in ("heave", "pitch"):
        for k in ("M_base", "K_base", "alpha", "epsilon"):
            assert float(getattr(getattr(back, mode), k)) == pytest.approx(
                float(getattr(getattr(model.controller, mode), k)), rel=1e-9)
    roads = (jnp.asarray(_roads(hc)[:, :100 + hc.delay_steps]),)
    obj = half_car_objective(constraints="penalty")
    vg = jax.jit(jax.value_and_grad(lambda u: _loss(u, roads, model, space, obj)[0]))
    _, g = assert_directional_derivative(vg, u0, seed=2)
    assert np.any(np.asarray(g)[8:] != 0)  # the pitch law's gains are in the loss


def test_parameter_files_and_bad_input(tmp_path):
    ctrl = ModalVIC.from_corner_vic(VIC(reference="tracked"), ASYM)
    back = ModalVIC.from_dict(json.loads(json.dumps(ctrl.to_dict())))
    assert back.pitch.reference == "tracked"
    assert float(back.pitch.K_base) == float(ctrl.pitch.K_base)
    with pytest.raises(jaxsus.JaxsusError, match="keys heave and pitch"):
        ModalVIC.from_dict({"heave": ctrl.to_dict()["heave"]})
    no_range = ctrl.to_dict()
    no_range["pitch"]["M_range"] = None
    with pytest.raises(jaxsus.JaxsusError, match="pitch.M_range must be given"):
        ModalVIC.from_dict(no_range)
    with pytest.raises(jaxsus.JaxsusError, match="one number"):
        ModalVIC(heave=VIC(K_base=np.array([1.0, 2.0])), pitch=ctrl.pitch)
    with pytest.raises(jaxsus.JaxsusError, match="needs the half car"):
        jaxsus.controllers.make_controller("modal", jaxsus.Vehicle())
    with pytest.raises(jaxsus.JaxsusError, match="runs on a HalfCar"):
        ModalVIC.from_corner_vic(VIC(), jaxsus.Vehicle())


def test_cli_simulate_reads_a_modal_or_a_corner_file_as_the_library(tmp_path, capsys):
    hc = HalfCar()
    roads = _roads(hc)  # the module's 2 roads: their road program is compiled already
    np.save(tmp_path / "road.npy", roads)
    corner = VIC(K_base=7000.0)
    (tmp_path / "corner.json").write_text(json.dumps(corner.to_dict()))
    modal = ModalVIC.from_corner_vic(corner, hc)
    want = jaxsus.simulate(Model(vehicle=hc, terrain=jaxsus.get_soil(), controller=modal),
                           roads).metrics  # the CLI default: soft soil
    d = modal.to_dict()
    (tmp_path / "modal.json").write_text(json.dumps(d))
    for f in ("corner.json", "modal.json"):
        assert jaxsus.cli.main(["simulate", "--vehicle", "half", "--controller", "modal",
                                "--vic-params", str(tmp_path / f), "--road",
                                str(tmp_path / "road.npy"), "--json"]) == 0
        got = json.loads(capsys.readouterr().out)
        np.testing.assert_allclose(got["rms_acc_pitch"],
                                   np.asarray(want.rms_acc_pitch), rtol=1e-12)
    assert_usage_error(capsys, ["simulate", "--controller", "modal", "--road",
                                tmp_path / "road.npy"], tmp_path, "needs the half car")
    assert_usage_error(capsys, ["simulate", "--vehicle", "half", "--controller", "lqr",
                                "--vic-params", tmp_path / "modal.json", "--road",
                                tmp_path / "road.npy"], tmp_path,
                       "--vic-params only applies to --controller vic or modal")
