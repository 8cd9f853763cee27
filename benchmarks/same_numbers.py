"""Same numbers before and after a change: fingerprint the shipped presets, sweeps and tuning file.

(``-S`` and a directory outside the checkout: an editable install's import hook, and the
current directory on ``sys.path``, would otherwise import the checkout's package, not the old
one; the line it prints names the package it fingerprinted.)

Writes one ``.npz`` of metrics from whatever ``fmomr_jax`` is imported, then compares two such
files key by key (bitwise, else the largest relative difference). Through the public API only,
so an older checkout can be fingerprinted the same way:

    git archive 7e4aeb8 | tar -x -C /tmp/before
    cd /tmp && PYTHONPATH=/tmp/before:$REPO/.venv/lib/python3.11/site-packages \
        $REPO/.venv/bin/python -S $REPO/benchmarks/same_numbers.py write /tmp/before.npz && cd $REPO
    .venv/bin/python benchmarks/same_numbers.py write /tmp/after.npz
    .venv/bin/python benchmarks/same_numbers.py compare /tmp/before.npz /tmp/after.npz

What it runs (over ``--t-final`` seconds, default 2, to keep it to a minute or two):
- each preset (paper, nominal) under each controller, one run each, metrics and final pose;
- the first ``--runs`` runs (default 256) of every shipped sweep file, every metric column;
- the tuning file's config, one run.
Exit status of ``compare``: 0 when every key of the first file is in the second and bitwise
equal, 1 otherwise (the report says by how much). A key only in the second (a new metric) is
listed as added and does not fail the comparison; a key missing from the second does.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONTROLLERS = ("ptc", "ptc_no_fnn", "smc", "fpfnnsmc")


def fingerprint(t_final: float, runs: int) -> dict[str, np.ndarray]:
    import fmomr_jax as fm

    # fm.sweep, or in a checkout of before it was top level the module fmomr_jax.sweep's function.
    sweep = fm.sweep if callable(getattr(fm, "sweep", None)) else importlib.import_module("fmomr_jax.sweep").sweep

    out = {}
    for preset in ("paper", "nominal"):
        for controller in CONTROLLERS:
            cfg = fm.load_config(preset, sets=[f"settings.t_final={t_final}", f"settings.controller={controller}"])
            r = fm.simulate(cfg.params, cfg.settings)
            for key, value in r.metrics.items():
                out[f"preset/{preset}/{controller}/{key}"] = np.asarray(value)
            out[f"preset/{preset}/{controller}/final_pose"] = np.asarray(r.final_state.pose)
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        table = sweep(str(path), runs=runs, sets=[f"settings.t_final={t_final}"], progress=False, plots=False,
                      log=lambda *_: None).table
        for name in table.column_names:
            column = table.column(name).to_numpy(zero_copy_only=False)
            if column.dtype.kind in "fiub":
                out[f"sweep/{path.stem}/{name}"] = column
    cfg = fm.load_config(config=str(ROOT / "tuning" / "torque_limit.toml"), sets=[f"settings.t_final={t_final}"],
                         extra_sections=("tune",))
    for key, value in fm.simulate(cfg.params, cfg.settings).metrics.items():
        out[f"tuning/torque_limit/{key}"] = np.asarray(value)
    return out


def compare(a: dict, b: dict) -> tuple[bool, list[str]]:
    """(every key of ``a`` bitwise equal in ``b``, the report's lines); keys only in ``b`` are added."""
    lines, same = [], True
    for key in sorted(set(a) | set(b)):
        if key not in b:
            lines.append(f"{key}: only in the first")
            same = False
            continue
        if key not in a:
            lines.append(f"{key}: added (only in the second)")
            continue
        x, y = np.atleast_1d(a[key]), np.atleast_1d(b[key])
        if x.shape != y.shape:
            lines.append(f"{key}: shapes {x.shape} and {y.shape}")
            same = False
        elif x.dtype.kind == "f" and y.dtype.kind == "f":
            bitwise = x.dtype == y.dtype and np.array_equal(x.view(np.uint8), y.view(np.uint8))
            if not bitwise:
                both = np.isfinite(x) & np.isfinite(y)
                nan_mismatch = int(np.sum(np.isnan(x) != np.isnan(y)))
                scale = np.maximum(np.abs(y[both]), 1e-300)
                rel = float(np.max(np.abs(x[both] - y[both]) / scale)) if both.any() else 0.0
                lines.append(f"{key}: not bitwise equal; max relative difference {rel:.3g}, NaN mismatches {nan_mismatch}")
                same = False
        elif not np.array_equal(x, y):
            lines.append(f"{key}: differs in {int(np.sum(x != y))} of {x.size} entries")
            same = False
    return same, lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Fingerprint the shipped presets, sweeps and tuning file, or "
                                                 "compare two fingerprints.")
    sub = parser.add_subparsers(dest="command", required=True)
    w = sub.add_parser("write", help="write the fingerprint of the imported fmomr_jax")
    w.add_argument("file")
    w.add_argument("--t-final", type=float, default=2.0)
    w.add_argument("--runs", type=int, default=256)
    c = sub.add_parser("compare", help="compare two fingerprints")
    c.add_argument("first")
    c.add_argument("second")
    args = parser.parse_args(argv)
    if args.command == "write":
        import fmomr_jax

        data = fingerprint(args.t_final, args.runs)
        np.savez(args.file, **data)
        print(f"{len(data)} arrays from {Path(fmomr_jax.__file__).parent} -> {args.file}")
        return 0
    a, b = dict(np.load(args.first)), dict(np.load(args.second))
    same, lines = compare(a, b)
    added = sum(1 for line in lines if line.endswith("added (only in the second)"))
    differing = [line for line in lines if not line.endswith("added (only in the second)")]
    print("\n".join(lines))
    print(f"all {len(a)} arrays of the first bitwise equal" + (f"; {added} added" if added else "")
          if same else f"{len(differing)} of {len(a)} arrays of the first differ or are missing")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
