"""Sinkage formula, contact solve and the unit-delay shortcut against independent references.

The reference root of the tire-soil loop is computed here in 36-digit decimal arithmetic
(float64 brentq start, Newton, then certified by a sign change of the residual at
1e-30 relative), so the library's float64 answers can be held to their own precision.
The solver stops at 8 eps q; the worst error measured over every library soil is
3.9 eps q (cold start), 6.5 eps q (any warm start), 7 eps q (adversarial guesses).
"""

import math
import warnings
from decimal import Decimal, localcontext

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import jaxsus

EPS = float(np.finfo(np.float64).eps)


def _f(W, n, k_c, k_phi, b, D):
    """docs/model.md section 2: f(W) = (3 W / (b (3 - n) (k_c/b + k_phi) sqrt(D)))^(2/(2n+1))."""
    return (3 * W / (b * (3 - n) * (k_c / b + k_phi) * math.sqrt(D))) ** (2 / (2 * n + 1))


def _certified(q, k_t, n, k_c, k_phi, b, D):
    """The root z of z = f(k_t (q - z)), i.e. of r(z) = C z^m + k_t (z - q) with
    W = C z^m the inverse of f (C = b (3-n) (k_c/b + k_phi) sqrt(D) / 3, m = n + 1/2),
    in decimal arithmetic. Returns Decimals (z, W, C, m)."""
    with localcontext() as ctx:
        ctx.prec = 36
        q, k_t, n, k_c, k_phi, b, D = (Decimal(float(x)) for x in (q, k_t, n, k_c, k_phi, b, D))
        C = b * (3 - n) * (k_c / b + k_phi) * D.sqrt() / 3
        m = (2 * n + 1) / 2

        def r(z):
            return C * z ** m + k_t * (z - q)

        fC, fm, fk, fq = float(C), float(m), float(k_t), float(q)
        z0 = brentq(lambda z: fC * z ** fm + fk * (z - fq), 0.0, fq, xtol=1e-300, rtol=1e-15,
                    maxiter=500)
        z = Decimal(z0) if z0 > 0 else q / 2
        for _ in range(100):
            Czm = C * z ** m
            step = (Czm + k_t * (z - q)) / (m * Czm / z + k_t)
            z = z - step if step < z else z / 2
            if abs(step) <= Decimal("1e-32") * z:
                break
        delta = Decimal("1e-30") * z
        assert r(z - delta) < 0 < r(z + delta), "reference root not certified"
        return z, k_t * (q - z), C, m


def _ref_root(q, tire, soil):
    return _certified(q, float(tire.k_t), float(soil.n), float(soil.k_c), float(soil.k_phi),
                      float(tire.width), float(tire.diameter))


@jax.jit
def _solve(q, k_t, n, k_c, k_phi, guess):
    """`jaxsus.soft_contact` compiled once per shape and dtype (default tire geometry).
    A guess equal to q is what soft_contact uses without one."""
    tire = jaxsus.Tire(k_t=k_t)
    return jaxsus.soft_contact(q, tire, jaxsus.Soil(n=n, k_c=k_c, k_phi=k_phi), z_guess=guess)


def _contact(q, tire, soil, guess=None, dtype=jnp.float64):
    q = jnp.asarray(q, dtype)
    g = q if guess is None else jnp.asarray(guess, dtype)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return _solve(q, cast(tire.k_t), cast(soil.n), cast(soil.k_c), cast(soil.k_phi), g)


def test_sinkage_lunar_roving_vehicle():
    # docs/model.md section 7: published check of eq. 18 (n 1, k_c 1400, k_phi 820000),
    # z_0 = 0.01731 m given to 4 significant digits: its rounding is the tolerance.
    s = jaxsus.Soil(n=1.0, k_c=1400.0, k_phi=820000.0)
    z = float(jaxsus.sinkage(s, 259.0, 0.229, 0.813))
    assert z == pytest.approx(0.01731, abs=5e-6)
    assert z == pytest.approx(_f(259.0, 1.0, 1400.0, 820000.0, 0.229, 0.813), rel=4 * EPS)


@pytest.mark.parametrize("name", jaxsus.soil_names())
def test_sinkage_is_the_closed_form(name):
    # Measured: the library's pow and the formula agree to 2 ulp.
    soil = jaxsus.get_soil(name)
    n, k_c, k_phi = float(soil.n), float(soil.k_c), float(soil.k_phi)
    W = np.array([1e-3, 1.0, 259.0, 4659.75, 2e4])
    got = np.asarray(jaxsus.sinkage(soil, jnp.asarray(W), 0.3, 0.9))
    np.testing.assert_allclose(got, [_f(w, n, k_c, k_phi, 0.3, 0.9) for w in W], rtol=8 * EPS)
    np.testing.assert_array_equal(np.asarray(jaxsus.sinkage(soil, jnp.array([0.0, -5.0]),
                                                            0.3, 0.9)), 0.0)


def test_default_static_sinkage_and_soil_stiffness(vehicle, soil):
    # docs/model.md: static sinkage 28.4 mm, k_soil = 197 kN/m at the static load (the
    # rounding of those published figures is the first tolerance) ...
    z = float(jaxsus.static_sinkage(vehicle, soil))
    k = float(jaxsus.static_soil_stiffness(vehicle, soil))
    assert z == pytest.approx(0.0284, abs=5e-5)
    assert k == pytest.approx(197e3, rel=3e-3)
    # ... and exactly the closed form: W_s = (420 + 55) 9.81 N, b 0.3 m, D 0.9 m,
    # k_soil = dW/dz_0 = (2n+1)/2 W_s / z_0.
    W_s = (420.0 + 55.0) * 9.81
    z_f = _f(W_s, 0.7, 5.27e3, 1515.04e3, 0.30, 0.90)
    assert z == pytest.approx(z_f, rel=8 * EPS)
    assert k == pytest.approx((2 * 0.7 + 1) / 2 * W_s / z_f, rel=16 * EPS)


def _bisection_reference(q, k_t, soil, b, D):
    """z_0 = f(k_t (q - z_0)) by brentq on h(z) = z - f(k_t (q - z)) directly (docs/model.md
    form). Only a second opinion: its own accuracy is ~1e-13 relative at worst."""
    n, kc, kphi = float(soil.n), float(soil.k_c), float(soil.k_phi)
    z = brentq(lambda z: z - _f(k_t * (q - z), n, kc, kphi, b, D), 0.0, q, xtol=1e-18,
               rtol=1e-15, maxiter=500)
    return k_t * (q - z), z


@pytest.mark.parametrize("name", ["sandy_loam_15", "sandy_loam_22", "dry_sand", "heavy_clay_25",
                                  "snow_us", "lete_sand"])
def test_contact_matches_certified_root(vehicle, name):
    soil = jaxsus.get_soil(name)
    t = vehicle.tire
    qs = np.array([1e-6, 1e-4, 3e-3, 0.02, 0.05, 0.2, 0.6])
    W, z = jaxsus.soft_contact(jnp.asarray(qs), t, soil)
    for i, q in enumerate(qs):
        z_ref, W_ref, _, _ = _ref_root(q, t, soil)
        # The solver's stopping tolerance, 8 eps q (measured worst 3.9 eps q) ...
        assert abs(float(z[i]) - float(z_ref)) <= 8 * EPS * q, (q, float(z[i]), z_ref)
        # ... and W = k_t (q - z_0) inherits it (measured worst 3.6 eps k_t q).
        assert abs(float(W[i]) - float(W_ref)) <= 8 * EPS * float(t.k_t) * q, (q, W_ref)
        # The brentq second opinion agrees to its own (lower) precision.
        W_b, z_b = _bisection_reference(q, float(t.k_t), soil, float(t.width),
                                        float(t.diameter))
        assert z_b == pytest.approx(float(z_ref), rel=1e-12)


@pytest.mark.parametrize("name", jaxsus.soil_names())
def test_contact_answer_does_not_depend_on_the_guess(vehicle, name):
    """Every library soil (n from 0.2 to 1.6, so r(z) concave and convex), cold and
    warm starts, good and bad guesses: the same root, to the solver's tolerance."""
    soil = jaxsus.get_soil(name)
    t = vehicle.tire
    qs = np.geomspace(1e-5, 0.5, 9)
    refs = np.array([float(_ref_root(q, t, soil)[0]) for q in qs])
    rng = np.random.default_rng(0)
    for factor in [1.0, 1 + 1e-6, 1 - 1e-3, 1 + 3e-2, 0.1, 1.9, 0.0]:
        guess = refs * factor * (1 + 1e-9 * rng.standard_normal(len(qs)))
        _, z = _contact(qs, t, soil, guess)
        # measured worst 6.5 eps q over all soils and guesses (was: rtol 1e-12)
        assert np.all(np.abs(np.asarray(z) - refs) <= 64 * EPS * qs), (factor, z, refs)
    _, cold = _contact(qs, t, soil)
    _, warm = _contact(qs, t, soil, refs * 1.01)
    assert np.all(np.abs(np.asarray(cold) - np.asarray(warm)) <= 32 * EPS * qs)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("n", [0.3, 0.55, 0.7, 0.9, 1.2, 1.6])
def test_contact_from_adversarial_guesses(vehicle, n, dtype):
    """Tiny absolute guesses (r'' ~ z^(m-2) is huge there), NaN, 0, beyond q; in
    float32 too. Found by review: a tiny guess once stopped after one step."""
    soil = jaxsus.Soil(n=n, k_c=5e3, k_phi=1.5e6)
    t = vehicle.tire
    eps = float(jnp.finfo(dtype).eps)
    for q in [1e-6, 0.01, 0.05, 0.3]:
        z_ref = float(_ref_root(q, t, soil)[0])
        guesses = np.array([1e-30, 1e-20, 1e-14, 1e-11, 1e-7, np.nan, 0.0, -q, 3 * q, q])
        W, z = _contact(np.full(len(guesses), q), t, soil, guesses, dtype=dtype)
        assert np.all(np.isfinite(np.asarray(W)))
        # measured worst 7.0 eps q (float64), 4.7 eps q (float32)
        np.testing.assert_allclose(np.asarray(z, np.float64), z_ref, rtol=0,
                                   atol=64 * eps * q, err_msg=f"q={q}")


def test_contact_where_halleys_error_constant_vanishes(vehicle):
    """For n > 1.5 the Halley error constant a2^2 - a3 crosses zero at some z; a guess
    there must not look converged (snow_us, root twice that z)."""
    soil = jaxsus.get_soil("snow_us")
    t = vehicle.tire
    k_t = float(t.k_t)
    _, _, C, m = _ref_root(0.1, t, soil)  # C and m of the formula, not the library's
    C, m = float(C), float(m)
    s = 2 * (m - 2) / (3 * (m - 1))
    z_c = (s / (1 - s) * k_t / (m * C)) ** (1 / (m - 1))
    q = 2 * z_c + C * (2 * z_c)**m / k_t
    z_root = float(_ref_root(q, t, soil)[0])  # twice z_c up to the rounding of q
    assert z_root == pytest.approx(2 * z_c, rel=1e-14)
    _, z = jaxsus.soft_contact(jnp.asarray(q), t, soil, z_guess=jnp.asarray(z_c))
    assert abs(float(z) - z_root) <= 8 * EPS * q


def test_lift_off_and_rigid(vehicle, soil):
    W, z = jaxsus.soft_contact(jnp.array([-0.01, 0.0]), vehicle.tire, soil)
    assert np.all(np.asarray(W) == 0) and np.all(np.asarray(z) == 0)
    W, z = jaxsus.rigid_contact(jnp.array([-0.01, 0.02]), vehicle.tire)
    np.testing.assert_allclose(np.asarray(W), [0.0, 0.02 * 230e3], rtol=EPS, atol=0)


def _implicit_gradient(q, tire, n, k_c, k_phi):
    """dW/d(q, k_t, n, k_c, k_phi) at the certified root, by implicit differentiation of
    r(z) = C z^m + k_t (z - q) = 0 and W = k_t (q - z): dz = -dr / r'(z)."""
    with localcontext() as ctx:
        ctx.prec = 36
        z, W, C, m = _certified(q, tire.k_t, n, k_c, k_phi, tire.width, tire.diameter)
        k_t, b, D, kc, kp = (Decimal(float(x)) for x in (tire.k_t, tire.width, tire.diameter,
                                                          k_c, k_phi))
        q = Decimal(float(q))
        zm = z ** m
        r1 = m * C * zm / z + k_t
        dC_dn = -b * (kc / b + kp) * D.sqrt() / 3  # C = b (3 - n) (k_c/b + k_phi) sqrt(D)/3
        dC_dkc = (3 - Decimal(float(n))) * D.sqrt() / 3
        dC_dkp = b * dC_dkc
        s = m * C * zm / z  # r' - k_t, kept apart: 1 - k_t / r' would cancel
        dW = {"q": k_t * s / r1, "k_t": (q - z) * s / r1,  # W = k_t (q - z): dz = -dr / r'
              "n": k_t * (dC_dn * zm + C * zm * z.ln()) / r1,  # dm/dn = 1
              "k_c": k_t * dC_dkc * zm / r1, "k_phi": k_t * dC_dkp * zm / r1}
        dW = {key: float(v) for key, v in dW.items()}
        return dW


def _W_of(theta):
    """W at theta = (q, k_t, n, k_c, k_phi), default tire geometry."""
    q, k_t, n, k_c, k_phi = theta
    s = jaxsus.Soil(n=n, k_c=k_c, k_phi=k_phi)
    tire = jaxsus.Tire(k_t=k_t)
    return jaxsus.soft_contact(q, tire, s)[0]


# Module-level: every soil's check runs the same two programs (the soil is in theta).
_dW_jit, _W_jit = jax.jit(jax.grad(_W_of)), jax.jit(_W_of)


@pytest.mark.parametrize("name", ["sandy_loam_15", "sandy_loam_22", "dry_sand"])
def test_contact_gradient_closed_form_and_finite_difference(vehicle, name):
    soil = jaxsus.get_soil(name)
    q0 = float(vehicle.static_tire_deflection + jaxsus.static_sinkage(vehicle, soil))
    theta = jnp.array([q0, 230e3, float(soil.n), float(soil.k_c), float(soil.k_phi)])
    g = np.asarray(_dW_jit(theta))
    exact = _implicit_gradient(q0, vehicle.tire, *(float(x) for x in theta[2:]))
    for i, key in enumerate(("q", "k_t", "n", "k_c", "k_phi")):
        # The implicit derivative at the exact root: measured 1.1e-15 relative.
        assert g[i] == pytest.approx(exact[key], rel=1e-13, abs=0), key
        # Central differences, step 1e-5 relative: measured 8.9e-9 worst.
        h = 1e-5 * abs(float(theta[i]))
        e = jnp.zeros(5).at[i].set(h)
        fd = (float(_W_jit(theta + e)) - float(_W_jit(theta - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=2e-7, abs=0), key


def test_gradients_at_lift_off_and_zero_load(vehicle, soil):
    t = vehicle.tire
    n, k_c, k_phi = float(soil.n), float(soil.k_c), float(soil.k_phi)
    dW = jax.jit(jax.grad(lambda q: jaxsus.soft_contact(q, t, soil)[0]))
    W = jax.jit(lambda q: jaxsus.soft_contact(q, t, soil)[0])
    # Lifted off (q < 0) W is identically 0; at q = 0 both one-sided slopes are 0 too
    # (m = n + 1/2 > 1: dW/dq = k_t m C z^(m-1) / r' -> 0): the derivative is exactly 0.
    for q in (-0.05, -1e-9, 0.0):
        assert float(dW(q)) == 0.0, q
    assert float(W(-0.05 + 1e-6)) == float(W(-0.05 - 1e-6)) == 0.0
    # Just above lift-off: the implicit derivative at the certified root (measured 1.8e-14)
    # and central differences (step 1e-4 q; measured 2.8e-10). dW/dq = k_t (1 - k_t / r'):
    # its round-off is eps k_t in absolute terms; at q = 1e-300 the true slope is ~4e-55
    # N/m, the library's 2.6e-11 N/m (W = k_t times one ulp of q): 1e-16 of k_t.
    k_t = float(t.k_t)
    for q in (1e-300, 1e-12, 1e-6, 1e-3):
        g = float(dW(q))
        exact = _implicit_gradient(q, t, n, k_c, k_phi)["q"]
        assert g == pytest.approx(exact, rel=1e-12, abs=4 * EPS * k_t), q
        if q >= 1e-12:
            h = 1e-4 * q
            fd = (float(W(q + h)) - float(W(q - h))) / (2 * h)
            assert g == pytest.approx(fd, rel=5e-9), q
    # Soil-parameter gradients near lift-off (q = 1e-9): closed form (measured 3.1e-15)
    # and differences (step 1e-5; measured 1e-8).
    for key, value in (("n", n), ("k_c", k_c), ("k_phi", k_phi)):
        def W_of(p, key=key):
            kw = {"n": n, "k_c": k_c, "k_phi": k_phi, key: p}
            return jaxsus.soft_contact(1e-9, t, jaxsus.Soil(**kw))[0]

        g = float(jax.grad(W_of)(value))
        exact = _implicit_gradient(1e-9, t, n, k_c, k_phi)[key]
        assert g == pytest.approx(exact, rel=1e-13), key
        h = 1e-5 * value
        fd = (float(W_of(value + h)) - float(W_of(value - h))) / (2 * h)
        assert g == pytest.approx(fd, rel=2e-7), key


def test_sinkage_gradient_at_and_near_zero_load():
    # f(W) = (W / C)^(1/m): f'(W) = f(W) / (m W) for W > 0 (measured 1 ulp) ...
    for name in ("sandy_loam_15", "sandy_loam_22", "clayey_soil_38"):  # n 0.7, 0.2, 0.5
        soil = jaxsus.get_soil(name)
        n, k_c, k_phi = float(soil.n), float(soil.k_c), float(soil.k_phi)
        df = jax.jit(jax.grad(lambda W, s=soil: jaxsus.sinkage(s, W, 0.3, 0.9)))
        for W in (1e-9, 1e-3, 1.0, 4659.75):
            want = _f(W, n, k_c, k_phi, 0.3, 0.9) / ((2 * n + 1) / 2 * W)
            assert float(df(W)) == pytest.approx(want, rel=16 * EPS), (name, W)
        # ... and at W = 0 the guarded gradient is 0 for every n (documented in `sinkage`).
        # Whether 0 is also the true slope depends on n: the closed form's right slope
        # f(h) / h as h -> 0 (the left one is 0: no load, no sinkage) tells.
        assert float(df(0.0)) == 0.0
        assert float(jaxsus.sinkage(soil, 0.0, 0.3, 0.9)) == 0.0
        hs = (1e-3, 1e-6, 1e-9)
        right = [_f(h, n, k_c, k_phi, 0.3, 0.9) / h for h in hs]
        # f ~ W^(2/(2n+1)): the right slope goes as h^e, e = (1 - 2n) / (2n + 1).
        e = (1 - 2 * n) / (2 * n + 1)
        for h, r in zip(hs[1:], right[1:]):
            assert r == pytest.approx(right[0] * (h / hs[0]) ** e, rel=1e-12), (name, h)
        if n < 0.5:
            # e > 0: the right slope falls to 0 with h, so 0 is the derivative.
            assert e > 0 and right[-1] < 1e-9, name
        elif n == 0.5:
            # f is linear, W / C with C = b (3 - n) (k_c/b + k_phi) sqrt(D) / 3: the right
            # slope is 1/C at every h (the guard's 0 is the left slope).
            C = 0.3 * 2.5 * (k_c / 0.3 + k_phi) * math.sqrt(0.9) / 3
            assert right == pytest.approx([1 / C] * 3, rel=1e-12), name
        else:
            # e < 0: the right slope grows without bound as h -> 0 (the guard's 0 is a
            # finite stand-in, not the slope).
            assert e < 0 and right[0] < right[1] < right[2], name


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
    # slope -k_t / k_soil, > 1; measured within 0.22 % (the 1 % start is not infinitesimal)
    assert ratio == pytest.approx(230e3 / k_soil, rel=0.01)
    assert abs(e[-1]) > 3 * abs(e[0])
    with pytest.warns(RuntimeWarning, match="diverges"):
        jaxsus.Model(vehicle=vehicle, terrain=soil, contact="unit_delay")


def test_unit_delay_converges_on_stiff_soil(vehicle, iso_c_roads):
    stiff = jaxsus.get_soil("lete_sand")
    assert float(jaxsus.static_soil_stiffness(vehicle, stiff)) > 230e3
    e = _fixed_point_errors(vehicle, stiff)
    assert abs(e[-1]) < 0.1 * abs(e[0])
    k_soil = float(jaxsus.static_soil_stiffness(vehicle, stiff))
    assert abs(e[4] / e[3]) == pytest.approx(230e3 / k_soil, rel=0.01)  # contraction k_t/k_soil
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m_delay = jaxsus.Model(vehicle=vehicle, terrain=stiff, contact="unit_delay")
    m_exact = jaxsus.Model(vehicle=vehicle, terrain=stiff)
    a = jaxsus.simulate(m_delay, iso_c_roads).metrics
    b = jaxsus.simulate(m_exact, iso_c_roads).metrics
    # Measured on these 4 roads (ISO C, 20 m/s, 2 s): unit delay vs exact contact within
    # 1.04 % (RMS body acceleration), 0.51 % (RMS suspension deflection), 1.20 % (RMS tire
    # deflection); asserted with a 40 % margin. (A delayed sinkage is a real model change,
    # so they do not agree to round-off.)
    for k, bound in (("rms_body_acc", 0.015), ("rms_susp_defl", 0.008),
                     ("rms_tire_defl", 0.017)):
        err = np.max(np.abs(np.asarray(getattr(a, k)) / np.asarray(getattr(b, k)) - 1))
        assert err < bound, (k, err)


def test_unit_delay_oscillates_in_simulation(vehicle, soil, iso_c_roads):
    with pytest.warns(RuntimeWarning):
        m = jaxsus.Model(vehicle=vehicle, terrain=soil, contact="unit_delay")
    road = iso_c_roads[0]  # one road, unbatched: the suite's usual single 2000 periods
    res = jaxsus.simulate(m, road, trajectory=True, throw=False)
    exact = jaxsus.simulate(jaxsus.Model(vehicle=vehicle, terrain=soil), road, trajectory=True)
    d_delay = np.diff(np.asarray(res.trajectory.sinkage))
    d_exact = np.diff(np.asarray(exact.trajectory.sinkage))
    # Period-2 mode: consecutive changes alternate in sign and dwarf the true sinkage rate.
    alternating = np.mean(np.sign(d_delay[1:]) == -np.sign(d_delay[:-1]))
    assert alternating > 0.9
    assert np.mean(np.abs(d_delay[-500:])) > 20 * np.mean(np.abs(d_exact[-500:]))
