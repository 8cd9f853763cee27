"""Compare predefined-time laws across scenarios: every law at the same T, every scenario, one table.

A compare file is a config file (``preset``, ``[settings]``, ... as for a sweep) plus a
``[compare]`` table::

    preset = "nominal"
    [settings]
    t_final = 2.5
    [compare]
    runs = 1024              # runs per cell (law x scenario), run ids 0 .. runs - 1
    seed = 0                 # the same seed in every cell: every law sees the same starts
    falsify_budget = 64      # simulations per falsifier method, per cell
    [compare.vary]           # the start distribution; the falsifier searches the same set
    "initial.pose" = { disk = 2.0, heading = [-1.5707963, 1.5707963] }
    [compare.laws.paper]     # config overrides, "SECTION.KEY" = value
    [compare.laws.kappa_exp]
    "components.predefined_time" = "kappa_exp"
    [compare.scenarios.ideal]
    [compare.scenarios.noise]
    "noise.enabled" = true

**Cells.** Each law x scenario is one cell: the base config, the law's overrides, the
scenario's overrides (a key both set takes the scenario's value), then ``--set``. A cell is one
sweep (:func:`~fmomr_jax.experiments.sweep.sweep`, in ``DIR/cells/LAW/SCENARIO/sweep``) and one
falsifier search of the same set (:func:`~fmomr_jax.experiments.falsification.falsify`, in
``.../falsify``), so chunks, resume, one compilation per static structure and the Dask executor
are the sweep's and the falsifier's. Every cell's sweep, search and tuning file is validated
before anything compiles (:func:`load_compare`).

**Tuned mode** (``tuned = true``): each law with a ``tune`` list is first tuned with the gradient
tuner (:func:`~fmomr_jax.experiments.tuning.tune`) on those fields in one scenario (``[compare.tune]
scenario``, default the first), every law at the same ``[compare.tune]`` budget; every scenario
of that law then runs with the tuned values.

The per-cell metrics, the tables and the figures: :mod:`fmomr_jax.experiments.compare_report`.
"""

from __future__ import annotations

import copy
import functools
import json
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..config import read_job_file
from ..errors import ConfigError
from ..fields import Field, check_table
from ..registry import KINDS
from .falsification import METHODS
from .overrides import refuse_sets, with_table_values

COMPARE_TABLE = {
    "runs": Field("int", low=1, low_open=False, high=2**32, default=1024, doc="runs per cell"),
    "seed": Field("int", low=0, low_open=False, high=2**31, default=0, doc="the seed of every cell's draws"),
    "chunk": Field("int", low=1, low_open=False, default=1024, doc="runs per chunk file"),
    # 64, not the sweep's 256: a cell's search runs through its sweep's program, and a search
    # block of 64 points (random draws, a CMA-ES generation of 32) pads less (docs/compare.md#cost).
    "block": Field("int", low=1, low_open=False, default=64, doc="lanes per device per compiled call"),
    "tuned": Field("bool", default=False, doc="tune each law with a tune list before comparing"),
    "confidence": Field("float", low=0.0, high=1.0, default=0.95,
                        doc="the confidence of each cell's bound on the violation probability (Clopper-Pearson)"),
    "falsify_budget": Field("int", low=0, low_open=False, default=64,
                            doc="simulations per falsifier method per cell (0: no search)"),
    "falsify_methods": Field("list", item=Field("choice", choices=METHODS), min_size=1, distinct=True,
                             default=("random", "cmaes"), doc="the falsifier's methods"),
    "vary": Field("table", default={}, doc="the start distribution (the sweep's [sweep.vary] syntax)"),
    "laws": Field("table", doc="a table per law: config overrides, and tune = [fields]"),
    "scenarios": Field("table", doc="a table per scenario: config overrides"),
    "tune": Field("table", default={}, doc="the tuner's budget in tuned mode (the [tune] keys) and scenario"),
    "description": Field("text", default="", doc="free text"),
}
"""The ``[compare]`` table: each key's range and default (:func:`fmomr_jax.fields.check_table`)."""

TUNE_DEFAULTS = {"steps": 20, "train_runs": 16, "held_out_runs": 64, "restarts": 1, "rounds": 1}
"""The tuner's budget in tuned mode where ``[compare.tune]`` does not set it (every law the same)."""

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")
IDENTITY = "compare_identity.json"


def _overrides(where: str, table: Any, extra: tuple = ()) -> dict:
    """A law's or scenario's table as ``{"SECTION.KEY": value}``: quoted dotted keys
    (``"limits.torque" = 1e4``) or one level of nested tables (``limits.torque = 1e4`` in TOML
    makes ``{"limits": {"torque": 1e4}}``). ``extra``: keys kept out (a law's ``tune``)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} = {table!r} has the wrong type: allowed a table of \"SECTION.KEY\" = value")
    out = {}
    for key, value in table.items():
        if key in extra:
            continue
        if isinstance(value, dict):
            for inner, v in value.items():
                if isinstance(v, dict):
                    raise ConfigError(f"{where}.{key}.{inner} is a table: allowed \"SECTION.KEY\" = value")
                out[f"{key}.{inner}"] = v
        elif key.count(".") == 1 and all(key.split(".")):
            out[key] = value
        else:
            raise ConfigError(f"{where}.{key} is not a config path: allowed \"SECTION.KEY\" = value, e.g. "
                              f"\"limits.torque\" = 1e4")
    return out


def _put(data: dict, path: str, value) -> None:
    section, key = path.split(".")
    if not isinstance(data.get(section), dict):
        data[section] = {}
    data[section][key] = copy.deepcopy(value)


@dataclass(frozen=True)
class CompareSpec:
    """A validated comparison (:func:`load_compare`): the base config, the laws, the scenarios
    and the sizes every cell shares."""

    base: dict
    """The compare file's config part (no ``[compare]``), as written."""
    laws: dict
    """Law name -> its overrides ``{"SECTION.KEY": value}``, in the file's order."""
    tune_fields: dict
    """Law name -> the fields tuned in tuned mode (empty: not tuned)."""
    scenarios: dict
    """Scenario name -> its overrides, in the file's order."""
    runs: int
    """Runs per cell."""
    seed: int
    """The seed of every cell's sweep and search (the same starts for every law)."""
    chunk: int
    """Runs per chunk file of a cell's sweep."""
    block: int
    """Lanes per device per compiled call."""
    tuned: bool
    """Whether the laws with a tune list are tuned first."""
    confidence: float
    """The confidence of each cell's upper bound on the violation probability."""
    falsify_budget: int
    """Simulations per falsifier method per cell; 0: no search."""
    falsify_methods: tuple
    """The falsifier's methods."""
    vary: dict
    """The ``[compare.vary]`` table (start distribution and searched set)."""
    tune: dict
    """The tuner's ``[tune]`` keys in tuned mode (``TUNE_DEFAULTS`` completed)."""
    tune_scenario: str
    """The scenario the laws are tuned in."""
    sets: tuple = ()
    """``SECTION.KEY=VALUE`` overrides of every cell."""
    base_dir: str | None = None
    """The compare file's directory (where a component named by import path is also found)."""
    source: str = ""
    """The compare file's path, when it came from one."""
    table: dict = field(default_factory=dict)
    """The ``[compare]`` table as written (after overrides)."""

    def cells(self) -> list[tuple[str, str]]:
        """Every (law, scenario), laws slowest, in the file's order."""
        return [(law, scenario) for law in self.laws for scenario in self.scenarios]

    def config_data(self, law: str, scenario: str | None, tuned: dict | None = None) -> dict:
        """A cell's config as file data: the base, the law's overrides, its tuned values, the
        scenario's overrides (None: none). A ``components.search_path`` is made absolute and the
        file's directory added, so a law named by import path is found from any directory."""
        data = copy.deepcopy(self.base)
        for path, value in self.laws[law].items():
            _put(data, path, value)
        for path, value in (tuned or {}).items():
            _put(data, path, value)
        for path, value in (self.scenarios[scenario] if scenario is not None else {}).items():
            _put(data, path, value)
        comps = data.get("components")
        if isinstance(comps, dict) and self.base_dir is not None:
            root = Path(self.base_dir)
            paths = [str((root / p).resolve()) for p in comps.get("search_path", [])]
            imports = any(isinstance(v, str) and ":" in v for k, v in comps.items() if k in KINDS)
            if imports and str(root.resolve()) not in paths:
                paths.append(str(root.resolve()))
            if paths:
                comps["search_path"] = paths
        return data

    def sweep_file(self, law: str, scenario: str | None, tuned: dict | None = None) -> dict:
        """The cell's sweep file content (the sweep's ``[sweep]`` table from the shared sizes)."""
        # With margins: the cell's search then runs through the sweep's program (_run_cell).
        table = {"runs": self.runs, "seed": self.seed, "chunk": self.chunk, "block": self.block,
                 "confidence": self.confidence, "margin": True, "vary": copy.deepcopy(self.vary),
                 "description": f"compare: {law} in {scenario}"}
        return {**self.config_data(law, scenario, tuned), "sweep": table}

    def falsify_file(self, law: str, scenario: str, tuned: dict | None = None) -> dict:
        """The cell's search file content: the same config and set, the fixed budget."""
        table = {"budget": self.falsify_budget, "methods": list(self.falsify_methods), "seed": self.seed,
                 "vary": copy.deepcopy(self.vary), "description": f"compare: {law} in {scenario}"}
        return {**self.config_data(law, scenario, tuned), "falsify": table}

    def tune_file(self, law: str) -> dict:
        """The law's tuning file content: the tuning scenario's config, its fields, the shared budget."""
        table = {**copy.deepcopy(self.tune), "fields": list(self.tune_fields[law]), "vary": copy.deepcopy(self.vary)}
        return {**self.config_data(law, self.tune_scenario), "tune": table}

    def identity(self) -> dict:
        """What a resumed comparison must share with the interrupted one."""
        return {"base": self.base, "laws": self.laws, "tune_fields": self.tune_fields, "scenarios": self.scenarios,
                "runs": self.runs, "seed": self.seed, "chunk": self.chunk, "block": self.block, "tuned": self.tuned,
                "confidence": self.confidence,
                "falsify_budget": self.falsify_budget, "falsify_methods": list(self.falsify_methods),
                "vary": self.vary, "tune": self.tune, "tune_scenario": self.tune_scenario, "sets": list(self.sets)}


def _prefixed(where: str, fn: Callable, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def load_compare(source, sets=(), runs=None, seed=None, chunk=None) -> CompareSpec:
    """Read and validate a compare file (path or dict), every cell's sweep and search (and, in
    tuned mode, every tuning file) included, before anything compiles.

    Args:
      source: a compare TOML path (a config plus a ``[compare]`` table), or its content as a dict.
      sets: ``SECTION.KEY=VALUE`` overrides of every cell's config.
      runs: override ``compare.runs``.
      seed: override ``compare.seed``.
      chunk: override ``compare.chunk``.

    Returns:
      The :class:`CompareSpec`.

    Raises:
      ConfigError: one line naming the law or scenario, the field, the value and the allowed range.
    """
    from .falsification import load_falsify
    from .sweep import load_sweep
    from .tune_spec import load_tuning_file

    data, table = read_job_file(source, "compare", "compare file", "compare/laws.toml",
                                "runs, seed, [compare.laws.NAME] and [compare.scenarios.NAME]")
    table = dict(table)
    for name, value in (("runs", runs), ("seed", seed), ("chunk", chunk)):
        if value is not None:
            table[name] = value
    checked = check_table("compare", table, COMPARE_TABLE)
    for what in ("laws", "scenarios"):
        if not checked[what]:
            raise ConfigError(f"compare.{what} is empty: allowed at least one [compare.{what}.NAME] table")
        for name in checked[what]:
            if not _NAME.match(name):
                raise ConfigError(f"compare.{what}.{name}: the name is not allowed: allowed letters, digits, "
                                  f"'_' and '-' (it names a directory and a table column)")
    laws, tune_fields = {}, {}
    for name, law in checked["laws"].items():
        laws[name] = _overrides(f"compare.laws.{name}", law, extra=("tune",))
        fields = law.get("tune", []) if isinstance(law, dict) else []
        if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
            raise ConfigError(f"compare.laws.{name}.tune = {fields!r} has the wrong type: allowed a list of "
                              f"field paths, e.g. [\"predefined_time.rho2\"]")
        tune_fields[name] = tuple(fields)
    scenarios = {name: _overrides(f"compare.scenarios.{name}", s) for name, s in checked["scenarios"].items()}
    tune_table = dict(checked["tune"])
    tune_scenario = tune_table.pop("scenario", next(iter(scenarios)))
    if tune_scenario not in scenarios:
        raise ConfigError(f"compare.tune.scenario = {tune_scenario!r} is not a scenario: allowed one of "
                          f"{list(scenarios)}")
    for key in ("fields", "vary"):
        if key in tune_table:
            raise ConfigError(f"compare.tune.{key}: set per law (compare.laws.NAME.tune) and in compare.vary: "
                              f"allowed the tuner's budget (steps, train_runs, held_out_runs, objective, ...) "
                              f"and scenario")
    if checked["falsify_budget"] > 0 and not checked["vary"]:
        raise ConfigError(f"compare.vary is empty, and the falsifier searches its set (falsify_budget = "
                          f"{checked['falsify_budget']}): allowed a start distribution such as \"initial.pose\" = "
                          f"{{ disk = 2.0, heading = [-1.57, 1.57] }}, or falsify_budget = 0")
    base = {k: v for k, v in data.items() if k != "compare"}
    spec = CompareSpec(
        base=base, laws=laws, tune_fields=tune_fields, scenarios=scenarios, runs=checked["runs"],
        seed=checked["seed"], chunk=checked["chunk"], block=checked["block"], tuned=checked["tuned"],
        confidence=checked["confidence"],
        falsify_budget=checked["falsify_budget"], falsify_methods=tuple(checked["falsify_methods"]),
        vary=checked["vary"], tune={**TUNE_DEFAULTS, **tune_table}, tune_scenario=tune_scenario,
        sets=tuple(sets), base_dir=str(Path(source).parent) if isinstance(source, (str, Path)) else None,
        source=str(source) if isinstance(source, (str, Path)) else "", table=table)
    for law in spec.laws:  # the law alone first: its own error names it
        _prefixed(f"compare.laws.{law}", load_sweep, spec.sweep_file(law, None), spec.sets)
    for law, scenario in spec.cells():
        where = f"compare.scenarios.{scenario} (law {law})"
        _prefixed(where, load_sweep, spec.sweep_file(law, scenario), spec.sets)
        if spec.falsify_budget > 0:
            _prefixed(f"{where}, its search", load_falsify, spec.falsify_file(law, scenario), spec.sets)
    if spec.tuned:
        for law in spec.laws:
            if spec.tune_fields[law]:
                _prefixed(f"compare.laws.{law}.tune", load_tuning_file, spec.tune_file(law), spec.sets)
    return spec


def with_sizes(spec: CompareSpec, runs=None, seed=None, chunk=None) -> CompareSpec:
    """``spec`` with its runs per cell, seed or chunk overridden, each checked as in a compare
    file (``runs=0``: ``compare.runs = 0 is out of range ...``): what :func:`load_compare`'s
    arguments do to a file's. None keeps the spec's.

    Raises:
      ConfigError: a value out of its range.
    """
    return with_table_values(spec, "compare", COMPARE_TABLE, {"runs": runs, "seed": seed, "chunk": chunk})


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------


@dataclass
class CompareResult:
    """What :func:`compare` returns."""

    cells: dict
    """``{law: {scenario: metrics}}`` (:func:`~fmomr_jax.experiments.compare_report.cell_metrics`)."""
    summary: dict
    """``compare.json``'s content: the cells, who holds where, the tuned values, timing, provenance."""
    verdict: str
    """The last line: the law (or laws) that hold their bound in the most scenarios."""
    table: str
    """``table.md``'s content."""
    out: Path | None = None
    """The output directory, or None."""


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)


def _open_dir(out: Path, spec: CompareSpec, resume: bool) -> None:
    """Create ``out`` (or check it holds this comparison, with ``resume``): its identity file first."""
    from .sweep_store import OutputError, atomic_write

    marker = out / IDENTITY
    identity = spec.identity()
    if marker.exists():
        if not resume:
            raise ConfigError(f"--out {out} already holds a comparison: allowed --resume to finish it, or a new "
                              f"directory")
        stored = _read_json(marker)
        if stored is None or _canonical(stored) != _canonical(identity):
            differs = sorted(k for k in identity if stored is None or _canonical(stored.get(k)) != _canonical(identity[k]))
            raise ConfigError(f"--resume {out}: the directory holds a different comparison (differs in "
                              f"{', '.join(differs) or IDENTITY}): allowed the same file, --runs and --set as the "
                              f"interrupted run")
        return
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror or type(err).__name__}") from None
    atomic_write(marker, (json.dumps(identity, indent=1, sort_keys=True, default=str) + "\n").encode())


def _tune_law(spec: CompareSpec, law: str, out: Path | None, resume: bool, executor, log) -> dict:
    """The law's tuned values ``{path: value}``: from ``out/tuned/LAW.json`` on resume, else tuned now."""
    from .sweep_store import atomic_write
    from .tuning import tune

    stored_path = out / "tuned" / f"{law}.json" if out is not None else None
    if resume and stored_path is not None and stored_path.exists():
        stored = _read_json(stored_path)
        if stored is not None:
            log(f"compare: {law}: tuned values reused from {stored_path}")
            return stored["tuned"]
    log(f"compare: tuning {law} ({', '.join(spec.tune_fields[law])}) in {spec.tune_scenario}")
    result = tune(spec.tune_file(law), sets=spec.sets, out=None if out is None else out / "tuned" / law,
                  log=None, executor=executor)
    record = {"tuned": result.tuned, "initial": result.initial, "stopped": result.stopped}
    if stored_path is not None:
        atomic_write(stored_path, (json.dumps(record, indent=1, sort_keys=True) + "\n").encode())
    return result.tuned


def _run_cell(spec: CompareSpec, law: str, scenario: str, tuned: dict | None, cell_dir: Path | None, resume: bool,
              executor, log) -> tuple[dict, Any, dict]:
    """One cell: its sweep and its search -> (metrics, the sweep's table, timing). The search's
    blocks run through the sweep's compiled program (with margins): one compilation a cell."""
    from . import compare_report as R
    from .falsification import falsify, load_falsify
    from .sweep import BlockRunner, load_sweep, sweep

    quiet = (lambda line: None)
    sweep_spec = load_sweep(spec.sweep_file(law, scenario, tuned), spec.sets)
    result = sweep(sweep_spec, out=None if cell_dir is None else cell_dir / "sweep", resume=resume, progress=False,
                   plots=False, log=log if resume else quiet, executor=executor)
    table, summary = result.table, result.summary
    assert summary is not None  # one process merges every chunk (no process split here)
    timing = {"sweep_wall_s": summary["timing"]["wall_s"], "compile_s": summary["timing"]["compile_s"],
              "compilations": summary["timing"]["compilations"]}
    report = None
    if spec.falsify_budget > 0:
        search_spec = load_falsify(spec.falsify_file(law, scenario, tuned), spec.sets)
        found = falsify(search_spec, out=None if cell_dir is None else cell_dir / "falsify", resume=resume,
                        progress=False, plots=False, executor=executor, log=log if resume else quiet,
                        runner=BlockRunner(sweep_spec.block))
        report = found.report
        timing["falsify_wall_s"] = found.search.get("wall_s")
        timing["compile_s"] += found.search["compile_s"]
        timing["compilations"] += found.search["compilations"]
    metrics = R.cell_metrics(table, report, spec.falsify_budget, spec.falsify_methods, summary["confidence"])
    return metrics, table, timing


class _CompileAhead:
    """Compiles the next ``depth`` cells' programs in background threads while a cell runs.

    A cell compiles its structure's program (about 6 s) and then runs it (a few seconds): on 2
    cores the compilation leaves part of the machine idle and the running program waits on
    nothing a compilation holds (XLA's compiler and a running program both release the GIL). So
    while cell i runs, the programs of the next cells to compute are compiled, one thread each
    (:func:`~fmomr_jax.experiments.sweep.precompile`), into the process's store of compiled
    blocks, where those cells' sweeps find them, or wait for them. The programs are the same
    whichever thread compiles them; only with this process's own devices (no remote executor).
    A failed compilation here is dropped: the cell's own run meets the error, in its order."""

    def __init__(self, enabled: bool, depth: int = 2):
        from concurrent.futures import ThreadPoolExecutor

        self.depth = depth
        self._pool = ThreadPoolExecutor(depth, thread_name_prefix="fmomr-compile-ahead") if enabled else None
        self._futures: dict = {}

    def submit(self, cell: tuple, sweep_file: Callable[[], dict], sets: tuple) -> None:
        """Start compiling ``cell``'s program (``sweep_file()``: its sweep file content)."""
        from .sweep import load_sweep, precompile

        if self._pool is None or cell in self._futures:
            return
        try:
            sweep_spec = load_sweep(sweep_file(), sets)
        except ConfigError:  # the cell's own run says so, in its order
            return
        self._futures[cell] = self._pool.submit(precompile, sweep_spec)

    def take(self, cell: tuple) -> tuple[float, int]:
        """(compile seconds, compilations) spent ahead for ``cell`` (0, 0 if none)."""
        future = self._futures.pop(cell, None)
        if future is None:
            return 0.0, 0
        try:
            runner = future.result()
        except Exception:  # noqa: BLE001 - the cell's own run met it (and raised) first
            return 0.0, 0
        return runner.compile_s, runner.compilations

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


def compare(source, *, runs=None, seed=None, chunk=None, sets=(), out=None, resume=False, progress=True, plots=True,
            executor=None, log=None) -> CompareResult:
    """Run a comparison: every law x scenario cell, then the tables, figures and verdict.

    Args:
      source: a compare TOML path, its content as a dict, or a :class:`CompareSpec`.
      runs: override ``compare.runs`` (runs per cell), of a file or a spec.
      seed: override ``compare.seed``, of a file or a spec.
      chunk: override ``compare.chunk``, of a file or a spec.
      sets: ``SECTION.KEY=VALUE`` overrides of every cell's config, with a file; refused with a
        :class:`CompareSpec` (give them to :func:`load_compare`).
      out: output directory: ``table.md``, ``table.csv``, ``heatmap.png``, ``settling_vs_e0/LAW.png``,
        ``compare.json`` and ``cells/`` (each cell's sweep and search, for resume); None: in memory.
      resume: finish the comparison in ``out``: finished cells are reused, the others resume.
      progress: a progress bar on stderr (runs and searched simulations of all cells).
      plots: write the PNG figures with ``out``.
      executor: where the chunks run (:mod:`fmomr_jax.experiments.executor`), as for
        :func:`~fmomr_jax.sweep`; a Dask executor needs ``out``.
      log: a function taking one line of text (default: print to stderr).

    Returns:
      :class:`CompareResult`.

    Raises:
      ConfigError: a bad compare file or argument (one that would change nothing, above), before
        anything compiles; or ``out`` holds another comparison.
      OutputError: ``out`` cannot be written (finished cells are kept; rerun with resume).
      ExecutorError: the cluster could not finish (finished cells are kept; rerun with resume).
    """
    from . import compare_report as R
    from .progress import progress_bar
    from .sweep_store import atomic_write

    log = log or (lambda line: print(line, file=sys.stderr))
    if isinstance(source, CompareSpec):  # the sizes override the spec's, as they override a file's
        refuse_sets(sets, source, "load_compare")
        spec = with_sizes(source, runs=runs, seed=seed, chunk=chunk)
    else:
        spec = load_compare(source, sets, runs, seed, chunk)
    if executor is not None and executor.name != "local" and out is None:
        raise ConfigError(f"--executor {executor.name} needs --out DIR: its workers write the chunks there "
                          f"(a directory every worker can reach)")
    out = Path(out) if out is not None else None
    if resume and out is None:
        raise ConfigError("resume needs out: allowed the directory of the interrupted comparison")
    if out is not None:
        _open_dir(out, spec, resume)
    t0 = time.perf_counter()
    tuned: dict[str, dict] = {}
    if spec.tuned:
        for law in spec.laws:
            if spec.tune_fields[law]:
                tuned[law] = _tune_law(spec, law, out, resume, executor, log)
    per_cell = spec.runs + spec.falsify_budget * len(spec.falsify_methods)
    bar = progress_bar(per_cell * len(spec.cells()), desc="compare", unit="sim", enabled=progress)
    cells: dict[str, dict] = {law: {} for law in spec.laws}
    tables: dict[tuple, Any] = {}
    timing = {"compilations": 0, "compile_s": 0.0, "cells_computed": 0, "cells_reused": 0}

    order = spec.cells()
    finished: dict[tuple, dict] = {}  # on resume, the cells an interrupted run completed: (law, scenario) -> cell.json
    if resume and out is not None:
        for cell in order:
            record = _read_json(out / "cells" / cell[0] / cell[1] / "cell.json")
            if record is not None:
                finished[cell] = record
    ahead = _CompileAhead(enabled=executor is None or executor.name == "local")
    try:
        for i, (law, scenario) in enumerate(order):
            cell_dir = out / "cells" / law / scenario if out is not None else None
            done = finished.get((law, scenario))
            bar.set_postfix_str(f"{law} / {scenario}", refresh=True)
            if done is None:  # the next cells to compute: their programs compile while this one runs
                later = [cell for cell in order[i + 1:] if cell not in finished][:ahead.depth]
                for cell in later:
                    ahead.submit(cell, functools.partial(spec.sweep_file, *cell, tuned.get(cell[0])), spec.sets)
            if done is not None and cell_dir is not None:
                import pyarrow.parquet as pq

                cells[law][scenario] = R.from_json(done["metrics"])
                tables[law, scenario] = pq.read_table(cell_dir / "sweep" / "results.parquet",
                                                      columns=R.needed_columns())
                timing["cells_reused"] += 1
            else:
                metrics, table, cell_timing = _run_cell(spec, law, scenario, tuned.get(law), cell_dir, resume,
                                                        executor, log)
                compile_s, compilations = ahead.take((law, scenario))
                cell_timing["compile_s"] += compile_s
                cell_timing["compilations"] += compilations
                cells[law][scenario] = metrics
                tables[law, scenario] = table
                timing["cells_computed"] += 1
                timing["compilations"] += cell_timing["compilations"]
                timing["compile_s"] += cell_timing["compile_s"]
                if cell_dir is not None:  # written last: a cell with cell.json is complete
                    record = {"metrics": metrics, "timing": cell_timing}
                    atomic_write(cell_dir / "cell.json", (json.dumps(R.jsonable(record), indent=1) + "\n").encode())
            bar.update(per_cell)
    finally:
        ahead.close()
        bar.close()
    timing["wall_s"] = time.perf_counter() - t0
    summary, line, md = R.finish(spec, cells, tables, tuned, timing, out, plots)
    return CompareResult(cells, summary, line, md, out)


__all__ = ["COMPARE_TABLE", "CompareResult", "CompareSpec", "TUNE_DEFAULTS", "compare", "load_compare", "with_sizes"]
