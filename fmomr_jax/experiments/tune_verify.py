"""Verification of tuned gains with the hard limits: the batches of runs as params, the hard
metrics (here, or as executor tasks over chunks of runs), and their summary
(share within the bound, mean IAE per axis, failed runs)."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from ..config import Config
from ..engine.metrics import AXES, STATUS_NAMES, STATUS_NONFINITE
from ..params import Params, Settings, replace


def to_python(x):
    """An array of gains as plain Python: a float, or a list of floats."""
    x = np.asarray(x, np.float64)
    return float(x) if x.ndim == 0 else [float(v) for v in x]


VERIFY_CHUNK = 256  # runs per verification task on a Dask executor (verification_metrics)


def batched_params(params: Params, batch: dict | None) -> Params:
    """``params`` with the batch's fields as a leading axis (None: one run)."""
    if not batch:
        return params
    from . import distributions

    traced = {k: v for k, v in batch.items() if k != "noise.seed"}
    out = distributions.apply(params, traced) if traced else params
    if "noise.seed" in batch:
        out = replace(out, **{"noise.seed": jnp.asarray(batch["noise.seed"], jnp.int32)})
    return out


def summarize(metrics: dict, objective_loss=None) -> dict:
    """Batch metrics -> a JSON-ready summary (shares within bound, settling, IAE, torque)."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    within = np.atleast_2d(m["within_bound"])
    settling = np.atleast_2d(m["settling_time"])
    status = np.atleast_1d(m["status"])
    out: dict[str, Any] = {
        "runs": int(within.shape[0]),
        "within_bound_all_axes": float(within.all(axis=1).mean()),
        "status": {STATUS_NAMES[s]: int((status == s).sum()) for s in STATUS_NAMES},
        "peak_torque_max": float(np.max(m["peak_torque"])),
        "axes": {},
    }
    for i, axis in enumerate(AXES):
        col = settling[:, i]
        finite = col[np.isfinite(col)]
        out["axes"][axis] = {
            "within_bound": float(within[:, i].mean()),
            "bound": float(np.atleast_2d(m["bound"])[0, i]),
            "settled": int(finite.size),
            "settling_median": float(np.median(finite)) if finite.size else None,
            "settling_max": float(np.max(finite)) if finite.size else None,
            "iae_mean": float(np.mean(np.atleast_2d(m["iae"])[:, i])),
        }
    if objective_loss is not None:
        out["objective"] = float(objective_loss)
    return out


def hard_metrics(params: Params, settings: Settings, batch: dict | None) -> dict:
    """Per-run metrics with the **hard** limits: ``simulate_batch`` over the batch (one run without one)."""
    from ..engine.batch import simulate_batch
    from ..engine.closed_loop import simulate

    hard = settings.replace(saturation="hard", record=False, checkpoint_segments=0)
    p = batched_params(params, batch)
    return (simulate_batch(p, hard) if batch else simulate(p, hard)).metrics


def evaluate(params: Params, settings: Settings, batch: dict | None) -> dict:
    """Verify with the **hard** limits: :func:`hard_metrics`, summarised."""
    return summarize(hard_metrics(params, settings, batch))


def with_values(params: Params, values: dict) -> Params:
    """``params`` with the tuned fields set to ``values`` (``{path: number or list}``)."""
    return replace(params, **{p: jnp.asarray(v) for p, v in values.items()})


def run_count(batch) -> int:
    return 1 if not batch else int(len(next(iter(batch.values()))))


def verify_chunk(data: dict, values: dict, lanes: int, piece: tuple) -> dict:
    """One executor task: :func:`hard_metrics` of the config ``data`` with the tuned ``values``
    over ``piece = (index, batch)``, the batch padded to ``lanes`` runs (copies of its last run,
    dropped again) so that every task of a verification has one shape: a worker compiles once."""
    cfg = Config(data)
    batch = piece[1]
    n = run_count(batch)
    index = np.minimum(np.arange(lanes), n - 1)
    padded = {k: np.asarray(v)[index] for k, v in batch.items()}
    metrics = hard_metrics(with_values(cfg.params, values), cfg.settings, padded)
    return {k: np.asarray(v)[:n] for k, v in metrics.items()}


def verification_metrics(cfg: Config, values: dict, batch: dict | None, executor=None, chunk: int = VERIFY_CHUNK,
                         params: Params | None = None) -> dict:
    """Per-run hard-limit metrics of ``cfg`` with the tuned ``values`` over ``batch``.

    Local (no executor, or the local one): :func:`hard_metrics` in this process, the batch
    sharded over its devices (``params``: ``cfg.params`` if the caller has it built). Otherwise
    the batch is cut into chunks of ``chunk`` runs, one :func:`verify_chunk` task each, and the
    rows are put back in batch order. A run is then a lane of a batch of another width, so a
    metric can differ from the local one in its last bit (docs/sweeps.md, Determinism).
    """
    if not all(np.all(np.isfinite(np.asarray(v, np.float64))) for v in values.values()):
        return broken_metrics(run_count(batch))
    if executor is None or executor.name == "local" or not batch:
        base = cfg.params if params is None else params
        return hard_metrics(with_values(base, values), cfg.settings, batch)
    import functools

    n = run_count(batch)
    lanes = min(chunk, n)
    pieces = [(i, {k: np.asarray(v)[start:start + lanes] for k, v in batch.items()})
              for i, start in enumerate(range(0, n, lanes))]
    task = functools.partial(verify_chunk, cfg.data, {p: to_python(v) for p, v in values.items()}, lanes)
    results = {piece[0]: metrics for piece, metrics in executor.map_unordered(task, pieces, label="tune_verify")}
    ordered = [results[i] for i in range(len(pieces))]
    return {k: np.concatenate([r[k] for r in ordered]) for k in ordered[0]}


def broken_metrics(runs: int) -> dict:
    """The metrics of ``runs`` runs with gains that are not numbers (a tuning path whose loss or
    gradient turned non-finite): every run non-finite, none within its bound, as the loop flags
    such runs. Not simulated: a concrete NaN gain is refused at the loop's door
    (:func:`fmomr_jax.check_params`), and a verification is of the values a path holds.

    Returns:
      ``{metric: ndarray}`` with what :func:`summarize` and :func:`within_all_axes` read.
    """
    return {"within_bound": np.zeros((runs, len(AXES)), bool), "settling_time": np.full((runs, len(AXES)), np.nan),
            "status": np.full(runs, STATUS_NONFINITE), "peak_torque": np.zeros(runs),
            "bound": np.full((runs, len(AXES)), np.nan), "iae": np.zeros((runs, len(AXES)))}


def within_all_axes(metrics: dict) -> np.ndarray:
    """Per run: within the bound on every axis (``Bool[ndarray, "runs"]``)."""
    return np.asarray(np.atleast_2d(np.asarray(metrics["within_bound"])).all(axis=1))


def run_within_bound(params: Params, settings: Settings, batch) -> np.ndarray:
    """Per run: within the bound on every axis, hard limits (``Bool[ndarray, "runs"]``)."""
    return within_all_axes(hard_metrics(params, settings, batch))


__all__ = ["VERIFY_CHUNK", "batched_params", "evaluate", "hard_metrics", "run_count", "run_within_bound", "summarize", "to_python", "verification_metrics", "verify_chunk", "with_values", "within_all_axes"]
