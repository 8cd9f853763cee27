"""The experiments built on the engine.

- :mod:`~fmomr_jax.experiments.sweep`: Monte Carlo sweeps (with
  :mod:`~fmomr_jax.experiments.distributions`, :mod:`~fmomr_jax.experiments.sweep_store`,
  :mod:`~fmomr_jax.experiments.sweep_summary`, :mod:`~fmomr_jax.experiments.sweep_plots`);
- :mod:`~fmomr_jax.experiments.tuning`: gradient tuning, with its
  :mod:`~fmomr_jax.experiments.objectives`;
- :mod:`~fmomr_jax.experiments.falsification`: the search for the worst case of the bound (with
  :mod:`~fmomr_jax.experiments.search_space`, :mod:`~fmomr_jax.experiments.falsify_report`);
- :mod:`~fmomr_jax.experiments.compare`: laws x scenarios, each cell a sweep and a search (with
  :mod:`~fmomr_jax.experiments.compare_report`);
- :mod:`~fmomr_jax.experiments.executor`: independent chunks here or as Dask tasks;
- :mod:`~fmomr_jax.experiments.explore`: the notebook explorer.
"""
