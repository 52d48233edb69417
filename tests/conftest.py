import logging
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
# The suite's programs are small and compiled once or twice each: a cold run spends most of
# its time in XLA's compiler, not in the programs. So the suite compiles with XLA CPU's
# older fusion emitters (LLVM IR emitted directly, not through MLIR) and LLVM's
# optimisation lowered: in one cold run of the whole suite this cut compile time from
# 1340 s to 478 s (docs/testing.md, "Speed"). At that optimisation level AVX2's fused
# multiply-add is used in some loops and not in others, so one road alone and the same
# road in a batch differed in the last bits; capping the instruction set at AVX keeps the
# suite's bit-for-bit comparisons (sharded, blocked, batched) exact. Results agree with
# XLA's defaults to rounding (test_process.py compares the two on the paths compiled
# most); the CLI, benchmarks and experiments keep XLA's defaults. Each program's machine
# code is one module, not split for parallel codegen: split, a program holds about 2.5
# times the memory mappings (measured: 158 against 64 per simulation), which brought the
# workers to the map limit below and to its cache clears of about 10 s each. Only flags
# the installed jaxlib knows are set (an unknown one aborts the process).
# JAXSUS_TEST_XLA_OPT=1 keeps XLA's defaults.
_FAST_COMPILE = {"xla_cpu_use_fusion_emitters": "false",
                 "xla_backend_optimization_level": "0",
                 "xla_llvm_disable_expensive_passes": "true",
                 "xla_cpu_max_isa": "AVX",
                 "xla_cpu_parallel_codegen_split_count": "1"}
if os.environ.get("JAXSUS_TEST_XLA_OPT", "0") in ("", "0"):
    from jaxsus._process import _jaxlib_knows

    _flags = os.environ.get("XLA_FLAGS", "")
    _extra = [f"--{k}={v}" for k, v in _FAST_COMPILE.items()
              if k not in _flags and _jaxlib_knows(k)]
    os.environ["XLA_FLAGS"] = " ".join([_flags, *_extra]).strip()  # the subprocesses too
# Two CPU devices for the whole suite, as the CLI sets up: batches take the sharded
# path (test_sharding.py compares it with the unsharded one).
jaxsus.use_host_devices(2)


@pytest.fixture(scope="session")
def vehicle():
    return jaxsus.Vehicle()


@pytest.fixture(scope="session")
def soil():
    return jaxsus.get_soil("sandy_loam_15")


@pytest.fixture
def compiled_programs(caplog):
    """`compiled_programs(fn)`: the names of the programs JAX compiles while `fn()` runs
    (its result waited for), e.g. "jit(_simulate)", from JAX's compile log (logged also
    where the persistent cache then supplies the executable)."""
    def names(fn):
        caplog.clear()
        with jax.log_compiles(True), caplog.at_level(logging.WARNING):
            jax.block_until_ready(fn())
        return [r.getMessage().split()[1] for r in caplog.records
                if "Compiling" in r.getMessage()]
    return names


@pytest.fixture
def count_compiles(compiled_programs):
    """`count_compiles(fn)`: how many programs JAX compiles while `fn()` runs."""
    return lambda fn: len(compiled_programs(fn))


@pytest.fixture(scope="session")
def iso_c_roads():
    """4 ISO C roads at 20 m/s, 2 s at dt = 1 ms (independent of any simulator)."""
    return jaxsus.generate_roads(7, jaxsus.iso_road("C", 20.0), 4, 2000, 1e-3)


# XLA's CPU compiler crashed with a segmentation fault in one process that had loaded so
# many executables (each holds memory mappings) that it neared the kernel's vm.max_map_count
# (65530 by default). Compiled programs are dropped only when the process's map count
# nears that limit, not after every module (which made every module compile again).
MAX_MAPS = int(os.environ.get("JAXSUS_TEST_MAX_MAPS", 50_000))  # diagnostics may lower it


def _map_count() -> int:
    try:
        with open("/proc/self/maps", "rb") as fh:
            return fh.read().count(b"\n")
    except OSError:  # not Linux: no such limit to watch
        return 0


def _rss_mib() -> int:
    """The process's resident memory in MiB (diagnostics; 0 where /proc is absent)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) // 1024
    except OSError:
        pass
    return 0


@pytest.fixture(autouse=True)
def _drop_compiled_programs_near_the_map_limit(request):
    """After each test: `jax.clear_caches()` if the process holds over MAX_MAPS memory
    mappings (later tests then recompile, or load from the persistent cache). Checked per
    test, not per module: a worker aborted inside XLA after modules of thousands of
    mappings each (a compiled simulation holds about 40)."""
    yield
    n = _map_count()
    log = os.environ.get("JAXSUS_TEST_MAPS_LOG")  # diagnostics: the map count per test
    if log:
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()} {request.node.nodeid} {n} {_rss_mib()}\n")
    if n > MAX_MAPS:
        jax.clear_caches()
        if log:
            with open(log, "a") as fh:
                fh.write(f"{os.getpid()} cleared {_map_count()}\n")


# Diagnostics: JAXSUS_TEST_COMPILE_LOG=FILE appends, per test phase, the time XLA spent
# compiling and tracing (JAX's monitoring events), to find where a cold run's time goes.
_COMPILE_LOG = os.environ.get("JAXSUS_TEST_COMPILE_LOG")
if _COMPILE_LOG:
    import collections

    _durations = collections.Counter()
    _counts = collections.Counter()

    def _listen(name, secs, **_):
        _durations[name] += secs
        _counts[name] += 1

    jax.monitoring.register_event_duration_secs_listener(_listen)

    # ... and FILE.programs each compiled program's name and seconds (JAX's compile log,
    # kept off the terminal), to see which programs a cold run compiles most.
    import logging
    import re

    class _ProgramLog(logging.Handler):
        _finished = re.compile(r"Finished XLA compilation of (\S+) in ([0-9.e-]+) sec")

        def emit(self, record):
            m = self._finished.search(record.getMessage())
            if m:
                with open(_COMPILE_LOG + ".programs", "a") as fh:
                    fh.write(f"{m.group(1)}\t{m.group(2)}\n")

    jax.config.update("jax_log_compiles", True)
    _jax_logger = logging.getLogger("jax")
    _jax_logger.addHandler(_ProgramLog())
    _jax_logger.propagate = False

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _durations.clear()
        _counts.clear()
        try:
            return (yield)
        finally:
            with open(_COMPILE_LOG, "a") as fh:
                comp = _durations["/jax/core/compile/backend_compile_duration"]
                n = _counts["/jax/core/compile/backend_compile_duration"]
                trace = (_durations["/jax/core/compile/jaxpr_trace_duration"]
                         + _durations["/jax/core/compile/jaxpr_to_mlir_module_duration"])
                fh.write(f"{item.nodeid}\t{n}\t{comp:.3f}\t{trace:.3f}\n")


# The slowest files first (measured: each file's time in one cold run of the suite on two
# workers, 2026-12-25), so that the two xdist workers (`--dist loadfile`: a file whole on
# one worker) do not end with one long file running alone: longest-first keeps the
# workers' loads within about one short file of each other. `make test` passes
# `--no-loadscope-reorder`: without it pytest-xdist (3.5+) hands out the files by their
# number of tests instead, and this order is lost.
# Within a file the order is unchanged; the other files keep their collection order.
SLOW_FILES_FIRST = (
    "test_rut_cli.py", "test_rut_convoy.py", "test_process.py", "test_tune_step.py",
    "test_tuning.py", "test_gradients.py", "test_actuator.py", "test_rut_enveloping.py",
    "test_half_car_tune.py", "test_rut_damping.py", "test_rut_frf_half.py",
    "test_sharding.py", "test_dynamics.py", "test_metric_selection.py", "test_paper.py",
    "test_native_build.py", "test_native_contact.py", "test_cli.py", "test_tune_any.py",
    "test_montecarlo.py", "test_rut_step.py", "test_sweep.py", "test_preview.py",
    "test_half_car.py", "test_identify.py", "test_rut_float32.py", "test_comfort.py",
    "test_range.py", "test_multihost.py", "test_components.py", "test_packaging.py",
    "test_frf.py", "test_modal_vic.py",
)


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))  # stable: file order kept


# A worker that dies (a segmentation fault or abort inside XLA, once in several full runs
# on two cores, never reproduced on its own) takes no test result with it but its own: the
# controller records which tests crashed a worker, in tests/.crashed, when no other test
# failed; `make test` then runs those once more in a fresh process (docs/testing.md,
# "A crashed worker"). Each worker's fatal-error traceback goes to tests/.crash/<worker>.log
# (an xdist worker's stderr is not shown when it dies).
_CRASH_DIR = pathlib.Path(__file__).resolve().parent / ".crash"
_CRASHED_FILE = pathlib.Path(__file__).resolve().parent / ".crashed"
_crashed: list[str] = []
_failed_otherwise: list[str] = []


@pytest.fixture(scope="session", autouse=True)
def _fatal_errors_to_a_file():
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None:  # one process: its stderr is the terminal
        yield
        return
    import faulthandler

    _CRASH_DIR.mkdir(exist_ok=True)
    with open(_CRASH_DIR / f"{worker}.log", "w") as fh:
        faulthandler.enable(file=fh, all_threads=True)
        try:
            yield
        finally:
            faulthandler.disable()


def pytest_runtest_logreport(report):
    if report.failed and os.environ.get("PYTEST_XDIST_WORKER") is None:
        crash = "crashed while running" in str(report.longrepr)
        (_crashed if crash else _failed_otherwise).append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    if os.environ.get("PYTEST_XDIST_WORKER") is not None:
        return
    if _crashed and not _failed_otherwise:
        _CRASHED_FILE.write_text("\n".join(dict.fromkeys(_crashed)) + "\n")
    else:
        _CRASHED_FILE.unlink(missing_ok=True)
