"""Gradient-based tuning of the gains: the optax loop and :func:`tune`.

The parts it is made of, each in its own module:

- :mod:`~fmomr_jax.experiments.tune_spec`: the ``[tune]`` table and :class:`TuneSpec`;
- :mod:`~fmomr_jax.experiments.reparam`: each tuned field as a smooth function of an
  unconstrained variable, so that every step stays in the field's range;
- :mod:`~fmomr_jax.experiments.objectives`: the loss;
- :mod:`~fmomr_jax.experiments.tune_verify`: verification with the hard limits;
- :mod:`~fmomr_jax.experiments.tune_outputs`: :class:`TuneResult` and the files a tuning writes.

**Robust objective.** The loss (``objectives.py``) is aggregated over a batch of sampled
initial conditions and noise seeds, drawn with the sweep's distributions
(``distributions.parse_vary`` / ``sample`` / ``run_seeds``), and ``vmap``-ed inside the loss.
A held-out batch (run ids after the training ones, same seed) checks generalisation.

**Smooth for training, hard for verification.** By default training runs under
``settings.saturation = "smooth"`` (a hard clip has zero gradient while active) and every
reported before/after metric is re-simulated with the hard limits of the user's config.

**Memory.** Training scans in ``checkpoint_segments`` segments under ``jax.checkpoint`` (by
default the divisor of the sample count nearest its square root), so the gradient over a 10 s
horizon at 1 ms keeps about 2 sqrt(N) carries per run instead of N.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, schema_for
from ..engine.devices import local_devices, map_over_devices
from ..engine.programs import ensure_headroom
from ..engine.reads import check_read
from ..errors import ConfigError
from ..params import Params, Settings, get_field, replace
from . import confidence, objectives
from .reparam import Reparam, constraint_for
from .tune_outputs import TuneResult, write_outputs
from .tune_spec import OPTIMIZERS, TuneSpec, load_tuning_file
from .tune_verify import (
    VERIFY_CHUNK,
    batched_params,
    run_count,
    summarize,
    to_python,
    verification_metrics,
    within_all_axes,
)

# ---------------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------------


def draw_batches(cfg: Config, spec: TuneSpec):
    """Training and held-out batches ``{path: array}`` (the sweep's distributions).

    Training runs are ids 0..train_runs-1 of ``spec.seed``, held-out runs the next
    held_out_runs ids; with noise on, each run also gets its own ``noise.seed``.
    """
    from . import distributions

    dists = distributions.parse_vary(spec.vary, cfg.data) if spec.vary else []
    for d in dists:
        if d.static:
            raise ConfigError(f"tune.vary.{d.path} cannot vary in tuning: allowed traced fields (a static setting "
                              f"would need one compilation per value)")
        if d.path in spec.fields:
            raise ConfigError(f"tune.vary.{d.path} is also tuned: allowed a field that is either tuned or varied")
    draw = _drawer(cfg, spec, dists)
    noise = bool(cfg.data["noise"]["enabled"])
    return draw(spec.train_runs if (dists or noise) else 1, 0), draw(spec.held_out_runs, spec.train_runs)


def _drawer(cfg: Config, spec: TuneSpec, dists=None):
    """draw(n, offset): runs offset..offset+n-1 of ``spec.seed`` from ``[tune.vary]``, as a batch."""
    from . import distributions

    if dists is None:
        dists = distributions.parse_vary(spec.vary, cfg.data) if spec.vary else []
    noise = bool(cfg.data["noise"]["enabled"])

    def draw(n, offset):
        if n == 0 or (not dists and not noise and offset > 0):
            return None
        batch = distributions.sample(dists, n, spec.seed, offset) if dists else {}
        if noise:
            batch["noise.seed"] = distributions.run_seeds(spec.seed, n, offset)
        return batch if batch else None

    return draw


def fresh_runs(cfg: Config, spec: TuneSpec, round_index: int):
    """The fresh draws that verify round ``round_index`` (1, 2, ...): ``spec.round_runs`` run ids
    after the training, held-out and every earlier round's ids, so no run is drawn twice."""
    offset = spec.train_runs + spec.held_out_runs + (round_index - 1) * spec.round_runs
    return _drawer(cfg, spec)(spec.round_runs, offset)


# ---------------------------------------------------------------------------------------------
# The optimiser loop
# ---------------------------------------------------------------------------------------------


def _fmt(x):
    return f"{x:.4g}" if isinstance(x, float) else "[" + ", ".join(f"{v:.4g}" for v in x) + "]"


def make_optimizer(spec: TuneSpec, optimizer=None):
    """The optax transformation of a tuning.

    ``optimizer``: None, ``spec.optimizer`` by name at ``spec.learning_rate`` after the global-norm
    clip ``spec.clip_norm`` (the file's ``[tune]`` keys); a name of :data:`OPTIMIZERS`, the same
    with that optimiser; or an ``optax.GradientTransformation``, used as it is (its own learning
    rate, clipping and schedule: ``learning_rate`` and ``clip_norm`` are then not applied).

    Raises:
      ConfigError: an unknown name; TypeError: anything else that is not a transformation.
    """
    import optax

    if optimizer is not None and not isinstance(optimizer, str):
        if not (callable(getattr(optimizer, "init", None)) and callable(getattr(optimizer, "update", None))):
            raise TypeError(f"optimizer = {optimizer!r}: allowed one of {list(OPTIMIZERS)} or an "
                            f"optax.GradientTransformation (with init and update)")
        return optimizer
    name = spec.optimizer if optimizer is None else optimizer
    if name not in OPTIMIZERS:
        raise ConfigError(f"optimizer = {name!r} is unknown: allowed one of {list(OPTIMIZERS)} or an "
                          f"optax.GradientTransformation")
    opt = getattr(optax, name)(learning_rate=spec.learning_rate)
    if math.isfinite(spec.clip_norm):
        opt = optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt)
    return opt


def training_settings(settings: Settings, spec: TuneSpec) -> Settings:
    segments = spec.checkpoint_segments or objectives.default_segments(settings.n_steps)
    if settings.n_steps % segments:
        raise ConfigError(f"tune.checkpoint_segments = {segments} is out of range: allowed a divisor of the sample "
                          f"count {settings.n_steps} (t_final/dt), or 0")
    return settings.replace(saturation="smooth" if spec.smooth_saturation else settings.saturation,
                            checkpoint_segments=segments, record=False)


def make_loss(reparam: Reparam, params: Params, settings: Settings, objective: objectives.Objective,
              truncate: bool = False):
    """loss(u) for a fixed (batched) ``params``: reparameterise, replace, vmapped rollouts, aggregate."""
    from ..engine.batch import batch_axes

    def loss(u):
        p = replace(params, **reparam.to_natural(u))
        axes = batch_axes(p)
        has_batch = any(a == 0 for a in jax.tree_util.tree_leaves(axes))
        value, (result, terms) = objectives.batch_loss(p, settings, objective, axes if has_batch else None,
                                                       truncate)
        return value, result

    return loss


def make_value_and_grad(reparam: Reparam, params: Params, settings: Settings, objective: objectives.Objective,
                        run_clip_norm: float = math.inf, truncate: bool = False):
    """Jitted u -> ((loss, metrics), gradient), the gradient combined run by run.

    With w_i = d(aggregate)/d(l_i) (1/n for the mean), the exact gradient is sum_i w_i grad l_i.
    ``run_clip_norm`` < inf clips each run's gradient to that norm before combining: in a
    chaotic run (a limit cycle under saturation) the sensitivity grows exponentially with the
    horizon, and one such run would otherwise set the direction of the whole step.
    """
    from ..engine.batch import batch_axes

    axes = batch_axes(params)
    batched = any(a == 0 for a in jax.tree_util.tree_leaves(axes))
    if not batched or not math.isfinite(run_clip_norm):
        return jax.jit(jax.value_and_grad(make_loss(reparam, params, settings, objective, truncate), has_aux=True))

    def run_loss(u, p):
        p = replace(p, **reparam.to_natural(u))
        result, terms = objectives.rollout_unjitted(p, settings, objective, truncate)
        return objectives.run_loss(terms, objective), result

    per_run = jax.vmap(jax.value_and_grad(run_loss, has_aux=True), in_axes=(None, axes))

    def value_and_grad(u):
        (losses, result), grads = map_over_devices(lambda p: per_run(u, p), params, axes, local_devices())
        value, grad = combine_run_gradients(losses, grads, objective, run_clip_norm)
        return (value, result), grad

    return jax.jit(value_and_grad)


def combine_run_gradients(losses, grads, objective: objectives.Objective, run_clip_norm: float):
    """(aggregate, sum_i w_i min(1, c / |g_i|) g_i) with w_i = d(aggregate)/d(l_i).

    ``losses``: ``Float[Array, "batch"]``; ``grads``: a pytree whose leaves have a leading
    batch axis (run i's gradient); c = ``run_clip_norm`` (inf: the exact gradient).
    """
    value, weights = jax.value_and_grad(lambda l: objectives.aggregate(l, objective))(losses)
    norms = jnp.sqrt(sum(jnp.sum(jnp.reshape(g, (g.shape[0], -1)) ** 2, axis=1)
                         for g in jax.tree_util.tree_leaves(grads)))
    scale = weights * jnp.minimum(1.0, run_clip_norm / jnp.maximum(norms, 1e-300))
    return value, jax.tree_util.tree_map(lambda g: jnp.tensordot(scale, g, axes=1), grads)


def tune(source, spec: TuneSpec | None = None, *, sets=(), out=None, optimizer=None, train=None, held_out=None,
         log: Callable[[str], Any] | None = print, executor=None, verify_chunk_runs: int = VERIFY_CHUNK) -> TuneResult:
    """Tune ``spec.fields`` of a config by gradient descent on the objective.

    ``spec.restarts`` paths per round, the winner chosen on the held-out runs with the hard
    limits; ``spec.rounds`` counterexample rounds (:class:`TuneSpec`). With one of each this is
    one optimiser path from the file's gains.

    Args:
      source: a tuning file (TOML path with a ``[tune]`` table), its content as a dict, as
        ``fmomr tune FILE`` reads it; or a loaded :class:`~fmomr_jax.Config` (its settings,
        limits and noise are the user's), then with ``spec``.
      spec: :class:`TuneSpec`: the file's ``[tune]`` table by default; needed with a Config.
      sets: ``SECTION.KEY=VALUE`` overrides of a file's config (kept in ``tuned.toml``);
        refused with a loaded Config (load it with them).
      out: write ``tuned.toml``, ``sweep_tuned.toml``, ``sweep_initial.toml``, ``history.csv``,
        ``loss.png`` and ``report.json`` here (:func:`write_outputs`), as ``fmomr tune --out``.
      optimizer: an ``optax.GradientTransformation`` to descend with, or an optimiser's name
        (:func:`make_optimizer`); None: the table's ``optimizer`` and ``learning_rate``.
      train: the training batch ``{path: array}`` (each array with a leading batch axis of
        ``spec.train_runs``); by default drawn from ``spec.vary``.
      held_out: the held-out batch the winner is chosen on, the same form; by default drawn
        from ``spec.vary`` with other run ids (also when ``train`` is given); ``{}``: none, the
        winner is chosen on the training batch.
      log: called with one line per step (loss, gradient norm, current values); None: silent.
      executor: where the hard-limit verifications run (:func:`verification_metrics`, chunks
        of ``verify_chunk_runs`` runs); the optimiser itself always runs in this process.
      verify_chunk_runs: runs per verification chunk (``fmomr tune --verify-chunk``), with a
        remote executor; another value than the default is refused without one.

    Returns:
      :class:`TuneResult`; ``report`` holds the hard-limit metrics before and after on both
      batches, the smooth training objective before and after, every path's outcome and every
      round's verification.
    """
    check_verify_chunk(verify_chunk_runs, executor)
    if isinstance(source, Config):
        if spec is None:
            raise TypeError("tune(config, spec): a loaded Config needs its TuneSpec (or pass a tuning file)")
        if sets:
            raise ConfigError(f"sets = {list(sets)!r} with a loaded Config: its values are resolved already, so they "
                              f"would change nothing: allowed load_config(..., sets=...) and the Config it returns, "
                              f"or a tuning file with sets")
        cfg, overrides = source, dict(source.data)
    else:
        cfg, file_spec, overrides = load_tuning_file(source, sets)
        spec = spec or file_spec
        overrides = with_sets(overrides, sets)
    transform = make_optimizer(spec, optimizer)  # a bad optimizer: one line, before anything compiles
    result = _tune(cfg, spec, transform, train=train, held_out=held_out, log=log, executor=executor,
                   verify_chunk_runs=verify_chunk_runs)
    if out is not None:
        write_outputs(result, overrides, out, source=str(source) if isinstance(source, (str, Path)) else "",
                      spec=spec)
    return result


def check_verify_chunk(runs, executor) -> None:
    """Refuse a ``verify_chunk_runs`` that is not a whole number >= 1, or one other than the
    default without a remote executor: there every verification runs in this process as one
    batch, and the chunk would change nothing.

    Raises:
      ConfigError: the value and why.
    """
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ConfigError(f"verify_chunk_runs (--verify-chunk) = {runs!r} is out of range: allowed an integer >= 1")
    remote = executor is not None and getattr(executor, "name", "local") != "local"
    if not remote and runs != VERIFY_CHUNK:
        raise ConfigError(f"verify_chunk_runs (--verify-chunk) = {runs} without a remote executor: the "
                          f"verifications run in this process as one batch, so it would change nothing: allowed "
                          f"it with a Dask executor (--executor dask), or the default {VERIFY_CHUNK}")


def with_sets(overrides: dict, sets) -> dict:
    """A tuning file's config part with its ``--set`` overrides added (what ``tuned.toml`` keeps)."""
    from ..config import parse_set

    out = {k: dict(v) if isinstance(v, dict) else v for k, v in overrides.items()}
    for item in sets:
        section, key, value = parse_set(item, None) if isinstance(item, str) else tuple(item)
        out.setdefault(section, {})[key] = value
    return out


def _tune(cfg: Config, spec: TuneSpec, optimizer, *, train, held_out, log, executor, verify_chunk_runs) -> TuneResult:
    """:func:`tune` on a loaded config with its transformation."""
    log = log or (lambda line: None)
    settings = cfg.settings
    train_settings = training_settings(settings, spec)
    schema = schema_for(cfg.data)
    reparam = Reparam([constraint_for(p, settings, spec.bounds.get(p), schema) for p in spec.fields])
    base = cfg.params
    for p in spec.fields:  # a part it lacks, or a field the loop does not read: one line, before any compile
        check_read(base, settings, p, "tune.fields: ")
    if train is None or held_out is None:  # each one not given is drawn, as the docstring says
        drawn_train, drawn_held_out = draw_batches(cfg, spec)
        train = drawn_train if train is None else train
        held_out = drawn_held_out if held_out is None else held_out
    initial = {p: np.asarray(get_field(base, p), np.float64) for p in spec.fields}
    u = reparam.to_unconstrained(initial)
    start = {p: to_python(v) for p, v in reparam.to_natural(u).items()}  # nudged inside the bounds
    first_train = train

    def verify(values, batch):  # hard-limit metrics of the file's config with these values, per run
        return verification_metrics(cfg, values, batch, executor, verify_chunk_runs, params=base)

    started = time.perf_counter()
    rounds: list[dict] = []
    for round_index in range(1, spec.rounds + 1):
        if spec.rounds > 1:
            log(f"round {round_index} of {spec.rounds}: {run_count(train)} training runs")
        ensure_headroom()  # a round compiles a new gradient: room for it (fmomr_jax/engine/programs.py)
        train_params = batched_params(base, train)
        # One compiled gradient for every path of the round (same shapes, other values).
        value_and_grad = make_value_and_grad(reparam, train_params, train_settings, spec.objective,
                                             spec.run_clip_norm, spec.truncate)
        paths = []
        checked = held_out if held_out else train

        def check(v, batch=checked) -> dict:  # gains (unconstrained) on this round's verification runs
            return summarize(verify(reparam.to_natural(v), batch))

        for j in range(spec.restarts):
            u0 = u if j == 0 else perturbed_start(u, spec, round_index, j)
            path = run_path(value_and_grad, optimizer, reparam, u0, spec, log,
                            label="" if spec.restarts == 1 else f"path {j} ",
                            check=check)
            path.verified_on = "held_out" if held_out else "train"
            if path.verified is None:  # else select_every checked it already
                path.verified = check(path.best_u)
            paths.append(path)
            if round_index == 1 and j == 0:
                initial_loss = path.history[0]["loss"]  # the file's gains on the first batch
        chosen = choose_path(paths)
        # The round's start competes too: the loss is not the bound's share, and a descent can
        # lower the one and the other with it. Tuning never hands back gains that hold the
        # verification runs in a smaller share than the gains it started the round from.
        start_share = check(u)["within_bound_all_axes"]
        kept_start = start_share > _verified(paths[chosen])["within_bound_all_axes"]
        if kept_start:
            log(f"round {round_index}: every path holds the bound in fewer {paths[chosen].verified_on} runs than "
                f"the round's start ({start_share:.1%}): the start is kept")
        else:
            u = paths[chosen].best_u
        info: dict[str, Any] = {"round": round_index, "train_runs": run_count(train), "chosen_path": chosen,
                                "start_within_bound": start_share, "kept_start": bool(kept_start), "train": train}
        rounds.append(info)
        if spec.rounds == 1:
            break
        fresh = fresh_runs(cfg, spec, round_index)
        within = within_all_axes(verify(reparam.to_natural(u), fresh))
        violators = int((~within).sum())
        # Fresh draws the winner was not chosen on: independent evidence, so the bound applies
        # (docs/tuning.md, "Which bound to quote").
        upper = confidence.violation_upper_bound(violators, int(within.size), spec.confidence)
        info.update({"fresh_runs": int(within.size), "fresh_within_bound": float(within.mean()),
                     "violators": violators, "fresh_violation_upper": upper, "confidence": spec.confidence})
        log(f"round {round_index}: the winner holds the bound in {within.mean():.1%} of {within.size} fresh runs "
            f"(target {spec.target:.1%}); violation probability below {confidence.format_probability(upper)} at "
            f"{100 * spec.confidence:g} % confidence ({confidence.METHOD}, i.i.d. fresh starts)")
        if within.mean() >= spec.target:
            info["stop"] = "target reached"
            break
        if round_index < spec.rounds and fresh is not None:
            info["added"] = {k: np.asarray(v)[~within] for k, v in fresh.items()}
            train = {k: np.concatenate([np.asarray(train[k]), info["added"][k]]) for k in train} if train else None
    elapsed = time.perf_counter() - started

    path = paths[chosen]
    history, best, stopped = path.history, path.best, path.stopped
    tuned = {p: to_python(v) for p, v in reparam.to_natural(u).items()}
    report: dict[str, Any] = {
        "fields": {p: {"initial": start[p], "tuned": tuned[p], "constraint": reparam.constraints[p].describe()}
                   for p in spec.fields},
        "stopped": stopped,
        "steps_run": len(history) - 1,
        "seconds": elapsed,
        "objective": {"initial": initial_loss, "best": best, "select_every": spec.select_every, "settings": {
            "saturation": train_settings.saturation, "checkpoint_segments": train_settings.checkpoint_segments}},
        "verification": "hard limits (settings.saturation = 'hard'), the config's t_final",
        "before": {"train": summarize(verify(start, first_train))},
        "after": {"train": summarize(verify(tuned, first_train))},
    }
    if held_out:
        report["before"]["held_out"] = summarize(verify(start, held_out))
        report["after"]["held_out"] = summarize(verify(tuned, held_out))
    report["objective"].update(path.selection())
    report["kept_start"] = rounds[-1]["kept_start"]  # the tuned gains are the last round's start
    if spec.restarts > 1:
        report["chosen_path"] = chosen
        report["paths"] = [{"start": {p: to_python(v) for p, v in reparam.to_natural(q.start_u).items()},
                            "tuned": {p: to_python(v) for p, v in reparam.to_natural(q.best_u).items()},
                            "best_objective": q.best, "stopped": q.stopped, "steps_run": len(q.history) - 1,
                            q.verified_on: q.verified, **q.selection()} for q in paths]
    if spec.rounds > 1:
        report["rounds"] = [{k: v for k, v in r.items() if k not in ("added", "train")} for r in rounds]
    return TuneResult(initial=start, tuned=tuned, history=history, report=report, stopped=stopped,
                      paths=[q.history for q in paths], rounds=rounds)


def perturbed_start(u: dict, spec: TuneSpec, round_index: int, path: int) -> dict:
    """Path ``path``'s start: ``u`` plus a normal draw of std ``restart_spread`` per entry, from
    its own stream (seed, round, path), in the unconstrained variable (so inside the bounds).
    The entries draw in the order of ``[tune] fields`` in every round, whatever order ``u``'s
    keys have (an optimiser's output sorts them by name): a field's draw never depends on how
    the fields are named."""
    rng = np.random.default_rng([spec.seed, round_index, path])
    return {p: jnp.asarray(np.asarray(u[p]) + spec.restart_spread * rng.standard_normal(np.shape(u[p])),
                           jnp.asarray(u[p]).dtype) for p in spec.fields}


def _verified(path: PathResult) -> dict:
    assert path.verified is not None, "a path is verified before it is chosen"
    return path.verified


def choose_path(paths: list) -> int:
    """The path (:class:`PathResult`) whose tuned gains hold the bound in the largest share of
    the verification runs (hard limits); ties go to the lower mean IAE over the axes, then to
    the earlier path."""
    def key(j):
        v = _verified(paths[j])
        iae = np.mean([a["iae_mean"] for a in v["axes"].values()])
        return (-v["within_bound_all_axes"], iae if math.isfinite(iae) else math.inf, j)

    return min(range(len(paths)), key=key)


@dataclass
class PathResult:
    """One optimiser path (:func:`run_path`).

    Attributes:
      history: one row per step, ``{"step", "loss", "grad_norm", path: value, ...}`` (and
        ``"verified_within_bound"`` at a verified step).
      best, best_u: the loss and the (unconstrained) point the path hands back.
      start_u: the point it started from.
      stopped: why it stopped (``"steps"``, ``"no improvement for N steps"``, ...).
      verified, verified_on: the :func:`summarize` of ``best_u`` on the verification runs, and
        which runs they are (``"held_out"`` or ``"train"``).
      selected_step, lowest, lowest_step: with ``select_every`` >= 1, the verified step handed
        back, and the lowest loss and its step; None otherwise.
    """

    history: list
    best: float
    best_u: dict
    start_u: dict
    stopped: str
    verified: dict | None = None
    verified_on: str = ""
    selected_step: int | None = None
    lowest: float | None = None
    lowest_step: int | None = None

    def selection(self) -> dict:
        """``{"selected_step", "lowest", "lowest_step"}`` when verified steps chose the point, else {}."""
        if self.selected_step is None:
            return {}
        return {"selected_step": self.selected_step, "lowest": self.lowest, "lowest_step": self.lowest_step}


def run_path(value_and_grad, optimizer, reparam: Reparam, u, spec: TuneSpec, log, label: str = "",
             check: Callable[[dict], dict] | None = None) -> PathResult:
    """One optimiser path from ``u`` with its own optax state: steps, early stopping, the best
    point (:class:`PathResult`).

    With ``check`` (u -> a :func:`summarize` of the held-out runs) and ``spec.select_every``
    = K >= 1, steps 0, K, 2K, ... and the lowest-loss step are verified, and ``best_u`` is the
    verified point with the largest share within the bound (ties: lower loss, earlier step);
    the result then also holds ``verified`` (its summary), ``selected_step``, and ``lowest``,
    ``lowest_step`` (the lowest loss and its step). Without, ``best_u`` is the lowest-loss point.
    """
    import optax

    every = spec.select_every if check is not None else 0
    verified: dict[int, tuple] = {}  # step -> (u, loss, summary)

    def verify_step(step, v, loss) -> None:  # only with every >= 1, so a check was given
        assert check is not None
        verified[step] = (v, loss, check(v))
        history[step]["verified_within_bound"] = verified[step][2]["within_bound_all_axes"]

    opt_state = optimizer.init(u)
    start_u = u
    history, best, best_u, best_step, since_best, stopped = [], math.inf, u, 0, 0, "steps"
    for step in range(spec.steps + 1):  # the last pass only evaluates the final update
        (loss, result), grads = value_and_grad(u)
        loss = float(loss)
        grad_norm = math.sqrt(sum(float(jnp.sum(g**2)) for g in jax.tree_util.tree_leaves(grads)))
        values = {p: to_python(v) for p, v in reparam.to_natural(u).items()}
        failed = int(np.sum(np.asarray(result["status"]) != 0))
        history.append({"step": step, "loss": loss, "grad_norm": grad_norm, **values})
        finite = math.isfinite(loss) and math.isfinite(grad_norm)
        shown = ""
        if every and finite and step % every == 0:
            verify_step(step, u, loss)
            shown = f"  verified {history[-1]['verified_within_bound']:.1%}"
        log(f"{label}step {step:4d}  loss {loss:.6g}  |grad| {grad_norm:.3g}  "
            + "  ".join(f"{p.split('.')[-1]}={_fmt(v)}" for p, v in values.items())
            + (f"  failed runs {failed}" if failed else "") + shown)
        if not finite:
            stopped = "non-finite loss or gradient"
            break
        improved = not math.isfinite(best) or loss < best - spec.min_improvement * abs(best)
        if improved:
            best, best_u, best_step, since_best = loss, u, step, 0
        else:
            since_best += 1
            if since_best >= spec.patience:
                stopped = f"no improvement for {spec.patience} steps"
                break
        if step == spec.steps:
            break
        with jax.numpy_dtype_promotion("standard"):  # optax mixes its int32 step count with floats
            updates, opt_state = optimizer.update(grads, opt_state, u)
            u = optax.apply_updates(u, updates)
    out = PathResult(history=history, best=best, best_u=best_u, start_u=start_u, stopped=stopped)
    if not every or not math.isfinite(best):
        return out
    if best_step not in verified:
        verify_step(best_step, best_u, best)
    selected = min(verified, key=lambda s: (-verified[s][2]["within_bound_all_axes"], verified[s][1], s))
    chosen_u, chosen_loss, summary = verified[selected]
    out = dataclasses.replace(out, best=chosen_loss, best_u=chosen_u, verified=summary, selected_step=selected,
                              lowest=best, lowest_step=best_step)
    if selected != best_step:
        log(f"{label}kept step {selected} (loss {chosen_loss:.6g}): it holds the bound in "
            f"{summary['within_bound_all_axes']:.1%} of the verification runs, the lowest loss "
            f"(step {best_step}) in {verified[best_step][2]['within_bound_all_axes']:.1%}")
    return out


__all__ = ["PathResult", "choose_path", "combine_run_gradients", "draw_batches", "fresh_runs", "make_loss",
           "make_optimizer", "make_value_and_grad", "perturbed_start", "run_path", "training_settings", "tune",
           "with_sets"]
