"""Does the shipped tuning example give a good result whatever the last bit?

Runs ``fmomr tune`` on the example (default ``tuning/torque_limit.toml``, with its own
``restarts`` and ``rounds``) from rounding-level perturbations of its start gains: every
tuned field x becomes x (1 + eps s), s = +-1 drawn per entry, for each eps (relative 1e-12 ...
1e-9). With ``--float32`` it also tunes once in float32. Each result is verified the way the
README does: the ``sweep_tuned.toml`` it writes, 1,024 fresh runs over 10 s, hard limits, in
float64. It prints one line per tuning and the spread of the verified share, in percentage points.

    .venv/bin/python benchmarks/tune_robustness.py [--file F] [--eps 1e-12,1e-11,1e-10,3e-10,1e-9]
        [--float32] [--runs 1024] [--t-final 10] [--out DIR]

Target: every perturbation >= 99 % of the 1,024 runs within the bound, spread <= 1 point.
"""

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from fmomr_jax.config import Config, validate
from fmomr_jax.experiments.sweep import sweep
from fmomr_jax.experiments.tune_outputs import verification_sweep
from fmomr_jax.experiments.tune_spec import load_tuning_file
from fmomr_jax.experiments.tuning import tune

ROOT = Path(__file__).resolve().parents[1]


def perturbed(cfg: Config, fields, eps: float, seed: int) -> Config:
    data = copy.deepcopy(cfg.data)
    rng = np.random.default_rng(seed)
    for path in fields:
        section, key = path.split(".")
        value = np.asarray(data[section][key], float)
        sign = rng.choice([-1.0, 1.0], size=value.shape)
        new = value * (1.0 + eps * sign)
        data[section][key] = new.tolist() if new.ndim else float(new)
    return Config(validate(data))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--file", default=str(ROOT / "tuning/torque_limit.toml"))
    parser.add_argument("--eps", default="1e-12,1e-11,1e-10,3e-10,1e-9")
    parser.add_argument("--float32", action="store_true", help="also tune once in float32 (eps 0)")
    parser.add_argument("--runs", type=int, default=1024)
    parser.add_argument("--t-final", type=float, default=10.0)
    parser.add_argument("--out", default=None, help="write robustness.json here")
    args = parser.parse_args(argv)

    cfg, spec, overrides = load_tuning_file(args.file)
    cases = [(float(e), "float64") for e in args.eps.split(",") if e] + ([(0.0, "float32")] if args.float32 else [])
    print(f"{args.file}: restarts {spec.restarts}, rounds {spec.rounds}, target {spec.target:g}; "
          f"verified by {args.runs} fresh runs x {args.t_final:g} s, hard limits, float64")
    rows = []
    for i, (eps, dtype) in enumerate(cases):
        start = perturbed(cfg, spec.fields, eps, seed=i)
        if dtype == "float32":
            data = copy.deepcopy(start.data)
            data["settings"]["dtype"] = "float32"
            start = Config(validate(data))
        t0 = time.perf_counter()
        result = tune(start, spec, log=None)
        tune_s = time.perf_counter() - t0
        check = verification_sweep(overrides, result.tuned, spec, runs=args.runs)
        check["settings"]["t_final"] = args.t_final
        check["settings"]["dtype"] = "float64"
        table = sweep(check, progress=False, plots=False, log=lambda line: None).table
        ok = table.column("status").to_numpy() == 0
        within = table.column("within_bound.all").to_numpy() & ok
        worst = {a: float(np.nanmax(table.column(f"settling_time.{a}").to_numpy())) for a in ("x", "y", "theta")}
        row = {"eps": eps, "dtype": dtype, "tune_s": tune_s, "held": int(within.sum()), "runs": int(within.size),
               "share": float(within.mean()), "worst_settling": worst,
               "rounds": [{k: v for k, v in r.items() if k not in ("train", "added")} for r in result.rounds],
               "tuned": result.tuned}
        rows.append(row)
        print(f"eps {eps:7.0e} {dtype}: {row['held']} of {row['runs']} within the bound ({row['share']:.1%}); "
              f"worst settling x {worst['x']:.3f} y {worst['y']:.3f} theta {worst['theta']:.3f} s; "
              f"tuned in {tune_s:.0f} s", flush=True)
    shares = [r["share"] for r in rows]
    spread = 100 * (max(shares) - min(shares))
    verdict = "met" if min(shares) >= 0.99 and spread <= 1.0 else "not met"
    print(f"verified share: min {min(shares):.1%}, max {max(shares):.1%}, spread {spread:.2f} percentage points; "
          f"target (>= 99 %, spread <= 1 point) {verdict}")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "robustness.json").write_text(json.dumps({"file": args.file, "rows": rows,
                                                                    "spread_points": spread}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
