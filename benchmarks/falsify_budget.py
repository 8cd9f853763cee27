"""Does gradient search find the worst case sooner than the black-box methods?

Runs ``fmomr falsify`` on the shipped search files (default: ``falsify/torque_limit.toml``, the
rare violation, and ``falsify/disturbance.toml``, the 16-parameter disturbance) for each seed,
every method at the file's budget. Per file and method it prints the median and the range over
the seeds of the best margin (re-simulated in float64, hard limits) and of the budget to the
first violation (in closed-loop simulations; a seed without a violation counts as "none" and
is left out of the median, which then says over how many seeds it is), and the measured cost
of one gradient evaluation. It writes ``falsify_budget.json`` (every number, the machine and
its load average before and after) and one ``budget_<file>.png`` per file (median and min-max
spread of the best margin so far against budget) into ``--out``.

    .venv/bin/python benchmarks/falsify_budget.py [--files falsify/torque_limit.toml,falsify/disturbance.toml]
        [--seeds 10] [--budget N] [--out docs/figures/falsification]

The question, in numbers: on the disturbance file, does gradient search need at most a tenth of
uniform random's budget to the first violation, and at most half of CMA-ES's?
"""

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

from fmomr_jax.experiments.falsification import falsify, load_falsify
from fmomr_jax.experiments.falsify_report import best_curve, plot_budget

ROOT = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.exists() else []
    models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return models[0] if models else platform.processor()


def summary(values):
    found = [v for v in values if v is not None]
    # A seed that found nothing counts as beyond the budget: the median over every seed.
    censored = statistics.median([math.inf if v is None else v for v in values]) if values else None
    if not found:
        return {"median": None, "min": None, "max": None, "seeds": 0, "median_all_seeds": censored}
    return {"median": statistics.median(found), "min": min(found), "max": max(found), "seeds": len(found),
            "median_all_seeds": censored}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--files", default="falsify/torque_limit.toml,falsify/disturbance.toml")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--budget", type=int, default=None, help="override each file's budget")
    parser.add_argument("--out", default="docs/figures/falsification")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"machine": {"platform": platform.platform(), "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
                          "loadavg_start": list(os.getloadavg())},
              "seeds": args.seeds, "files": {}}
    started = time.perf_counter()
    for name in args.files.split(","):
        path = ROOT / name if not Path(name).is_absolute() else Path(name)
        spec = load_falsify(path, budget=args.budget)
        rows, curves, costs = [], {m: [] for m in spec.methods}, []
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            result = falsify(spec, seed=seed, progress=False, log=lambda line: None)
            costs.append(result.search["gradient_cost"])
            for m, log in result.logs.items():
                t = log.table()
                curves[m].append(best_curve(t["budget"], t["margin"]))
            rows.append({"seed": seed, "report": result.report, "gradient_cost": result.search["gradient_cost"],
                         "seconds": time.perf_counter() - t0, "verdict": result.verdict})
            print(f"{path.name} seed {seed}: {result.verdict} ({time.perf_counter() - t0:.1f} s, gradient cost "
                  f"{result.search['gradient_cost']:.3g})", flush=True)
        per_method = {}
        for m in spec.methods:
            firsts = [r["report"]["methods"][m]["budget_to_first_violation"] for r in rows]
            per_method[m] = {
                "best_margin": summary([r["report"]["methods"][m]["best_margin"] for r in rows]),
                "budget_to_first_violation": summary(firsts),
                "seeds_with_violation": sum(f is not None for f in firsts),
                "budget_spent": summary([r["report"]["methods"][m]["budget_spent"] for r in rows]),
            }
        record["files"][name] = {"budget": spec.budget, "dimension": spec.space.dim, "methods": per_method,
                                 "gradient_cost": summary(costs), "runs": rows}
        png = plot_budget(curves, out / f"budget_{path.stem}.png",
                          f"{path.name}: best margin against budget ({args.seeds} seeds)")
        del png
        print(f"\n{name} (budget {spec.budget}, {spec.space.dim} dimensions, gradient cost median "
              f"{record['files'][name]['gradient_cost']['median']:.3g} simulations):")
        print(f"{'method':>9} | best margin: median [min, max] | first violation: median of all seeds (none = "
              f"beyond the budget); median [min, max] of the seeds that found one (how many)")
        for m, s in per_method.items():
            b, f = s["best_margin"], s["budget_to_first_violation"]
            first = (f"{f['median_all_seeds']:.0f}; {f['median']:.0f} [{f['min']:.0f}, {f['max']:.0f}] "
                     f"({s['seeds_with_violation']} of {args.seeds})" if f["median"] is not None
                     else f"none (0 of {args.seeds})")
            print(f"{m:>9} | {b['median']:.4g} [{b['min']:.4g}, {b['max']:.4g}] | {first}")
        print(flush=True)
    record["machine"]["loadavg_end"] = list(os.getloadavg())
    record["wall_s"] = time.perf_counter() - started
    (out / "falsify_budget.json").write_text(json.dumps(record, indent=1, default=float) + "\n")
    print(f"load average {record['machine']['loadavg_start'][0]:.2f} -> {record['machine']['loadavg_end'][0]:.2f}; "
          f"wrote {out}/falsify_budget.json and budget_*.png")


if __name__ == "__main__":
    main()
