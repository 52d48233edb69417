"""Rut soil (soil with memory, docs/rut-soil.md) and the multi-pass soil bin: the column law,
the window force and its slope, the contact solve's implicit gradient, and the steady passes
against closed forms solved here independently with scipy (brentq, quad).

Published reference values (a reference implementation of the same model) are asserted
with the tolerance of their printed digits. One compiled soil-bin program serves every test
(the default window shape; the unloading stiffness is an array leaf, not a shape).
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.special import beta as beta_fn

import jaxsus
from jaxsus.cli import main
from jaxsus.multipass import soil_bin_at_loads

W_S = (420.0 + 55.0) * 9.81  # the default quarter car's static wheel load, N
B_W, D_W = 0.30, 0.90  # tire width and diameter, m
N, K_C, K_PHI = 0.7, 5.27e3, 1515.04e3  # sandy loam 15 % (Wong), SI
K_0 = 4e8


def _k_w(n=N, k_c=K_C, k_phi=K_PHI, b=B_W):
    """The column modulus c_B (k_c/b + k_phi), c_B = 2 (3 - n) / (3 B(n+1, 1/2))."""
    return 2 * (3 - n) / (3 * beta_fn(n + 1, 0.5)) * (k_c / b + k_phi)


def _k_u(z, k_0=K_0, A_u=0.0):
    return max(k_0 + A_u * z, _k_w() * z ** (N - 1)) if z > 0 else k_0


def _g(z):
    """eq. 18's load at sinkage z."""
    return B_W * (3 - N) * (K_C / B_W + K_PHI) * math.sqrt(D_W) * z ** ((2 * N + 1) / 2) / 3


def _eq18_sinkage(W):
    return (3 * W / (B_W * (3 - N) * (K_C / B_W + K_PHI) * math.sqrt(D_W))) ** (2 / (2 * N + 1))


def _first_pass(W=W_S, k_0=K_0):
    """z1 solving g(z) (1 + R(z)) = W, R = 4 / (3 B(n+1,1/2)) sqrt(delta_e / z)."""
    def f(z):
        delta_e = _k_w() * z ** N / _k_u(z, k_0)
        return _g(z) * (1 + 4 / (3 * beta_fn(N + 1, 0.5)) * math.sqrt(delta_e / z)) - W
    return brentq(f, 1e-6, 0.2, xtol=1e-16, rtol=1e-15)


def _second_pass(z1, W=W_S):
    """The continuum steady second pass in a flat rut of past maximum z1."""
    k_w = _k_w()
    p1, k_u1 = k_w * z1 ** N, _k_u(z1)
    s1 = z1 - p1 / k_u1

    def load(z):
        x1, xe = math.sqrt(D_W * (z - z1)), math.sqrt(D_W * (z - s1))
        virgin = quad(lambda x: k_w * (z - x * x / D_W) ** N, 0, x1, epsabs=0, epsrel=1e-13)[0]
        reload = quad(lambda x: p1 - k_u1 * (z1 - z) - k_u1 * x * x / D_W, x1, xe,
                      epsabs=0, epsrel=1e-13)[0]
        p = k_w * z ** N
        return B_W * (virgin + reload) + B_W * 2 / 3 * p * math.sqrt(D_W * p / _k_u(z)) - W
    return brentq(load, z1 * (1 + 1e-9), 0.2, xtol=1e-15)


@pytest.fixture(scope="module")
def tire():
    return jaxsus.Tire()


@pytest.fixture(scope="module")
def rut():
    return jaxsus.RutSoil()


@pytest.fixture(scope="module")
def two_passes(rut, tire):
    return jaxsus.multipass.multipass(rut, tire, W_S, 2)


def test_calibration_matches_the_published_constants(rut):
    B, c_B = jaxsus.column_calibration(N)
    assert float(B) == pytest.approx(beta_fn(N + 1, 0.5), rel=1e-13)
    assert float(B) == pytest.approx(1.46171, abs=5e-6)  # published
    assert float(c_B) == pytest.approx(1.04900, abs=5e-6)  # published
    assert float(rut.column_modulus(B_W)) == pytest.approx(1607.7e3, abs=50)  # published
    assert float(rut.column_modulus(B_W)) == pytest.approx(_k_w(), rel=1e-13)
    # At n = 0 and n = 1 Bekker's (3 - n)/3 is exact: c_B = 1.
    for n in (0.0, 1.0):
        assert float(jaxsus.column_calibration(n)[1]) == pytest.approx(1.0, rel=1e-13)


@pytest.mark.parametrize("kwargs,match", [
    ({"k_0": 0.0}, "rut_soil.k_0 must be in (0, inf) Pa/m"),
    ({"k_0": -1e8}, "rut_soil.k_0 must be in (0, inf) Pa/m"),
    ({"A_u": -1.0}, "rut_soil.A_u must be in [0, inf) Pa/m^2"),
    ({"cell_size": 0.0}, "rut_soil.cell_size must be in (0, inf) m"),
    ({"window_front": 0.0}, "rut_soil.window_front must be in (0, inf) m"),
    ({"window_rear": -0.1}, "rut_soil.window_rear must be in (0, inf) m"),
    ({"k_0": float("nan")}, "rut_soil.k_0 must be a finite number"),
])
def test_bad_parameters_are_refused_in_one_line(kwargs, match):
    with pytest.raises(ValueError) as e:
        jaxsus.RutSoil(**kwargs)
    assert match in str(e.value) and "\n" not in str(e.value)


def test_window_shape(rut):
    assert (rut.n_rear, rut.n_front, rut.n_cells) == (20, 60, 81)
    np.testing.assert_allclose(rut.offsets()[[0, 20, -1]], [-0.1, 0.0, 0.3], atol=1e-15)


def test_one_column_loaded_then_unloaded_follows_the_line_exactly(rut):
    k_w = _k_w()
    zeta_top = 0.03
    up = np.linspace(0, zeta_top, 31)
    down = np.linspace(zeta_top, 0, 61)
    again = np.linspace(0, 0.04, 81)
    zeta, got, want = 0.0, [], []
    for d_path in (up, down, again):
        for d in d_path:
            got.append(float(rut.pressure(d, zeta, B_W)))
            p_max, k_u = k_w * zeta ** N, _k_u(zeta)
            if d >= zeta:
                want.append(k_w * d ** N)
            else:
                want.append(max(0.0, p_max - k_u * (zeta - d)))
            zeta = max(zeta, d)  # the column update
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-9)
    # Unloaded, the column rebounds to s = zeta - p_max / k_u: zero pressure there and below.
    s = float(rut.rebound_depth(zeta_top, B_W))
    assert s == pytest.approx(zeta_top - k_w * zeta_top ** N / K_0, rel=1e-14)
    assert float(rut.pressure(s, zeta_top, B_W)) == pytest.approx(0.0, abs=1e-6)
    assert float(rut.pressure(0.5 * s, zeta_top, B_W)) == 0.0
    # Plastic work: zero for an elastic reload/unload; the closed form from rest at 0.
    assert float(rut.plastic_work(zeta_top, zeta_top, B_W)) == 0.0
    p = k_w * zeta_top ** N
    e = k_w * zeta_top ** (N + 1) / (N + 1) - p * p / (2 * K_0)
    assert float(rut.plastic_work(0.0, zeta_top, B_W)) == pytest.approx(e, rel=1e-13)
    # The guard k_u >= p_max / zeta keeps a tiny column's rebound surface at or below 0.
    assert float(rut.rebound_depth(1e-12, B_W)) >= 0.0
    assert float(rut.unloading_stiffness(0.0, B_W)) == K_0


def _random_windows(rut, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        zeta = rng.uniform(0, 0.05, rut.n_cells) * (rng.uniform(size=rut.n_cells) < 0.7)
        out.append((rng.uniform(0.004, 0.06), zeta))
    return out


def test_window_force_slope_matches_a_central_difference(rut, tire):
    W_of = jax.jit(lambda z, zeta: rut.window_force(z, zeta, tire))
    grad = jax.jit(jax.grad(lambda z, zeta: rut.window_force(z, zeta, tire)[0]))
    h = 1e-9
    checked = 0
    for z, zeta in _random_windows(rut, 40, 1):
        zeta = jnp.asarray(zeta)
        W, dW = (float(v) for v in W_of(z, zeta))
        # autodiff of the force agrees with the hand-written slope everywhere
        assert float(grad(z, zeta)) == pytest.approx(dW, rel=1e-10, abs=1e-6)
        lo, hi = float(W_of(z - h, zeta)[1]), float(W_of(z + h, zeta)[1])
        if abs(hi - lo) > 1e-3 * abs(dW):
            continue  # a kink (a cell entering contact, a column reaching its maximum) nearby
        fd = (float(W_of(z + h, zeta)[0]) - float(W_of(z - h, zeta)[0])) / (2 * h)
        assert fd == pytest.approx(dW, rel=1e-6), (z, W)
        checked += 1
    assert checked >= 15


def test_contact_solve_and_its_implicit_gradient(rut, tire, two_passes):
    window = jnp.asarray(two_passes.windows[1])  # the steady window of the second pass
    k_t = float(tire.k_t)
    z2 = two_passes.passes[1].sinkage_m
    q0 = z2 + 0.9 * W_S / k_t

    def solve(q, k_0, zeta, k_t):
        r = jaxsus.RutSoil(k_0=k_0)
        t = jaxsus.Tire(k_t=k_t)
        W, z = r.contact(q, zeta, t)
        return W, z, r.window_force(z, zeta, t)[0]
    f = jax.jit(solve)
    W0, z, W_soil = (float(v) for v in f(q0, K_0, window, k_t))
    assert W0 == pytest.approx(k_t * (q0 - z), rel=1e-14)
    assert W0 == pytest.approx(W_soil, rel=1e-12)  # the root: tire force = soil force
    assert float(f(-1e-3, K_0, window, k_t)[0]) == 0.0  # lift-off
    args = (q0, K_0, window, k_t)
    grads = jax.jit(jax.grad(lambda *a: solve(*a)[0], argnums=(0, 1, 2, 3)))(*args)
    for i, step in ((0, 1e-9), (1, 1e-4 * K_0), (3, 1e-4 * k_t)):
        a = list(args)
        a[i] = args[i] + step
        up = float(f(*a)[0])
        a[i] = args[i] - step
        fd = (up - float(f(*a)[0])) / (2 * step)
        assert float(grads[i]) == pytest.approx(fd, rel=1e-6), i
    j = rut.n_rear - 2  # a rear cell in contact
    e = jnp.zeros(rut.n_cells).at[j].set(1e-9)
    fd = (float(f(q0, K_0, window + e, k_t)[0]) - float(f(q0, K_0, window - e, k_t)[0])) / 2e-9
    assert float(grads[2][j]) == pytest.approx(fd, rel=1e-6)
    assert float(grads[2][j]) < 0  # a deeper past maximum there carries less


def test_first_pass_is_the_closed_form(two_passes):
    z1 = _first_pass()
    p = two_passes.passes[0]
    assert p.sinkage_m == pytest.approx(z1, rel=1e-10)
    assert z1 == pytest.approx(26.240e-3, abs=5e-7)  # published
    assert p.max_depth_m == pytest.approx(z1, rel=1e-10)
    assert p.below_rut_m == p.sinkage_m and p.rut_met_m == 0.0
    R = 4 / (3 * beta_fn(N + 1, 0.5)) * math.sqrt(_k_w() * z1 ** N / _k_u(z1) / z1)
    assert R == pytest.approx(0.0998, abs=5e-5)  # published
    assert _eq18_sinkage(W_S) == pytest.approx(28.405e-3, abs=5e-7)  # published
    assert p.drift_m < 1e-12  # steady


def test_compaction_resistance_of_the_first_pass(two_passes):
    z1 = _first_pass()
    p1 = _k_w() * z1 ** N
    R_c1 = B_W * (_k_w() * z1 ** (N + 1) / (N + 1) - p1 * p1 / (2 * _k_u(z1)))
    assert two_passes.passes[0].compaction_resistance_n == pytest.approx(R_c1, rel=1e-9)
    assert R_c1 == pytest.approx(576.3, abs=0.05)  # published
    s = two_passes.passes[0].rut_depth_m
    assert s == pytest.approx(z1 - p1 / _k_u(z1), rel=1e-10)


def test_first_pass_tends_to_eq_18_as_the_unloading_stiffness_grows(tire):
    z_e = _eq18_sinkage(W_S)
    errors = []
    for k_0 in (4e10, 4e12, 1e20):
        p = jaxsus.multipass.multipass(jaxsus.RutSoil(k_0=k_0), tire, W_S, 1).passes[0]
        assert p.sinkage_m == pytest.approx(_first_pass(k_0=k_0), rel=1e-9)
        errors.append(abs(p.sinkage_m / z_e - 1))
    # error ~ R ~ k_0^(-1/2): a factor 10 per factor 100 in k_0
    assert errors[0] / errors[1] == pytest.approx(10, rel=0.05)
    assert errors[2] < 1e-6


def test_rolling_from_another_start_settles_on_the_steady_pass(rut, tire, two_passes):
    # Start the bin from the steady window of eq. 18's sinkage (2.2 mm too deep): rolling
    # two window lengths brings the wheel to the steady first pass.
    run = soil_bin_at_loads(rut, tire, jnp.full(3, W_S), jnp.asarray(0.0), 2 * rut.n_cells,
                            jnp.asarray([np.nan, _eq18_sinkage(W_S), np.nan]))
    z = np.asarray(run.z)[1]
    assert abs(z[0] - z[-1]) > 1e-3
    assert z[-1] == pytest.approx(two_passes.passes[0].sinkage_m, rel=2e-5)


def test_second_pass_in_a_flat_rut(two_passes):
    z1 = _first_pass()
    z2 = _second_pass(z1)
    assert z2 == pytest.approx(35.709e-3, abs=5e-7)  # published continuum value
    p = two_passes.passes[1]
    assert abs(p.sinkage_m / z2 - 1) < 0.01  # discrete at 5 mm cells (published +0.52 %)
    assert p.rut_met_m == pytest.approx(two_passes.passes[0].rut_depth_m, rel=1e-15)
    assert p.below_rut_m == pytest.approx(p.sinkage_m - p.rut_met_m, rel=1e-15)
    # e(z1, z2): the second wheel's plastic work per metre
    k_w = _k_w()
    e = (k_w * (p.max_depth_m ** (N + 1) - z1 ** (N + 1)) / (N + 1)
         + (k_w * z1 ** N) ** 2 / (2 * _k_u(z1))
         - (k_w * p.max_depth_m ** N) ** 2 / (2 * _k_u(p.max_depth_m)))
    assert p.compaction_resistance_n == pytest.approx(B_W * e, rel=1e-8)


def test_published_multipass_table_first_two_rows(two_passes):
    # The published reference table (5 mm cells, the default soil, W_S), to its digits.
    ref = [(26.24, 26.24, 25.93, 576.3, 210.6, 0.686, 1592),
           (35.89, 9.97, 35.50, 406.3, 295.9, 0.133, 317)]
    for p, r in zip(two_passes.passes, ref):
        got = (p.sinkage_m * 1e3, p.below_rut_m * 1e3, p.rut_depth_m * 1e3,
               p.compaction_resistance_n, p.secant_stiffness_n_per_m / 1e3, p.n_eff,
               p.k_eff / 1e3)
        for g, want, tol in zip(got, r, (0.005, 0.005, 0.005, 0.05, 0.05, 5e-4, 0.5)):
            assert g == pytest.approx(want, abs=tol), (p.number, got, r)


def test_multipass_json_and_the_equivalent_soil_round_trip(capsys, tmp_path, two_passes):
    out = tmp_path / "mp"
    assert main(["multipass", "--passes", "2", "--json", "--out", str(out)]) == 0
    stdout, err = capsys.readouterr()
    obj = json.loads(stdout)
    assert obj["load_n"] == pytest.approx(W_S, rel=1e-15)  # the default quarter car's load
    assert obj["cell_size_m"] == 0.005
    keys = {"pass", "sinkage_m", "below_rut_m", "rut_depth_m", "compaction_resistance_n",
            "secant_stiffness_n_per_m", "n_eff", "k_eff"}
    assert [p["pass"] for p in obj["passes"]] == [1, 2]
    for p, lib in zip(obj["passes"], two_passes.passes):
        assert set(p) == keys
        assert p["sinkage_m"] == pytest.approx(lib.sinkage_m, rel=1e-12)
        assert p["k_eff"] == pytest.approx(lib.k_eff, rel=1e-12)
    assert (out / "multipass.png").stat().st_size > 0
    saved = json.loads((out / "multipass.json").read_text())
    assert saved["passes"] == obj["passes"]
    for p in obj["passes"]:
        path = out / f"multipass_soil_pass{p['pass']}.json"
        assert str(path) in err
        soil = jaxsus.load_soil(str(path))  # the reader of --soil FILE.json
        assert float(soil.n) == p["n_eff"] and float(soil.k_phi) == p["k_eff"]
        # A memoryless wheel on it sits at the pass's sinkage below the rut, with the
        # pass's secant soil stiffness as its soil spring.
        assert float(jaxsus.sinkage(soil, W_S, B_W, D_W)) == pytest.approx(
            p["below_rut_m"], rel=1e-12)
        assert float(jaxsus.soil_stiffness(soil, W_S, B_W, D_W)) == pytest.approx(
            p["secant_stiffness_n_per_m"], rel=1e-12)
    # --soil FILE.json reads the exported file on the command line too.
    assert main(["multipass", "--soil", str(out / "multipass_soil_pass2.json"), "--passes",
                 "1", "--json", "--out", str(tmp_path / "again")]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["soil"] == "sandy_loam_15_pass2"


def test_multipass_text_table(capsys, tmp_path):
    assert main(["multipass", "--passes", "1", "--unloading-stiffness", "4e10", "--out",
                 str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.split()[:2] == ["pass", "z_N"])
    assert lines[head + 1].split() == ["[-]", "[mm]", "[mm]", "[mm]", "[N]", "[kN/m]", "[-]",
                                       "[kN/m^(n+2)]"]
    row = lines[head + 2].split()
    assert row[0] == "1"
    assert float(row[1]) == pytest.approx(_first_pass(k_0=4e10) * 1e3, abs=0.005)
