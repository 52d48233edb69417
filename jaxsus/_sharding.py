"""Where a batch of roads runs: a 1-D device mesh, `shard_map` over it, several hosts.

`simulate` calls `run_sharded` when more than one device is in play; the
computation inside each block is the same vmapped scan as unsharded.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ._validate import JaxsusError, float_roads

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


def replicate(tree, devices="auto"):
    """`tree`'s arrays replicated on the mesh `simulate` runs a batch on (when that has
    several devices), where a step's outputs that come from such a run live.

    A loop that feeds a compiled step's outputs back as its inputs (the tuner's parameters
    and optimiser state) then compiles the step once: started from single-device arrays
    it compiles once for those and again for its own replicated outputs."""
    devs = resolve_devices(devices)
    if devs is None or len(devs) < 2:
        return tree
    return jax.device_put(tree, NamedSharding(road_mesh(devs), P()))


def road_sharding(mesh: Mesh) -> NamedSharding:
    """One block of roads per device of `mesh` (the batch axis split, time kept whole)."""
    return NamedSharding(mesh, P(ROAD_AXIS))


def place_roads(roads, mesh: Mesh):
    """`roads` laid out one block per device of `mesh`, as `_run_sharded` reads them.

    Roads already laid out so are used in place; others are copied once, here (numpy
    straight from host memory). Left as they are: traced roads (the caller's jit places
    them), a batch the device count does not divide (`_run_sharded` pads it first), and
    any batch on a mesh over several hosts.
    Placing them here rather than inside the compiled run is cheaper: 1024 roads x 10 s
    on 2 CPU devices, 25 ms from numpy and 50 ms from one device, against 110-120 ms
    through device 0 and the program's own resharding (docs/performance.md, Update 9).
    """
    several_hosts = any(d.process_index != jax.process_index() for d in mesh.devices.flat)
    if is_traced(roads) or roads.shape[0] % mesh.devices.size or several_hosts:
        return roads  # the compiled run places these itself
    sharding = road_sharding(mesh)
    if isinstance(roads, jax.Array) and roads.sharding.is_equivalent_to(sharding, roads.ndim):
        return roads
    return jax.device_put(roads, sharding)


@eqx.filter_jit
def _run_sharded(fn, replicated, sharded, mesh, *static):
    """`fn(replicated, block, *static)` (a vmapped run), one block of `sharded` per device
    (shard_map); `replicated` (the model, say) goes whole to every device.

    No `eqx.error_if` in here: a host callback that raises on one device would
    leave the others waiting in a collective. `simulate` checks on the host.
    """
    n = sharded.shape[0]
    n_dev = mesh.devices.size
    pad = (-n) % n_dev
    if pad:  # repeat the last lane: padded lanes are real work, then dropped
        sharded = jnp.concatenate([sharded, jnp.repeat(sharded[-1:], pad, axis=0)])

    def block(replicated, b):
        return fn(replicated, b, *static)

    spec = P(ROAD_AXIS)
    out = jax.shard_map(block, mesh=mesh, in_specs=(P(), spec), out_specs=spec,
                        check_vma=False)(replicated, sharded)
    return jax.tree.map(lambda a: a[:n], out)


def shard_roads(roads, devices="auto") -> jax.Array:
    """Roads `(n_roads, n_steps)`, m, placed once where `simulate(..., devices=devices)` runs
    them: for runs that reuse one batch (timing, tuning on fixed roads, several models).

    `simulate` copies roads that lie elsewhere onto its devices on every call; on 2 CPU
    devices, 1024 roads x 10 s, that copy is about a sixth of the forward's time. Roads
    from here are used in place. `devices` as in `simulate`: "auto" (default; every local
    device), None (the default device) or a list. Over several devices each holds one
    block of roads, so `n_roads` must be a multiple of their number. Same values and
    dtype as `jnp.asarray(roads)` (integer roads become the default float).
    """
    roads = float_roads(roads)
    if roads.ndim != 2:
        raise JaxsusError(f"roads must have shape (n_roads, n_steps), got {roads.shape}")
    devs = resolve_devices(devices)
    if devs is None or len(devs) == 1:
        return jax.device_put(roads, None if devs is None else devs[0])
    mesh = road_mesh(devs)
    if roads.shape[0] % len(devs):
        raise JaxsusError(f"n_roads ({roads.shape[0]}) must be a multiple of the number of "
                          f"devices ({len(devs)}) to place the roads in blocks; simulate "
                          "takes any count (it pads the batch on every call)")
    return jnp.asarray(place_roads(roads, mesh))


def is_traced(*trees) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


def run_sharded(fn, replicated, sharded, mesh, *static):
    """`fn(replicated, block, *static)` over the blocks of `sharded` (its leading axis split
    over the devices of `mesh`); on a multi-host mesh every process gets the whole answer.

    `simulate` passes the model and the roads; `jaxsus.montecarlo` the model and the
    roads' realisation indices. `static`: hashable arguments of `fn` (compiled in)."""
    out = _run_sharded(fn, replicated, sharded, mesh, *static)
    multihost = any(d.process_index != jax.process_index() for d in mesh.devices.flat)
    if multihost and not is_traced(out):
        # Every process passed the same roads. Inside the caller's grad/jit the result
        # stays a global array (a mean of it, or a gradient, is computed across hosts).
        from jax.experimental import multihost_utils

        out = multihost_utils.process_allgather(out, tiled=True)
    return out
