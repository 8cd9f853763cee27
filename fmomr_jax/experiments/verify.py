"""Sequential verification: draw the sweep's distribution chunk after chunk until the question
"is the violation probability below epsilon?" is settled at confidence C (``fmomr verify``).

After each chunk (a *look*), with k violations in n runs so far, the test compares the exact
Clopper-Pearson bounds (:mod:`fmomr_jax.experiments.confidence`) at the look's own level with
epsilon:

- *certified* when the upper bound at level 1 - alpha_j falls below epsilon;
- *refuted* when the lower bound at level 1 - alpha_j exceeds epsilon (with epsilon = 0: at the
  first violation, which a zero probability never produces); the counterexample is written as
  ``worst_run.toml`` for ``fmomr simulate --config``;
- *undecided* when ``max_runs`` are spent.

**Why the error is controlled under the stopping.** A fixed-n bound checked after every chunk
is not a valid test: with enough looks some look certifies by chance. Here look j spends
alpha_j = (1 - C) 6 / (pi^2 j^2) of the error, and sum_j alpha_j = 1 - C. If p >= epsilon, the
test certifies only if some look's upper bound falls below p, which at look j has probability at
most alpha_j; by the union bound over looks (Bonferroni), the probability of any wrong
certificate is at most 1 - C, whenever the test stops. The same holds for a wrong refutation
with the lower bounds. This is alpha spending (K. K. G. Lan, D. L. DeMets, "Discrete sequential
boundaries for clinical trials", Biometrika 70(3), 1983) with the spending sequence above,
which leaves the number of looks open; the bounds form a confidence sequence in the sense of
D. A. Darling, H. Robbins, "Confidence sequences for mean, variance, and median", PNAS 58, 1967.
The price of looking: a certificate needs more clean runs than the fixed-sample
n >= ln(1/(1 - C)) / epsilon, by the factor ln(1/alpha_j) / ln(1/(1 - C)) at the certifying look
(the report gives both).

The runs are the sweep's own (run ids 0, 1, ... of its seed, in chunks of ``[sweep] chunk``),
written to ``--out`` through the sweep's store, so an interrupted verification resumes and
reaches the same outcome at the same run count. The draws must be i.i.d. from one distribution:
a grid, a sweep that draws nothing, or static choices (runs grouped by compiled structure, so a
chunk is not a draw from the whole distribution) are refused with one line.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError
from . import confidence as C
from .overrides import refuse_sets
from .progress import progress_bar
from .sweep import SweepSpec, load_sweep

OUTCOMES = {"certified": 0, "refuted": 3, "undecided": 4}
"""Each outcome and the exit status ``fmomr verify`` gives it."""


@dataclass(frozen=True)
class VerifySpec:
    """A validated verification (:func:`load_verify`): the sweep it samples and the question."""

    sweep: SweepSpec
    """The sweep file's spec, with ``runs`` = ``max_runs`` (the draws are its run ids, in order)."""
    epsilon: float
    """The violation probability to certify below, 0 <= epsilon < 1."""
    confidence: float
    """C, 0 < C < 1."""
    falsify: Any = None
    """A :class:`~fmomr_jax.experiments.falsification.FalsifySpec` of the same config and set
    (``--falsify BUDGET``), or None: its worst case joins the report."""

    @property
    def max_runs(self) -> int:
        """The runs at most (undecided beyond)."""
        return self.sweep.runs

    def identity(self) -> dict:
        """What a resumed verification must share with the interrupted one."""
        return {**self.sweep.identity(), "verify": {"epsilon": self.epsilon, "confidence": self.confidence}}


def load_verify(source, *, epsilon: float, confidence: float = C.DEFAULT_CONFIDENCE, max_runs: int | None = None,
                chunk: int | None = None, seed: int | None = None, sets=(), falsify_budget: int | None = None,
                falsify_methods=None) -> VerifySpec:
    """Read and check a verification of a sweep file before anything compiles.

    Args:
      source: a sweep file (path or dict): its config and ``[sweep.vary]`` are the distribution.
      epsilon: the violation probability to certify below, 0 <= epsilon < 1 (0: only a
        refutation can settle it).
      confidence: C, 0 < C < 1.
      max_runs: the runs at most; default the file's ``[sweep] runs``.
      chunk: runs per look (``[sweep] chunk`` by default).
      seed: override ``[sweep] seed``.
      sets: ``SECTION.KEY=VALUE`` overrides of the fixed config.
      falsify_budget: simulations per method of a falsification of the same config over the set
        of ``[sweep.vary]`` (its distributions' supports), joined to the report.
      falsify_methods: the falsifier's methods (a list or ``"a,b"``); default its own default.
        Refused without ``falsify_budget`` (no search would run).

    Returns:
      The :class:`VerifySpec`.

    Raises:
      ConfigError: one line naming the option or field, the value and the allowed range; or
        why the file's runs are not i.i.d. draws.
    """
    _check_question(epsilon, confidence, max_runs)
    if falsify_budget is not None and falsify_budget < 1:
        raise ConfigError(f"--falsify = {falsify_budget} is out of range: allowed an integer >= 1")
    if falsify_methods is not None and falsify_budget is None:
        raise ConfigError(f"--falsify-methods = {falsify_methods!r} without --falsify BUDGET: no search runs, so "
                          f"they would change nothing: allowed --falsify BUDGET (falsify_budget) with them, or "
                          f"neither")
    spec = load_sweep(source, sets, runs=max_runs, chunk=chunk, seed=seed)
    design = C.sampling_design(spec.distributions, bool(spec.config.data["noise"]["enabled"]))
    if not design["iid"]:
        raise ConfigError(f"fmomr verify draws i.i.d. runs from the sweep's distribution, and here "
                          f"{design['reason']}: allowed random draws (uniform, normal, log_uniform, disk, "
                          f"choice) or noise on")
    if spec.static:
        paths = ", ".join(d.path for d in spec.static)
        raise ConfigError(f"fmomr verify samples one compiled loop, and {paths} splits the runs into groups "
                          f"(a chunk would not be a draw from the whole distribution): allowed a file per value")
    search = None
    if falsify_budget is not None:
        from .falsification import load_falsify

        data = {k: v for k, v in spec.config.data.items()}
        table: dict[str, Any] = {"budget": falsify_budget, "seed": spec.seed, "vary": spec.table.get("vary", {})}
        if falsify_methods is not None:
            table["methods"] = falsify_methods
        search = load_falsify({**data, "falsify": table})
    return VerifySpec(spec, float(epsilon), float(confidence), search)


def _check_question(epsilon, confidence, max_runs) -> None:
    """The one-line refusals of an epsilon, a confidence or a max_runs out of range (None: not given)."""
    if epsilon is not None and not (isinstance(epsilon, (int, float)) and 0.0 <= epsilon < 1.0):
        raise ConfigError(f"--epsilon = {epsilon!r} is out of range: allowed 0 <= epsilon < 1")
    if confidence is not None and not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ConfigError(f"--confidence = {confidence!r} is out of range: allowed 0 < confidence < 1")
    if max_runs is not None and max_runs < 1:
        raise ConfigError(f"--max-runs = {max_runs} is out of range: allowed an integer >= 1")


def with_question(spec: VerifySpec, epsilon=None, confidence=None, max_runs=None) -> VerifySpec:
    """``spec`` with its epsilon, confidence or max_runs overridden (None keeps the spec's),
    each checked as :func:`load_verify` checks a file's.

    Raises:
      ConfigError: a value out of its range.
    """
    import dataclasses

    from .sweep import with_sizes

    _check_question(epsilon, confidence, max_runs)
    changes: dict[str, Any] = {}
    if epsilon is not None:
        changes["epsilon"] = float(epsilon)
    if confidence is not None:
        changes["confidence"] = float(confidence)
    if max_runs is not None:
        changes["sweep"] = with_sizes(spec.sweep, runs=max_runs)
    return dataclasses.replace(spec, **changes) if changes else spec


def look_alpha(look: int, confidence: float) -> float:
    """alpha_j = (1 - C) 6 / (pi^2 j^2), the error look j may spend (they sum to 1 - C).

    Args:
      look: j = 1, 2, ...
      confidence: C.

    Returns:
      alpha_j.
    """
    return (1.0 - confidence) * 6.0 / (math.pi**2 * look**2)


def decide(violations: int, runs: int, look: int, epsilon: float, confidence: float) -> dict:
    """The test at one look: its bounds at level 1 - alpha_j and the outcome if it settles.

    Args:
      violations: k so far.
      runs: n so far.
      look: j, 1-based.
      epsilon: the probability to certify below.
      confidence: C.

    Returns:
      ``{"look", "runs", "violations", "alpha", "upper", "lower", "outcome"}``: outcome
      ``"certified"``, ``"refuted"`` or None (go on).
    """
    alpha = look_alpha(look, confidence)
    upper = C.violation_upper_bound(violations, runs, 1.0 - alpha)
    lower = C.violation_lower_bound(violations, runs, 1.0 - alpha)
    outcome = None
    if violations and (epsilon == 0.0 or lower > epsilon):
        outcome = "refuted"
    elif epsilon > 0.0 and upper < epsilon:
        outcome = "certified"
    return {"look": look, "runs": runs, "violations": violations, "alpha": alpha, "upper": upper, "lower": lower,
            "outcome": outcome}


def operating_characteristic(p: float, epsilon: float, confidence: float, *, chunk: int, max_runs: int,
                              streams: int, seed: int = 0) -> tuple[dict, float | None]:
    """The test on ``streams`` Bernoulli(p) streams of known violation probability p, in looks of
    ``chunk`` draws up to ``max_runs``: how often it certifies, refutes or stays undecided
    (benchmarks/sequential_error.py, docs/sweeps.md).

    Args:
      p: the streams' violation probability.
      epsilon: the probability to certify below.
      confidence: C.
      chunk: draws per look.
      max_runs: draws at most per stream.
      streams: independent streams.
      seed: the seed of ``numpy.random.default_rng``.

    Returns:
      ``({"certified": share, "refuted": share, "undecided": share}, median runs of the decided
      streams or None)``.
    """
    rng = np.random.default_rng(seed)
    outcomes, used = [], []
    for _ in range(streams):
        k = n = 0
        outcome = None
        for look in range(1, max_runs // chunk + 1):
            k += int(rng.binomial(chunk, p))
            n += chunk
            outcome = decide(k, n, look, epsilon, confidence)["outcome"]
            if outcome:
                break
        outcomes.append(outcome or "undecided")
        used.append(n)
    names, runs = np.array(outcomes), np.array(used)
    decided = names != "undecided"
    share = {o: float(np.mean(names == o)) for o in OUTCOMES}
    return share, (float(np.median(runs[decided])) if decided.any() else None)


@dataclass
class VerifyResult:
    """What :func:`verify` returns."""

    outcome: str
    """``"certified"``, ``"refuted"`` or ``"undecided"``."""
    runs: int
    """The runs the test used."""
    violations: int
    """The violations among them."""
    report: dict
    """``verify.json``'s content (the looks, the bounds, the fixed-sample count, provenance)."""
    line: str
    """The one-line outcome ``fmomr verify`` prints last."""
    out: Path | None = None
    """The output directory, or None."""
    table: Any = field(default=None, repr=False)
    """The runs used, one row each (pyarrow), in run-id order."""

    @property
    def exit_status(self) -> int:
        """0 certified, 3 refuted, 4 undecided."""
        return OUTCOMES[self.outcome]


def _violations(table) -> np.ndarray:
    held = table.column("within_bound.all").to_numpy(zero_copy_only=False).astype(bool)
    ok = table.column("status").to_numpy(zero_copy_only=False) == 0
    return ~(held & ok)


def counterexample(spec: SweepSpec, table) -> int:
    """The run to replay: the first failed run (diverged, non-finite), else the violating run
    with the largest settling time / T (never settled: infinite), lowest run id on ties."""
    from ..engine.metrics import AXES

    ids = table.column("run_id").to_numpy()
    status = table.column("status").to_numpy(zero_copy_only=False)
    bad = _violations(table)
    if np.any(bad & (status != 0)):
        return int(ids[np.flatnonzero(bad & (status != 0))[0]])
    ratio = np.stack([np.nan_to_num(table.column(f"settling_time.{a}").to_numpy(zero_copy_only=False).astype(float)
                                    / table.column(f"bound.{a}").to_numpy(zero_copy_only=False).astype(float),
                                    nan=np.inf) for a in AXES], axis=1).max(axis=1)
    ratio = np.where(bad, ratio, -np.inf)
    return int(ids[int(np.argmax(ratio))])


def verify(source, *, epsilon: float | None = None, confidence: float | None = None,
           max_runs: int | None = None, sets=(), out=None, resume: bool = False, progress: bool = True,
           executor=None, log=None) -> VerifyResult:
    """Sample the sweep's distribution until the violation probability is settled (module docstring).

    Args:
      source: a :class:`VerifySpec` (:func:`load_verify`), or a sweep file with ``epsilon``.
      epsilon: the probability to certify below: needed with a file; with a spec, overrides its own.
      confidence: C (default 0.95 with a file); with a spec, overrides its own.
      max_runs: the runs at most (default the file's ``[sweep] runs``); with a spec, overrides its own.
      sets: with a file: ``SECTION.KEY=VALUE`` overrides; refused with a :class:`VerifySpec`
        (its config is resolved: give them to :func:`load_verify`).
      out: write the chunks, ``verify.json`` and (refuted) ``worst_run.toml`` here; resumable.
      resume: finish the interrupted verification in ``out``, reusing its chunks (refused
        without ``out``).
      progress: a progress bar on stderr (runs against ``max_runs``).
      executor: where the chunks run (:mod:`fmomr_jax.experiments.executor`): None or the local
        one, here; a Dask one, as tasks, as many at once as it has workers (a chunk computed
        beyond the stopping look is kept on disk and not used).
      log: a function taking one line of text (default: print to stderr).

    Returns:
      :class:`VerifyResult`.

    Raises:
      ConfigError: bad input (an argument that would change nothing, above, included), before
        anything compiles.
    """
    import pyarrow as pa

    from .sweep import BlockRunner, chunk_task, group_settings, plan, reproducibility, run_chunk, run_config
    from .sweep_store import SweepStore

    log = log or (lambda line: print(line, file=sys.stderr))
    if isinstance(source, VerifySpec):
        refuse_sets(sets, source, "load_verify")
        spec = with_question(source, epsilon=epsilon, confidence=confidence, max_runs=max_runs)
    else:
        if epsilon is None:
            raise ConfigError("verify needs epsilon: allowed 0 <= epsilon < 1")
        spec = load_verify(source, epsilon=epsilon, confidence=C.DEFAULT_CONFIDENCE if confidence is None else confidence,
                           max_runs=max_runs, sets=sets)
    sweep = spec.sweep
    remote = executor is not None and executor.name != "local"
    if remote and out is None:
        raise ConfigError(f"--executor {executor.name} needs --out DIR: its workers write the chunks there")
    if resume and out is None:
        raise ConfigError("resume = True needs out: allowed the directory of the interrupted verification")
    groups, chunks = plan(sweep)
    settings = group_settings(sweep, groups[0])
    store = SweepStore(out, spec.identity(), resume).open() if out is not None else None
    runner = BlockRunner(sweep.block)
    window = max(1, int(executor.workers)) if remote else 1

    t0 = time.perf_counter()
    tables: list = []
    looks: list[dict] = []
    k = n = 0
    computed = reused = 0
    bar = progress_bar(spec.max_runs, desc="verify", unit="run", enabled=progress, smoothing=0.1)
    pending: dict[int, Any] = {}  # remote: chunk index -> its table once a worker wrote it
    try:
        for j, chunk in enumerate(chunks, 1):
            table = None
            if store is not None and resume:
                table, _ = store.load_chunk(chunk.index, chunk.run_ids)
                reused += table is not None
            if table is None and remote:
                if chunk.index not in pending:
                    ahead = [c for c in chunks[j - 1:j - 1 + window] if c.index not in pending]
                    task = _remote_task(chunk_task, sweep, str(out), groups)
                    for c, _info in executor.map_unordered(task, ahead, label="verify_chunk"):
                        pending[c.index] = True
                        computed += 1
                table, _ = store.load_chunk(chunk.index, chunk.run_ids)  # type: ignore[union-attr]
            elif table is None:
                table = run_chunk(sweep, chunk, settings, runner, group=groups[0])
                computed += 1
                if store is not None:
                    store.write_chunk(chunk.index, table)
            assert table is not None
            tables.append(table)
            k += int(_violations(table).sum())
            n += int(chunk.run_ids.size)
            bar.update(int(chunk.run_ids.size))
            looks.append(decide(k, n, j, spec.epsilon, spec.confidence))
            if looks[-1]["outcome"] is not None:
                break
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    outcome = looks[-1]["outcome"] or "undecided"
    used = pa.concat_tables(tables)
    fixed = C.runs_for(spec.epsilon, spec.confidence) if spec.epsilon > 0 else None
    low, high = C.violation_interval(k, n, spec.confidence)
    report: dict[str, Any] = {
        "outcome": outcome,
        "epsilon": spec.epsilon,
        "confidence": spec.confidence,
        "runs": n,
        "violations": k,
        "max_runs": spec.max_runs,
        "fixed_sample_runs": fixed,
        "test": ("Clopper-Pearson bounds at each look j at level 1 - alpha_j, alpha_j = (1 - C) 6 / (pi^2 j^2) "
                 "(alpha spending, union bound over looks)"),
        "assumption": C.ASSUMPTION,
        "looks": looks,
        "violation_interval_fixed_n": [low, high],
        "counterexample": None,
        "timing": {"wall_s": wall, "compile_s": runner.compile_s, "compilations": runner.compilations,
                   "chunks_computed": computed, "chunks_reused": reused},
        "reproduce": reproducibility(sweep, runner.devices),
    }
    if outcome == "refuted":
        run_id = counterexample(sweep, used)
        report["counterexample"] = {"run_id": run_id}
        if store is not None:
            import tomli_w

            store.write("worst_run.toml", tomli_w.dumps(run_config(sweep, used, run_id)).encode())
            report["counterexample"]["reproduce"] = f"fmomr simulate --config {store.out / 'worst_run.toml'}"
    line = outcome_line(report, store.out if store is not None else None)
    if spec.falsify is not None:
        line = _join_falsification(spec, report, line, out, resume, progress, executor, log)
        outcome = report["outcome"]
    report["line"] = line
    if store is not None:
        from .sweep import jsonable

        store.write("verify.json", (json.dumps(jsonable(report), indent=2) + "\n").encode())
    return VerifyResult(outcome, n, k, report, line, store.out if store is not None else None, used)


def _join_falsification(spec: VerifySpec, report: dict, line: str, out, resume: bool, progress: bool, executor,
                        log) -> str:
    """Search the same set with the falsifier and join its worst case to the statistical line. A
    violation it finds overrides a certificate: the outcome becomes refuted, and the line says so."""
    from .falsification import falsify

    where = Path(out) / "falsify" if out is not None else None
    found = falsify(spec.falsify, out=where, resume=resume, progress=progress, executor=executor, log=log)
    worst = found.report["worst"]
    replay = f"replay: {where / 'worst.toml'}" if where is not None else "replay: --out DIR writes worst.toml"
    inputs = ", ".join(f"{k} = {_short(v)}" for k, v in worst["inputs"].items())
    report["falsification"] = {"budget": spec.falsify.budget, "methods": list(spec.falsify.methods),
                               "worst_margin": worst["margin"], "method": worst["method"], "inputs": worst["inputs"],
                               "verdict": found.verdict}
    joined = (f"statistical: {line}; worst case found: margin {worst['margin']:.4g} at {inputs} ({replay})")
    if worst["margin"] < 0 and report["outcome"] != "refuted":
        was = report["outcome"]
        report["outcome"] = "refuted"
        report["overridden"] = f"the falsifier found a violation: it overrides the statistical outcome ({was})"
        joined = f"refuted by the falsifier (it overrides the statistical {was}): " + joined
    return joined


def _short(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _remote_task(chunk_task, sweep, out, groups):
    import functools

    return functools.partial(chunk_task, sweep, out, groups)


def outcome_line(report: dict, out: Path | None = None) -> str:
    """The last line: the outcome, the runs used against the fixed-sample count, the bound.

    Args:
      report: :func:`verify`'s report.
      out: the output directory (names the counterexample's file).

    Returns:
      The line.
    """
    n, k, eps, conf = report["runs"], report["violations"], report["epsilon"], report["confidence"]
    last = report["looks"][-1]
    level = f"{100 * conf:g} %"
    fixed = report["fixed_sample_runs"]
    against = f" (a fixed-sample test needs {fixed:,} clean runs)" if fixed else ""
    if report["outcome"] == "certified":
        return (f"certified: violation probability below {C.format_probability(eps)} at {level} confidence after "
                f"{n:,} runs{against}, {k:,} violations; its bound {C.format_probability(last['upper'])} at look "
                f"{last['look']} ({C.METHOD}, sequential, {C.ASSUMPTION})")
    if report["outcome"] == "refuted":
        where = f" (replay: {out / 'worst_run.toml'})" if out is not None else ""
        if eps == 0.0:
            why = "a violation with epsilon = 0"
        else:
            why = f"violation probability above {C.format_probability(last['lower'])} > {C.format_probability(eps)}"
        return (f"refuted: {why} at {level} confidence after {n:,} runs, {k:,} violations; counterexample run "
                f"{report['counterexample']['run_id']}{where}")
    return (f"undecided after {n:,} runs (at most {report['max_runs']:,}){against}: {k:,} violations, violation "
            f"probability in [{C.format_probability(last['lower'])}, {C.format_probability(last['upper'])}] at look "
            f"{last['look']}'s level against epsilon = {C.format_probability(eps)}")


__all__ = ["OUTCOMES", "VerifyResult", "VerifySpec", "counterexample", "decide", "load_verify", "look_alpha",
           "operating_characteristic", "outcome_line", "verify", "with_question"]
