"""One process of the multi-process test (tests/test_multihost.py); not collected by pytest.

usage: python multihost_worker.py PROCESS_ID N_PROCESSES PORT OUT.json
Each process has one CPU device; the mesh spans both processes (gloo collectives).
"""

import json
import os
import sys

pid, nproc, port, out = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
# One device; the suite's other XLA flags (its faster compilation) kept, as the test passes them
os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""),
                                    "--xla_force_host_platform_device_count=1"]).strip()

import jax

jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=nproc,
                           process_id=pid)

import equinox as eqx
import jax.numpy as jnp
import numpy as np

import jaxsus

roads = jaxsus.generate_roads(3, jaxsus.iso_road("C"), 5, 400, 1e-3)  # 5: padded to 6
model = jaxsus.Model(terrain=jaxsus.get_soil(), controller=jaxsus.VIC())


def loss(c, devices):
    m = eqx.tree_at(lambda m: m.controller.C_base, model, c)
    return jnp.mean(jaxsus.simulate(m, roads, devices=devices, remat_segment=100)
                    .metrics.rms_body_acc)


glob = jaxsus.simulate(model, roads, devices=jax.devices()).metrics.as_dict()
local = jaxsus.simulate(model, roads, devices=None).metrics.as_dict()
result = {
    "n_global_devices": len(jax.devices()), "n_local_devices": len(jax.local_devices()),
    "global": {k: np.asarray(v).tolist() for k, v in glob.items()},
    "local": {k: np.asarray(v).tolist() for k, v in local.items()},
    "grad_global": float(jax.grad(loss)(2500.0, jax.devices())),
    "grad_local": float(jax.grad(loss)(2500.0, None)),
}
with open(out, "w") as fh:
    json.dump(result, fh)
jax.distributed.shutdown()
