"""ISO 8608 roads: PSD against the standard, exact discretisation, keys and files."""

import math

import numpy as np
import pytest
from scipy.signal import welch

import jaxsus

ISO_G0 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6, "F": 16384e-6,
          "G": 65536e-6, "H": 262144e-6}  # ISO 8608 geometric means, m^3


def test_class_values_are_iso_geometric_means():
    for c, g in ISO_G0.items():
        assert float(jaxsus.iso_road(c).roughness) == pytest.approx(g, rel=1e-12)


def _spatial_psd(roads, dt, v, nperseg=8192):
    f, P = welch(np.asarray(roads), fs=1.0 / dt, nperseg=nperseg, axis=-1)
    P = P.mean(axis=0)
    return f / v, P * v  # n = f / v (cycles/m), G_d(n) = v G_t(f)


@pytest.mark.parametrize("cls", list("ABCDEFGH"))
def test_psd_matches_iso_8608(cls):
    v, dt, n_roads, n_steps, nperseg = 20.0, 1e-3, 64, 40_000, 8192
    roads = jaxsus.generate_roads(11 + ord(cls), jaxsus.iso_road(cls, v), n_roads, n_steps, dt)
    n, G = _spatial_psd(roads, dt, v, nperseg)
    # Sampling error of a Welch estimate averaged over roads, segments and the band's bins
    # (Hann: ~1.5 bins per independent value); 4 standard errors, plus 1 % for the bias of
    # the sampled process (its PSD is 1 + (2 pi f dt)^2 / 12 above the continuous one:
    # 0.5 % at the top band) and of the window.
    n_segments = (n_steps - nperseg) // (nperseg // 2) + 1
    edges = np.geomspace(0.05, 2.0, 9)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (n >= lo) & (n < hi)
        target = ISO_G0[cls] * (n[sel] / 0.1) ** -2.0
        ratio = np.mean(G[sel] / target)
        se = math.sqrt(1.5 / (n_roads * n_segments * sel.sum()))
        assert ratio == pytest.approx(1.0, abs=4 * se + 0.01), (cls, lo, hi, ratio, se)


def test_paper_gain_doubles_the_psd():
    v, dt = 20.0, 1e-3
    iso = jaxsus.generate_roads(5, jaxsus.iso_road("C", v, gain="iso"), 8, 20_000, dt)
    paper = jaxsus.generate_roads(5, jaxsus.iso_road("C", v, gain="paper"), 8, 20_000, dt)
    # Same draws, gain ratio 2 pi n0 sqrt(G v) / (pi n0 sqrt(2 G v)) = sqrt(2): PSD x 2.
    # Measured 1.0e-15 m worst (round-off of the recursion on ~1e-2 m values).
    np.testing.assert_allclose(np.asarray(paper), math.sqrt(2) * np.asarray(iso), rtol=1e-13,
                               atol=1e-14)


def test_exact_discretisation_variance():
    # With a coarse dt (0.5 s) an Euler scheme would be badly off; the exact OU step keeps
    # Var z_k = sigma^2 / (2a) (1 - phi^(2k)) (z_0 = 0).
    road = jaxsus.iso_road("C", 20.0, f_min=0.05)
    dt, k = 0.5, np.array([1, 4, 20, 60])
    roads = np.asarray(jaxsus.generate_roads(0, road, 20_000, 61, dt))
    a = 2 * math.pi * 0.05
    sigma = math.pi * 0.1 * math.sqrt(2 * 256e-6 * 20.0)
    var = sigma**2 / (2 * a) * (1 - np.exp(-2 * a * dt * k))
    np.testing.assert_allclose(roads[:, k].var(axis=0), var, rtol=0.04)
    assert np.all(roads[:, 0] == 0)


def test_batch_size_independence_and_keys():
    road = jaxsus.iso_road("D", 15.0)
    small = np.asarray(jaxsus.generate_roads(42, road, 3, 500, 1e-3))
    big = np.asarray(jaxsus.generate_roads(42, road, 9, 500, 1e-3))
    np.testing.assert_array_equal(small, big[:3])
    again = np.asarray(jaxsus.generate_roads(42, road, 3, 500, 1e-3))
    np.testing.assert_array_equal(small, again)
    other = np.asarray(jaxsus.generate_roads(43, road, 3, 500, 1e-3))
    assert not np.allclose(small[:, 1:], other[:, 1:])
    assert not np.allclose(small[0], small[1])


def test_road_files_roundtrip(tmp_path):
    roads = np.asarray(jaxsus.generate_roads(1, jaxsus.iso_road("B"), 2, 100, 1e-3))
    for ext in ("npy", "csv"):  # csv is written with 17 significant digits: exact too
        p = str(tmp_path / f"r.{ext}")
        jaxsus.save_roads(p, roads)
        np.testing.assert_array_equal(jaxsus.load_roads(p), roads)
    p = str(tmp_path / "one.npy")
    np.save(p, roads[0])
    assert jaxsus.load_roads(p).shape == (1, 100)


@pytest.mark.parametrize("case", ["nan", "3d", "missing", "ext", "text", "short"])
def test_bad_road_files(tmp_path, case):
    p = tmp_path / "bad.npy"
    if case == "nan":
        np.save(p, np.array([[0.0, np.nan, 0.1]]))
        msg = "non-finite"
    elif case == "3d":
        np.save(p, np.zeros((2, 3, 4)))
        msg = "shape"
    elif case == "missing":
        p = tmp_path / "nope.npy"
        msg = "not found"
    elif case == "ext":
        p = tmp_path / "road.xlsx"
        p.write_text("1,2")
        msg = ".npy or .csv"
    elif case == "text":
        p = tmp_path / "road.csv"
        p.write_text("0.0,abc,0.1\n")
        msg = "could not be read"
    else:
        np.save(p, np.zeros((1, 1)))
        msg = ">= 2 samples"
    with pytest.raises(jaxsus.JaxsusError, match=msg):
        jaxsus.load_roads(str(p))


@pytest.mark.parametrize("kwargs,name", [({"road_class": "Z"}, "road class"),
                                         ({"speed": 0.0}, "road.speed"),
                                         ({"speed": -3.0}, "road.speed"),
                                         ({"f_min": 0.0}, "road.f_min"),
                                         ({"gain": "double"}, "road.gain")])
def test_bad_road_parameters(kwargs, name):
    with pytest.raises(jaxsus.JaxsusError, match=name):
        jaxsus.iso_road(**kwargs)


def test_bad_durations():
    with pytest.raises(jaxsus.JaxsusError, match="duration"):
        jaxsus.n_steps_for(0.0, 1e-3)
    with pytest.raises(jaxsus.JaxsusError, match="dt"):
        jaxsus.n_steps_for(1.0, -1e-3)
