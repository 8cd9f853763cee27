"""``fmomr bench``: closed-loop throughput (run-steps/s), JAX beside the NumPy and scalar loops."""

from __future__ import annotations

import json
from pathlib import Path

from . import add_config_arguments


def _positive_int(text):
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer: allowed an integer >= 1") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is out of range: allowed an integer >= 1")
    return value


def register(sub):
    p = sub.add_parser("bench", help="measure closed-loop throughput: JAX, batched NumPy, scalar loop")
    add_config_arguments(p, preset_default="nominal; with --config, the file's `preset`, else paper")
    p.add_argument("--batch", type=_positive_int, nargs="+", default=[1, 64, 1024, 4096, 16384], metavar="N",
                   help="batch sizes (default: 1 64 1024 4096 16384)")
    p.add_argument("--steps", type=_positive_int, default=1000, metavar="N", help="samples per run (default 1000)")
    p.add_argument("--dtype", nargs="+", choices=["float64", "float32"], default=["float64", "float32"],
                   help="JAX dtypes to time (NumPy is float64)")
    p.add_argument("--repeats", type=_positive_int, default=3, metavar="N", help="timed repeats; medians are kept")
    p.add_argument("--numpy-max-batch", type=_positive_int, default=None, metavar="N",
                   help="skip the NumPy loop above this batch (default: run it at every batch)")
    p.add_argument("--no-numpy", action="store_true", help="skip the batched NumPy loop")
    p.add_argument("--no-scalar", action="store_true", help="skip the scalar per-run loop")
    p.add_argument("--grad-batch", type=int, default=64, metavar="N",
                   help="batch at which grad/forward is timed (0: skip)")
    p.add_argument("--devices", type=_positive_int, default=None, metavar="N",
                   help="split each JAX batch over the first N local devices (default: all, as simulate_batch "
                        "does; 1: one device)")
    p.add_argument("--json", metavar="FILE", help="write {results, machine, versions} as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from ...config import ConfigError, load_config

    if args.grad_batch < 0:
        raise ConfigError(f"--grad-batch = {args.grad_batch} is out of range: allowed an integer >= 0")
    import jax

    if args.devices is not None and args.devices > jax.local_device_count():
        raise ConfigError(f"--devices = {args.devices} is out of range: allowed 1 to {jax.local_device_count()} "
                          f"(the local {jax.default_backend()} devices)")
    # The benchmark's default is the noise-free preset (the NumPy loop has no JAX PRNG).
    cfg = load_config(args.preset or ("nominal" if not args.config else None), args.config, args.sets)

    from ...engine.bench import format_table, run_benchmark

    report = run_benchmark(cfg, batches=args.batch, steps=args.steps, dtypes=args.dtype, repeats=args.repeats,
                           numpy_loop=not args.no_numpy, scalar_loop=not args.no_scalar,
                           numpy_max_batch=args.numpy_max_batch, gradient_batch=args.grad_batch,
                           devices=args.devices)
    print(format_table(report))
    print(f"device: {report['machine']['device_kind']} ({report['machine']['backend']}), batch split over "
          f"{report['machine']['split_over_devices']} of {report['machine']['device_count']} devices, "
          f"load average {report['machine']['loadavg_start'][0]:.2f} -> {report['machine']['loadavg_end'][0]:.2f}")
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=1))
        print(f"wrote {path}")
    return 0
