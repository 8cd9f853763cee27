"""Gradient cost of the tuning objective.

For a batch of runs (default 256 start poses on a 1 m disk) over a horizon at Ts = 1 ms
(default 10 s), under a smooth 1e4 N m torque limit (the shipped example's setting):

- forward: the aggregated objective (``objectives.batch_loss``: the same rollouts as
  ``simulate_batch`` plus the objective integrals), jitted;
- gradient: ``value_and_grad`` of it with respect to (T_y, m_y, sigma_y, k_d), through a scan
  checkpointed in ``segments`` segments (default: the divisor of N nearest sqrt(N));
- memory: XLA's buffer plan of each compiled function (``memory_analysis()``: temporaries
  plus arguments and outputs), which is what grows with the horizon, and the process's peak
  resident set size at the end (includes the Python process and all compilations).

Compile and run times are reported apart; run times are medians of ``--repeats`` calls, as
wall time and as process CPU time (all threads): on a shared machine the CPU-time ratio is
the steadier measure of the gradient's extra work.
With ``--horizons`` the buffer plan is also compiled (not run) for several horizons, with and
without checkpoints, to show how memory grows.

    python benchmarks/gradient_cost.py                      # 256 runs x 10 s
    python benchmarks/gradient_cost.py --runs 256 --t-final 2 --horizons 0.5,1,2,5,10
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import fmomr_jax as fm
from fmomr_jax.experiments import distributions, objectives

PATHS = ("outer.T_y", "predefined_time.m_y", "predefined_time.sigma_y", "inner.k_d")
OBJECTIVE = objectives.Objective(iae=1.0, late=10.0, late_fraction=0.8)


def problem(runs: int, t_final: float, segments: int | None):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={t_final}", "limits.torque=1e4",
                                          "settings.saturation=smooth"])
    n = cfg.settings.n_steps
    segments = objectives.default_segments(n) if segments is None else segments
    settings = cfg.settings.replace(checkpoint_segments=segments)
    dists = distributions.parse_vary({"initial.pose": {"disk": 1.0, "heading": [-0.5, 0.5]}}, cfg.data)
    params = distributions.apply(cfg.params, distributions.sample(dists, runs, seed=0))
    axes = fm.batch_axes(params)
    x0 = jnp.array([float(fm.params.get_field(cfg.params, p)) for p in PATHS])

    def loss(x):
        p = fm.replace(params, **{path: x[i] for i, path in enumerate(PATHS)})
        return objectives.batch_loss(p, settings, OBJECTIVE, axes)[0]

    return loss, x0, settings


def memory_bytes(compiled) -> dict:
    m = compiled.memory_analysis()
    if m is None:
        return {}
    return {"temp": int(m.temp_size_in_bytes), "arguments": int(m.argument_size_in_bytes),
            "outputs": int(m.output_size_in_bytes)}


def timed(fn, x, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(x).compile()
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(x))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return compiled, compile_s, times, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=256)
    ap.add_argument("--t-final", type=float, default=10.0)
    ap.add_argument("--segments", type=int, default=None, help="checkpoint segments (default: ~sqrt(N))")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--horizons", default="", help="comma-separated horizons (s) for the memory plan only")
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    args = ap.parse_args(argv)

    loss, x0, settings = problem(args.runs, args.t_final, args.segments)
    grad = jax.value_and_grad(loss)
    fwd_c, fwd_compile, fwd_times, fwd_cpu = timed(loss, x0, args.repeats)
    grad_c, grad_compile, grad_times, grad_cpu = timed(grad, x0, args.repeats)
    fwd, g = statistics.median(fwd_times), statistics.median(grad_times)
    fwd_c_s, g_c_s = statistics.median(fwd_cpu), statistics.median(grad_cpu)
    run_steps = args.runs * settings.n_steps
    out = {
        "device": str(jax.devices()[0]),
        "runs": args.runs, "t_final": args.t_final, "dt": settings.dt, "steps": settings.n_steps,
        "segments": settings.checkpoint_segments,
        "forward_s": fwd_times, "gradient_s": grad_times,
        "forward_median_s": fwd, "gradient_median_s": g, "ratio": g / fwd,
        "forward_cpu_s": fwd_cpu, "gradient_cpu_s": grad_cpu, "cpu_ratio": g_c_s / fwd_c_s,
        "forward_run_steps_per_s": run_steps / fwd, "gradient_run_steps_per_s": run_steps / g,
        "compile_forward_s": fwd_compile, "compile_gradient_s": grad_compile,
        "memory_forward": memory_bytes(fwd_c), "memory_gradient": memory_bytes(grad_c),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "gradient": [float(v) for v in np.asarray(grad_c(x0)[1])],
    }
    print(f"{args.runs} runs x {args.t_final:g} s at dt = {settings.dt:g} s ({settings.n_steps} steps), "
          f"{settings.checkpoint_segments} checkpoint segments, on {out['device']}")
    print(f"forward : compile {fwd_compile:6.1f} s, run median {fwd:7.2f} s  "
          f"({out['forward_run_steps_per_s']:.3g} run-steps/s)  runs {[round(t, 2) for t in fwd_times]}")
    print(f"gradient: compile {grad_compile:6.1f} s, run median {g:7.2f} s  "
          f"({out['gradient_run_steps_per_s']:.3g} run-steps/s)  runs {[round(t, 2) for t in grad_times]}")
    print(f"gradient / forward = {g / fwd:.2f} (wall), {g_c_s / fwd_c_s:.2f} (process CPU time: "
          f"forward {fwd_c_s:.2f} s, gradient {g_c_s:.2f} s; robust to other load on the machine)")
    mf, mg = out["memory_forward"], out["memory_gradient"]
    if mf:
        print(f"XLA temporaries: forward {mf['temp'] / 2**20:.1f} MiB, gradient {mg['temp'] / 2**20:.1f} MiB")
    print(f"peak RSS of the process: {out['peak_rss_mb']:.0f} MiB")

    if args.horizons:
        out["horizons"] = []
        print(f"\nXLA temporaries of the gradient ({args.runs} runs), compiled only:")
        print(f"{'t_final [s]':>11} {'steps':>7} {'segments':>9} {'checkpointed [MiB]':>19} {'plain [MiB]':>12}")
        for h in [float(v) for v in args.horizons.split(",")]:
            row = {"t_final": h}
            for label, segments in (("checkpointed", None), ("plain", 0)):
                loss_h, x_h, s_h = problem(args.runs, h, segments)
                c = jax.jit(jax.value_and_grad(loss_h)).lower(x_h).compile()
                row[label] = memory_bytes(c).get("temp", float("nan"))
                row[f"{label}_segments"] = s_h.checkpoint_segments
                row["steps"] = s_h.n_steps
            out["horizons"].append(row)
            print(f"{h:>11g} {row['steps']:>7} {row['checkpointed_segments']:>9} "
                  f"{row['checkpointed'] / 2**20:>19.1f} {row['plain'] / 2**20:>12.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
