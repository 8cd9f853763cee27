"""A falsification's outputs: the report, the evaluations table, the worst case, plots.

``report.json`` has exactly the issue's schema::

    {"methods": {NAME: {"best_margin", "budget_to_first_violation", "evaluations", "budget_spent"}},
     "worst": {"method", "margin", "inputs"}}

``best_margin`` is the method's lowest margin re-simulated in float64 with the hard limits;
``budget_to_first_violation`` the budget spent (forward equivalents) when the method first
evaluated a point with margin < 0, null if it never did. Everything else (the gradient's
cost, timings, the machine, each method's verified candidate) is in ``search.json``.

An output directory is written with :func:`fmomr_jax.experiments.sweep_store.atomic_write`; each finished
method is kept as ``methods/NAME.parquet`` so that ``--resume`` skips it.
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
from pathlib import Path

import numpy as np

from ..config import merge, validate
from ..engine.metrics import AXES, STATUS_NAMES
from ..errors import ConfigError
from .falsify_records import FalsifyResult, MethodLog
from .sweep_store import OutputError, atomic_write

# ---------------------------------------------------------------------------------------------
# The output directory
# ---------------------------------------------------------------------------------------------


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    return x


class Store:
    """``out``: ``search_identity.json`` (what is searched; a resume must match it),
    ``methods/NAME.parquet`` per finished method, ``gradient_cost.json`` once measured."""

    def __init__(self, out, identity: dict, resume: bool):
        self.root = Path(out)
        try:
            (self.root / "methods").mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"cannot create {self.root}: {err.strerror or type(err).__name__}") from None
        self.identity = json.loads(json.dumps(_jsonable(identity)))
        marker = self.root / "search_identity.json"
        if resume and marker.exists():
            if json.loads(marker.read_text()) != self.identity:
                raise ConfigError(f"--resume: {self.root} holds another search (its file, budget, methods or seed "
                                  f"differ): allowed the same search, or a new --out")
        elif not resume:
            for old in (self.root / "methods").glob("*.parquet"):
                old.unlink()
            (self.root / "gradient_cost.json").unlink(missing_ok=True)
        self.resume = resume
        self.write("search_identity.json", json.dumps(self.identity, indent=1).encode())

    def write(self, name: str, data: bytes):
        atomic_write(self.root / name, data)

    def load_cost(self):
        path = self.root / "gradient_cost.json"
        return json.loads(path.read_text())["gradient_cost"] if self.resume and path.exists() else None

    def save_cost(self, cost: float):
        self.write("gradient_cost.json", json.dumps({"gradient_cost": cost}).encode())

    def save_method(self, log, space):
        import pyarrow as pa
        import pyarrow.parquet as pq

        buf = io.BytesIO()
        pq.write_table(pa.table({k: pa.array(v) for k, v in method_columns(log, space).items()}), buf)
        self.write(f"methods/{log.method}.parquet", buf.getvalue())

    def load_method(self, method: str, space):
        """The finished method's :class:`~fmomr_jax.experiments.falsify_records.MethodLog`, or None."""
        path = self.root / "methods" / f"{method}.parquet"
        if not (self.resume and path.exists()):
            return None
        import pyarrow.parquet as pq

        table = pq.read_table(path).to_pydict()
        z = np.column_stack([np.asarray(table[f"z[{j}]"], np.float64) for j in range(space.dim)])
        outputs = {
            "margin": np.asarray(table["margin"]),
            "margin_axes": np.column_stack([table[f"margin.{a}"] for a in AXES]),
            "smooth_margin": np.asarray(table["smooth_margin"]),
            "time_margin": np.column_stack([table[f"time_margin.{a}"] for a in AXES]),
            "settling_time": np.column_stack([table[f"settling_time.{a}"] for a in AXES]),
            "predicted": np.column_stack([table[f"predicted.{a}"] for a in AXES]),
            "within_bound": np.column_stack([table[f"within_bound.{a}"] for a in AXES]),
            "status": np.asarray(table["status"], np.int32),
        }
        log = MethodLog(method, [z], [outputs], [np.asarray(table["budget"])], [np.asarray(table["step"])])
        log.spent = float(table["budget"][-1]) if table["budget"] else 0.0
        return log


def method_columns(log, space) -> dict:
    """One method's evaluations as table columns, in evaluation order."""
    t = log.table()
    n = t["z"].shape[0]
    cols = {"method": np.array([log.method] * n, object), "order": np.arange(n), "step": t["step"],
            "budget": t["budget"], "margin": t["margin"], "smooth_margin": t["smooth_margin"],
            "violation": t["margin"] < 0}
    for i, a in enumerate(AXES):
        cols[f"margin.{a}"] = t["margin_axes"][:, i]
    for name in ("time_margin", "settling_time", "predicted", "within_bound"):
        for i, a in enumerate(AXES):
            cols[f"{name}.{a}"] = t[name][:, i]
    cols["status"] = t["status"].astype(np.int8)
    cols["status_name"] = np.array([STATUS_NAMES[int(s)] for s in t["status"]], object)
    cols.update(space.columns(t["z"]))
    for j in range(space.dim):
        cols[f"z[{j}]"] = t["z"][:, j]
    return cols


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------


def best_curve(budget, margin):
    """(budget, best margin so far) at each evaluation, in order."""
    return np.asarray(budget, np.float64), np.minimum.accumulate(np.asarray(margin, np.float64))


def best_within(budget, margin, limit: float) -> float:
    """The lowest margin among the evaluations made within ``limit`` budget (inf if none)."""
    budget, margin = np.asarray(budget), np.asarray(margin)
    inside = budget <= limit + 1e-9
    return float(np.min(margin[inside])) if inside.any() else math.inf


def _machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "loadavg": list(os.getloadavg())}


def assemble(spec, logs: dict, verifier, gradient_cost, measured, evaluator, timings: dict, wall: float):
    """The report, the search record, the evaluations and the verdict of a finished search."""
    import jax

    tables = {m: log.table() for m, log in logs.items()}
    best_index = {m: int(np.argmin(t["margin"])) for m, t in tables.items()}
    candidates = np.stack([tables[m]["z"][best_index[m]] for m in logs])
    checked = verifier(candidates)
    methods, verified = {}, {}
    for j, m in enumerate(logs):
        t = tables[m]
        violations = np.flatnonzero(t["margin"] < 0)
        methods[m] = {
            "best_margin": float(checked["margin"][j]),
            "budget_to_first_violation": float(t["budget"][violations[0]]) if violations.size else None,
            "evaluations": int(t["z"].shape[0]),
            "budget_spent": float(logs[m].spent),
        }
        verified[m] = {
            "search_margin": float(t["margin"][best_index[m]]),
            "found_at_budget": float(t["budget"][best_index[m]]),
            "margin_axes": dict(zip(AXES, checked["margin_axes"][j].tolist())),
            "time_margin": dict(zip(AXES, checked["time_margin"][j].tolist())),
            "settling_time": dict(zip(AXES, checked["settling_time"][j].tolist())),
            "predicted_band_entry": dict(zip(AXES, checked["predicted"][j].tolist())),
            "within_bound": dict(zip(AXES, [bool(v) for v in checked["within_bound"][j]])),
            "status": STATUS_NAMES[int(checked["status"][j])],
            "inputs": spec.space.inputs(candidates[j]),
            "z": candidates[j].tolist(),
        }
    worst_method = min(logs, key=lambda m: (methods[m]["best_margin"], list(logs).index(m)))
    report = {
        "methods": methods,
        "worst": {"method": worst_method, "margin": methods[worst_method]["best_margin"],
                  "inputs": verified[worst_method]["inputs"]},
    }
    search = {
        "source": spec.source,
        "seed": spec.seed,
        "budget": spec.budget,
        "methods": list(spec.methods),
        "dimension": spec.space.dim,
        "space": spec.space.describe(),
        "gradient_cost": gradient_cost if "gradient" in spec.methods else None,
        "gradient_cost_measured": measured is not None,
        "gradient_is_exact": evaluator.gradient_is_exact,
        "gradient_settings": {"saturation": evaluator.gradient_settings.saturation,
                              "checkpoint_segments": evaluator.gradient_settings.checkpoint_segments},
        "temperature": spec.temperature,
        "options": {k: getattr(spec, k) for k in ("block", "starts", "screen", "learning_rate",
                                                  "cmaes_population", "cmaes_sigma")},
        "candidates": verified,
        "verification": "float64, hard limits (settings.saturation = 'hard'), the file's t_final",
        "compilations": evaluator.compilations,
        "compile_s": evaluator.compile_s,
        "method_seconds": timings,
        "wall_s": wall,
        "machine": _machine(),
        "versions": {"jax": jax.__version__, "numpy": np.__version__, "python": platform.python_version()},
        "config": spec.config.data,
    }
    parts: dict[str, list] = {}
    for log in logs.values():
        for k, v in method_columns(log, spec.space).items():
            parts.setdefault(k, []).append(v)
    evaluations = {k: np.concatenate(v) for k, v in parts.items()}
    return FalsifyResult(report, search, evaluations, verdict(report, search, tables), logs=logs)


def verdict(report: dict, search: dict, tables: dict) -> str:
    """One line: the worst margin, the method and budget that found it, the others at that budget."""
    worst = report["worst"]
    m = worst["method"]
    found = search["candidates"][m]["found_at_budget"]
    others = ", ".join(f"{o} {best_within(t['budget'], t['margin'], found):.3g}" for o, t in tables.items() if o != m)
    what = "bound broken" if worst["margin"] < 0 else "no violation found"
    axes = search["candidates"][m]["margin_axes"]
    axis = min(axes, key=lambda a: axes[a])
    line = (f"{what}: worst margin {worst['margin']:.4g} on {axis} (rho/b, float64, hard limits), found by {m} "
            f"after {found:,.0f} of {search['budget']:,} simulations")
    return line + (f"; at that budget: {others}" if others else "")


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def worst_config(spec, inputs: dict) -> dict:
    """The full config of a point (``fmomr simulate --config`` reproduces it)."""
    data = spec.config.data
    for path, value in inputs.items():
        section, key = path.split(".")
        data = merge(data, {section: {key: value}})
    return validate(data)


def plot_budget(curves: dict, path, title: str = "Best margin against budget"):
    """Best margin so far against budget spent, per method: ``curves[method]`` a list of
    ``(budget, best)`` arrays, one per seed; the median over seeds, and its min-max spread."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for j, (method, runs) in enumerate(curves.items()):
        top = max(float(b[-1]) for b, _ in runs)
        grid = np.linspace(0.0, top, 200)
        rows = []
        for b, best in runs:
            idx = np.searchsorted(b, grid, side="right") - 1
            rows.append(np.where(idx >= 0, best[np.maximum(idx, 0)], np.nan))
        ys = np.array(rows)
        color = f"C{j}"
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                median = np.nanmedian(ys, axis=0)
                low, high = np.nanmin(ys, axis=0), np.nanmax(ys, axis=0)
        ax.plot(grid, median, color=color, lw=1.6, label=f"{method}" + (f" (median of {len(runs)})" if len(runs) > 1
                                                                            else ""))
        if len(runs) > 1:
            ax.fill_between(grid, low, high, color=color, alpha=0.2, lw=0)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    # Linear within +-1 band (where "holds" and "barely broken" differ), logarithmic beyond:
    # a deep violation found by one seed would flatten every other curve on a linear axis.
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("budget spent [closed-loop simulations]")
    ax.set_ylabel("best margin so far (rho / b, symlog)")
    ax.set_title(title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data


def _png(plot, *args) -> bytes:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        target = Path(d) / "figure.png"
        plot(*args, target)
        return target.read_bytes()


def write_outputs(result, spec, store: Store, plots: bool = True):
    """evaluations.parquet, search.json, worst.toml, budget.png, the worst case's plots and
    report.json (written last: a directory with report.json is complete)."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    import tomli_w

    buf = io.BytesIO()
    pq.write_table(pa.table({k: pa.array(v) for k, v in result.evaluations.items()}), buf)
    store.write("evaluations.parquet", buf.getvalue())
    worst = result.report["worst"]
    config = worst_config(spec, worst["inputs"])
    header = (f"# The worst case a falsification found ({worst['method']}, margin {worst['margin']:.6g}):\n"
              f"#   fmomr simulate --config {store.root / 'worst.toml'}\n")
    store.write("worst.toml", (header + tomli_w.dumps(config)).encode())
    result.search["reproduce"] = f"fmomr simulate --config {store.root / 'worst.toml'}"
    if plots:
        from ..config import build_params, build_settings
        from ..engine.closed_loop import simulate
        from ..paper.plotting import plot_errors, plot_trajectory

        curves = {m: [best_curve(log.table()["budget"], log.table()["margin"])] for m, log in result.logs.items()}
        store.write("budget.png", plot_budget(curves, None, f"Best margin against budget (seed {spec.seed})"))
        settings = build_settings(config).replace(record=True, dtype="float64", saturation="hard")
        run = simulate(build_params(config), settings)
        store.write("worst_trajectory.png", _png(plot_trajectory, run.series))
        store.write("worst_errors.png", _png(lambda s, p: plot_errors(s, run.metrics["bound"], settings.band, p),
                                             run.series))
    store.write("search.json", (json.dumps(_jsonable(result.search), indent=1) + "\n").encode())
    store.write("report.json", (json.dumps(_jsonable(result.report), indent=1) + "\n").encode())


__all__ = ["Store", "assemble", "best_curve", "best_within", "method_columns", "plot_budget", "verdict",
           "worst_config", "write_outputs"]
