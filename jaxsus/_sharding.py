"""Where a batch of roads runs: a 1-D device mesh, `shard_map` over it, several hosts.

`simulate` calls `run_sharded` when more than one device is in play; the
computation inside each block is the same vmapped scan as unsharded.
"""

from __future__ import annotations

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ._validate import JaxsusError

ROAD_AXIS = "roads"


def resolve_devices(devices):
    """The devices of `simulate(..., devices=...)`: None (never shard), "auto" (all local
    devices) or a non-empty list."""
    if devices is None:
        return None
    if isinstance(devices, str):
        if devices != "auto":
            raise JaxsusError(f'devices must be "auto", None or a list of devices, got {devices!r}')
        return jax.local_devices()
    devs = list(devices)
    if not devs:
        raise JaxsusError("devices must name at least one device (or be None or \"auto\")")
    return devs


def road_mesh(devices=None) -> Mesh:
    """A 1-D device mesh over which `simulate` shards the road batch (axis name "roads").

    Default: every device of this process (`jax.local_devices()`); with
    `jax.distributed.initialize()` pass `jax.devices()` for every host's devices.
    """
    devs = jax.local_devices() if devices is None else list(devices)
    if not devs:
        raise JaxsusError("devices must name at least one device")
    return Mesh(np.array(devs), (ROAD_AXIS,))


@eqx.filter_jit
def _run_sharded(scan_batch, model, roads, trajectory, segment, mesh, *extra):
    """`scan_batch` (the vmapped scan), one block of roads per device (shard_map).

    No `eqx.error_if` in here: a host callback that raises on one device would
    leave the others waiting in a collective. `simulate` checks on the host.
    """
    n = roads.shape[0]
    n_dev = mesh.devices.size
    pad = (-n) % n_dev
    if pad:  # repeat the last road: padded lanes are real roads, then dropped
        roads = jnp.concatenate([roads, jnp.repeat(roads[-1:], pad, axis=0)])

    def block(model, r):
        return scan_batch(model, r, trajectory, segment, *extra)

    spec = P(ROAD_AXIS)
    out = jax.shard_map(block, mesh=mesh, in_specs=(P(), spec), out_specs=spec,
                        check_vma=False)(
        model, jax.lax.with_sharding_constraint(roads, NamedSharding(mesh, spec)))
    return jax.tree.map(lambda a: a[:n], out)


def is_traced(*trees) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


def run_sharded(scan_batch, model, roads, trajectory, segment, mesh, *extra):
    """The sharded run; on a multi-host mesh every process gets the whole answer.

    `extra`: more static arguments of `scan_batch`, after `segment`."""
    out = _run_sharded(scan_batch, model, roads, trajectory, segment, mesh, *extra)
    multihost = any(d.process_index != jax.process_index() for d in mesh.devices.flat)
    if multihost and not is_traced(out):
        # Every process passed the same roads. Inside the caller's grad/jit the result
        # stays a global array (a mean of it, or a gradient, is computed across hosts).
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    return out


def use_host_devices(n: int | None = None) -> int:
    """Split the CPU into `n` XLA devices (default: all cores) so batches shard across cores.

    Must run before JAX first touches a device (before any computation);
    afterwards it changes nothing and returns the current device count. The
    CLI does this by default. Equivalent to setting
    `XLA_FLAGS=--xla_force_host_platform_device_count=n` before starting Python.
    """
    n = (os.cpu_count() or 1) if n is None else int(n)
    if n < 1:
        raise JaxsusError(f"n must be >= 1, got {n}")
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and not _backend_started():
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()
    return n if not _backend_started() else jax.local_device_count()


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # private API moved: assume started, change nothing
        return True
