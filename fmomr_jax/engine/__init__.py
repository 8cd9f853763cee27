"""The simulation engine: the sampled closed loop and what runs it fast.

- :mod:`~fmomr_jax.engine.closed_loop`: one ``lax.scan`` over samples, the order of the
  components' calls, the limits, the divergence check (``simulate``, ``step``);
- :mod:`~fmomr_jax.engine.batch`: ``vmap`` over parameter sets;
  :mod:`~fmomr_jax.engine.devices`: the batch over the CPU cores;
- :mod:`~fmomr_jax.engine.metrics`: the metrics folded into the scan carry;
  :mod:`~fmomr_jax.engine.margin`: the STL robustness margin, folded the same way;
- :mod:`~fmomr_jax.engine.fastmath`: vectorised float64 log and sin/cos, materialisation points;
- :mod:`~fmomr_jax.engine.reads`: which parameters the loop reads (a setting that changes
  nothing is refused);
- :mod:`~fmomr_jax.engine.cache`: JAX's persistent compilation cache;
- :mod:`~fmomr_jax.engine.numpy_loop`: the independent NumPy oracle of the whole loop;
  :mod:`~fmomr_jax.engine.bench`: ``fmomr bench``, the loop against that oracle.
"""
