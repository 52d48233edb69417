import jax
import pytest

import jaxsus  # noqa: F401  (turns on float64)

jax.config.update("jax_enable_x64", True)
# Two CPU devices for the whole suite, as the CLI sets up: batches take the sharded
# path (test_sharding.py compares it with the unsharded one).
jaxsus.use_host_devices(2)


@pytest.fixture(scope="session")
def vehicle():
    return jaxsus.Vehicle()


@pytest.fixture(scope="session")
def soil():
    return jaxsus.get_soil("sandy_loam_15")


@pytest.fixture(scope="session")
def iso_c_roads():
    """4 ISO C roads at 20 m/s, 2 s at dt = 1 ms (independent of any simulator)."""
    return jaxsus.generate_roads(7, jaxsus.iso_road("C", 20.0), 4, 2000, 1e-3)
