"""Benchmark harness behind ``fmomr bench``: throughput of the closed loop, JAX beside NumPy.

Measures, for the full closed loop of the configured preset (default ``nominal``: Kalman filter,
T1FNN, exact-flow laws, RK4, float64, no injected noise):

- JAX: compile time (ahead-of-time ``lower().compile()``, separate from the runs), the run time
  of each repeat (``block_until_ready``), run-steps per second, the compiled function's memory
  (``memory_analysis``; device peak where the backend reports one), per batch size and dtype;
- the NumPy loop vectorised over the batch and the scalar per-run loop (:mod:`fmomr_jax.engine.numpy_loop`),
  timed in the same run and interleaved with the JAX repeats, so load from other processes
  hits both alike;
- the gradient of a scalar loss (sum of the ISE) over its forward time, at one batch size.

A throughput is ``batch * steps / median(seconds)``. Every record carries the load average
before and after. The JAX batch is split over the local devices as ``simulate_batch`` splits it
(one CPU device per core, :mod:`fmomr_jax.engine.devices`; ``devices=1`` measures one). Nothing here is
CPU-specific: on a GPU backend the JAX rows run on the device (recorded in ``machine``) and the
NumPy rows on the host.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import numpy_loop as nl

DEFAULT_BATCHES = (1, 64, 1024, 4096, 16384)


def initial_poses(batch: int, seed: int = 0):
    """Random start poses ``(batch, 3)`` around the circle's start (0, 1, 0); the first is the paper's."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(-1, 1, batch), rng.uniform(0, 2, batch), rng.uniform(-0.5, 0.5, batch)])
    poses[0] = 0.0
    return poses


def machine_info() -> dict:
    import jax

    device = jax.devices()[0]
    return {
        "backend": jax.default_backend(),
        "device": str(device),
        "device_kind": device.device_kind,
        "device_count": jax.device_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "loadavg_start": list(os.getloadavg()),
    }


def _cpu_model():
    cpuinfo = Path("/proc/cpuinfo")  # Linux; elsewhere platform.processor() is what there is
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return models[0] if models else platform.processor()


def versions() -> dict:
    import jax
    import jaxlib

    return {"python": platform.python_version(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "numpy": np.__version__}


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _memory(compiled) -> dict:
    out: dict[str, Any]
    try:
        m = compiled.memory_analysis()
        out = {"temp_bytes": int(m.temp_size_in_bytes), "argument_bytes": int(m.argument_size_in_bytes),
               "output_bytes": int(m.output_size_in_bytes)}
        out["compiled_peak_bytes"] = out["temp_bytes"] + out["argument_bytes"] + out["output_bytes"]
    except Exception as err:  # noqa: BLE001 - not every backend reports it
        out = {"unavailable": f"{type(err).__name__}: {err}"}
    return out


def _device_peak():
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


class JaxLoop:
    """One compiled batched closed loop (settings static, poses traced)."""

    def __init__(self, cfg, settings, poses, devices):
        import jax
        import jax.numpy as jnp

        from ..params import replace
        from .batch import axes_key, simulate_batch_keyed

        self.params = replace(cfg.params, **{"initial.pose": jnp.asarray(poses)})
        key = axes_key(self.params)
        t0 = time.perf_counter()
        lowered = simulate_batch_keyed.lower(self.params, settings, key, devices)
        self.compiled = lowered.compile()
        self.compile_s = time.perf_counter() - t0
        self._jax = jax

    def run(self):
        return self._jax.block_until_ready(self.compiled(self.params))

    def cost(self) -> dict:
        try:
            c = self.compiled.cost_analysis()
            c = c[0] if isinstance(c, (list, tuple)) else c
            return {"flops": float(c.get("flops", float("nan"))),
                    "transcendentals": float(c.get("transcendentals", float("nan")))}
        except Exception:  # noqa: BLE001
            return {}


def gradient_ratio(cfg, settings, batch: int, repeats: int, devices) -> dict:
    """Time of grad(sum ISE) w.r.t. every parameter over the forward time of the same loss."""
    import jax
    import jax.numpy as jnp

    from ..params import replace
    from .batch import axes_key, simulate_batch_keyed

    params = replace(cfg.params, **{"initial.pose": jnp.asarray(initial_poses(batch))})
    key = axes_key(params)

    def loss(p):
        return jnp.sum(simulate_batch_keyed(p, settings, key, devices).metrics["ise"])

    forward = jax.jit(loss)
    backward = jax.jit(jax.grad(loss, allow_int=True))
    t0 = time.perf_counter()
    forward_c = forward.lower(params).compile()
    forward_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    backward_c = backward.lower(params).compile()
    backward_compile = time.perf_counter() - t0
    jax.block_until_ready(forward_c(params))
    jax.block_until_ready(backward_c(params))
    f_times, g_times = [], []
    for _ in range(repeats):
        f_times.append(_timed(lambda: jax.block_until_ready(forward_c(params))))
        g_times.append(_timed(lambda: jax.block_until_ready(backward_c(params))))
    f, g = statistics.median(f_times), statistics.median(g_times)
    return {"grad_batch": batch, "forward_s": f, "grad_s": g, "grad_over_forward": g / f,
            "forward_times_s": f_times, "grad_times_s": g_times, "grad_compile_s": backward_compile,
            "forward_compile_s": forward_compile, "grad_memory": _memory(backward_c)}


def run_benchmark(cfg, *, batches=DEFAULT_BATCHES, steps=1000, dtypes=("float64", "float32"), repeats=3,
                  numpy_loop=True, scalar_loop=True, numpy_max_batch=None, gradient_batch=64, devices=None,
                  log=print) -> dict:
    """Run every measurement and return ``{"results": [...], "machine": ..., "versions": ...}``.

    ``devices``: split each JAX batch over the first ``devices`` local devices (None: all of
    them, as ``simulate_batch`` does; 1: no split).
    """
    import jax

    local = tuple(jax.local_devices())
    split = local[: devices or len(local)]
    base = cfg.settings
    settings64 = base.replace(t_final=steps * base.dt, record=False)
    results = []
    constants: Any = None  # nl.LoopConstants once built (Any: mypy cannot narrow it inside the timed lambdas)
    if numpy_loop or scalar_loop:
        try:
            built = nl.constants(cfg.params, settings64)
            if built.noise:  # the NumPy rows time the noise-free loop (they would need JAX's draws)
                raise ValueError("noise.enabled = True is not benchmarked by the NumPy loops: allowed False")
            constants = built
        except ValueError as err:
            log(f"NumPy loops skipped: {err}")
    run_scalar = False
    if scalar_loop and constants is not None:
        why = nl.scalar_unsupported(constants)
        if why:
            log(f"scalar loop skipped: {why}")
        run_scalar = why is None
    machine = machine_info()
    machine["split_over_devices"] = len(split)

    for batch in batches:
        poses = initial_poses(batch)
        for dtype in dtypes:
            settings = settings64.replace(dtype=dtype)
            loop = JaxLoop(cfg, settings, poses, split)
            loop.run()  # warm-up (first call allocates)
            run_numpy = (dtype == "float64" and constants is not None and numpy_loop
                         and (numpy_max_batch is None or batch <= numpy_max_batch))
            jax_times, np_times, load = [], [], [os.getloadavg()[0]]
            for _ in range(repeats):  # interleaved: contention hits both alike
                jax_times.append(_timed(loop.run))
                if run_numpy:
                    np_times.append(_timed(lambda p=poses: nl.simulate_batched(constants, p, steps)))
            load.append(os.getloadavg()[0])
            median = statistics.median(jax_times)
            record = {"impl": "jax", "batch": batch, "dtype": dtype, "steps": steps, "devices": len(split),
                      "run_steps_per_s": batch * steps / median, "median_s": median, "times_s": jax_times,
                      "compile_s": loop.compile_s, "repeats": repeats, "loadavg": load,
                      # Both analyses describe one device's program: its share of the lanes.
                      "memory": {**_memory(loop.compiled), "device_peak_bytes": _device_peak(), "per_device": True},
                      "cost_per_run_step": {k: v / -(-batch // len(split)) for k, v in loop.cost().items()}}
            results.append(record)
            log(f"jax    {dtype}  batch {batch:6d}: {record['run_steps_per_s']:.3g} run-steps/s "
                f"(median {median:.3g} s, compile {loop.compile_s:.1f} s)")
            if run_numpy:
                np_median = statistics.median(np_times)
                results.append({"impl": "numpy", "batch": batch, "dtype": "float64", "steps": steps,
                                "run_steps_per_s": batch * steps / np_median, "median_s": np_median,
                                "times_s": np_times, "repeats": repeats, "loadavg": load})
                record["speedup_vs_numpy"] = np_median / median
                log(f"numpy  float64  batch {batch:6d}: {batch * steps / np_median:.3g} run-steps/s "
                    f"(jax/numpy {record['speedup_vs_numpy']:.2f}x)")
            del loop

    if run_scalar:
        # The per-run loop's cost is linear in the batch: time one run, interleaved with nothing.
        poses = initial_poses(1)
        times = [_timed(lambda: nl.simulate_scalar(constants, poses, steps)) for _ in range(repeats)]
        median = statistics.median(times)
        scalar_rate = steps / median
        results.append({"impl": "scalar", "batch": 1, "dtype": "float64", "steps": steps,
                        "run_steps_per_s": scalar_rate, "median_s": median, "times_s": times, "repeats": repeats,
                        "loadavg": [os.getloadavg()[0]]})
        log(f"scalar float64  batch      1: {scalar_rate:.3g} run-steps/s (one run after another)")
        for r in results:
            if r["impl"] == "jax":
                r["speedup_vs_scalar"] = r["run_steps_per_s"] / scalar_rate

    if gradient_batch:
        grad = gradient_ratio(cfg, settings64, gradient_batch, repeats, split)
        for r in results:
            if r["impl"] == "jax" and r["dtype"] == "float64" and r["batch"] == gradient_batch:
                r.update(grad)
                break
        else:
            results.append({"impl": "jax", "batch": gradient_batch, "dtype": "float64", "steps": steps,
                            "run_steps_per_s": gradient_batch * steps / grad["forward_s"], **grad})
        log(f"gradient at batch {gradient_batch}: grad/forward = {grad['grad_over_forward']:.2f} "
            f"({grad['grad_s']:.3g} s / {grad['forward_s']:.3g} s)")

    machine["loadavg_end"] = list(os.getloadavg())
    machine["max_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"results": results, "machine": machine, "versions": versions()}


def format_table(report: dict) -> str:
    """A Markdown table of the throughputs (one row per batch and dtype)."""
    rows: dict[tuple, dict] = {}
    for r in report["results"]:
        rows.setdefault((r["batch"], r["dtype"]), {})[r["impl"]] = r
    lines = ["| batch | dtype | JAX run-steps/s | compile s | NumPy run-steps/s | JAX / NumPy | JAX / scalar |",
             "|---:|---|---:|---:|---:|---:|---:|"]
    for (batch, dtype), impls in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        if "jax" not in impls:
            continue
        j = impls["jax"]
        n = impls.get("numpy")
        lines.append(f"| {batch} | {dtype} | {j['run_steps_per_s']:.3g} | {j.get('compile_s', float('nan')):.1f} | "
                     f"{n['run_steps_per_s']:.3g} | {j['speedup_vs_numpy']:.2f} |" if n else
                     f"| {batch} | {dtype} | {j['run_steps_per_s']:.3g} | {j.get('compile_s', float('nan')):.1f} | - | - |")
        lines[-1] += f" {j['speedup_vs_scalar']:.0f} |" if "speedup_vs_scalar" in j else " - |"
    scalar = [r for r in report["results"] if r["impl"] == "scalar"]
    if scalar:
        lines.append(f"\nscalar per-run loop: {scalar[0]['run_steps_per_s']:.3g} run-steps/s")
    return "\n".join(lines)
