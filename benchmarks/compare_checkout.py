"""A/B one checkout of fmomr_jax against the batched NumPy loop, interleaved in one process.

Run it once per checkout, alternating, e.g. the core as first committed against the tree:

    git archive 9c879a6 | tar -x -C /tmp/orig
    cd /tmp && PYTHONPATH=/tmp/orig:$REPO/.venv/lib/python3.11/site-packages \
        $REPO/.venv/bin/python -S $REPO/benchmarks/compare_checkout.py 4096 300; cd $REPO
    .venv/bin/python benchmarks/compare_checkout.py 4096 300

(``-S`` from outside the checkout: an editable install's import hook would otherwise import
the checkout's package whatever PYTHONPATH says; the first thing printed is the package used.)
With ``FMOMR_JAX_CACHE_DIR=off`` the compile time printed is a real compilation, not a cache hit.

Each prints the package it imported, the JAX and NumPy throughputs (medians of 5 interleaved
repeats, compile excluded) and their ratio; the ratio cancels most of the load from other
processes, the absolute numbers do not.
"""

import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from checkout_modules import module

import fmomr_jax as fm

fm_batch = module("batch")


def _numpy_loop():
    """This tree's NumPy loop, by file path: the same baseline whichever checkout is imported
    (older checkouts kept it in benchmarks/, newer ones in the package). It imports NumPy only."""
    path = Path(__file__).resolve().parents[1] / "fmomr_jax" / "engine" / "numpy_loop.py"
    spec = importlib.util.spec_from_file_location("fmomr_numpy_loop_baseline", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


nl = _numpy_loop()


def _numpy_inputs(params, settings):
    """``(params, settings)`` as this tree's NumPy loop reads them. An older checkout's parts
    are given the component classes' names and fields it reads, each where that checkout
    lacks it (the values are the checkout's own): before issue 12's step 4 one ControllerParams
    and FilterParams; before step 6 ReferenceParams with the reference named in Settings;
    before step 7 NoiseParams with Settings.noise; before the plant step Settings.plant and
    Settings.uncertainty; before the paper's h was a component, its m and sigma in the laws."""
    import dataclasses
    import types

    def part(name, **fields):
        return dataclasses.make_dataclass(name, list(fields))(**fields)

    fields = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    if "plant" not in fields:
        fields["plant"] = part({"dynamic": "DynamicPlant", "kinematic": "KinematicPlant"}[settings.plant],
                               uncertainty=settings.uncertainty)
    if "sensor" not in fields:
        noise = fields.pop("noise")
        fields["sensor"] = part("GaussianNoise", position_std=noise.position_std, velocity_std=noise.velocity_std,
                                seed=noise.seed, enabled=settings.noise)
    if isinstance(settings.reference, str):
        ref = fields["reference"]
        fields["reference"] = part({"circle": "Circle", "line": "Line", "figure8": "Figure8"}[settings.reference],
                                   radius=ref.radius, rate=ref.rate)
        settings = dataclasses.replace(settings, reference=None)
    if "controller" in fields:
        c, filt = fields.pop("controller"), fields.pop("filter")

        def take(*names):
            return {n: getattr(c, n) for n in names}

        axes = [f"{g}_{a}" for g in ("T", "m", "sigma") for a in ("x", "y", "theta")]
        paper = settings.controller in ("ptc", "ptc_no_fnn")
        fields.update(
            outer=part("PaperOuter", **take(*axes)) if paper else
            part("ProportionalOuter", **take(*axes, "kp_x", "kp_y", "kp_theta")),
            inner=part("PaperInner", **take("T_w", "m_w", "sigma_w", "k_d")) if paper else
            part("SlidingModeInner", **take("k_d", "smc_gain", "smc_boundary")),
            compensator=part("T1FNN", **take("gamma_r", "fnn_centres", "fnn_width"))
            if settings.controller in ("ptc", "fpfnnsmc") else None,
            estimator=part("KalmanFilter", Q=filt.Q, R=filt.R) if settings.filter else None)
    fields.setdefault("disturbance", None)
    if fields.get("predefined_time") is None:  # before the paper's h was a component: its m, sigma in the laws
        outer, inner = fields["outer"], fields["inner"]
        gains = {f"{g}_{a}": getattr(outer, f"{g}_{a}", 0.2) for g in ("m", "sigma") for a in ("x", "y", "theta")}
        gains.update(m_w=getattr(inner, "m_w", 0.2), sigma_w=getattr(inner, "sigma_w", 0.2))
        fields["predefined_time"] = part("PaperPredefinedTime", **gains)
    return types.SimpleNamespace(**fields), settings


if hasattr(fm_batch, "simulate_batch_keyed"):  # the public names (after issue 12's first step)
    simulate_batch_keyed, axes_key = fm_batch.simulate_batch_keyed, fm_batch.axes_key
else:  # older checkouts
    simulate_batch_keyed = fm_batch._simulate_batch_keyed

    def axes_key(params):
        return fm_batch._hashable_axes(fm_batch.batch_axes(params))


def main(batch=4096, steps=300, repeats=5):
    cfg = fm.load_config("nominal", sets=[f"settings.t_final={steps * 1e-3}"])
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-1, 1, batch), rng.uniform(0, 2, batch), rng.uniform(-0.5, 0.5, batch)])
    poses[0] = 0.0
    params = fm.replace(cfg.params, **{"initial.pose": jnp.asarray(poses)})
    key = axes_key(params)
    t_trace = time.perf_counter()
    try:  # split over the local devices as simulate_batch does, where the checkout can
        local_devices = module("devices").local_devices
        lowered = simulate_batch_keyed.lower(params, cfg.settings, key, local_devices())
    except (ImportError, AttributeError):  # a checkout from before fmomr_jax/devices.py: one device
        lowered = simulate_batch_keyed.lower(params, cfg.settings, key)
    t_compile = time.perf_counter()
    compiled = lowered.compile()
    t_done = time.perf_counter()
    jax.block_until_ready(compiled(params))
    constants = nl.constants(*_numpy_inputs(cfg.params, cfg.settings))
    jax_times, numpy_times = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(params))
        jax_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        nl.simulate_batched(constants, poses, steps)
        numpy_times.append(time.perf_counter() - t0)
    j, n = statistics.median(jax_times), statistics.median(numpy_times)
    print(f"{Path(fm.__file__).parent}  B={batch} steps={steps}: jax {batch * steps / j:.3g} run-steps/s, "
          f"numpy {batch * steps / n:.3g}, jax/numpy {n / j:.2f}, trace+lower {t_compile - t_trace:.2f} s, "
          f"compile {t_done - t_compile:.2f} s, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
