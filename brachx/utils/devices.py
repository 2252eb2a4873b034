"""Spreading a batch over the machine's devices: the one place that shards arrays.

On a CPU JAX sees one device unless it is told otherwise before it starts
(``XLA_FLAGS=--xla_force_host_platform_device_count=K``); then a batch placed with
:func:`spread` runs as K programs side by side, one per core group, instead of one
program that XLA parallelises only inside some of its operations.  With one device (the
default, and every GPU set-up of one card) :func:`spread` returns its input unchanged.
"""

from __future__ import annotations

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"


def spread(tree, size: int):
    """``tree`` (every leaf with leading axis ``size``) sharded along that axis over all
    local devices, or unchanged when there is one device or ``size`` does not divide."""
    devices = jax.local_devices()
    if len(devices) < 2 or size % len(devices):
        return tree
    sharding = NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))
    return jax.device_put(tree, sharding)
