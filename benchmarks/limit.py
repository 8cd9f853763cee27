"""The closed loop's throughput limit on this machine: work per run-step times the cost of each op.

1. Work per run-step, counted from the loop itself: the jaxpr of one unbatched ``lax.scan`` body
   of ``fmomr_jax.engine.closed_loop.simulate_unjitted`` (nested calls followed), each primitive weighted by its
   output size, split into transcendental calls (exp, log, sin, ...) and the rest (flops:
   add, mul, compare, select, ...). XLA's ``cost_analysis`` of the compiled batched loop is
   printed beside it (it counts after fusion, which may duplicate work).
2. Cost of each op on this machine: a chain of 8 of the op on a ``(lanes,)`` float64 array
   inside a ``lax.scan`` (vectorised, as the loop runs), split over the local devices (one per
   core, as ``simulate_batch`` splits the loop) and on one device (where XLA's thread pool
   splits a large fusion itself), the cheaper of the two kept; nanoseconds per element; and the
   same op in NumPy (SIMD, one thread) for comparison. 65536 lanes (512 KB) by default: at the
   loop's 4096 a chain of cheap ops takes about a microsecond per scan iteration, and the
   price would be the iteration's overhead rather than the op's. Short chains leave the CPU
   independent elements to overlap (a chain of 32 multiply-adds measured 0.07 ns per op, a
   chain of 8 0.04-0.05: latency, not throughput).
3. limit = 1 / sum_op (count_op * cost_op): run-steps/s if the loop did nothing but its own
   arithmetic at the machine's vectorised rate. Three pricings: XLA's own op costs; every
   transcendental call priced like XLA's vectorised exp (the issue's definition: "a chained
   float64 exp"), the rest like a fused multiply-add; and NumPy's (SIMD, one thread) op costs.

Run: ``.venv/bin/python benchmarks/limit.py [--lanes 65536] [--json FILE] [--mix FILE]``; the
mix of an older checkout: ``PYTHONPATH=DIR .venv/bin/python benchmarks/limit.py --counts-only
--json FILE``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from checkout_modules import module  # noqa: E402

import fmomr_jax as fm  # noqa: E402 (after x64 is on)

simulate_unjitted = module("closed_loop").simulate_unjitted

TRANSCENDENTAL = {"exp", "exp2", "log", "log1p", "expm1", "sin", "cos", "tan", "atan2", "pow", "tanh", "logistic",
                  "sqrt", "rsqrt", "erf", "atan", "asin", "acos"}
FREE = {"broadcast_in_dim", "reshape", "squeeze", "convert_element_type", "slice", "concatenate", "dynamic_slice",
        "dynamic_update_slice", "gather", "scatter", "transpose", "copy", "iota", "pjit", "closed_call",
        "custom_jvp_call", "custom_vjp_call", "stop_gradient", "expand_dims", "scan", "while", "cond",
        "random_bits", "random_wrap", "random_unwrap", "random_fold_in", "random_seed", "threefry2x32",
        "optimization_barrier", "split", "rev"}

# Each op as the loop uses it; chained on x in (0.2, 0.9) so the argument stays in range.
MICRO = {
    "add/mul": lambda x: x * 0.999 + 0.0007,
    "div": lambda x: 0.5 / (x + 0.3),
    "exp": lambda x: jnp.exp(-x),
    "log": lambda x: -0.1 * jnp.log(x),
    "log1p": lambda x: jnp.log1p(x) * 0.9,
    "expm1": lambda x: -jnp.expm1(-x),
    "sin": lambda x: jnp.sin(x + 0.1),
    "cos": lambda x: jnp.cos(x) * 0.8,
    "atan2": lambda x: jnp.arctan2(x, 0.9),
    "pow": lambda x: x**0.4,
    "sqrt": lambda x: jnp.sqrt(x) * 0.9,
}
NUMPY = {"add/mul": lambda x: x * 0.999 + 0.0007, "div": lambda x: 0.5 / (x + 0.3), "exp": lambda x: np.exp(-x),
         "log": lambda x: -0.1 * np.log(x), "log1p": lambda x: np.log1p(x) * 0.9, "expm1": lambda x: -np.expm1(-x),
         "sin": lambda x: np.sin(x + 0.1), "cos": lambda x: np.cos(x) * 0.8, "atan2": lambda x: np.arctan2(x, 0.9),
         "pow": lambda x: x**0.4, "sqrt": lambda x: np.sqrt(x) * 0.9}
# Primitive name -> micro-benchmark that prices it.
PRICE = {"exp": "exp", "exp2": "exp", "log": "log", "log1p": "log1p", "expm1": "expm1", "sin": "sin", "cos": "cos",
         "atan2": "atan2", "pow": "pow", "sqrt": "sqrt", "div": "div", "logistic": "exp", "tanh": "exp"}


def _count(jaxpr, counts):
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        for sub in _subs(eqn):
            _count(sub, counts)
        if name in FREE or name.startswith("random"):
            continue
        size = sum(int(np.prod(v.aval.shape)) for v in eqn.outvars if hasattr(v.aval, "shape"))
        counts[name] += size


def _subs(eqn):
    for value in eqn.params.values():
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if hasattr(v, "jaxpr") and hasattr(v, "consts"):  # ClosedJaxpr
                yield v.jaxpr
            elif hasattr(v, "eqns"):
                yield v


def work_per_run_step(cfg):
    """Primitive counts of one scan body (one run, one sample): {primitive: elements}."""
    settings = cfg.settings.replace(t_final=10 * cfg.settings.dt)
    closed = jax.make_jaxpr(lambda p: simulate_unjitted(p, settings))(cfg.params)
    scans = [e for e in closed.jaxpr.eqns if e.primitive.name == "scan"]
    assert len(scans) == 1, "expected one lax.scan over the samples"
    counts = collections.Counter()
    _count(scans[0].params["jaxpr"].jaxpr, counts)
    return dict(counts)


def _jax_cost(op, batch, devices, steps=50, chain=8, repeats=7):
    map_over_devices = module("devices").map_over_devices  # here: --counts-only runs on older checkouts

    def body(x, _):
        for _ in range(chain):
            x = op(x)
        return x, None

    f = jax.jit(lambda x: map_over_devices(lambda y: jax.lax.scan(body, y, None, length=steps)[0], x, 0, devices))
    x = jnp.linspace(0.2, 0.9, batch)
    jax.block_until_ready(f(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / (batch * steps * chain) * 1e9


def _numpy_cost(op, batch, loops=400, repeats=7):
    x = np.linspace(0.2, 0.9, batch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(loops):
            op(x)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / (batch * loops) * 1e9


def op_costs(batch):
    """ns per element for each micro-benchmark op, interleaved: {'jax_split': split over the
    local devices, 'jax_one_device': one device, 'jax': the cheaper of the two, 'numpy': ...}.

    Both XLA timings use the whole machine in their own way: a split gives each core its
    share, and on one device XLA's thread pool splits a large enough fusion itself (a chain of
    cheap arithmetic runs no faster split). The machine does each op at least as fast as the
    cheaper of the two.
    """
    local_devices = module("devices").local_devices

    out = {"jax_split": {}, "jax_one_device": {}, "numpy": {}}
    for name, op in MICRO.items():
        out["jax_split"][name] = _jax_cost(op, batch, local_devices())
        out["jax_one_device"][name] = _jax_cost(op, batch, None)
        out["numpy"][name] = _numpy_cost(NUMPY[name], batch)
    # The chain op itself carries a multiply-add: take it off the transcendental's price.
    for costs in out.values():
        base = costs["add/mul"]
        for name in MICRO:
            if name != "add/mul":
                costs[name] = max(costs[name] - base, 0.0)
    out["jax"] = {name: min(out["jax_split"][name], out["jax_one_device"][name]) for name in MICRO}
    return out


def limit(counts, costs):
    """(ns per run-step, breakdown {op: ns}) for counts priced by costs (ns/element)."""
    breakdown = collections.Counter()
    for name, n in counts.items():
        breakdown[PRICE.get(name, "add/mul")] += n * costs[PRICE.get(name, "add/mul")]
    return sum(breakdown.values()), dict(breakdown)


def _describe(counts):
    transcendental = {k: v for k, v in counts.items() if k in TRANSCENDENTAL}
    other = sum(v for k, v in counts.items() if k not in TRANSCENDENTAL)
    return (f"  transcendental calls: {sum(transcendental.values())}  {dict(sorted(transcendental.items()))}\n"
            f"  other ops (flops, compares, selects): {other}")


def _price(name, counts, costs, report):
    for which in ("jax", "exp_priced", "numpy"):
        ns, breakdown = limit(counts, costs[which])
        report[f"limit_{which}"] = {"ns_per_run_step": ns, "run_steps_per_s": 1e9 / ns, "breakdown_ns": breakdown}
        top = ", ".join(f"{k} {v:.0f}" for k, v in sorted(breakdown.items(), key=lambda kv: -kv[1]))
        print(f"{name} at {which} op costs: {ns:.0f} ns/run-step = {1e9 / ns:.3g} run-steps/s  ({top} ns)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lanes", type=int, default=65536,
                        help="array size of the op micro-benchmarks (default 65536 = 512 KB of float64)")
    parser.add_argument("--json", metavar="FILE")
    parser.add_argument("--counts-only", action="store_true",
                        help="count the work and stop (runs on older checkouts: PYTHONPATH=...)")
    parser.add_argument("--mix", metavar="FILE", help="also price the counts in FILE (a --json of another checkout)")
    args = parser.parse_args()
    cfg = fm.load_config("nominal")
    counts = work_per_run_step(cfg)
    print("work per run-step (one scan body, one run):")
    print(_describe(counts))
    report = {"lanes": args.lanes, "counts": counts}
    if not args.counts_only:
        local_devices = module("devices").local_devices

        costs = op_costs(args.lanes)
        print(f"op cost, ns per element over {args.lanes} lanes (load average {os.getloadavg()[0]:.2f}); XLA split over "
              f"{len(local_devices())} devices / on one device / the cheaper:")
        for name, numpy_cost in costs["numpy"].items():
            print(f"  {name:8s} XLA {costs['jax_split'][name]:6.2f} / {costs['jax_one_device'][name]:6.2f} / "
                  f"{costs['jax'][name]:6.2f}   NumPy (1 thread) {numpy_cost:6.2f}")
        # The pricing: every transcendental call at the price of a chained exp.
        costs["exp_priced"] = {name: costs["jax"]["exp"] if name not in ("add/mul", "div") else costs["jax"][name]
                               for name in MICRO}
        report.update(costs_ns=costs, loadavg=list(os.getloadavg()))
        _price("limit", counts, costs, report)
        if args.mix:
            with open(args.mix) as fh:
                other = json.load(fh)["counts"]
            print(f"the mix of {args.mix}:")
            print(_describe(other))
            report["mix"] = {"file": args.mix, "counts": other}
            _price("its limit", other, costs, report["mix"])
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=1)


if __name__ == "__main__":
    main()
