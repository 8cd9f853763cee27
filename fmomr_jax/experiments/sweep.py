"""Monte Carlo sweeps: thousands of closed loops in vmapped, sharded chunks, resumable.

A sweep file is a config file (``preset``, ``[settings]``, ``[controller]``, ... as for
``fmomr simulate``) plus a ``[sweep]`` table::

    preset = "nominal"
    [settings]
    t_final = 10.0
    [sweep]
    runs = 10000     # run ids 0 .. runs - 1
    seed = 0         # every sampled value and noise seed derives from (seed, run id)
    chunk = 1024     # runs per chunk file (the unit of writing and resuming)
    block = 256      # lanes per device in one compiled call (see Determinism)
    [sweep.vary]
    initial.pose = { disk = 2.0, heading = [-1.5707963, 1.5707963] }

(distributions: :mod:`fmomr_jax.experiments.distributions`).

**Plan.** Static fields (``settings.*``, choice/grid only) split the runs into groups, one
compiled function each; each group's run ids, ascending, are cut into chunks of ``chunk`` runs.
A chunk runs as blocks of ``block x devices`` lanes (the last one padded with copies of a real
run, dropped afterwards); metrics are folded in the scan carry, no time series are kept.

**Determinism.** A run's inputs depend on (seed, run id) only. Its outputs are bitwise
reproducible because every run always executes as one lane of a compiled batch of exactly
``block`` lanes per device: XLA's CPU code differs in the last bit between batch widths (measured:
the same 7 runs as a batch of 7 and inside a batch of 40 differed by up to 5.6e-17 in
``floor_peak``), not between lanes of one width (docs/sweeps.md). Changing ``block`` may change the last bits; chunk size and device
count do not.

**Devices.** The batch axis is sharded over all local devices with a 1-D ``jax.sharding.Mesh``;
on a CPU, ``import fmomr_jax`` makes one device per core (:mod:`fmomr_jax.engine.devices`;
``JAX_NUM_CPU_DEVICES=N`` chooses another count). Several processes (``jax.distributed`` or a job array) share a sweep directory on a common
filesystem: process p of P computes the chunks k with k mod P == p; process 0 merges once
every chunk is there (after a barrier under ``jax.distributed``; else rerun with ``--resume``).

**Executors.** By default this process computes every chunk. With a Dask executor
(:mod:`fmomr_jax.experiments.executor`, ``--executor dask``) each chunk is one task, :func:`chunk_task`:
a worker computes it, writes it through the same store (so the directory must be one the
workers can reach) and returns a few numbers; this process merges as before. A worker keeps
its compiled functions between tasks (one compilation per static group and worker).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, merge, read_job_file, resolve, validate
from ..engine.metrics import metric_columns
from ..engine.programs import ProgramStore
from ..errors import ConfigError
from ..fields import Field, check_table
from . import distributions as D
from .overrides import refuse_sets, with_table_values
from .progress import progress_bar

SWEEP_TABLE = {
    "runs": Field("int", low=1, low_open=False, high=2**32, default=1000, doc="number of runs"),
    "seed": Field("int", low=0, low_open=False, high=2**31, default=0),
    "chunk": Field("int", low=1, low_open=False, default=1024, doc="runs per chunk file"),
    "block": Field("int", low=1, low_open=False, default=256, doc="lanes per device per compiled call"),
    "vary": Field("table", default={}, doc="a table of field = distribution"),
    "description": Field("text", default="", doc="free text"),
    "confidence": Field("float", low=0.0, high=1.0, default=0.95,
                        doc="the confidence of the bound on the violation probability (Clopper-Pearson)"),
    "margin": Field("bool", default=False,
                    doc="add each run's robustness margin to the results (margin, margin_axes.*, time_margin.*)"),
}
"""The ``[sweep]`` table: each key's range and default (:func:`fmomr_jax.fields.check_table`)."""
SIZES = ("runs", "seed", "chunk", "block")


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep (:func:`load_sweep`): the base config, the distributions and the sweep's sizes."""

    config: Config
    """The fixed config every run starts from (the file's, with its overrides)."""
    distributions: tuple
    """The ``[sweep.vary]`` distributions, one per varied path."""
    runs: int
    """Closed loops in all."""
    seed: int
    """The seed every draw depends on (not the chunks or the devices)."""
    chunk: int
    """Runs per chunk file."""
    block: int
    """Runs per compiled batch within a chunk."""
    table: dict = field(default_factory=dict)
    """The ``[sweep]`` table as written (after overrides)."""
    source: str = ""
    """The sweep file's path, when it came from one."""
    margin: bool = False
    """Whether each run's robustness margins join its metrics (:mod:`fmomr_jax.engine.margin`)."""

    @property
    def static(self):
        """The distributions of static choices (a controller, a plant): runs are grouped by them."""
        return [d for d in self.distributions if d.static]

    @property
    def traced(self):
        """The distributions of traced values: vmapped within a group."""
        return [d for d in self.distributions if not d.static]

    def identity(self) -> dict:
        """What a resumed sweep must share with the interrupted one."""
        identity = {"config": self.config.data, "vary": {d.path: d.spec for d in self.distributions},
                    "runs": self.runs, "seed": self.seed, "chunk": self.chunk, "block": self.block}
        return {**identity, "margin": True} if self.margin else identity


def load_sweep(sweep_file, sets=(), runs=None, chunk=None, seed=None, preset=None) -> SweepSpec:
    """Read and validate a sweep file (path or dict) before anything compiles.

    Args:
      sweep_file: a sweep TOML path (a config plus a ``[sweep]`` table), or its content as a dict.
      sets: ``--set SECTION.KEY=VALUE`` overrides of the fixed config.
      runs: override ``sweep.runs``.
      chunk: override ``sweep.chunk``.
      seed: override ``sweep.seed``.
      preset: the base preset, in place of the file's ``preset``.

    Returns:
      The :class:`SweepSpec`.

    Raises:
      ConfigError: one line naming the field, the value and the allowed range.
    """
    data, table = read_job_file(sweep_file, "sweep", "sweep file", "sweeps/settling_bound.toml",
                                "runs, seed, chunk and [sweep.vary]")
    check_table("sweep", table, SWEEP_TABLE)  # the file's table first: its own keys and values
    table = {**{k: SWEEP_TABLE[k].default for k in SIZES}, **table}  # as written, with the sizes' defaults
    for name, value in (("runs", runs), ("chunk", chunk), ("seed", seed)):
        if value is not None:
            table[name] = value
    checked = check_table("sweep", table, SWEEP_TABLE)
    data = {k: v for k, v in data.items() if k != "sweep"}
    base_dir = Path(sweep_file).parent if isinstance(sweep_file, (str, Path)) else None
    resolved = resolve(preset, data, sets, base_dir=base_dir)
    resolved["settings"]["record"] = False  # sweeps keep metrics only
    config = Config(resolved)
    dists = tuple(D.parse_vary(checked["vary"], config.data))
    spec = SweepSpec(config, dists, checked["runs"], checked["seed"], checked["chunk"], checked["block"],
                     {k: v for k, v in table.items()}, str(sweep_file) if isinstance(sweep_file, (str, Path)) else "",
                     margin=checked["margin"])
    _check_corners(spec, sets)
    return spec


def with_sizes(spec: SweepSpec, runs=None, chunk=None, seed=None) -> SweepSpec:
    """``spec`` with some of its sizes overridden, each checked as in a sweep file
    (``runs=0``: ``sweep.runs = 0 is out of range ...``): what :func:`load_sweep`'s ``runs``,
    ``chunk`` and ``seed`` do to a file's. None keeps the spec's.

    Raises:
      ConfigError: a value out of its range.
    """
    return with_table_values(spec, "sweep", SWEEP_TABLE, {"runs": runs, "chunk": chunk, "seed": seed})


def _static_combinations(spec: SweepSpec):
    """Every combination of the static values (a superset of the groups a plan can have)."""
    import itertools

    paths = [d.path for d in spec.static]
    return [dict(zip(paths, values)) for values in itertools.product(*[d.values for d in spec.static])]


def _section_set(cfg: dict, path: str, value) -> dict:
    section, key = path.split(".")
    return merge(cfg, {section: {key: value}})


def _check_corners(spec: SweepSpec, sets=()):
    """Validate the config at each static value x each end of every traced range (dt < T, ...);
    refuse a traced entry, or a ``--set``, that no group's loop reads."""
    from ..config import schema_for, traced_set_paths
    from ..engine.reads import check_read
    from .sweep_summary import bound_labels

    unread_sets: dict[str, ConfigError] = {}
    read_sets: set[str] = set()
    set_paths = traced_set_paths(sets, schema_for(spec.config.data))
    for combo in _static_combinations(spec):
        base = _group_data(spec, combo)
        try:
            validate(base)
        except ConfigError as err:
            raise ConfigError(f"sweep.vary {combo}: {err}") from None
        params, settings = group_params(spec, combo), group_settings(spec, combo)
        bound_labels(params.outer)  # the verdict names the bounds so: a law's bad labels, before compiling
        for d in spec.traced:
            # A gain of a part it lacks (outer.kp_x under ptc), or one the loop does not read.
            check_read(params, settings, d.path, "sweep.vary.")
            ends = {"uniform": d.args, "log_uniform": d.args, "normal": d.within or (), "choice": d.values,
                    "grid": d.values}.get(d.kind, ())
            for value in ends:
                try:
                    validate(_section_set(base, d.path, value))
                except ConfigError as err:
                    raise ConfigError(f"sweep.vary.{d.path} = {value}: {err}") from None
        for path in set_paths:  # a --set may serve some groups only (the gains of one controller)
            try:
                check_read(params, settings, path, "--set ")
                read_sets.add(path)
            except ConfigError as err:
                unread_sets.setdefault(path, err)
    for path in set_paths:
        if path not in read_sets:
            raise unread_sets[path]


# ---------------------------------------------------------------------------------------------
# Plan
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Chunk:
    index: int
    group: int
    run_ids: np.ndarray = dataclasses.field(compare=False)


def plan(spec: SweepSpec):
    """(groups: list of static-value dicts, chunks: list of :class:`Chunk`), deterministic."""
    ids = np.arange(spec.runs, dtype=np.int64)
    if spec.static:
        # Every grid takes part in the cartesian product, static or not: sample them together.
        values = D.sample([d for d in spec.distributions if d.static or d.kind == "grid"], spec.runs, spec.seed)
        keys = list(zip(*[values[d.path] for d in spec.static]))
        order: dict[tuple, int] = {}
        group_of = np.array([order.setdefault(k, len(order)) for k in keys], np.int64)
        groups = [dict(zip([d.path for d in spec.static], k)) for k in order]
    else:
        group_of = np.zeros(spec.runs, np.int64)
        groups = [{}]
    chunks: list[Chunk] = []
    for g in range(len(groups)):
        members = ids[group_of == g]
        for start in range(0, members.size, spec.chunk):
            chunks.append(Chunk(len(chunks), g, members[start:start + spec.chunk]))
    return groups, chunks


def _group_data(spec: SweepSpec, combo: dict) -> dict:
    """The file's config with a group's static values set."""
    data = spec.config.data
    for path, value in combo.items():
        data = _section_set(data, path, value)
    return data


def group_settings(spec: SweepSpec, combo: dict):
    from ..config import build_settings

    return build_settings(validate(_group_data(spec, combo)))


def group_params(spec: SweepSpec, combo: dict):
    """The base params of a group: the file's, or, when the group chooses other components
    (``components.controller``, ``components.estimator``, ...) or a static option of one
    (``plant.uncertainty``), the ones made of them."""
    from ..config import build_params

    if all(path.startswith("settings.") for path in combo):
        return spec.config.params
    return build_params(validate(_group_data(spec, combo)))


# ---------------------------------------------------------------------------------------------
# Running a chunk
# ---------------------------------------------------------------------------------------------


# (settings, batched fields, lanes, devices) -> compiled; shared by sweeps in a process, bounded
_COMPILED = ProgramStore("sweep blocks")


class BlockRunner:
    """Runs batched params in fixed-width blocks, sharded over the local devices.

    Every call of the compiled function sees ``block x devices`` lanes, each device ``block``
    (bitwise reproducibility, see the module docstring). One compilation per settings.
    """

    def __init__(self, block: int, devices=None):
        import jax
        from jax.sharding import NamedSharding, PartitionSpec

        from ..engine.devices import batch_mesh

        self.devices = list(devices) if devices is not None else jax.local_devices()
        self.block = block
        self.lanes = block * len(self.devices)
        mesh = batch_mesh(self.devices)
        self.sharded = NamedSharding(mesh, PartitionSpec("batch"))
        self.replicated = NamedSharding(mesh, PartitionSpec())
        self.compile_s = 0.0
        self.compilations = 0

    def _place(self, params, axes, index):
        import jax

        def put(leaf, axis):
            if leaf is None:  # an absent component: nothing to place
                return None
            leaf = np.asarray(leaf)
            if axis == 0:
                return jax.device_put(leaf[index], self.sharded)
            return jax.device_put(leaf, self.replicated)

        return jax.tree_util.tree_map(put, params, axes, is_leaf=lambda x: x is None)

    def _compile(self, simulate_batch_keyed, placed, settings, key, margin):
        """One block's program, timed and counted (a second sweep of the same structure reuses it)."""
        t0 = time.perf_counter()
        program = simulate_batch_keyed.lower(placed, settings, key, tuple(self.devices), margin).compile()
        self.compile_s += time.perf_counter() - t0
        self.compilations += 1
        return program

    def _program(self, placed, settings, key, margin):
        """The compiled block of this structure: from the process's store, or compiled now."""
        from ..engine.batch import simulate_batch_keyed

        cache_key = (settings, key, self.lanes, tuple(self.devices), margin)
        compile_block = functools.partial(self._compile, simulate_batch_keyed, placed, settings, key, margin)
        return _COMPILED.get(cache_key, compile_block)

    def __call__(self, params, n: int, settings, on_block=None, margin=None) -> dict[str, np.ndarray]:
        """Metrics of the ``n`` runs of batched ``params`` (padded to whole blocks with the last
        run; the padding dropped); ``margin``: the smooth margin's temperature, to add each run's
        robustness margins (:func:`~fmomr_jax.engine.batch.simulate_batch_keyed`); None: none."""
        import jax

        from ..engine.batch import AxesKey, batch_axes
        from ..validation import check_params

        check_params(params, settings)  # the door of every job's blocks: concrete values in range
        axes = batch_axes(params)
        key = AxesKey.of(axes)
        parts = []
        for start in range(0, n, self.lanes):
            index = np.minimum(np.arange(start, start + self.lanes), n - 1)  # pad with the last real run
            placed = self._place(params, axes, index)
            result = self._program(placed, settings, key, margin)(placed)
            metrics = jax.tree_util.tree_map(np.asarray, result.metrics)
            valid = min(self.lanes, n - start)
            parts.append({k: v[:valid] for k, v in metrics.items()})
            if on_block is not None:
                on_block(valid)
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def prepare(self, params, n: int, settings, margin=None) -> None:
        """Compile the program that ``self(params, n, settings, margin=margin)`` runs, and run
        nothing: the call then finds it in the process's store (also while it is still being
        compiled here, from another thread)."""
        from ..engine.batch import AxesKey, batch_axes

        axes = batch_axes(params)
        index = np.minimum(np.arange(self.lanes), n - 1)
        self._program(self._place(params, axes, index), settings, AxesKey.of(axes), margin)


def chunk_params(spec: SweepSpec, chunk: Chunk, group=None):
    """(the batched params of ``chunk``'s runs, their samples, their noise seeds): the draws of
    its run ids (so any chunk of any process draws the same runs), on its group's base params."""
    import jax.numpy as jnp

    from ..params import replace

    ids = chunk.run_ids
    samples = D.sample(spec.distributions, ids.size, spec.seed, run_ids=ids)
    seeds = D.run_seeds(spec.seed, ids.size, run_ids=ids)
    params = D.apply(group_params(spec, group or {}), samples)
    return replace(params, **{"noise.seed": jnp.asarray(seeds, jnp.int32)}), samples, seeds


def precompile(spec: SweepSpec, runner: BlockRunner | None = None) -> BlockRunner:
    """Compile the programs a sweep of ``spec`` runs in this process, one per static group, and
    run none; returns the runner that compiled them (its ``compile_s`` and ``compilations``).
    A sweep of ``spec`` then compiles nothing. Safe in a background thread while this process
    runs another sweep: :func:`fmomr_jax.compare` compiles its next cell so, while a cell runs."""
    runner = runner or BlockRunner(spec.block)
    groups, chunks = plan(spec)
    for g, group in enumerate(groups):
        first = next(c for c in chunks if c.group == g)
        params, _, _ = chunk_params(spec, first, group)
        runner.prepare(params, first.run_ids.size, group_settings(spec, group), margin=sweep_margin(spec))
    return runner


def run_chunk(spec: SweepSpec, chunk: Chunk, settings, runner: BlockRunner, on_block=None, group=None):
    """One chunk -> a pyarrow Table, one row per run, ordered by run id.

    ``group``: the chunk's static values (checked against the samples), ``settings`` built from them.
    """
    import pyarrow as pa

    ids = chunk.run_ids
    group = group or {}
    params, samples, seeds = chunk_params(spec, chunk, group)
    for path, value in group.items():  # the compiled settings are the ones the rows will name
        if not all(v == value for v in samples[path]):
            raise AssertionError(f"chunk {chunk.index}: {path} differs from its group's {value}")
    metrics = runner(params, ids.size, settings, on_block, margin=sweep_margin(spec))
    cols = {"run_id": ids, "noise_seed": seeds}
    for name, values in D.columns(samples).items():
        values = np.asarray(values)
        if values.dtype == object:  # static values: keep their own type (float, int, str, bool)
            values = np.array(values.tolist())
        cols[name] = values
    cols.update(metric_columns(metrics))
    return pa.table({k: pa.array(v) for k, v in cols.items()})


def sweep_margin(spec: SweepSpec):
    """The margin argument of :class:`BlockRunner` for ``spec``'s runs: the default temperature
    with ``[sweep] margin = true``, else None."""
    from ..engine.margin import DEFAULT_TEMPERATURE

    return DEFAULT_TEMPERATURE if spec.margin else None


_RUNNERS: dict = {}  # block -> BlockRunner over this process's devices: a Dask worker's, kept between tasks


def process_runner(block: int) -> BlockRunner:
    """This process's :class:`BlockRunner` for ``block`` (its compiled functions are shared
    process-wide through the compiled cache, so a worker compiles each static group once)."""
    if block not in _RUNNERS:
        _RUNNERS[block] = BlockRunner(block)
    return _RUNNERS[block]


def chunk_task(spec: SweepSpec, out: str, groups: list, chunk: Chunk) -> dict:
    """Compute ``chunk`` and write it into the sweep directory ``out``: one executor task.

    Runs in any process that can reach ``out`` (a Dask worker). Returns what the merging
    process needs for its timing: runs, run-steps, this task's compile time and compilations,
    and which process did it.
    """
    import os
    import socket

    from .sweep_store import SweepStore

    runner = process_runner(spec.block)
    compile_s, compilations = runner.compile_s, runner.compilations
    settings = group_settings(spec, groups[chunk.group])
    table = run_chunk(spec, chunk, settings, runner, group=groups[chunk.group])
    SweepStore(out, spec.identity(), resume=True).write_chunk(chunk.index, table)
    return {"index": chunk.index, "runs": int(chunk.run_ids.size), "run_steps": int(chunk.run_ids.size) * settings.n_steps,
            "compile_s": runner.compile_s - compile_s, "compilations": runner.compilations - compilations,
            "worker": f"{socket.gethostname()}:{os.getpid()}", "devices": len(runner.devices)}


# ---------------------------------------------------------------------------------------------
# The whole sweep
# ---------------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`sweep` returns. ``table``: a pyarrow Table, one row per run (read lazily from
    ``out/results.parquet`` when the sweep wrote one); ``summary``: summary.json's content (None
    on a process that does not merge); ``verdict``: the one-line verdict."""

    rows: Any
    """The in-memory table, or None when it lives in ``out/results.parquet``."""
    summary: dict | None
    """The content of ``summary.json``: counts, fractions settled by T, quantiles, the worst
    run, timing, versions (docs/sweeps.md); None on a process that does not merge."""
    out: Path | None
    """The output directory, or None."""
    verdict: str = ""
    """The one-line verdict: ``bound held in N of M runs (...); worst: ...``."""

    @property
    def table(self):
        """One row per run: the varied inputs, every metric per axis (``settling_time.y`` ...),
        ``status``, ``status_name``, ``within_bound.all`` (a ``pyarrow.Table``; ``.to_pandas()``
        with pandas)."""
        if self.rows is None and self.out is not None and (self.out / "results.parquet").exists():
            import pyarrow.parquet as pq

            return pq.read_table(self.out / "results.parquet")
        return self.rows


def _progress(total, enabled):
    return progress_bar(total, desc="sweep", unit="run", enabled=enabled, smoothing=0.1)


def reproducibility(spec: SweepSpec, devices) -> dict:
    import jax
    import pyarrow

    from .. import __version__

    return {
        "source": spec.source,
        "config": spec.config.data,
        "sweep": {k: v for k, v in spec.table.items()},
        "seed": spec.seed,
        "fmomr_jax": __version__,
        "jax": jax.__version__,
        "jaxlib": getattr(jax.lib, "__version__", None) or __import__("jaxlib").__version__,
        "numpy": np.__version__,
        "pyarrow": pyarrow.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "devices": [str(d) for d in devices],
        "block": spec.block,
        "command": " ".join(sys.argv) if sys.argv and sys.argv[0] else "",
    }


def sweep(sweep_file, *, runs=None, chunk=None, seed=None, sets=(), out=None, resume=False, progress=True,
          devices=None, process_index=None, process_count=None, plots=True, log=None, executor=None) -> SweepResult:
    """Run a sweep; with ``out`` write chunks, ``results.parquet``, ``summary.json`` and plots.

    Args:
      sweep_file: a sweep TOML path, the same content as a dict, or a :class:`SweepSpec`
        (:func:`load_sweep`).
      runs: override the file's (or the spec's) ``sweep.runs`` (closed loops in all).
      chunk: override ``sweep.chunk`` (runs per chunk file), of a file or a spec.
      seed: override ``sweep.seed`` (the draws depend on it alone, not on chunks or devices),
        of a file or a spec.
      sets: ``SECTION.KEY=VALUE`` overrides of a file's fixed config; refused with a
        :class:`SweepSpec` (its config is resolved: give them to :func:`load_sweep`).
      out: output directory (None: keep everything in memory, nothing written, no resume).
      resume: finish the sweep in ``out``, reusing its valid chunks (refused without ``out``).
      progress: show a progress bar (runs done, runs/s, ETA) on stderr.
      devices: the devices to shard over (default: all local devices); refused with a remote
        executor, whose workers shard over their own.
      process_index: this process's index among ``process_count`` processes that share ``out``
        and split its chunks (job arrays; default ``jax.process_index()``), 0 <= index < count.
      process_count: the number of those processes (default ``jax.process_count()``).
      plots: write the PNG figures with ``out`` (``settling_vs_e0.png``, ``settling_hist.png``,
        ``violation_map.png`` where a field is varied).
      log: a function taking one line of text (default: print to stderr).
      executor: where the chunks run (:mod:`fmomr_jax.experiments.executor`); default: this process.
        A Dask executor needs ``out``: its workers write the chunks there.

    Returns:
      :class:`SweepResult`; ``table`` holds this process's chunks unless it merged them all.

    Raises:
      ConfigError: a bad sweep file or argument (one that would change nothing, above), before
        anything compiles.
      OutputError: ``out`` cannot be written (finished chunks are kept; rerun with resume).
      ExecutorError: the cluster could not finish (finished chunks are kept; rerun with resume).
    """
    import jax

    from .sweep_store import SweepStore

    log = log or (lambda line: print(line, file=sys.stderr))
    remote = executor is not None and executor.name != "local"
    check_run_arguments(sweep_file, sets=sets, out=out, resume=resume, devices=devices, executor=executor,
                        process_index=process_index, process_count=process_count)
    if isinstance(sweep_file, SweepSpec):  # the sizes override the spec's, as they override a file's
        spec = with_sizes(sweep_file, runs=runs, chunk=chunk, seed=seed)
    else:
        spec = load_sweep(sweep_file, sets, runs, chunk, seed)
    groups, chunks = plan(spec)
    settings = [group_settings(spec, g) for g in groups]
    store = SweepStore(out, spec.identity(), resume).open() if out is not None else None
    pindex = jax.process_index() if process_index is None else process_index
    pcount = jax.process_count() if process_count is None else process_count
    runner = BlockRunner(spec.block, devices)
    done, todo = pending_chunks(chunks, store, resume, pindex, pcount, log)

    t0 = time.perf_counter()
    tables: dict[int, Any] = {}  # without a store, the chunks' tables; with one, they live on disk only
    bar = _progress(sum(c.run_ids.size for c in todo), progress)
    try:
        if remote:
            counts = run_remote(spec, todo, groups, str(out), executor, done, bar, t0)
        else:
            counts = run_local(spec, todo, groups, settings, runner, store, tables, done, bar, t0)
    finally:
        bar.close()
    timing = counts.timing(time.perf_counter() - t0, runner, len(groups), executor if remote else None)

    if pcount > 1 and process_count is None:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("fmomr_jax.experiments.sweep: chunks written")
    if store is not None and pindex == 0 and len(done) < len(chunks):
        # Other processes' chunks may have landed meanwhile.
        done |= {c.index for c in chunks if c.index not in done and store.load_chunk(c.index, c.run_ids)[0] is not None}
    if pindex != 0 or len(done) < len(chunks):
        if store is not None:
            log(f"process {pindex} of {pcount}: wrote {len(todo)} chunks; {len(chunks) - len(done)} of "
                f"{len(chunks)} not there yet: when every process is done, rerun with --resume on one process to merge")
        return SweepResult(_concat(tables), None, Path(out) if out is not None else None)
    return finish(spec, store, chunks, tables, timing, reproducibility(spec, runner.devices), plots)


def check_run_arguments(source, *, sets=(), out=None, resume=False, devices=None, executor=None,
                        process_index=None, process_count=None) -> None:
    """Refuse the arguments of :func:`sweep` that would change nothing, with one line each:
    ``sets`` with a :class:`SweepSpec` (its config is resolved already), ``resume`` without
    ``out``, a remote ``executor`` without ``out`` or with ``devices`` (its workers shard over
    their own), and a process index outside ``0 <= index < count``.

    Raises:
      ConfigError: the argument, its value and why.
    """
    if isinstance(source, SweepSpec):
        refuse_sets(sets, source, "load_sweep")
    if resume and out is None:
        raise ConfigError("resume = True needs out: allowed the directory of the interrupted sweep")
    if executor is not None and executor.name != "local":
        if out is None:
            raise ConfigError(f"--executor {executor.name} needs --out DIR: its workers write the chunks there "
                              f"(a directory every worker can reach)")
        if devices is not None:
            raise ConfigError(f"devices = {list(devices)!r} with the {executor.name} executor: its workers shard "
                              f"their chunks over their own devices: allowed devices with the local executor, or "
                              f"none")
    if process_count is not None and (not _is_int(process_count) or process_count < 1):
        raise ConfigError(f"process_count = {process_count!r} is out of range: allowed an integer >= 1")
    if process_index is not None:
        count = process_count if process_count is not None else _process_count()
        if not _is_int(process_index) or not 0 <= process_index < count:
            raise ConfigError(f"process_index = {process_index!r} is out of range: allowed 0 <= index < "
                              f"process_count = {count} (otherwise this process computes no chunk)")


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _process_count() -> int:
    import jax

    return jax.process_count()


def pending_chunks(chunks, store, resume: bool, pindex: int, pcount: int, log) -> tuple[set, list]:
    """(the chunks already done in ``store``, the chunks this process computes): on resume a
    valid chunk on disk is done, one that is not is recomputed (with a line saying why); this
    process takes every ``pcount``-th chunk of the rest, from ``pindex``."""
    done, todo = set(), []
    for c in chunks:
        if store is not None and resume:
            table, why = store.load_chunk(c.index, c.run_ids)
            if table is not None:
                done.add(c.index)
                continue
            if why != "missing":
                log(f"chunk {c.index}: {why}; recomputing")
        if c.index % pcount == pindex:
            todo.append(c)
    if done:
        log(f"resuming: {len(done)} of {len(chunks)} chunks already done")
    return done, todo


@dataclass
class Counts:
    """What this process's loop over chunks computed (local or on an executor's workers)."""

    runs: int = 0
    run_steps: int = 0
    compilations: int = 0
    compile_by_worker: dict = field(default_factory=dict)  # remote: seconds compiling per worker process

    def timing(self, wall: float, runner: "BlockRunner", groups: int, executor=None) -> dict:
        """summary.json's ``timing``: wall and compile time, the throughput with and without compiling."""
        remote = executor is not None
        # Workers compile side by side: the longest any of them spent is what compiling cost the wall time.
        compile_s = max(self.compile_by_worker.values(), default=0.0) if remote else runner.compile_s
        timing = {"wall_s": wall, "compile_s": compile_s,
                  "compilations": self.compilations if remote else runner.compilations,
                  "groups": groups, "runs_computed": self.runs,
                  "run_steps_computed": self.run_steps,
                  "run_steps_per_s": self.run_steps / (wall - compile_s) if wall > compile_s else None,
                  "run_steps_per_s_with_compile": self.run_steps / wall if wall > 0 else None,
                  "executor": executor.describe() if remote else "local"}
        if remote:
            timing["workers"] = len(self.compile_by_worker)  # the worker processes that computed a chunk
        return timing


def _show_rate(bar, counts: Counts, t0: float) -> None:
    elapsed = time.perf_counter() - t0
    bar.set_postfix_str(f"{counts.run_steps / max(elapsed, 1e-9):.3g} run-steps/s", refresh=False)


def run_local(spec: SweepSpec, todo: list, groups: list, settings: list, runner: "BlockRunner", store, tables: dict,
              done: set, bar, t0: float) -> Counts:
    """The chunks ``todo`` in this process, one after another (``settings``: each group's): each
    written to ``store`` (or kept in ``tables``) as it finishes and added to ``done``."""
    counts = Counts()
    for c in todo:
        s = settings[c.group]
        table = run_chunk(spec, c, s, runner, on_block=bar.update, group=groups[c.group])
        if store is not None:
            store.write_chunk(c.index, table)
        else:
            tables[c.index] = table
        done.add(c.index)
        counts.runs += c.run_ids.size
        counts.run_steps += c.run_ids.size * s.n_steps
        _show_rate(bar, counts, t0)
    return counts


def run_remote(spec: SweepSpec, todo: list, groups: list, out: str, executor, done: set, bar, t0: float) -> Counts:
    """The chunks ``todo`` as one executor task each (:func:`chunk_task`: the workers write them
    to ``out``); the bar and the counts follow the tasks as they finish."""
    counts = Counts()
    task = functools.partial(chunk_task, spec, out, groups)
    for c, info in executor.map_unordered(task, todo, label="sweep_chunk"):
        done.add(c.index)
        counts.runs += info["runs"]
        counts.run_steps += info["run_steps"]
        counts.compilations += info["compilations"]
        counts.compile_by_worker[info["worker"]] = counts.compile_by_worker.get(info["worker"], 0.0) + info["compile_s"]
        bar.update(info["runs"])
        _show_rate(bar, counts, t0)
    return counts


def _concat(tables: dict):
    import pyarrow as pa

    return pa.concat_tables([tables[i] for i in sorted(tables)]) if tables else None


def group_bound_labels(spec, combo: dict) -> tuple[str, str, str]:
    """The bound labels of the outer law of ``spec``'s group with the static values ``combo``
    (:func:`group_params`: a group may choose another controller)."""
    from .sweep_summary import bound_labels

    return bound_labels(group_params(spec, combo).outer)


def run_bound_labels(spec, table, row: int) -> tuple[str, str, str]:
    """The bound labels of the law that ran row ``row`` of a results table: made from the
    spec's config and the row's static values, so a table read back from disk (a resumed or a
    Dask sweep) names its bounds as the runs in memory would."""
    combo = {}
    for d in spec.static:
        value = table.column(d.path).to_numpy(zero_copy_only=False)[row]
        combo[d.path] = value.item() if hasattr(value, "item") else value
    return group_bound_labels(spec, combo)


def finish(spec: SweepSpec, store, chunks: list, tables: dict, timing: dict, provenance: dict,
           plots: bool = True) -> "SweepResult":
    """Every chunk is done: the summary and the verdict; with a store, also ``results.parquet``
    (the chunks merged), ``worst_run.toml``, the plots and, last, ``summary.json`` (a directory
    with summary.json is complete). ``provenance``: :func:`reproducibility`'s record."""
    from .sweep_summary import needed_columns, summarize, verdict

    if store is None:
        results = _concat(tables)
        summary = summarize(results, spec, timing, provenance, functools.partial(run_bound_labels, spec, results))
        return SweepResult(results, summary, None, verdict(summary))

    # Rows in chunk order (= run id order unless static fields vary: then by group, run id within).
    digest = store.merge([c.index for c in chunks], "results.parquet")
    # Read back only what the summary and plots use: memory stays flat in the number of runs.
    results = store.read("results.parquet", columns=needed_columns(store.schema("results.parquet").names))
    summary = summarize(results, spec, timing, provenance, functools.partial(run_bound_labels, spec, results))
    summary["results_sha256"] = digest
    if summary["worst"] is not None:
        import tomli_w

        worst_id = summary["worst"]["inputs"]["run_id"]
        store.write("worst_run.toml", tomli_w.dumps(run_config(spec, results, worst_id)).encode())
        summary["worst"]["reproduce"] = f"fmomr simulate --config {store.out / 'worst_run.toml'}"
    if plots:
        from . import sweep_plots

        for name, png in sweep_plots.all_plots(results, spec).items():
            store.write(name, png)
    import json

    store.write("summary.json", (json.dumps(jsonable(summary), indent=2) + "\n").encode())
    return SweepResult(None, summary, store.out, verdict(summary))


def run_config(spec: SweepSpec, table, run_id: int) -> dict:
    """The full config of one run of a finished sweep (``fmomr simulate --config`` reproduces it).

    Inputs are exact (TOML floats round-trip); outputs can differ from the sweep's in the last
    bits, since a single run is not a lane of a ``block``-wide batch.
    """
    ids = table.column("run_id").to_numpy()
    row = int(np.flatnonzero(ids == run_id)[0])

    def cell(name):
        value = table.column(name)[row].as_py()
        return value

    data = spec.config.data
    for d in spec.distributions:
        if d.path == "initial.pose":
            value = [cell(c) for c in D.POSE_COLUMNS]
        else:
            value = cell(d.path)
        data = _section_set(data, d.path, value)
    data = _section_set(data, "noise.seed", cell("noise_seed"))
    return validate(data)


def jsonable(x):
    """``x`` with NumPy scalars and arrays as plain Python, non-finite floats as None (JSON).

    Args:
      x: a dict, list, tuple, NumPy value or plain value.

    Returns:
      The same structure, ready for ``json.dumps``.
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    return x


__all__ = ["BlockRunner", "Chunk", "Counts", "SweepResult", "SweepSpec", "chunk_params", "chunk_task", "finish",
           "check_run_arguments", "load_sweep", "jsonable", "pending_chunks", "plan", "precompile", "process_runner", "run_chunk", "run_local",
           "run_remote", "sweep", "sweep_margin", "with_sizes"]
