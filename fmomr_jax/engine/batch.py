"""Batching: ``vmap`` the closed loop over parameter sets and initial conditions together.

A batched :class:`~fmomr_jax.params.Params` has a leading batch axis on the fields that vary
and none elsewhere; the ``in_axes`` pytree is inferred by comparing each leaf's rank with the
unbatched layout (brax-style: ``None`` except on the swept fields).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ..errors import ConfigError
from ..params import Params, Settings, replace, resolve_path
from ..registry import KINDS
from ..validation import check_params
from .axes import batch_axes, batch_size
from .closed_loop import SimulationResult, simulate_unjitted
from .devices import local_devices, map_over_devices


class AxesKey(tuple):
    """A hashable stand-in for an in_axes pytree (jit needs static args hashable)."""

    def __new__(cls, leaves, treedef):
        obj = super().__new__(cls, (leaves, treedef))
        return obj

    @classmethod
    def of(cls, axes) -> "AxesKey":
        leaves, treedef = jax.tree_util.tree_flatten(axes, is_leaf=lambda x: x is None)
        return cls(tuple(leaves), treedef)

    def tree(self):
        leaves, treedef = self
        return jax.tree_util.tree_unflatten(treedef, list(leaves))


def axes_key(params: Params) -> AxesKey:
    """The static key of ``params``'s batch layout (:func:`batch_axes`), for :func:`simulate_batch_keyed`."""
    return AxesKey.of(batch_axes(params))


@functools.partial(jax.jit, static_argnames=("settings", "axes_key", "devices", "margin"))
def simulate_batch_keyed(params, settings, axes_key, devices=None, margin=None):
    """The jitted batch loop behind :func:`simulate_batch`, for ahead-of-time use:
    ``simulate_batch_keyed.lower(params, settings, axes_key(params), devices).compile()``.

    With ``devices`` (a tuple of two or more) the batch is split over them. With ``margin`` (the
    smooth margin's temperature, e.g. :data:`~fmomr_jax.engine.margin.DEFAULT_TEMPERATURE`) the
    metrics also hold each run's robustness margins (:func:`~fmomr_jax.engine.margin.simulate_with_margin`):
    one program serves a sweep and a falsifier search of the same structure.
    """
    from .margin import simulate_with_margin

    axes = axes_key.tree()
    varying = varying_fields(params, axes)

    def lane(p):
        p = for_batch(p, varying)
        return simulate_unjitted(p, settings) if margin is None else simulate_with_margin(p, settings, margin)

    return map_over_devices(jax.vmap(lane, in_axes=(axes,)), params, axes, devices)


def _varying(params: Params, varies) -> dict[str, frozenset]:
    """kind -> the traced fields ``name`` of each component held for which ``varies(kind, name)``."""
    return {kind: frozenset(name for name in type(part).schema() if varies(kind, name))
            for kind in KINDS if (part := getattr(params, kind)) is not None}


def varying_fields(params: Params, axes) -> dict[str, frozenset]:
    """kind -> the traced fields of that component which ``axes`` batches (the rest are shared)."""
    return _varying(params, lambda kind, name: getattr(getattr(axes, kind), name) is not None)


def varying_from_paths(params: Params, paths) -> dict[str, frozenset]:
    """kind -> the traced fields of that component that ``paths`` name (config paths such as
    ``outer.T_y``, resolved by :func:`~fmomr_jax.params.resolve_path`): for a batch whose
    runs differ in those paths only (the falsifier's points)."""
    resolved = {resolve_path(params, path) for path in paths}
    return _varying(params, lambda kind, name: f"{kind}.{name}" in resolved)


def for_batch(params: Params, varying: dict[str, frozenset]) -> Params:
    """One run's params with each component's :meth:`~fmomr_jax.model.components.Component.for_batch`."""
    return dataclasses.replace(params, **{kind: getattr(params, kind).for_batch(fields) for kind, fields in varying.items()})


def simulate_batch(params: Params, settings: Settings) -> SimulationResult:
    """Simulate a batch: every field with a leading batch axis is mapped over, the rest shared.

    One compiled function per (settings, set of batched fields, batch size); values never
    recompile. The batch is split over ``jax.local_devices()`` (one CPU device per core, see
    :mod:`fmomr_jax.engine.devices`).

    Args:
      params: :class:`~fmomr_jax.Params` whose batched fields carry a leading axis of the same
        size N (:func:`~fmomr_jax.batch_axes` finds them by rank): ``replace(params,
        **{"outer.T_y": jnp.linspace(0.2, 0.5, N)})``. Batched and shared fields mix freely.
      settings: :class:`~fmomr_jax.Settings`, shared by every run (static).

    Returns:
      :class:`~fmomr_jax.SimulationResult` whose every metric has a leading axis of N (per-axis
      metrics ``Float[Array, "N 3"]``), the series (with ``settings.record``) ``(N, steps, ...)``.

    Raises:
      ValueError: batched fields of different sizes, or a field of the wrong rank.
      ConfigError: no field is batched (nothing to map over: :func:`~fmomr_jax.simulate` runs one).
    """
    batch_size(params)  # shape check before compiling
    if all(axis is None for axis in jax.tree_util.tree_leaves(batch_axes(params), is_leaf=lambda x: x is None)):
        raise ConfigError("simulate_batch: no field of params has a batch axis, so there is nothing to map over: "
                          "allowed params with a leading batch axis on the fields that vary (fm.replace(params, "
                          "**{\"outer.T_y\": jnp.linspace(0.2, 0.5, N)})), or fm.simulate for one run")
    check_params(params, settings)  # concrete values in range, on the host
    return simulate_batch_keyed(params, settings, axes_key(params), local_devices())


def simulate_initial_conditions(params: Params, settings: Settings, poses, wheel_speeds=None) -> SimulationResult:
    """The common case: N initial poses, one parameter set (:func:`simulate_batch`).

    Args:
      params: :class:`~fmomr_jax.Params`, unbatched.
      settings: :class:`~fmomr_jax.Settings`.
      poses: start poses (X, Y, theta), ``Float[Array, "N 3"]``, m and rad.
      wheel_speeds: start wheel speeds, ``Float[Array, "N 4"]`` (or ``"4"``, the same for
        every run), rad/s; None: those of ``params`` (at rest by default) for every run.

    Returns:
      :class:`~fmomr_jax.SimulationResult` with a leading axis of N.

    Raises:
      ConfigError: ``poses`` not of shape (N, 3), or ``wheel_speeds`` neither (N, 4) nor (4,)
        (one for every run).
    """
    poses = jnp.asarray(poses)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 1:
        raise ConfigError(f"poses has shape {tuple(poses.shape)}: allowed (N, 3), one start pose (X, Y, theta) per "
                          f"run (a single pose as poses[None], or fm.simulate for one run)")
    changes = {"initial.pose": poses}
    if wheel_speeds is not None:
        wheel_speeds = jnp.asarray(wheel_speeds)
        if wheel_speeds.shape not in ((poses.shape[0], 4), (4,)):
            raise ConfigError(f"wheel_speeds has shape {tuple(wheel_speeds.shape)} for {poses.shape[0]} poses: "
                              f"allowed ({poses.shape[0]}, 4), the start wheel speeds of each run, or (4,), the "
                              f"same for every run")
        changes["initial.wheel_speed"] = wheel_speeds
    return simulate_batch(replace(params, **changes), settings)
