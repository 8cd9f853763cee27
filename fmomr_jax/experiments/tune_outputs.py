"""What a tuning hands back and writes: :class:`TuneResult`, ``tuned.toml`` (the tuning
file's config part with the tuned values), ``report.json``, ``history.csv``, the loss plot and
a verification sweep file of the tuned gains."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

from .tune_spec import TuneSpec


@dataclass
class TuneResult:
    """Outcome of :func:`~fmomr_jax.tune`: tuned values (natural units), history rows and the report."""

    initial: dict
    """The starting values, ``{path: float or list}``, in the fields' units."""
    tuned: dict
    """The values handed back, the same form."""
    history: list
    """The chosen path's rows: step, loss, grad_norm, each tuned value."""
    report: dict
    """``report.json``'s content: the hard-limit metrics before and after on both batches, the
    training objective before and after, every path's outcome and every round's verification."""
    stopped: str
    """Why the loop ended (steps done, early stopping, the target met)."""
    paths: list = field(default_factory=list)
    """Every path's history in the last round (the chosen one too)."""
    rounds: list = field(default_factory=list)
    """Per round: the training runs, the chosen path, the fresh verification."""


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


__all__ = ["TuneResult", "plot_loss", "tuned_overrides", "verification_sweep", "write_history", "write_outputs"]
