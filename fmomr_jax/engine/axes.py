"""Which leaves of a :class:`~fmomr_jax.params.Params` carry a batch axis.

A batched Params has a leading batch axis on the fields that vary and none elsewhere; the
``in_axes`` pytree is inferred by comparing each leaf's rank with the unbatched layout
(brax-style: ``None`` except on the swept fields). A leaf of its own, imported by the batch
runner and by the results' tables alike.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model.components import section_schema
from ..params import Params, leaf_path
from ..registry import KINDS
from .devices import batch_sizes

# Rank of each leaf in an unbatched Params; the components' come from their fields (_ranks).
_UNBATCHED_RANK = {
    "robot.damping": 1,
    "limits.twist": 1,
    "limits.wheel_speed": 1,
    "limits.torque": 1,
    "initial.pose": 1,
    "initial.wheel_speed": 1,
}


def _ranks(params: Params) -> dict[str, int]:
    """Unbatched rank of every field that is not a scalar, the components' from their schema."""
    ranks = dict(_UNBATCHED_RANK)
    for kind in KINDS:  # the component fields of Params, named as their kinds
        part = getattr(params, kind)
        if part is not None:
            ranks.update({f"{kind}.{k}": f.rank for k, f in section_schema(kind, type(part)).items()})
    return ranks


def batch_axes(params: Params):
    """``in_axes`` for ``vmap``: 0 on leaves with one more axis than unbatched, else None.

    Args:
      params: a :class:`~fmomr_jax.Params`, batched on some fields.

    Returns:
      A pytree of the structure of ``params`` with 0 or None at each leaf.

    Raises:
      ValueError: a leaf whose rank is neither its unbatched rank nor one more.
    """
    ranks = _ranks(params)

    def axis(path, leaf):
        name = leaf_path(path)
        rank = ranks.get(name, 0)
        ndim = jnp.ndim(leaf)
        if ndim == rank:
            return None
        if ndim == rank + 1:
            return 0
        raise ValueError(f"{name} has shape {jnp.shape(leaf)}: expected rank {rank} (or {rank + 1} batched)")

    return jax.tree_util.tree_map_with_path(axis, params)


def batch_size(params: Params) -> int:
    sizes = batch_sizes(params, batch_axes(params))
    if len(sizes) > 1:
        raise ValueError(f"batched fields disagree on the batch size: {sorted(sizes)}")
    return sizes.pop() if sizes else 1


__all__ = ["batch_axes", "batch_size"]
