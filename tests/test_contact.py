"""Sinkage formula, contact solve and the unit-delay shortcut against independent references."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import jaxsus


def test_sinkage_lunar_roving_vehicle():
    # MODEL.md section 7: published check of eq. 18 (n 1, k_c 1400, k_phi 820000).
    s = jaxsus.Soil(n=1.0, k_c=1400.0, k_phi=820000.0)
    z = float(jaxsus.sinkage(s, 259.0, 0.229, 0.813))
    assert z == pytest.approx(0.01731, abs=5e-6)


def test_default_static_sinkage_and_soil_stiffness(vehicle, soil):
    # MODEL.md: static sinkage 28.4 mm, k_soil = 197 kN/m at the static load.
    assert float(jaxsus.static_sinkage(vehicle, soil)) == pytest.approx(0.0284, abs=5e-5)
    assert float(jaxsus.static_soil_stiffness(vehicle, soil)) == pytest.approx(197e3, rel=3e-3)


def _bisection_reference(q, k_t, soil, b, D):
    """z_0 = f(k_t (q - z_0)) by brentq on h(z) = z - f(k_t (q - z)) directly (MODEL.md form)."""
    n, kc, kphi = float(soil.n), float(soil.k_c), float(soil.k_phi)

    def f(W):
        return (3 * W / (b * (3 - n) * (kc / b + kphi) * np.sqrt(D))) ** (2 / (2 * n + 1))

    z = brentq(lambda z: z - f(k_t * (q - z)), 0.0, q, xtol=1e-18, rtol=1e-15, maxiter=500)
    return k_t * (q - z), z


@pytest.mark.parametrize("name", ["sandy_loam_15", "sandy_loam_22", "dry_sand", "heavy_clay_25",
                                  "snow_us", "lete_sand"])
def test_contact_matches_bisection(vehicle, name):
    soil = jaxsus.get_soil(name)
    t = vehicle.tire
    qs = np.array([1e-6, 1e-4, 3e-3, 0.02, 0.05, 0.2, 0.6])
    W, z = jaxsus.soft_contact(jnp.asarray(qs), t, soil)
    for i, q in enumerate(qs):
        W_ref, z_ref = _bisection_reference(q, float(t.k_t), soil, float(t.width),
                                            float(t.diameter))
        assert float(z[i]) == pytest.approx(z_ref, rel=1e-10, abs=1e-15)
        assert float(W[i]) == pytest.approx(W_ref, rel=1e-8, abs=1e-9)


@pytest.mark.parametrize("name", jaxsus.soil_names())
def test_contact_answer_does_not_depend_on_the_guess(vehicle, name):
    """Every library soil (n from 0.2 to 1.6, so r(z) concave and convex), cold and
    warm starts, good and bad guesses: the same root, to the solver's tolerance."""
    soil = jaxsus.get_soil(name)
    t = vehicle.tire
    qs = np.geomspace(1e-5, 0.5, 9)
    refs = np.array([_bisection_reference(q, float(t.k_t), soil, float(t.width),
                                          float(t.diameter))[1] for q in qs])
    rng = np.random.default_rng(0)
    eps = np.finfo(np.float64).eps
    for factor in [1.0, 1 + 1e-6, 1 - 1e-3, 1 + 3e-2, 0.1, 1.9, 0.0]:
        guess = refs * factor * (1 + 1e-9 * rng.standard_normal(len(qs)))
        _, z = jaxsus.soft_contact(jnp.asarray(qs), t, soil, z_guess=jnp.asarray(guess))
        np.testing.assert_allclose(np.asarray(z), refs, rtol=1e-12, atol=64 * eps * qs.min())
    _, cold = jaxsus.soft_contact(jnp.asarray(qs), t, soil)
    _, warm = jaxsus.soft_contact(jnp.asarray(qs), t, soil, z_guess=jnp.asarray(refs * 1.01))
    assert np.all(np.abs(np.asarray(cold) - np.asarray(warm)) <= 32 * eps * qs)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("n", [0.3, 0.55, 0.7, 0.9, 1.2, 1.6])
def test_contact_from_adversarial_guesses(vehicle, n, dtype):
    """Tiny absolute guesses (r'' ~ z^(m-2) is huge there), NaN, 0, beyond q; in
    float32 too. Found by review: a tiny guess once stopped after one step."""
    soil = jaxsus.Soil(n=n, k_c=5e3, k_phi=1.5e6)
    t = vehicle.tire
    eps = float(jnp.finfo(dtype).eps)
    for q in [1e-6, 0.01, 0.05, 0.3]:
        _, z_ref = _bisection_reference(q, float(t.k_t), soil, float(t.width), float(t.diameter))
        guesses = np.array([1e-30, 1e-20, 1e-14, 1e-11, 1e-7, np.nan, 0.0, -q, 3 * q, q])
        qs = jnp.full(len(guesses), q, dtype)
        W, z = jaxsus.soft_contact(qs, t, soil, z_guess=jnp.asarray(guesses, dtype))
        assert np.all(np.isfinite(np.asarray(W)))
        np.testing.assert_allclose(np.asarray(z, np.float64), z_ref, rtol=0,
                                   atol=64 * eps * q, err_msg=f"q={q}")


def test_contact_where_halleys_error_constant_vanishes(vehicle):
    """For n > 1.5 the Halley error constant a2^2 - a3 crosses zero at some z; a guess
    there must not look converged (snow_us, root twice that z)."""
    soil = jaxsus.get_soil("snow_us")
    t = vehicle.tire
    k_t = float(t.k_t)
    C, m = (float(x) for x in jaxsus.wheel_coefficient(soil, t.width, t.diameter))
    s = 2 * (m - 2) / (3 * (m - 1))
    z_c = (s / (1 - s) * k_t / (m * C)) ** (1 / (m - 1))
    z_root = 2 * z_c
    q = z_root + C * z_root**m / k_t
    _, z = jaxsus.soft_contact(jnp.asarray(q), t, soil, z_guess=jnp.asarray(z_c))
    assert float(z) == pytest.approx(z_root, rel=1e-13)


def test_lift_off_and_rigid(vehicle, soil):
    W, z = jaxsus.soft_contact(jnp.array([-0.01, 0.0]), vehicle.tire, soil)
    assert np.all(np.asarray(W) == 0) and np.all(np.asarray(z) == 0)
    W, z = jaxsus.rigid_contact(jnp.array([-0.01, 0.02]), vehicle.tire)
    np.testing.assert_allclose(np.asarray(W), [0.0, 0.02 * 230e3])


@pytest.mark.parametrize("name", ["sandy_loam_15", "sandy_loam_22", "dry_sand"])
def test_contact_gradient_finite_difference(vehicle, name):
    soil = jaxsus.get_soil(name)
    q0 = float(vehicle.static_tire_deflection + jaxsus.static_sinkage(vehicle, soil))

    def W_of(theta):
        q, k_t, n, k_c, k_phi = theta
        s = jaxsus.Soil(n=n, k_c=k_c, k_phi=k_phi)
        tire = jaxsus.Tire(k_t=k_t)
        return jaxsus.soft_contact(q, tire, s)[0]

    theta = jnp.array([q0, 230e3, float(soil.n), float(soil.k_c), float(soil.k_phi)])
    g = np.asarray(jax.grad(W_of)(theta))
    for i in range(5):
        h = 1e-6 * abs(float(theta[i]))
        e = jnp.zeros(5).at[i].set(h)
        fd = (float(W_of(theta + e)) - float(W_of(theta - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-6, abs=1e-9 * abs(fd) + 1e-12)


def test_gradients_finite_at_lift_off_and_zero_load(vehicle, soil):
    f = lambda q: jaxsus.soft_contact(q, vehicle.tire, soil)[0]  # noqa: E731
    for q in (-0.05, 0.0, 1e-300, 1e-12, 1e-6):
        g = float(jax.grad(f)(q))
        assert np.isfinite(g)
    # W -> 0: the sinkage pow has an infinite slope at 0 (n > 0.5), its guarded gradient is finite.
    gz = jax.grad(lambda W: jaxsus.sinkage(soil, W, 0.3, 0.9))(0.0)
    assert np.isfinite(float(gz))
    # Soil-parameter gradients near lift-off.
    gs = jax.grad(lambda n: jaxsus.soft_contact(1e-9, vehicle.tire,
                                                jaxsus.Soil(n=n, k_c=5e3, k_phi=1.5e6))[0])(0.7)
    assert np.isfinite(float(gs))


def _fixed_point_errors(vehicle, soil, n_iter=12):
    """Iterate the unit-delay map z <- f(k_t (q - z)) from a 1 % perturbation of the root."""
    t = vehicle.tire
    z_star = float(jaxsus.static_sinkage(vehicle, soil))
    q = float(vehicle.static_tire_deflection) + z_star
    z = 1.01 * z_star
    errs = []
    for _ in range(n_iter):
        W = float(t.k_t) * max(q - z, 0.0)
        z = float(jaxsus.sinkage(soil, W, t.width, t.diameter))
        errs.append(z - z_star)
    return np.array(errs)


def test_unit_delay_diverges_on_default_soil(vehicle, soil):
    e = _fixed_point_errors(vehicle, soil)
    assert np.all(np.sign(e[1:]) == -np.sign(e[:-1]))  # period-2 oscillation
    ratio = abs(e[4] / e[3])
    k_soil = float(jaxsus.static_soil_stiffness(vehicle, soil))
    assert ratio == pytest.approx(230e3 / k_soil, rel=0.05)  # slope -k_t / k_soil, > 1
    assert abs(e[-1]) > 3 * abs(e[0])
    with pytest.warns(RuntimeWarning, match="diverges"):
        jaxsus.Model(vehicle=vehicle, terrain=soil, contact="unit_delay")


def test_unit_delay_converges_on_stiff_soil(vehicle, iso_c_roads):
    stiff = jaxsus.get_soil("lete_sand")
    assert float(jaxsus.static_soil_stiffness(vehicle, stiff)) > 230e3
    e = _fixed_point_errors(vehicle, stiff)
    assert abs(e[-1]) < 0.1 * abs(e[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m_delay = jaxsus.Model(vehicle=vehicle, terrain=stiff, contact="unit_delay")
    m_exact = jaxsus.Model(vehicle=vehicle, terrain=stiff)
    a = jaxsus.simulate(m_delay, iso_c_roads).metrics
    b = jaxsus.simulate(m_exact, iso_c_roads).metrics
    np.testing.assert_allclose(np.asarray(a.rms_body_acc), np.asarray(b.rms_body_acc), rtol=0.05)


def test_unit_delay_oscillates_in_simulation(vehicle, soil, iso_c_roads):
    with pytest.warns(RuntimeWarning):
        m = jaxsus.Model(vehicle=vehicle, terrain=soil, contact="unit_delay")
    res = jaxsus.simulate(m, iso_c_roads[:1], trajectory=True, throw=False)
    exact = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil), iso_c_roads[:1],
                            trajectory=True)
    d_delay = np.diff(np.asarray(res.trajectory.sinkage[0]))
    d_exact = np.diff(np.asarray(exact.trajectory.sinkage[0]))
    # Period-2 mode: consecutive changes alternate in sign and dwarf the true sinkage rate.
    alternating = np.mean(np.sign(d_delay[1:]) == -np.sign(d_delay[:-1]))
    assert alternating > 0.9
    assert np.mean(np.abs(d_delay[-500:])) > 20 * np.mean(np.abs(d_exact[-500:]))
