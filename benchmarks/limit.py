"""The closed loop's throughput limit on this machine: work per run-step times the cost of each op.

1. Work per run-step, counted from the loop itself: the jaxpr of one unbatched ``lax.scan`` body
   of ``fmomr_jax.closed_loop._simulate`` (nested calls followed), each primitive weighted by its
   output size, split into transcendental calls (exp, log, sin, ...) and the rest (flops:
   add, mul, compare, select, ...). XLA's ``cost_analysis`` of the compiled batched loop is
   printed beside it (it counts after fusion, which may duplicate work).
2. Cost of each op on this machine: a chain of the op on a ``(batch,)`` float64 array inside a
   ``lax.scan`` (so it runs as the loop does, vectorised over the batch), nanoseconds per element;
   and the same op in NumPy (SIMD, one thread) for comparison.
3. limit = 1 / sum_op (count_op * cost_op): run-steps/s if the loop did nothing but its own
   arithmetic at the machine's vectorised rate. Three pricings: XLA's own op costs; every
   transcendental call priced like XLA's vectorised exp (the issue's definition: "a chained
   float64 exp"), the rest like a fused multiply-add; and NumPy's (SIMD, one thread) op costs.

Run: ``.venv/bin/python benchmarks/limit.py [--batch 4096] [--json FILE]``.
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

import fmomr_jax as fm
from fmomr_jax.closed_loop import _simulate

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
    closed = jax.make_jaxpr(lambda p: _simulate(p, settings))(cfg.params)
    scans = [e for e in closed.jaxpr.eqns if e.primitive.name == "scan"]
    assert len(scans) == 1, "expected one lax.scan over the samples"
    counts = collections.Counter()
    _count(scans[0].params["jaxpr"].jaxpr, counts)
    return dict(counts)


def _jax_cost(op, batch, steps=200, chain=8, repeats=7):
    def body(x, _):
        for _ in range(chain):
            x = op(x)
        return x, None

    f = jax.jit(lambda x: jax.lax.scan(body, x, None, length=steps)[0])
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
    """ns per element for each micro-benchmark op: {'jax': {...}, 'numpy': {...}}, interleaved."""
    out = {"jax": {}, "numpy": {}}
    for name, op in MICRO.items():
        out["jax"][name] = _jax_cost(op, batch)
        out["numpy"][name] = _numpy_cost(NUMPY[name], batch)
    # The chain op itself carries a multiply-add: take it off the transcendental's price.
    base_j, base_n = out["jax"]["add/mul"], out["numpy"]["add/mul"]
    for name in MICRO:
        if name != "add/mul":
            out["jax"][name] = max(out["jax"][name] - base_j, 0.0)
            out["numpy"][name] = max(out["numpy"][name] - base_n, 0.0)
    return out


def limit(counts, costs):
    """(ns per run-step, breakdown {op: ns}) for counts priced by costs (ns/element)."""
    breakdown = collections.Counter()
    for name, n in counts.items():
        breakdown[PRICE.get(name, "add/mul")] += n * costs[PRICE.get(name, "add/mul")]
    return sum(breakdown.values()), dict(breakdown)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    cfg = fm.load_config("nominal")
    counts = work_per_run_step(cfg)
    transcendental = {k: v for k, v in counts.items() if k in TRANSCENDENTAL}
    print("work per run-step (one scan body, one run):")
    print(f"  transcendental calls: {sum(transcendental.values())}  {dict(sorted(transcendental.items()))}")
    print(f"  other ops (flops, compares, selects): {sum(v for k, v in counts.items() if k not in TRANSCENDENTAL)}")
    costs = op_costs(args.batch)
    print(f"op cost, ns per element at batch {args.batch} (load average {os.getloadavg()[0]:.2f}):")
    for name, numpy_cost in costs["numpy"].items():
        print(f"  {name:8s} XLA {costs['jax'][name]:6.2f}   NumPy (1 thread) {numpy_cost:6.2f}")
    report = {"batch": args.batch, "counts": counts, "costs_ns": costs, "loadavg": list(os.getloadavg())}
    as_exp = {name: (costs["jax"]["exp"] if name not in ("add/mul", "div") else costs["jax"][name]) for name in MICRO}
    costs["exp_priced"] = as_exp
    for which in ("jax", "exp_priced", "numpy"):
        ns, breakdown = limit(counts, costs[which])
        report[f"limit_{which}"] = {"ns_per_run_step": ns, "run_steps_per_s": 1e9 / ns, "breakdown_ns": breakdown}
        top = ", ".join(f"{k} {v:.0f}" for k, v in sorted(breakdown.items(), key=lambda kv: -kv[1]))
        print(f"limit at {which} op costs: {ns:.0f} ns/run-step = {1e9 / ns:.3g} run-steps/s  ({top} ns)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(report, fh, indent=1)


if __name__ == "__main__":
    main()
