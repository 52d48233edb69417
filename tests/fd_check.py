"""One check for gradients: the derivative along a random unit direction against a central
difference of the same function."""

import jax.numpy as jnp
import numpy as np
import pytest


def assert_directional_derivative(value_and_grad, u0, seed, h=1e-4, rel=1e-5):
    """`value_and_grad(u)` -> (f, g): g . d equals (f(u0 + h d) - f(u0 - h d)) / 2h to
    `rel`, d a random unit vector (`seed`). Returns (f(u0), g(u0))."""
    f0, g = value_and_grad(u0)
    d = jnp.asarray(np.random.default_rng(seed).standard_normal(np.size(u0)))
    d = d / jnp.linalg.norm(d)
    fd = (float(value_and_grad(u0 + h * d)[0]) - float(value_and_grad(u0 - h * d)[0])) / (2 * h)
    assert float(g @ d) == pytest.approx(fd, rel=rel)
    return f0, g
