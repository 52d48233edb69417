import os
import pathlib

import jax
import pytest

import jaxsus

# float64 for the whole suite, before anything computes (`import jaxsus` no longer turns it
# on by itself). A test that runs library code in a subprocess turns it on there too.
jax.config.update("jax_enable_x64", True)

# JAX's persistent compilation cache, in the gitignored tests/.jax_cache/: the two xdist
# workers, the subprocesses and a rerun share compiled programs instead of compiling each
# again (docs/testing.md, "Speed"). JAXSUS_TEST_JAX_CACHE=0 turns it off; another folder
# can be named with it.
_CACHE = os.environ.get("JAXSUS_TEST_JAX_CACHE",
                        str(pathlib.Path(__file__).resolve().parent / ".jax_cache"))
if _CACHE not in ("", "0"):
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)  # the subprocesses too
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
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


# XLA's CPU compiler crashed with a segmentation fault in one process that had loaded so
# many executables (each holds memory mappings) that it neared the kernel's vm.max_map_count
# (65530 by default). Compiled programs are dropped only when the process's map count
# nears that limit, not after every module (which made every module compile again).
MAX_MAPS = 50_000


def _map_count() -> int:
    try:
        with open("/proc/self/maps", "rb") as fh:
            return sum(1 for _ in fh)
    except OSError:  # not Linux: no such limit to watch
        return 0


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs_near_the_map_limit(request):
    """After each test module: `jax.clear_caches()` if the process holds over MAX_MAPS
    memory mappings (later modules then recompile, or load from the persistent cache)."""
    yield
    n = _map_count()
    log = os.environ.get("JAXSUS_TEST_MAPS_LOG")  # diagnostics: the map count per module
    if log:
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()} {request.module.__name__} {n}\n")
    if n > MAX_MAPS:
        jax.clear_caches()
