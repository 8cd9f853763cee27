"""The ``[tune]`` table of a tuning file: its keys (:data:`TUNE_TABLE`), the validated
:class:`TuneSpec`, and :func:`load_tuning_file` (the config part, the spec, the overrides that
``tuned.toml`` is written from)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..config import Config, fold_alias, fold_settings_aliases, load_config, read_toml
from ..errors import ConfigError
from ..fields import Field, check_table, defaults
from . import distributions as D
from . import objectives

OPTIMIZERS = ("adam", "adamw", "adabelief", "nadam", "radam", "rmsprop", "sgd", "lion", "yogi", "lamb")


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
    "confidence": Field("float", low=0.0, high=1.0, default=0.95,
                        doc="the confidence of the bound on the fresh runs' violation probability"),
}


"""The ``[tune]`` table: each key's range and default (:func:`fmomr_jax.fields.check_table`)."""


_DEFAULT = defaults(TUNE_TABLE)


@dataclass(frozen=True)
class TuneSpec:
    """What to tune and how: the ``[tune]`` table of a tuning file.

    Attributes:
      fields: traced config paths to tune (``outer.T_y``, ...).
      bounds: ``{path: (low, high)}``, narrowing each field's allowed range.
      steps: optimiser steps at most.
      patience: early stopping after ``patience`` steps without a relative improvement of the
        best loss by ``min_improvement``.
      min_improvement: the relative improvement that counts, for ``patience``.
      optimizer: an optax optimiser by name (``"adam"`` ...).
      learning_rate: its learning rate, in the unconstrained variables.
      clip_norm: the global gradient-norm clip.
      run_clip_norm: clip each run's gradient to this norm before combining (inf: exact gradient).
      truncate: truncated backpropagation, the gradient through the loop state cut at each
        checkpoint segment's start (``objectives.rollout``); biased, but bounded in chaotic runs.
      smooth_saturation: train with L tanh(x/L) limits (verification always uses hard ones).
      checkpoint_segments: segments of the checkpointed scan (0: the divisor nearest sqrt(N)).
      train_runs: the training batch's size, drawn from ``vary`` (sweep distributions).
      held_out_runs: the held-out batch's size, drawn from ``vary`` with the next run ids.
      seed: the seed of both draws.
      vary: the ``[tune.vary]`` table, in the sweep's ``[sweep.vary]`` format.
      objective: :class:`~fmomr_jax.experiments.objectives.Objective`.
      restarts: optimiser paths per round; path 0 starts at the file's gains, path j > 0 at
        them perturbed by ``restart_spread`` (standard deviation in the unconstrained variable
        of each field, about a relative spread for a positive field) with its own draw. Each
        path has its own optax state; the winner is the best on the held-out runs with the
        hard limits (share within the bound, then the lower mean IAE), not on the training loss.
      restart_spread: the perturbation of the paths j > 0 (above).
      rounds: counterexample rounds. After a round, ``round_runs`` fresh draws of ``vary`` (run
        ids beyond every earlier batch) verify the winner with the hard limits; if a share
        ``target`` of them holds the bound, stop; else the violators join the training batch and
        the next round starts from the winner's gains. ``rounds = 1``: none.
      round_runs: the fresh draws of each round's verification.
      target: the share of them that ends the rounds.
      select_every: 0: a path hands back its lowest-loss point. K >= 1: every K steps, and at
        its lowest-loss point, the path's gains are verified on the held-out runs with the hard
        limits, and the path hands back the verified point that holds the bound in the largest
        share (ties: the lower loss, then the earlier step). The loss is a smooth surrogate of
        the bound, and a descent that lowers it can lose runs; this is early stopping on the
        held-out runs.
      confidence: the confidence of the Clopper-Pearson bound on the violation probability each
        round states from its fresh runs (docs/tuning.md, "Which bound to quote").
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
    confidence: float = _DEFAULT["confidence"]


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

    Args:
      path: the tuning TOML path, or its content as a dict.
      sets: ``SECTION.KEY=VALUE`` overrides of its config.

    Returns:
      ``(config, spec, overrides)``: the validated :class:`~fmomr_jax.Config`, the
      :class:`TuneSpec`, and the file's config part (what ``tuned.toml`` is written from).

    Raises:
      ConfigError: a bad file or value, one line, before anything compiles.
    """
    is_path = isinstance(path, (str, Path))
    data = read_toml(path) if is_path else dict(path)
    table = data.get("tune")
    if not isinstance(table, dict):
        name = path if is_path else "tuning"
        raise ConfigError(f"{name}: [tune] is missing: allowed a tuning file with a [tune] table (fields = [...])")
    cfg = load_config(None, data, sets, extra_sections=("tune",), base_dir=Path(path).parent if is_path else None)
    spec = parse_spec(table)
    overrides = fold_settings_aliases(fold_alias({k: v for k, v in data.items() if k != "tune"}))  # one name each
    if "components" in overrides:
        # The resolved table: its search path is absolute, so the files written elsewhere
        # (tuned.toml, the verification sweeps) still find a component next to this file.
        overrides["components"] = cfg.data["components"]
    return cfg, spec, overrides


__all__ = ["OPTIMIZERS", "TUNE_TABLE", "TuneSpec", "load_tuning_file", "parse_spec"]
