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


@pytest.fixture(autouse=True, scope="module")
def _fresh_compilation_caches():
    """Drop compiled programs after each test module.

    One process compiles thousands of XLA programs over the suite, and every loaded
    executable holds memory mappings. Near the kernel's vm.max_map_count (65530 by
    default), XLA's CPU compiler crashed with a segmentation fault. Later modules
    recompile what they need."""
    yield
    jax.clear_caches()
