"""Gradient-based tuning of the gains (issue 4): reparameterisation, the optax loop, ``tune()``.

**Constraints by reparameterisation.** Each tuned field x is a smooth function of an
unconstrained variable u, from the field's range in ``config.SCHEMA`` intersected with the
user's ``[tune.bounds]``:

    (low, high)  both finite:  x = low + (high - low) sigmoid(u)      e.g. m in (0, 1/2)
    (low, inf):                x = low + exp(u)                       e.g. T, sigma, k_d, Gamma_r > 0
    (-inf, high):              x = high - exp(-u)
    (-inf, inf):               x = u

The predefined times (every field declared ``above_dt``: the paper's T_x ... T_w, a user
law's own) also get low = settings.dt, since the config requires dt < T. Adam then steps in
log-units for the positive gains (scale-free) and in logits for the bounded ones; every tuned
value satisfies its constraint by construction and is reported in its natural unit.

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

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..config import SCHEMA, Config, check_path, field_is_traced, fold_alias, load_config, read_toml, schema_for
from ..engine.devices import local_devices, map_over_devices
from ..engine.metrics import AXES, STATUS_NAMES
from ..engine.programs import ensure_headroom
from ..engine.reads import check_read
from ..errors import ConfigError
from ..fields import Field, check_table, defaults
from ..params import Params, Settings, get_field, replace
from . import distributions as D
from . import objectives

OPTIMIZERS = ("adam", "adamw", "adabelief", "nadam", "radam", "rmsprop", "sgd", "lion", "yogi", "lamb")
VERIFY_CHUNK = 256  # runs per verification task on a Dask executor (verification_metrics)


# ---------------------------------------------------------------------------------------------
# Reparameterisation
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Constraint:
    """The open interval (low, high) a tuned field lives in; +-inf for none."""

    path: str
    low: float
    high: float

    def to_natural(self, u):
        """x(u), elementwise (the table of the module docstring)."""
        lo, hi = self.low, self.high
        if math.isfinite(lo) and math.isfinite(hi):
            return lo + (hi - lo) * jax.nn.sigmoid(u)
        if math.isfinite(lo):
            return lo + jnp.exp(u)
        if math.isfinite(hi):
            return hi - jnp.exp(-u)
        return u

    def to_unconstrained(self, x, margin: float = 0.02):
        """u(x), the inverse; a start on (or past) a bound is moved ``margin`` inside it.

        ``margin`` is a share of the interval for a bounded field; a half-bounded field's start
        on or past its bound moves to low + margin * max(|low|, 1) (or high - ...), and any
        other start is kept exactly.
        """
        x = np.asarray(x, np.float64)
        lo, hi = self.low, self.high
        if math.isfinite(lo) and math.isfinite(hi):
            y = np.clip((x - lo) / (hi - lo), margin, 1.0 - margin)
            return np.log(y) - np.log1p(-y)
        if math.isfinite(lo):
            gap = x - lo
            return np.log(np.where(gap > 0, gap, margin * max(abs(lo), 1.0)))
        if math.isfinite(hi):
            gap = hi - x
            return -np.log(np.where(gap > 0, gap, margin * max(abs(hi), 1.0)))
        return x

    def describe(self) -> str:
        return f"{self.low:g} < {self.path.split('.')[-1]} < {self.high:g}"


def constraint_for(path: str, settings: Settings, bounds=None, schema=None) -> Constraint:
    """The constraint of a traced field: its schema range (``schema``: the config's,
    :func:`~fmomr_jax.config.schema_for`), dt < T, then the user's [low, high]."""
    schema = schema or SCHEMA
    section, _, key = path.partition(".")
    if section in schema and section not in ("settings", "components"):
        check_path(path, schema, what="tune.fields: ")  # a key the section lacks: the config's one line
    if not field_is_traced(path, schema):
        raise ConfigError(f"tune.fields: {path!r} is not a traced field: allowed SECTION.KEY outside [settings], "
                          f"e.g. outer.T_y")
    section, key = path.split(".")
    f = schema[section][key]
    if f.kind not in ("float", "vector"):
        raise ConfigError(f"tune.fields: {path} is a {f.kind} field: allowed a number or a vector field")
    low = -math.inf if f.low is None else float(f.low)
    high = math.inf if f.high is None else float(f.high)
    if f.above_dt:  # a predefined time: the config requires dt < T
        low = max(low, settings.dt)
    if bounds is not None:
        b_low, b_high = bounds
        if not b_low < b_high:
            raise ConfigError(f"tune.bounds.{path} = [{b_low}, {b_high}] has low >= high: allowed low < high")
        if b_high <= low or b_low >= high:
            raise ConfigError(f"tune.bounds.{path} = [{b_low}, {b_high}] is out of range: allowed inside "
                              f"({low:g}, {high:g})")
        low, high = max(low, b_low), min(high, b_high)
    return Constraint(path, low, high)


class Reparam:
    """Maps ``{path: u}`` (unconstrained, the optimiser's variables) to ``{path: x}``."""

    def __init__(self, constraints: list[Constraint]):
        self.constraints = {c.path: c for c in constraints}

    @property
    def paths(self):
        return tuple(self.constraints)

    def to_natural(self, u: dict) -> dict:
        return {p: self.constraints[p].to_natural(u[p]) for p in self.paths}

    def to_unconstrained(self, x: dict) -> dict:
        return {p: jnp.asarray(self.constraints[p].to_unconstrained(x[p])) for p in self.paths}


# ---------------------------------------------------------------------------------------------
# The tuning spec ([tune] table)
# ---------------------------------------------------------------------------------------------


TUNE_TABLE = {
    "fields": Field("list", item=Field("text", doc="a field path"), min_size=1, distinct=True,
                    doc='field paths, e.g. ["outer.T_y", "predefined_time.m_y"]'),
    "bounds": Field("table", default={}, doc="a table of field = [low, high]"),
    "steps": Field("int", low=1, low_open=False, default=50),
    "optimizer": Field("choice", choices=OPTIMIZERS, default="adam"),
    "learning_rate": Field("float", low=0.0, default=0.05),
    "clip_norm": Field("float", low=0.0, allow_inf=True, default=1.0),
    "run_clip_norm": Field("float", low=0.0, allow_inf=True, default=math.inf),
    "truncate": Field("bool", default=False),
    "patience": Field("int", low=1, low_open=False, default=10),
    "min_improvement": Field("float", low=0.0, low_open=False, default=1e-3),
    "smooth_saturation": Field("bool", default=True),
    "checkpoint_segments": Field("int", low=0, low_open=False, default=0),
    "train_runs": Field("int", low=1, low_open=False, default=16),
    "held_out_runs": Field("int", low=0, low_open=False, default=64),
    "seed": Field("int", low=0, low_open=False, default=0),
    "vary": Field("table", default={}, doc="a table of field = distribution"),
    "objective": Field("table", default={}, doc="a table of the objective's weights (objectives.OBJECTIVE_TABLE)"),
    "restarts": Field("int", low=1, low_open=False, default=1),
    "restart_spread": Field("float", low=0.0, low_open=False, default=0.3),
    "rounds": Field("int", low=1, low_open=False, default=1),
    "round_runs": Field("int", low=1, low_open=False, default=256),
    "target": Field("float", low=0.0, high=1.0, high_open=False, default=0.99),
    "select_every": Field("int", low=0, low_open=False, default=0),
}
"""The ``[tune]`` table: each key's range and default (:func:`fmomr_jax.fields.check_table`)."""
_DEFAULT = defaults(TUNE_TABLE)


@dataclass(frozen=True)
class TuneSpec:
    """What to tune and how: the ``[tune]`` table of a tuning file.

    Attributes:
      fields: traced config paths to tune (``outer.T_y``, ...).
      bounds: ``{path: (low, high)}``, narrowing each field's allowed range.
      steps: optimiser steps at most; patience / min_improvement: early stopping after
        ``patience`` steps without a relative improvement of the best loss by min_improvement.
      optimizer, learning_rate: an optax optimiser by name; clip_norm: global gradient-norm clip.
      run_clip_norm: clip each run's gradient to this norm before combining (inf: exact gradient).
      truncate: truncated backpropagation, the gradient through the loop state cut at each
        checkpoint segment's start (``objectives.rollout``); biased, but bounded in chaotic runs.
      smooth_saturation: train with L tanh(x/L) limits (verification always uses hard ones).
      checkpoint_segments: segments of the checkpointed scan (0: the divisor nearest sqrt(N)).
      train_runs, held_out_runs, seed: the batches drawn from ``vary`` (sweep distributions).
      vary: the ``[tune.vary]`` table, in the sweep's ``[sweep.vary]`` format.
      objective: :class:`~fmomr_jax.experiments.objectives.Objective`.
      restarts: optimiser paths per round; path 0 starts at the file's gains, path j > 0 at
        them perturbed by ``restart_spread`` (standard deviation in the unconstrained variable
        of each field, about a relative spread for a positive field) with its own draw. Each
        path has its own optax state; the winner is the best on the held-out runs with the
        hard limits (share within the bound, then the lower mean IAE), not on the training loss.
      rounds, round_runs, target: counterexample rounds. After a round, ``round_runs`` fresh
        draws of ``vary`` (run ids beyond every earlier batch) verify the winner with the hard
        limits; if a share ``target`` of them holds the bound, stop; else the violators join the
        training batch and the next round starts from the winner's gains. ``rounds = 1``: none.
      select_every: 0: a path hands back its lowest-loss point. K >= 1: every K steps, and at
        its lowest-loss point, the path's gains are verified on the held-out runs with the hard
        limits, and the path hands back the verified point that holds the bound in the largest
        share (ties: the lower loss, then the earlier step). The loss is a smooth surrogate of
        the bound, and a descent that lowers it can lose runs; this is early stopping on the
        held-out runs.
    """

    fields: tuple
    bounds: dict = field(default_factory=dict)
    steps: int = _DEFAULT["steps"]
    optimizer: str = _DEFAULT["optimizer"]
    learning_rate: float = _DEFAULT["learning_rate"]
    clip_norm: float = _DEFAULT["clip_norm"]
    run_clip_norm: float = _DEFAULT["run_clip_norm"]
    truncate: bool = _DEFAULT["truncate"]
    patience: int = _DEFAULT["patience"]
    min_improvement: float = _DEFAULT["min_improvement"]
    smooth_saturation: bool = _DEFAULT["smooth_saturation"]
    checkpoint_segments: int = _DEFAULT["checkpoint_segments"]
    train_runs: int = _DEFAULT["train_runs"]
    held_out_runs: int = _DEFAULT["held_out_runs"]
    seed: int = _DEFAULT["seed"]
    vary: dict = field(default_factory=dict)
    objective: objectives.Objective = objectives.Objective()
    restarts: int = _DEFAULT["restarts"]
    restart_spread: float = _DEFAULT["restart_spread"]
    rounds: int = _DEFAULT["rounds"]
    round_runs: int = _DEFAULT["round_runs"]
    target: float = _DEFAULT["target"]
    select_every: int = _DEFAULT["select_every"]


def _objective(table: dict) -> objectives.Objective:
    out = check_table("tune.objective", table, objectives.OBJECTIVE_TABLE)
    return objectives.Objective(**{**out, "axis_weights": tuple(out["axis_weights"])})


def parse_spec(table: dict) -> TuneSpec:
    """Validate a ``[tune]`` table (:data:`TUNE_TABLE`); one line naming field, value and
    allowed range if bad."""
    checked = check_table("tune", table, TUNE_TABLE)
    fields_ = list(D.canonical_table({f: None for f in checked["fields"]}, None, where="tune.fields: "))
    bounds = {}
    for path, b in D.canonical_table(_flat(checked["bounds"]), None, where="tune.bounds.").items():
        if path not in fields_:
            raise ConfigError(f"tune.bounds.{path} is not a tuned field: allowed one of {fields_}")
        if not (isinstance(b, list) and len(b) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in b)):
            raise ConfigError(f"tune.bounds.{path} = {b!r} has the wrong type: allowed [low, high]")
        bounds[path] = (float(b[0]), float(b[1]))
    rest = {k: v for k, v in checked.items() if k not in ("fields", "bounds", "vary", "objective")}
    return TuneSpec(fields=tuple(fields_), bounds=bounds, vary=D.canonical_vary(checked["vary"], "tune.vary."),
                    objective=_objective(checked["objective"]), **rest)


def _flat(table: dict, prefix: str = "") -> dict:
    """``{"outer": {"T_y": [..]}}`` and ``{"outer.T_y": [..]}`` alike."""
    out = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict):
            out.update(_flat(value, path))
        else:
            out[path] = value
    return out


def load_tuning_file(path, sets=()) -> tuple[Config, TuneSpec, dict]:
    """A tuning file (a path, or its content as a dict): a config override (may name ``preset``)
    plus a ``[tune]`` table.

    Returns the validated config, the spec and the file's config part (for ``tuned.toml``).
    """
    is_path = isinstance(path, (str, Path))
    data = read_toml(path) if is_path else dict(path)
    table = data.get("tune")
    if not isinstance(table, dict):
        name = path if is_path else "tuning"
        raise ConfigError(f"{name}: [tune] is missing: allowed a tuning file with a [tune] table (fields = [...])")
    cfg = load_config(None, data, sets, extra_sections=("tune",), base_dir=Path(path).parent if is_path else None)
    spec = parse_spec(table)
    overrides = fold_alias({k: v for k, v in data.items() if k != "tune"})  # one name per field
    if "components" in cfg.data:
        # The resolved table: its search path is absolute, so the files written elsewhere
        # (tuned.toml, the verification sweeps) still find a component next to this file.
        overrides["components"] = cfg.data["components"]
    return cfg, spec, overrides


# ---------------------------------------------------------------------------------------------
# Batches and evaluation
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


# ---------------------------------------------------------------------------------------------
# The optimiser loop
# ---------------------------------------------------------------------------------------------


@dataclass
class TuneResult:
    """Outcome of :func:`tune`: tuned values (natural units), history rows and the report."""

    initial: dict  # {path: float or list}
    tuned: dict  # best values found
    history: list  # rows: step, loss, grad_norm, each tuned value
    report: dict
    stopped: str  # why the loop ended
    paths: list = field(default_factory=list)  # every path's history in the last round (the chosen one too)
    rounds: list = field(default_factory=list)  # per round: training runs, chosen path, fresh verification


def _python(x):
    x = np.asarray(x, np.float64)
    return float(x) if x.ndim == 0 else [float(v) for v in x]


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
      sets: ``SECTION.KEY=VALUE`` overrides of a file's config (kept in ``tuned.toml``).
      out: write ``tuned.toml``, ``sweep_tuned.toml``, ``sweep_initial.toml``, ``history.csv``,
        ``loss.png`` and ``report.json`` here (:func:`write_outputs`), as ``fmomr tune --out``.
      optimizer: an ``optax.GradientTransformation`` to descend with, or an optimiser's name
        (:func:`make_optimizer`); None: the table's ``optimizer`` and ``learning_rate``.
      train, held_out: batches ``{path: array}``; by default drawn from ``spec.vary``.
      log: called with one line per step (loss, gradient norm, current values); None: silent.
      executor: where the hard-limit verifications run (:func:`verification_metrics`, chunks
        of ``verify_chunk_runs`` runs); the optimiser itself always runs in this process.

    Returns:
      :class:`TuneResult`; ``report`` holds the hard-limit metrics before and after on both
      batches, the smooth training objective before and after, every path's outcome and every
      round's verification.
    """
    if isinstance(source, Config):
        if spec is None:
            raise TypeError("tune(config, spec): a loaded Config needs its TuneSpec (or pass a tuning file)")
        if sets:
            raise TypeError("tune(config, spec, sets=...): sets apply to a tuning file; load the Config with them")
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
    if train is None and held_out is None:
        train, held_out = draw_batches(cfg, spec)
    initial = {p: np.asarray(get_field(base, p), np.float64) for p in spec.fields}
    u = reparam.to_unconstrained(initial)
    start = {p: _python(v) for p, v in reparam.to_natural(u).items()}  # nudged inside the bounds
    first_train = train

    def verify(values, batch):  # hard-limit metrics of the file's config with these values, per run
        return verification_metrics(cfg, values, batch, executor, verify_chunk_runs, params=base)

    started = time.perf_counter()
    rounds: list[dict] = []
    for round_index in range(1, spec.rounds + 1):
        if spec.rounds > 1:
            log(f"round {round_index} of {spec.rounds}: {_runs(train)} training runs")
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
            path["verified_on"] = "held_out" if held_out else "train"
            if "verified" not in path:  # select_every checked it already
                path["verified"] = check(path["best_u"])
            paths.append(path)
            if round_index == 1 and j == 0:
                initial_loss = path["history"][0]["loss"]  # the file's gains on the first batch
        chosen = choose_path(paths)
        # The round's start competes too: the loss is not the bound's share, and a descent can
        # lower the one and the other with it. Tuning never hands back gains that hold the
        # verification runs in a smaller share than the gains it started the round from.
        start_share = check(u)["within_bound_all_axes"]
        kept_start = start_share > paths[chosen]["verified"]["within_bound_all_axes"]
        if kept_start:
            log(f"round {round_index}: every path holds the bound in fewer {paths[chosen]['verified_on']} runs than "
                f"the round's start ({start_share:.1%}): the start is kept")
        else:
            u = paths[chosen]["best_u"]
        info: dict[str, Any] = {"round": round_index, "train_runs": _runs(train), "chosen_path": chosen,
                                "start_within_bound": start_share, "kept_start": bool(kept_start), "train": train}
        rounds.append(info)
        if spec.rounds == 1:
            break
        fresh = fresh_runs(cfg, spec, round_index)
        within = within_all_axes(verify(reparam.to_natural(u), fresh))
        info.update({"fresh_runs": int(within.size), "fresh_within_bound": float(within.mean()),
                     "violators": int((~within).sum())})
        log(f"round {round_index}: the winner holds the bound in {within.mean():.1%} of {within.size} fresh runs "
            f"(target {spec.target:.1%})")
        if within.mean() >= spec.target:
            info["stop"] = "target reached"
            break
        if round_index < spec.rounds and fresh is not None:
            info["added"] = {k: np.asarray(v)[~within] for k, v in fresh.items()}
            train = {k: np.concatenate([np.asarray(train[k]), info["added"][k]]) for k in train} if train else None
    elapsed = time.perf_counter() - started

    path = paths[chosen]
    history, best, stopped = path["history"], path["best"], path["stopped"]
    tuned = {p: _python(v) for p, v in reparam.to_natural(u).items()}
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
    if "selected_step" in path:
        report["objective"].update({k: path[k] for k in _SELECTION})
    report["kept_start"] = rounds[-1]["kept_start"]  # the tuned gains are the last round's start
    if spec.restarts > 1:
        report["chosen_path"] = chosen
        report["paths"] = [{"start": {p: _python(v) for p, v in reparam.to_natural(q["start_u"]).items()},
                            "tuned": {p: _python(v) for p, v in reparam.to_natural(q["best_u"]).items()},
                            "best_objective": q["best"], "stopped": q["stopped"], "steps_run": len(q["history"]) - 1,
                            q["verified_on"]: q["verified"],
                            **({k: q[k] for k in _SELECTION} if "selected_step" in q else {})} for q in paths]
    if spec.rounds > 1:
        report["rounds"] = [{k: v for k, v in r.items() if k not in ("added", "train")} for r in rounds]
    return TuneResult(initial=start, tuned=tuned, history=history, report=report, stopped=stopped,
                      paths=[q["history"] for q in paths], rounds=rounds)


def with_values(params: Params, values: dict) -> Params:
    """``params`` with the tuned fields set to ``values`` (``{path: number or list}``)."""
    return replace(params, **{p: jnp.asarray(v) for p, v in values.items()})


def _runs(batch) -> int:
    return 1 if not batch else int(len(next(iter(batch.values()))))


def perturbed_start(u: dict, spec: TuneSpec, round_index: int, path: int) -> dict:
    """Path ``path``'s start: ``u`` plus a normal draw of std ``restart_spread`` per entry, from
    its own stream (seed, round, path), in the unconstrained variable (so inside the bounds).
    The entries draw in the order of ``[tune] fields`` in every round, whatever order ``u``'s
    keys have (an optimiser's output sorts them by name): a field's draw never depends on how
    the fields are named."""
    rng = np.random.default_rng([spec.seed, round_index, path])
    return {p: jnp.asarray(np.asarray(u[p]) + spec.restart_spread * rng.standard_normal(np.shape(u[p])),
                           jnp.asarray(u[p]).dtype) for p in spec.fields}


def choose_path(paths: list) -> int:
    """The path whose tuned gains hold the bound in the largest share of the verification runs
    (hard limits); ties go to the lower mean IAE over the axes, then to the earlier path."""
    def key(j):
        v = paths[j]["verified"]
        iae = np.mean([a["iae_mean"] for a in v["axes"].values()])
        return (-v["within_bound_all_axes"], iae if math.isfinite(iae) else math.inf, j)

    return min(range(len(paths)), key=key)


def verify_chunk(data: dict, values: dict, lanes: int, piece: tuple) -> dict:
    """One executor task: :func:`hard_metrics` of the config ``data`` with the tuned ``values``
    over ``piece = (index, batch)``, the batch padded to ``lanes`` runs (copies of its last run,
    dropped again) so that every task of a verification has one shape: a worker compiles once."""
    cfg = Config(data)
    batch = piece[1]
    n = _runs(batch)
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
    if executor is None or executor.name == "local" or not batch:
        base = cfg.params if params is None else params
        return hard_metrics(with_values(base, values), cfg.settings, batch)
    import functools

    n = _runs(batch)
    lanes = min(chunk, n)
    pieces = [(i, {k: np.asarray(v)[start:start + lanes] for k, v in batch.items()})
              for i, start in enumerate(range(0, n, lanes))]
    task = functools.partial(verify_chunk, cfg.data, {p: _python(v) for p, v in values.items()}, lanes)
    results = {piece[0]: metrics for piece, metrics in executor.map_unordered(task, pieces, label="tune_verify")}
    ordered = [results[i] for i in range(len(pieces))]
    return {k: np.concatenate([r[k] for r in ordered]) for k in ordered[0]}


def within_all_axes(metrics: dict) -> np.ndarray:
    """Per run: within the bound on every axis (``Bool[ndarray, "runs"]``)."""
    return np.asarray(np.atleast_2d(np.asarray(metrics["within_bound"])).all(axis=1))


def run_within_bound(params: Params, settings: Settings, batch) -> np.ndarray:
    """Per run: within the bound on every axis, hard limits (``Bool[ndarray, "runs"]``)."""
    return within_all_axes(hard_metrics(params, settings, batch))


# What run_path adds with select_every: the kept step, and the lowest loss and its step.
_SELECTION = ("selected_step", "lowest", "lowest_step")


def run_path(value_and_grad, optimizer, reparam: Reparam, u, spec: TuneSpec, log, label: str = "",
             check: Callable[[dict], dict] | None = None) -> dict:
    """One optimiser path from ``u`` with its own optax state: steps, early stopping, the best
    point. Returns ``{"history", "best", "best_u", "start_u", "stopped"}``.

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
        values = {p: _python(v) for p, v in reparam.to_natural(u).items()}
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
    out = {"history": history, "best": best, "best_u": best_u, "start_u": start_u, "stopped": stopped}
    if not every or not math.isfinite(best):
        return out
    if best_step not in verified:
        verify_step(best_step, best_u, best)
    selected = min(verified, key=lambda s: (-verified[s][2]["within_bound_all_axes"], verified[s][1], s))
    chosen_u, chosen_loss, summary = verified[selected]
    out.update(best=chosen_loss, best_u=chosen_u, verified=summary, selected_step=selected, lowest=best,
               lowest_step=best_step)
    if selected != best_step:
        log(f"{label}kept step {selected} (loss {chosen_loss:.6g}): it holds the bound in "
            f"{summary['within_bound_all_axes']:.1%} of the verification runs, the lowest loss "
            f"(step {best_step}) in {verified[best_step][2]['within_bound_all_axes']:.1%}")
    return out


# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------


def tuned_overrides(overrides: dict, tuned: dict) -> dict:
    """The tuning file's config part with the tuned values set: an override file."""
    import copy

    out = copy.deepcopy(overrides)
    for path, value in tuned.items():
        section, key = path.split(".")
        out.setdefault(section, {})[key] = value
    # ``preset`` first, as a reader expects at the top of the file.
    return {**({"preset": out.pop("preset")} if "preset" in out else {}), **out}


def verification_sweep(overrides: dict, values: dict, spec: TuneSpec, runs: int = 1024) -> dict:
    """A sweep file (``fmomr sweep``) of ``values`` on fresh start conditions.

    Same distributions as training, but ``seed + 1``: none of its runs is a training run.
    """
    table = {"description": "verification of tuned gains on fresh start conditions (hard limits)",
             "runs": runs, "seed": spec.seed + 1}
    if spec.vary:
        table["vary"] = spec.vary
    data = tuned_overrides(overrides, values)
    data.setdefault("settings", {})["saturation"] = "hard"
    return {**data, "sweep": table}


def write_outputs(result: TuneResult, overrides: dict, out_dir, source: str = "", spec: TuneSpec | None = None
                  ) -> list[str]:
    """Write tuned.toml, history.csv, loss.png and report.json into ``out_dir``.

    With ``spec``, also ``sweep_tuned.toml`` and ``sweep_initial.toml``: sweep files that check
    the tuned and the initial gains on fresh start conditions (``fmomr sweep FILE``; a sweep
    file carries its config, since ``fmomr sweep`` takes no ``--config``).
    """
    import tomli_w

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = (f"# Tuned by `fmomr tune {source}`: an override file for `fmomr simulate --config`.\n"
              f"# Verify with the hard limits; stopped: {result.stopped}.\n")
    (out / "tuned.toml").write_text(header + tomli_w.dumps(tuned_overrides(overrides, result.tuned)))
    files = ["tuned.toml"]
    if spec is not None:
        for name, values in (("sweep_tuned.toml", result.tuned), ("sweep_initial.toml", result.initial)):
            which = "tuned" if name == "sweep_tuned.toml" else "initial"
            (out / name).write_text(f"# The {which} gains of `fmomr tune {source}` on fresh start conditions:\n"
                                    f"#   fmomr sweep {out / name} --out {out / name.removesuffix('.toml')}\n"
                                    + tomli_w.dumps(verification_sweep(overrides, values, spec)))
            files.append(name)
    write_history(result.history, out / "history.csv")
    if len(result.paths) > 1:  # every path of the last round; history.csv is the chosen one's
        for j, history in enumerate(result.paths):
            write_history(history, out / f"history_path{j}.csv")
            files.append(f"history_path{j}.csv")
    (out / "report.json").write_text(json.dumps(result.report, indent=2))
    plot_loss(result.history, out / "loss.png",
              paths=result.paths if len(result.paths) > 1 else None, chosen=result.report.get("chosen_path"))
    return files + ["history.csv", "loss.png", "report.json"]


def write_history(history: list, path) -> None:
    """One row per step: step, loss, gradient norm, each value (a vector: one column per entry);
    with ``select_every``, ``verified_within_bound`` (empty on the steps not verified)."""
    columns = list(dict.fromkeys(c for row in history for c in row))
    first = {c: next(row[c] for row in history if c in row) for c in columns}
    with Path(path).open("w", newline="") as fh:
        writer = csv.writer(fh)
        flat_cols = []
        for c in columns:
            v = first[c]
            flat_cols += [f"{c}[{i}]" for i in range(len(v))] if isinstance(v, list) else [c]
        writer.writerow(flat_cols)
        for row in history:
            cells = []
            for c in columns:
                v = row.get(c, "")
                cells += v if isinstance(v, list) else [v]
            writer.writerow(cells)


def plot_loss(history: list, path, paths=None, chosen=None):
    """Loss and gradient norm per step; with ``paths``, every path's curves, the chosen one bold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 5), sharex=True)
    curves = list(enumerate(paths)) if paths else [(None, history)]
    for j, h in curves:
        steps = [r["step"] for r in h]
        bold = j is None or j == chosen
        label = None if j is None else f"path {j}" + (" (chosen)" if j == chosen else "")
        ax1.plot(steps, [r["loss"] for r in h], marker="." if bold else None, lw=1.5 if bold else 0.8,
                 alpha=1.0 if bold else 0.6, label=label, color=None if j is not None else "C0")
        ax2.plot(steps, [r["grad_norm"] for r in h], lw=1.5 if bold else 0.8, alpha=1.0 if bold else 0.6,
                 color="C1" if j is None else None)
    if paths:
        ax1.legend(fontsize="small")
    everything = [r for _, h in curves for r in h]
    ax1.set_ylabel("loss (smooth objective)")
    ax1.set_yscale("log" if all(r["loss"] > 0 for r in everything) else "linear")
    ax2.set_ylabel("gradient norm")
    ax2.set_yscale("log" if all(r["grad_norm"] > 0 for r in everything) else "linear")
    ax2.set_xlabel("step")
    ax1.set_title("Tuning")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


__all__ = ["Constraint", "OPTIMIZERS", "Reparam", "TuneResult", "TuneSpec", "combine_run_gradients", "constraint_for",
           "draw_batches",
           "evaluate", "load_tuning_file", "verification_sweep", "make_loss", "parse_spec", "summarize", "tune", "tuned_overrides",
           "verification_metrics", "verify_chunk", "within_all_axes", "write_outputs"]
