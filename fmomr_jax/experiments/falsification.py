"""Falsification of the predefined settling bound: search a set for its worst case.

A search file is a config file plus a ``[falsify]`` table::

    [falsify]
    budget = 2000            # closed-loop simulations of the file's horizon, per method
    methods = ["gradient", "cmaes", "sobol", "random"]
    seed = 0
    [falsify.vary]           # the searched set (fmomr_jax.experiments.search_space)
    initial.pose = { disk = 1.0, heading = [-0.5, 0.5] }

Each method minimises the robustness margin rho of :mod:`fmomr_jax.engine.margin` (rho < 0: the bound
is broken) over the set, with the same budget, counted in forward equivalents: one closed-loop
simulation of the file's horizon costs 1, one gradient evaluation costs ``gradient_cost``
(measured once per search: the time of one start's value and gradient in the compiled
gradient call over the time of one run in the compiled forward block; or the file's number).

- ``random``: uniform draws from the set (the disk uniform by area), seed stream 1.
- ``sobol``: a scrambled Sobol sequence (``scipy.stats.qmc``), mapped onto the set the same way;
  ``lhs``: a Latin hypercube, likewise.
- ``cmaes``: CMA-ES (evosax's ``CMA_ES``), one generation per compiled batch, started at the
  set's centre with step ``cmaes_sigma`` in normalised coordinates. Each sample is projected
  onto the set and evaluated there; CMA-ES is told margin(project(z)) + |z - project(z)|^2
  (the usual repair with a distance penalty), and its mean is projected after every update.
- ``gradient``: a random screen of ``screen`` x budget draws (at least one per start), then
  projected descent with optax (Adam, ``learning_rate`` in normalised coordinates) on the
  smooth margin from the ``starts`` lowest screen points, all starts vmapped in one compiled
  value-and-gradient call, each iterate projected onto the set; what the descent's whole steps
  leave of the budget goes to more draws of the screen's stream at the end. Every new iterate
  is first simulated forward with the file's model (1 run per start and step), then
  differentiated, so a violation is seen before its gradient is paid for. ``line_search =
  [0.5, 1.0]`` tries those fractions of each Adam step (one forward run each) and goes on from
  the lowest margin; the default ``[1.0]`` is the plain step. When the file has finite limits
  the gradient runs with smooth saturation (a hard clip has no gradient while active;
  ``smooth_saturation = false`` keeps the hard clip, whose gradient still flows through the
  plant).

Every evaluation records the exact margin of the file's model (hard limits); every candidate a
method reports (its lowest margin) is re-simulated in float64 with the hard limits, and the
report carries those values. The random screen, the draws of ``random`` and ``sobol`` and the
CMA-ES generations run as chunks of one width through :func:`evaluate_chunks`, whose ``map_fn``
is where a parallel executor (Dask's) plugs in: the chunks are independent.

One compiled forward function (width ``block``) and one compiled gradient function (width
``starts``) serve a whole search: values never recompile (:attr:`Evaluator.compilations`).
Given a sweep's :class:`~fmomr_jax.experiments.sweep.BlockRunner` (``falsify(..., runner=)``),
the forward points run through the sweep's program with margins instead, so a sweep and a
search of one config compile one program (:func:`~fmomr_jax.compare` runs each cell so).
"""

from __future__ import annotations

import functools
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..config import Config, check_sets_read, read_job_file, resolve
from ..engine import margin as M
from ..engine.programs import ProgramStore
from ..engine.reads import check_read
from ..errors import ConfigError
from ..fields import Field, check_table, check_value, defaults
from .falsify_records import OUTPUTS, FalsifyResult, MethodLog
from .overrides import refuse_sets, with_table_values
from .progress import progress_bar
from .search_space import SearchSpace, parse_space

METHODS = ("gradient", "cmaes", "sobol", "lhs", "random")
DEFAULT_METHODS = ("gradient", "cmaes", "sobol", "random")
_STREAMS = {"random": 1, "sobol": 2, "lhs": 3, "cmaes": 4, "gradient": 5}

FALSIFY_TABLE = {
    "budget": Field("int", low=1, low_open=False, default=1000, doc="closed-loop simulations per method"),
    "methods": Field("list", item=Field("choice", choices=METHODS), min_size=1, distinct=True,
                     default=DEFAULT_METHODS),
    "seed": Field("int", low=0, low_open=False, high=2**31, default=0),
    "vary": Field("table", default={}, doc="a table of field = set"),
    "description": Field("text", default="", doc="free text"),
    "temperature": Field("float", low=0.0, default=M.DEFAULT_TEMPERATURE, doc="tau of the smooth margin (normalised units)"),
    "block": Field("int", low=1, low_open=False, default=32, doc="lanes of the compiled forward batch"),
    "starts": Field("int", low=1, low_open=False, default=16, doc="gradient starts, vmapped together"),
    "screen": Field("float", low=0.0, high=1.0, default=0.02, doc="share of the gradient budget spent on the random screen"),
    "learning_rate": Field("float", low=0.0, default=1.5, doc="Adam's step in normalised coordinates"),
    "line_search": Field("list", item=Field("float", low=0.0), min_size=1, default=(1.0,), doc="fractions of each Adam step tried"),
    "cmaes_population": Field("int", low=2, low_open=False, default=32),
    "cmaes_sigma": Field("float", low=0.0, default=0.3, doc="CMA-ES initial step in normalised coordinates"),
    "gradient_cost": Field("float", low=0.0, words=("measure",), default="measure",
                           doc="the cost of one gradient evaluation in forward runs"),
    "smooth_saturation": Field("bool", default=True, doc="gradients with smooth limits (verdicts always hard)"),
}
"""The ``[falsify]`` table: each key's range and default (:func:`fmomr_jax.fields.check_table`)."""
_DEFAULT = defaults(FALSIFY_TABLE)


@dataclass(frozen=True)
class FalsifySpec:
    """A validated search (:func:`load_falsify`): the config, the set and the ``[falsify]`` options.

    Attributes:
      config: the search's :class:`~fmomr_jax.Config`.
      space: the searched set, a :class:`~fmomr_jax.experiments.search_space.SearchSpace`.
      budget: closed-loop simulations per method.
      methods: the methods run, of ``gradient``, ``cmaes``, ``sobol``, ``lhs``, ``random``.
      seed: the seed of every method's draws.
      temperature: tau of the smooth margin (normalised units).
      block: lanes of the compiled forward batch.
      starts: gradient starts, vmapped together.
      screen: the share of the gradient method's budget spent on its random screen.
      learning_rate: Adam's step in normalised coordinates.
      line_search: fractions of each Adam step tried.
      cmaes_population: CMA-ES's population.
      cmaes_sigma: CMA-ES's initial step in normalised coordinates.
      gradient_cost: one gradient evaluation's cost in forward runs; None: measured.
      smooth_saturation: gradients with smooth limits (verdicts always with the hard ones).
      table: the ``[falsify]`` table as written (after overrides).
      source: the search file's path, when it came from one.
    """

    config: Config
    space: SearchSpace
    budget: int = _DEFAULT["budget"]
    methods: tuple = _DEFAULT["methods"]
    seed: int = _DEFAULT["seed"]
    temperature: float = _DEFAULT["temperature"]
    block: int = _DEFAULT["block"]
    starts: int = _DEFAULT["starts"]
    screen: float = _DEFAULT["screen"]
    learning_rate: float = _DEFAULT["learning_rate"]
    line_search: tuple = _DEFAULT["line_search"]
    cmaes_population: int = _DEFAULT["cmaes_population"]
    cmaes_sigma: float = _DEFAULT["cmaes_sigma"]
    gradient_cost: float | None = None  # None: measure (the table's "measure")
    smooth_saturation: bool = _DEFAULT["smooth_saturation"]
    table: dict = field(default_factory=dict)
    source: str = ""

    def identity(self) -> dict:
        """What a resumed search must share with the interrupted one."""
        return {"config": self.config.data, "falsify": _plain(self.table), "budget": self.budget,
                "methods": list(self.methods), "seed": self.seed}


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def parse_methods(value) -> tuple:
    """``["gradient", "cmaes"]`` or ``"gradient,cmaes"`` -> a tuple of known method names."""
    items = [m.strip() for m in value.split(",")] if isinstance(value, str) else value
    return tuple(check_value("falsify.methods", items, FALSIFY_TABLE["methods"]))


def load_falsify(source, sets=(), budget=None, methods=None, seed=None) -> FalsifySpec:
    """Read and validate a search file (path or dict) before anything compiles.

    Args:
      source: a search TOML path (a config plus a ``[falsify]`` table), or its content as a dict.
      sets: ``SECTION.KEY=VALUE`` overrides of the config.
      budget: override ``falsify.budget``.
      methods: override ``falsify.methods`` (a list or ``"a,b"``).
      seed: override ``falsify.seed``.

    Returns:
      The :class:`FalsifySpec`.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    data, table = read_job_file(source, "falsify", "search file", "falsify/torque_limit.toml",
                                "budget, methods, seed and [falsify.vary]")
    name = str(source) if isinstance(source, (str, Path)) else "search"
    if not isinstance(table, dict):
        raise ConfigError(f"{name}: no [falsify] table: allowed a config file with [falsify] budget, methods, "
                          f"seed and [falsify.vary]")
    def check(table):  # methods may also be "gradient,cmaes"
        given = {**table, "methods": list(parse_methods(table["methods"]))} if "methods" in table else table
        return check_table("falsify", given, FALSIFY_TABLE)

    check(table)  # the file's table first: its own keys and values
    table = dict(table)
    for key, value in (("budget", budget), ("methods", methods), ("seed", seed)):
        if value is not None:
            table[key] = value  # as given (the search's identity keeps it so)
    checked = check(table)
    base_dir = Path(source).parent if isinstance(source, (str, Path)) else None
    cfg_data = {k: v for k, v in data.items() if k != "falsify"}
    resolved = resolve(None, cfg_data, sets, base_dir=base_dir)
    resolved["settings"]["record"] = False
    config = Config(resolved)
    check_sets_read(config, sets)  # a --set that changes nothing: one line, before compiling
    spec = FalsifySpec(
        config=config,
        space=parse_space(checked["vary"], config.data),
        budget=checked["budget"], methods=tuple(checked["methods"]), seed=checked["seed"],
        temperature=checked["temperature"], block=checked["block"], starts=checked["starts"],
        screen=checked["screen"], learning_rate=checked["learning_rate"],
        line_search=tuple(checked["line_search"]), cmaes_population=checked["cmaes_population"],
        cmaes_sigma=checked["cmaes_sigma"], smooth_saturation=checked["smooth_saturation"],
        gradient_cost=None if checked["gradient_cost"] == "measure" else checked["gradient_cost"],
        table=table,
        source=str(source) if isinstance(source, (str, Path)) else "",
    )
    params, settings = config.params, config.settings
    for entry in spec.space.entries:  # a part the config lacks, or a field the loop does not read: before compiling
        check_read(params, settings, entry.path, "falsify.vary.")
    return spec


def with_options(spec: FalsifySpec, budget=None, methods=None, seed=None) -> FalsifySpec:
    """``spec`` with ``budget``, ``methods`` and ``seed`` overridden, each checked as in a search
    file (``budget=0``: ``falsify.budget = 0 is out of range ...``): what :func:`load_falsify`'s
    arguments do to a file's. None keeps the spec's.

    Raises:
      ConfigError: a value out of its range, or an unknown method.
    """
    return with_table_values(spec, "falsify", FALSIFY_TABLE, {"budget": budget, "methods": methods, "seed": seed},
                             parse={"methods": parse_methods})


# ---------------------------------------------------------------------------------------------
# Evaluation: one compiled forward block, one compiled gradient call
# ---------------------------------------------------------------------------------------------

def _outputs(metrics, margins) -> dict:
    return {"margin": margins["margin"], "margin_axes": margins["margin_axes"],
            "smooth_margin": margins["smooth_margin"], "time_margin": margins["time_margin"],
            "settling_time": metrics["settling_time"], "predicted": metrics["predicted"],
            "within_bound": metrics["within_bound"],
            "status": metrics["status"]}


def has_limits(spec: FalsifySpec) -> bool:
    """Whether a finite limit can act (in the file, or because a limit is searched)."""
    limits = spec.config.data["limits"]
    finite = any(math.isfinite(v) for values in limits.values() for v in values)
    return finite or any(e.path.startswith("limits.") for e in spec.space.entries)


# (what, settings, space, temperature, width, devices, params layout) -> compiled; bounded
_COMPILED = ProgramStore("falsification batches")


class Evaluator:
    """The compiled functions of one search: ``forward(z)`` over a block of points and
    ``value_and_grad(z)`` over the gradient starts. Each is compiled once per process (ahead of
    time, so a wrong shape raises instead of compiling again); :attr:`compilations` counts the
    compilations this evaluator caused.

    With ``runner`` (a sweep's :class:`~fmomr_jax.experiments.sweep.BlockRunner`) the forward
    blocks run through the sweep's program with margins (``[sweep] margin = true``), in blocks
    of its width: after a sweep of the same structure in this process the search compiles
    nothing for them (:func:`~fmomr_jax.compare` runs each cell so)."""

    def __init__(self, spec: FalsifySpec, settings=None, devices=None, runner=None):
        from ..engine.devices import local_devices
        from .objectives import default_segments

        self.spec = spec
        self.runner = runner
        self.space = spec.space
        self.settings = (settings or spec.config.settings).replace(record=False)
        self.base = spec.config.params
        self.devices = tuple(devices) if devices is not None else local_devices()
        gradient_settings = self.settings.replace(checkpoint_segments=default_segments(self.settings.n_steps))
        if spec.smooth_saturation and has_limits(spec):
            gradient_settings = gradient_settings.replace(saturation="smooth")
        self.gradient_settings = gradient_settings
        #: the gradient pass runs the file's own model: its exact margin is the verdict.
        self.gradient_is_exact = gradient_settings.saturation == self.settings.saturation
        self.compilations = 0
        self.compile_s = 0.0
        self._forward: Callable | None = None
        self._gradient: Callable | None = None

    def _run(self, settings):
        from ..engine.batch import for_batch, varying_from_paths

        space, temperature = self.space, self.spec.temperature
        # The points of a block differ in the searched fields only: the components are told so
        # (Component.for_batch; a shared noise seed is then drawn once for the block).
        varying = varying_from_paths(self.base, [entry.path for entry in space.entries])

        def one(base, z):
            metrics, margins = M.run_margin(for_batch(space.apply(base, z), varying), settings, temperature)
            return _outputs(metrics, margins)

        return one

    def _compile(self, what: str, settings, width: int, fn):
        """The compiled ``fn(base, z)`` for ``width`` points, from the process-wide cache: a
        second search of the same structure (other values, another seed) compiles nothing."""
        sample = jnp.zeros((width, self.space.dim), self._dtype(settings))
        key = (what, settings, self.space, self.spec.temperature, width, self.devices,
               jax.tree_util.tree_structure(self.base),
               tuple((np.shape(x), np.asarray(x).dtype.str) for x in jax.tree_util.tree_leaves(self.base)))

        def compile_batch():
            t0 = time.perf_counter()
            program = jax.jit(fn).lower(self.base, sample).compile()
            self.compile_s += time.perf_counter() - t0
            self.compilations += 1
            return program

        return _COMPILED.get(key, compile_batch)

    def _dtype(self, settings):
        return jnp.dtype(settings.dtype)

    @property
    def width(self) -> int:
        """The points of one compiled forward call: ``spec.block``, or the runner's lanes."""
        return self.runner.lanes if self.runner is not None else self.spec.block

    def _forward_by_runner(self, z: np.ndarray) -> dict:
        """:meth:`forward` through the sweep's program: the points' fields and a noise seed per
        point (the base's, as the search's own block shares it) batched as a sweep batches them."""
        from ..params import get_field, replace

        runner = self.runner
        assert runner is not None
        n = z.shape[0]
        values = {path: np.asarray(v) for path, v in self.space.values(jnp.asarray(z, jnp.float64)).items()}
        seed = np.full(n, np.asarray(get_field(self.base, "noise.seed")), np.int32)
        params = replace(self.base, **values, **{"noise.seed": jnp.asarray(seed)})
        compilations, compile_s = runner.compilations, runner.compile_s
        metrics = runner(params, n, self.settings, margin=self.spec.temperature)
        self.compilations += runner.compilations - compilations
        self.compile_s += runner.compile_s - compile_s
        return {k: np.asarray(v) for k, v in _outputs(metrics, metrics).items()}

    def forward(self, z) -> dict:
        """Outputs for points ``Float[ndarray, "n dim"]``, run in blocks of :attr:`width` lanes
        (the last padded with copies of its last point, dropped): ``{name: ndarray (n, ...)}``."""
        from ..engine.devices import map_over_devices

        z = np.asarray(z, np.float64)
        if self.runner is not None:
            return self._forward_by_runner(z)
        width = self.spec.block
        if self._forward is None:
            one = self._run(self.settings)
            devices = self.devices

            def block(base, zs):
                return map_over_devices(jax.vmap(lambda zz: one(base, zz)), zs, 0, devices)

            self._forward = self._compile("forward", self.settings, width, block)
        parts = []
        for start in range(0, z.shape[0], width):
            index = np.minimum(np.arange(start, start + width), z.shape[0] - 1)
            out = self._forward(self.base, jnp.asarray(z[index], self._dtype(self.settings)))
            valid = min(width, z.shape[0] - start)
            parts.append({k: np.asarray(v)[:valid] for k, v in out.items()})
        return {k: np.concatenate([p[k] for p in parts]) for k in OUTPUTS}

    def value_and_grad(self, z):
        """``(outputs, gradient of each start's smooth margin)`` for ``Float[ndarray, "starts dim"]``.

        The starts are independent: the gradient of their sum is each one's own gradient. A
        non-finite gradient entry (a failed run's frozen lane) is set to 0: that start stays.
        """
        from ..engine.devices import map_over_devices

        z = np.asarray(z, np.float64)
        if self._gradient is None:
            one = self._run(self.gradient_settings)
            devices = self.devices

            def total(zs, base):
                out = map_over_devices(jax.vmap(lambda zz: one(base, zz)), zs, 0, devices)
                return jnp.sum(out["smooth_margin"]), out

            def call(base, zs):
                (_, out), grads = jax.value_and_grad(total, has_aux=True)(zs, base)
                return out, jnp.where(jnp.isfinite(grads), grads, jnp.zeros_like(grads))

            self._gradient = self._compile("gradient", self.gradient_settings, self.spec.starts, call)
        out, grads = self._gradient(self.base, jnp.asarray(z, self._dtype(self.gradient_settings)))
        return {k: np.asarray(v) for k, v in out.items()}, np.asarray(grads, np.float64)

    def measure_gradient_cost(self, repeats: int = 5) -> float:
        """Seconds of one start's value and gradient over seconds of one forward run, each in
        its compiled batch: after compiling, ``repeats`` timed calls of each, interleaved (so
        that other work on the machine slows both alike), the fastest of each kept."""
        rng = np.random.default_rng(0)
        zf = self.space.from_unit(rng.random((self.width, self.space.dim)))  # one compiled forward call
        zg = self.space.from_unit(rng.random((self.spec.starts, self.space.dim)))
        self.forward(zf)
        self.value_and_grad(zg)
        forward_s: list[float] = []
        gradient_s: list[float] = []
        for _ in range(repeats):
            for fn, times in ((lambda: self.forward(zf), forward_s), (lambda: self.value_and_grad(zg), gradient_s)):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
        return (min(gradient_s) / self.spec.starts) / (min(forward_s) / self.width)


def evaluate_chunks(evaluate: Callable, chunks: list, map_fn: Callable = map) -> list:
    """``[evaluate(chunk) for chunk in chunks]`` through ``map_fn``: the chunks (point arrays)
    are independent, so any executor's map (Dask's: :func:`executor_map`) can take
    the place of ``map``."""
    return list(map_fn(evaluate, chunks))


_PROCESS_EVALUATORS: dict = {}  # search structure -> this process's Evaluator (a Dask worker's, kept)


def forward_chunk(spec: FalsifySpec, piece: tuple, block: int | None = None):
    """One executor task: ``piece = (index, z)`` -> ``(index, Evaluator.forward(z))``, in the
    process that runs it. A worker keeps one :class:`Evaluator` per search, so it compiles the
    forward block once whatever the number of chunks it is given. ``block``: evaluate through
    the worker's sweep program of that block (:func:`~fmomr_jax.experiments.sweep.process_runner`,
    with margins), as the search's own process does with ``falsify(..., runner=)``."""
    import hashlib
    import pickle

    from .sweep import process_runner

    key = hashlib.sha256(pickle.dumps((spec.config.data, spec.space, spec.temperature, spec.block, block))).hexdigest()
    if key not in _PROCESS_EVALUATORS:
        _PROCESS_EVALUATORS[key] = Evaluator(spec, runner=process_runner(block) if block is not None else None)
    index, z = piece
    return index, _PROCESS_EVALUATORS[key].forward(z)


def executor_map(executor, spec: FalsifySpec, block: int | None = None) -> Callable:
    """The ``map_fn`` :func:`falsify` uses with a remote ``executor``: it runs each chunk of points as one
    :func:`forward_chunk` task of ``executor`` (:mod:`fmomr_jax.experiments.executor`), results in chunk
    order: the random screen and the random, Sobol and Latin-hypercube draws. CMA-ES
    generations and descent steps depend on the step before and stay in this process.
    ``block``: the workers evaluate through their sweep program of that block (:func:`forward_chunk`)."""
    import functools

    def map_fn(evaluate, chunks):
        del evaluate  # the worker's own Evaluator of the same search computes it
        pieces = list(enumerate(chunks))
        task = functools.partial(forward_chunk, spec, block=block)
        results = dict(out for _, out in executor.map_unordered(task, pieces, label="falsify_points"))
        return [results[i] for i in range(len(pieces))]

    return map_fn


# ---------------------------------------------------------------------------------------------
# The methods
# ---------------------------------------------------------------------------------------------


def _key(spec: FalsifySpec, method: str) -> int:
    return int(np.random.SeedSequence([spec.seed, _STREAMS[method]]).generate_state(1)[0])


def _draw_uniform(spec: FalsifySpec, n: int, method: str, offset: int = 0) -> np.ndarray:
    """n points uniform over the set from the method's own stream (points ``offset..``)."""
    rng = np.random.default_rng([spec.seed, _STREAMS[method]])
    u = rng.random((offset + n, spec.space.dim))[offset:]
    return spec.space.from_unit(u)


def _chunks(z: np.ndarray, width: int) -> list:
    return [z[i:i + width] for i in range(0, z.shape[0], width)]


def _sample_method(spec, evaluator, method, log, progress, map_fn):
    n = spec.budget
    if method == "random":
        z = _draw_uniform(spec, n, "random")
    else:
        import warnings

        from scipy.stats import qmc

        d = spec.space.dim
        engine = qmc.Sobol(d, scramble=True, seed=_key(spec, method)) if method == "sobol" else \
            qmc.LatinHypercube(d, seed=_key(spec, method))
        with warnings.catch_warnings():  # Sobol's balance wants a power of 2; the budget decides n
            warnings.simplefilter("ignore", UserWarning)
            z = spec.space.from_unit(engine.random(n))
    width = evaluator.width
    for i, (chunk, out) in enumerate(zip(_chunks(z, width), evaluate_chunks(evaluator.forward, _chunks(z, width), map_fn))):
        log.add(chunk, out, 1.0, i)
        progress(chunk.shape[0])


def cmaes_fitness(margin, z, projected) -> np.ndarray:
    """CMA-ES's fitness of a population ``z`` (``Float[ndarray, "n dim"]``): the margin at its
    projection onto the set plus the squared distance to it, the usual repair of a box-bounded
    search. It is never below the margin and equals it inside the set."""
    return np.asarray(margin) + np.sum((np.asarray(z) - np.asarray(projected)) ** 2, axis=1)


@functools.lru_cache(maxsize=16)
def cmaes_strategy(population: int, dim: int):
    """evosax's ``CMA_ES`` for ``population`` x ``dim``, one instance per shape and process.

    Its ``ask`` and ``tell`` are jitted with the instance static: a new instance per search
    compiled them again (3.5 s a search on 2 cores, measured), one per shape compiles them
    once. The instance holds no search state (that is the ``state`` it returns), so sharing it
    changes no number.

    Args:
      population: CMA-ES's population size.
      dim: the dimension of the searched set's coordinates.

    Returns:
      The ``evosax.algorithms.CMA_ES`` instance.
    """
    from evosax.algorithms import CMA_ES

    with jax.numpy_dtype_promotion("standard"):  # evosax mixes bools and floats
        return CMA_ES(population_size=population, solution=jnp.zeros(dim))


def _cmaes(spec, evaluator, log, progress):
    space, lam = spec.space, spec.cmaes_population
    generations = spec.budget // lam
    rest = spec.budget - generations * lam
    key = jax.random.key(_key(spec, "cmaes"))
    with jax.numpy_dtype_promotion("standard"):  # evosax mixes bools and floats
        es = cmaes_strategy(lam, space.dim)
        params = es.default_params.replace(std_init=spec.cmaes_sigma)
        key, k0 = jax.random.split(key)
        state = es.init(k0, jnp.asarray(space.centre()), params)
        for g in range(generations):
            key, k_ask, k_tell = jax.random.split(key, 3)
            population, state = es.ask(k_ask, state, params)
            z = np.asarray(population, np.float64)
            projected = space.project(z)
            out = evaluator.forward(projected)
            log.add(projected, out, 1.0, g)
            progress(lam)
            fitness = cmaes_fitness(out["margin"], z, projected)
            state, _ = es.tell(k_tell, population, jnp.asarray(fitness), state, params)
            state = state.replace(mean=jnp.asarray(space.project(np.asarray(state.mean))))
        if rest:  # the budget's remainder: samples of the last distribution
            key, k_ask = jax.random.split(key)
            population, _ = es.ask(k_ask, state, params)
            projected = space.project(np.asarray(population, np.float64)[:rest])
            log.add(projected, evaluator.forward(projected), 1.0, generations)
            progress(rest)


def _gradient(spec, evaluator, log, progress, map_fn, gradient_cost):
    import optax

    space, K = spec.space, spec.starts
    # Budget: the screen takes its share (at least one point per start), the descent whole steps
    # of K starts, and more draws of the screen's stream the remainder, after the descent (so the
    # method spends its budget to within one simulation, and the descent starts early).
    # Each descent step: the gradient at the current iterates, then forward runs of the new
    # iterates with the verdict's model (one per line-search fraction of Adam's step), logged
    # before the next gradient is paid for: a violation found by a step costs its forward runs,
    # not another gradient. Each start goes on from its lowest margin.
    step_cost = gradient_cost + len(spec.line_search)
    n_screen = min(spec.budget, max(K, int(round(spec.screen * spec.budget))))
    steps = int((spec.budget - n_screen) // (K * step_cost))
    n_rest = int(math.floor(spec.budget - n_screen - steps * K * step_cost + 1e-9))

    def draws(n, offset):  # n points of the screen's stream; negative steps label its chunks
        z = _draw_uniform(spec, n, "gradient", offset)
        width = evaluator.width
        outs = evaluate_chunks(evaluator.forward, _chunks(z, width), map_fn)
        first = -1 - math.ceil(offset / width)  # after the chunks of the points before offset
        for i, (chunk, out) in enumerate(zip(_chunks(z, width), outs)):
            log.add(chunk, out, 1.0, first - i)
            progress(chunk.shape[0])
        return z, outs

    z, outs = draws(n_screen, 0)
    screen_margin = np.concatenate([o["margin"] for o in outs])
    order = np.argsort(screen_margin, kind="stable")[:K]
    if order.size < K:  # a budget below the starts: repeat the best points (never evaluated twice)
        order = np.resize(order, K)
    zs = z[order]  # already evaluated by the screen
    optimizer = optax.adam(spec.learning_rate)
    params = jnp.asarray(zs)
    state = optimizer.init(params)
    for step in range(1, steps + 1):
        _, grads = evaluator.value_and_grad(np.asarray(params))
        log.charge(K * gradient_cost)
        progress(K * gradient_cost)
        with jax.numpy_dtype_promotion("standard"):
            updates, state = optimizer.update(jnp.asarray(grads), state, params)
        tries, margins = [], []
        for fraction in spec.line_search:
            z_try = space.project(np.asarray(params) + fraction * np.asarray(updates))
            out = evaluator.forward(z_try)
            log.add(z_try, out, 1.0, step)
            progress(K)
            tries.append(z_try)
            margins.append(out["margin"])  # finite: a failed run gets the most negative margin
        lowest = np.argmin(margins, axis=0)  # the first fraction on a tie
        params = jnp.asarray(np.stack(tries)[lowest, np.arange(K)])
    if n_rest:
        draws(n_rest, n_screen)


def run_method(spec: FalsifySpec, evaluator: Evaluator, method: str, gradient_cost: float = 1.0,
               progress: Callable = lambda n: None, map_fn: Callable = map) -> MethodLog:
    """One method at the spec's budget: its :class:`MethodLog`."""
    log = MethodLog(method)
    if method in ("random", "sobol", "lhs"):
        _sample_method(spec, evaluator, method, log, progress, map_fn)
    elif method == "cmaes":
        _cmaes(spec, evaluator, log, progress)
    elif method == "gradient":
        _gradient(spec, evaluator, log, progress, map_fn, gradient_cost)
    else:  # pragma: no cover - parse_methods rejects others
        raise AssertionError(method)
    return log


# ---------------------------------------------------------------------------------------------
# The search
# ---------------------------------------------------------------------------------------------


def exact_settings(spec: FalsifySpec):
    """The file's settings in float64 with the hard limits: the model of every verdict."""
    return spec.config.settings.replace(dtype="float64", saturation="hard", record=False, checkpoint_segments=0)


def verify(spec: FalsifySpec, z) -> dict:
    """Re-simulate points ``Float[ndarray, "n dim"]`` in float64 with the hard limits: the exact
    margin and the hard metrics (``{name: ndarray (n, ...)}``, as :meth:`Evaluator.forward`).
    When the file's model is already that, this is the search's own compiled block."""
    return Evaluator(spec, settings=exact_settings(spec)).forward(z)


def falsify(source, *, budget=None, methods=None, seed=None, sets=(), out=None, resume=False, progress=True,
            executor=None, log=None, plots=True, runner=None) -> FalsifyResult:
    """Search the set of a search file for the worst case of the predefined settling bound.

    Args:
      source: a search file (TOML path), its content as a dict, or a :class:`FalsifySpec`.
      budget: override ``falsify.budget`` (a file's or a spec's), closed-loop simulations per method.
      methods: override ``falsify.methods``: a list or ``"a,b"`` of ``gradient``, ``cmaes``,
        ``sobol``, ``lhs``, ``random``.
      seed: override ``falsify.seed``.
      sets: ``SECTION.KEY=VALUE`` overrides of a file's config; refused with a
        :class:`FalsifySpec` (its config is resolved: give them to :func:`load_falsify`).
      out: write ``evaluations.parquet``, ``report.json``, ``search.json``, ``worst.toml``,
        ``budget.png``, ``worst_trajectory.png`` and ``worst_errors.png`` here.
      resume: in ``out``, reuse the methods an interrupted search finished (refused without ``out``).
      progress: a progress bar on stderr (budget spent, all methods together).
      executor: where the independent chunks of points run (:mod:`fmomr_jax.experiments.executor`,
        as for :func:`~fmomr_jax.sweep` and :func:`~fmomr_jax.tune`): None or a local executor, this
        process; another (Dask), one task per chunk (:func:`executor_map`). CMA-ES generations
        and descent steps depend on the step before and stay in this process.
      log: a function taking one line of text (default: print to stderr).
      plots: write the PNG figures with ``out``.
      runner: run the forward blocks (and the check of the reported candidates) through this
        :class:`~fmomr_jax.experiments.sweep.BlockRunner`'s program with margins, in blocks of its
        width (:class:`Evaluator`): a search after a sweep of the same config and set with
        ``[sweep] margin = true``, in this process, compiles nothing for them. A remote
        ``executor``'s workers run their points through their own sweep program of the same
        block; the gradient method keeps its own compiled call.

    Returns:
      :class:`FalsifyResult`.

    Raises:
      ConfigError: a bad search file or argument (one that would change nothing, above),
        before anything compiles.
    """
    from . import falsify_report as R

    log = log or (lambda line: print(line, file=sys.stderr))
    map_fn: Callable = map
    if isinstance(source, FalsifySpec):
        refuse_sets(sets, source, "load_falsify")
        spec = with_options(source, budget=budget, methods=methods, seed=seed)
    else:
        spec = load_falsify(source, sets, budget, methods, seed)
    if resume and out is None:
        raise ConfigError("resume = True needs out: allowed the directory of the interrupted search")
    if executor is not None and getattr(executor, "name", "local") != "local":
        map_fn = executor_map(executor, spec, block=runner.block if runner is not None else None)
    store = R.Store(out, spec.identity(), resume) if out is not None else None
    evaluator = Evaluator(spec, runner=runner)
    t0 = time.perf_counter()
    logs: dict[str, MethodLog] = {}
    timings: dict[str, float] = {}
    gradient_cost = spec.gradient_cost
    measured = None
    if "gradient" in spec.methods and gradient_cost is None:
        stored = store.load_cost() if store is not None else None
        gradient_cost = measured = stored if stored is not None else evaluator.measure_gradient_cost()
        if store is not None:
            store.save_cost(measured)
    bar = progress_bar(spec.budget * len(spec.methods), desc="falsify", unit="sim", enabled=progress)
    spent = {"done": 0.0, "shown": 0}

    def advance(n):
        """The bar in whole simulations (a gradient step charges a fraction of one)."""
        spent["done"] += n
        step = int(spent["done"] + 1e-9) - spent["shown"]
        if step:
            bar.update(step)
            spent["shown"] += step

    try:
        for method in spec.methods:
            done = store.load_method(method, spec.space) if store is not None else None
            if done is not None:
                logs[method] = done
                advance(done.spent)
                log(f"{method}: resumed from {out}")
                continue
            started = time.perf_counter()
            logs[method] = run_method(spec, evaluator, method, gradient_cost or 1.0, advance, map_fn)
            timings[method] = time.perf_counter() - started
            if store is not None:
                store.save_method(logs[method], spec.space)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    # The reported candidates in float64 with the hard limits: the search's own compiled block
    # when that is already the file's model, else one more compilation.
    checker = Evaluator(spec, settings=exact_settings(spec), runner=runner)
    result = R.assemble(spec, logs, checker.forward, gradient_cost, measured, evaluator, timings, wall)
    result.search["compilations"] += checker.compilations
    result.search["compile_s"] += checker.compile_s
    if store is not None:
        R.write_outputs(result, spec, store, plots=plots)
        result.out = Path(out)
    return result


__all__ = ["DEFAULT_METHODS", "cmaes_fitness", "Evaluator", "FalsifyResult", "FalsifySpec", "METHODS", "MethodLog", "evaluate_chunks",
           "falsify", "load_falsify", "parse_methods", "run_method", "verify", "with_options"]

