"""Where a batch runs: one JAX device per CPU core, and a batch split over the local devices.

XLA's CPU backend runs the closed loop on one core: its fusions are too small for the intra-op
thread pool to split (measured, docs/performance.md: 1.94e6 run-steps/s pinned to one core,
2.14e6 with two). The runs of a batch are independent, so the batch axis is split over devices
instead, and with one CPU device per core each core runs its own share of the lanes (3.92e6
with two devices). On a GPU, ``jax.local_devices()`` is the GPUs: one GPU takes the whole
batch, several share it the same way.

- :func:`use_cpu_cores` (called by ``import fmomr_jax``) asks JAX for one CPU device per core
  this process may use, unless the user chose a count (``JAX_NUM_CPU_DEVICES``,
  ``jax.config.update("jax_num_cpu_devices", N)`` or
  ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``); ``JAX_NUM_CPU_DEVICES=1`` keeps
  one device. It can only act before JAX's backend starts, i.e. before the first array exists.
- :func:`map_over_devices`, inside ``jit``: a batched function run with one share of the batch
  per device (``jax.shard_map``), padded to a multiple of the device count with copies of the
  last run, the copies dropped from the results.

Per-device widths change which lanes XLA's CPU code vectorises together, which can move the last
bit of a result (docs/sweeps.md, Determinism); split and unsplit batches agree to rounding.
"""

from __future__ import annotations

import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _user_chose_count() -> bool:
    chose = jax.config.jax_num_cpu_devices >= 0  # type: ignore[attr-defined]
    return chose or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")


def use_cpu_cores() -> int | None:
    """One JAX CPU device per available core, unless the user chose a count.

    Returns the count set, or None when nothing was changed (the user's choice stands, one core,
    or the backend had already started: then a warning says how to get the cores back).
    """
    if _user_chose_count():
        return None
    cores = available_cores()
    if cores < 2:
        return None
    try:
        jax.config.update("jax_num_cpu_devices", cores)
    except RuntimeError:
        warnings.warn(
            f"fmomr_jax: JAX's backend started before fmomr_jax was imported, so batches run on "
            f"{len(jax.devices('cpu'))} CPU device(s) of the {cores} cores. Import fmomr_jax before "
            f"creating any JAX array, or set JAX_NUM_CPU_DEVICES={cores} (or =1 to silence this).",
            stacklevel=3,
        )
        return None
    return cores


def axes_of_leaves(tree, axes) -> list:
    """The axis ``axes`` (an in_axes tree, None for a shared leaf) gives each leaf of ``tree``,
    in ``tree_leaves(tree)`` order. Structure-aware: an empty subtree of ``tree`` (an absent
    component, None) takes no entry, where flattening ``axes`` on its own would give it one."""
    return jax.tree_util.tree_structure(tree).flatten_up_to(axes)  # type: ignore[attr-defined]


def batch_sizes(tree, axes) -> set:
    """The leading sizes of the leaves of ``tree`` that ``axes`` (an in_axes tree) marks 0."""
    return {jnp.shape(leaf)[0] for leaf, axis in zip(jax.tree_util.tree_leaves(tree), axes_of_leaves(tree, axes))
            if axis == 0}


def batch_mesh(devices) -> Mesh:
    """The 1-D mesh a batch is split over: axis ``"batch"``, one contiguous share per device."""
    return Mesh(np.array(devices), ("batch",))


def map_over_devices(fn, tree, axes, devices):
    """``fn(tree)`` with the batch split over ``devices``: each device maps ``fn`` over its share.

    ``fn`` maps a batch to outputs that all have a leading batch axis (a ``vmap``); ``axes`` says
    which leaves of ``tree`` are batched (0) and which are shared (None). The batch is padded to a
    multiple of ``len(devices)`` with copies of its last run (a real run: the padding cannot fail
    or cost more than a real lane), split into one contiguous share per device with
    ``jax.shard_map`` (the shared leaves replicated), and the copies are dropped from the outputs.
    Under ``jax.grad`` each device differentiates its own share and the shared leaves' cotangents
    are summed across devices once, at the end (a sharding constraint instead would sum them at
    every step of the scan's backward pass, many times dearer: docs/performance.md).

    For one device (or no batched leaf) this is ``fn(tree)``.
    """
    sizes = batch_sizes(tree, axes)
    if devices is None or len(devices) < 2 or not sizes:
        return fn(tree)
    size = max(sizes)  # one size (vmap rejects a batch that disagrees)
    padded = -(-size // len(devices)) * len(devices)
    is_leaf = lambda x: x is None  # noqa: E731 - None marks a shared leaf in an in_axes tree

    def pad(leaf, axis):
        if axis != 0 or padded == size:
            return leaf
        return jnp.concatenate([leaf, jnp.repeat(leaf[-1:], padded - size, axis=0)])

    tree = jax.tree_util.tree_map(pad, tree, axes, is_leaf=is_leaf)
    specs = jax.tree_util.tree_map(lambda axis: PartitionSpec("batch") if axis == 0 else PartitionSpec(), axes,
                                   is_leaf=is_leaf)
    mesh = batch_mesh(devices)
    # check_vma=False: the loop's scan carries start from constants (zeros), which shard_map's
    # varying-axis check would otherwise ask to be marked per device one by one.
    out = jax.shard_map(fn, mesh=mesh, in_specs=(specs,), out_specs=PartitionSpec("batch"), check_vma=False)(tree)
    if padded == size:
        return out
    return jax.tree_util.tree_map(lambda x: x[:size], out)


def local_devices() -> tuple:
    """The devices a batch is split over: ``jax.local_devices()`` as a (hashable) tuple."""
    return tuple(jax.local_devices())
