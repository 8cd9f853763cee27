"""``fmomr simulate``: one closed loop, a metrics table, and with ``--out`` its files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from . import add_config_arguments


def register(sub):
    p = sub.add_parser("simulate", help="simulate one closed loop and print its metrics")
    add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", help="write metrics.json, rollout.npz, trajectory.png, errors.png")
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import load_config  # validate before importing/compiling anything heavy

    cfg = load_config(args.preset, args.config, args.sets)

    import numpy as np

    from ...engine.closed_loop import simulate
    from ...engine.results import format_table, metrics_to_dict

    settings = cfg.settings
    if args.out:
        settings = settings.replace(record=True)
    result = simulate(cfg.params, settings)
    summary = metrics_to_dict(result.metrics)
    print(format_table(summary))
    if args.out:
        from ...paper.plotting import plot_errors, plot_trajectory

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(summary, indent=2))
        series = result.series
        assert series is not None  # settings.record is on with --out
        arrays: dict[str, Any] = {k: np.asarray(v) for k, v in series.items()}
        np.savez_compressed(out / "rollout.npz", **arrays)
        plot_trajectory(series, out / "trajectory.png")
        plot_errors(series, result.metrics["bound"], settings.band, out / "errors.png")
        (out / "config.toml").write_text(cfg.to_toml())
        print(f"wrote {out}/metrics.json, rollout.npz, trajectory.png, errors.png, config.toml")
    return 0
