"""Mutation check: would the tests CI runs notice a plausible one-line bug?

Each mutant below is one small, plausible mistake in the model, the loop, the metrics, the sweep
or the tuning code (a sign, a weight, a forgotten wrap or guard), with the tests that ought to
catch it. For each, this script copies the source tree to a scratch directory, applies the one
change there (the tree you work in is never touched), runs those tests with ``pytest -x`` and
records whether they failed (the mutant is *caught*) or passed (it *survived*: a hole in the
suite). It prints the table and the score. On demand only, not in CI:

    .venv/bin/python benchmarks/mutation_check.py                 # every mutant
    .venv/bin/python benchmarks/mutation_check.py --list          # the mutants, without running
    .venv/bin/python benchmarks/mutation_check.py wrap-heading coupling-sign   # some of them
    .venv/bin/python benchmarks/mutation_check.py --json mutation.json

Exit status: 0 when every mutant was caught, 1 when one survived, 2 when a mutant no longer
applies (its original line changed: update the entry) or the unmutated tests fail.

To add a mutant when new code lands: append a :class:`Mutant` with the file, the exact text to
change (it must occur exactly once in that file), its replacement, and the test files (or
``file::test`` ids) that should fail; run the script on that id. A mutant that survives is a
missing test, not a reason to drop the mutant. See docs/testing.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    id: str
    area: str  # model | loop | metrics | sweep | samplers | validation | falsification | explorer | tuning
    file: str
    original: str
    replacement: str
    tests: tuple[str, ...]
    why: str  # the bug it stands for


M = Mutant
MUTANTS = [
    # --- model ---------------------------------------------------------------------------------
    M("kinematics-sign", "model", "fmomr_jax/model/kinematics.py", "jnp.stack([one, -one, -L]),",
      "jnp.stack([one, one, -L]),", ("tests/test_kinematics_dynamics.py",), "a sign in row 1 of J (1)"),
    M("inertia-axes", "model", "fmomr_jax/model/dynamics.py", "body_inertia = jnp.stack([mass, mass, I_z])",
      "body_inertia = jnp.stack([mass, I_z, mass])", ("tests/test_kinematics_dynamics.py",),
      "yaw inertia on the wrong axis of (3)"),
    M("uncertainty-cos", "model", "fmomr_jax/model/dynamics.py",
      "20.0 * sincos(w[1])[1] + 0.6 * t, 3.0 * w[2]", "20.0 * sincos(w[1])[0] + 0.6 * t, 3.0 * w[2]",
      ("tests/test_bench.py::test_uncertainty_models_with_the_vectorised_sincos_equal_libm", "tests/test_oracle.py"),
      "sin for cos in (38)"),
    M("exact-flow-sigma", "model", "fmomr_jax/model/predefined_time.py", "y = -2.0 * sigma**2 * log_remaining",
      "y = -2.0 * sigma * log_remaining", ("tests/test_predefined_time.py",), "sigma for sigma^2 in h^-1"),
    M("explicit-power", "model", "fmomr_jax/model/predefined_time.py",
      "value = (sigma**2 / m) * a_safe ** (1.0 - 2.0 * m)", "value = (sigma**2 / m) * a_safe ** (1.0 - m)",
      ("tests/test_predefined_time.py", "tests/test_oracle.py"), "the exponent of phi (6)"),
    M("band-entry-sign", "model", "fmomr_jax/model/predefined_time.py",
      "jnp.maximum(self.g(jnp.abs(e0)) - self.g(jnp.asarray(band, jnp.result_type(e0))), 0.0)",
      "jnp.maximum(self.g(jnp.abs(e0)) + self.g(jnp.asarray(band, jnp.result_type(e0))), 0.0)",
      ("tests/test_predefined_time.py", "tests/test_closed_loop.py::test_kinematic_loop_enters_the_band_at_the_analytic_time"),
      "t_b adds h(b) instead of subtracting it"),
    M("kalman-update-sign", "model", "fmomr_jax/model/kalman.py",
      "estimate = prior_estimate + gain * (measurement - prior_estimate)",
      "estimate = prior_estimate - gain * (measurement - prior_estimate)",
      ("tests/test_branches.py", "tests/test_fuzzy_kalman.py"), "the innovation's sign in (24)"),
    M("kalman-predict-dt", "model", "fmomr_jax/model/kalman.py", "covariance + dt**2 * Q", "covariance + dt * Q",
      ("tests/test_branches.py", "tests/test_fuzzy_kalman.py"), "B = I instead of Ts I in (22)"),
    M("adaptation-rate", "model", "fmomr_jax/model/fuzzy.py", "return weights + (dt / gamma_r) * zeta",
      "return weights + (dt * gamma_r) * zeta", ("tests/test_fuzzy_kalman.py",), "Gamma_r multiplied, not divided (19)"),
    M("membership-centre", "model", "fmomr_jax/model/fuzzy.py", "((inputs[j] - centres[:, j]) / widths[:, j]) ** 2",
      "((inputs[j] + centres[:, j]) / widths[:, j]) ** 2", ("tests/test_fuzzy_kalman.py", "tests/test_oracle.py"),
      "x + c in the membership (17)"),
    M("figure8-rate", "model", "fmomr_jax/model/reference.py", "rate_ = jnp.stack([radius * rate * c1, radius * rate * c2, zero])",
      "rate_ = jnp.stack([radius * rate * c1, 0.5 * radius * rate * c2, zero])",
      ("tests/test_closed_loop.py::test_reference_derivatives_match_finite_differences",), "the chain rule of the figure 8"),
    # --- loop ----------------------------------------------------------------------------------
    M("rk4-weights", "loop", "fmomr_jax/model/plant.py", "(dh / 6.0) * (b1 + 2 * b2 + 2 * b3 + b4)",
      "(dh / 6.0) * (b1 + 2 * b2 + b3 + 2 * b4)", ("tests/test_kinematics_dynamics.py", "tests/test_oracle.py"),
      "RK4 weights swapped"),
    M("wrap-heading", "loop", "fmomr_jax/engine/closed_loop.py", "wrap_angle(pose_d[2] - pose[2])[None]",
      "(pose_d[2] - pose[2])[None]", ("tests/test_branches.py", "tests/test_oracle.py"),
      "the heading error not wrapped"),
    M("coupling-sign", "loop", "fmomr_jax/model/controllers.py", "jnp.stack([w_z * error[1], -w_z * error[0], jnp.zeros_like(w_z)])",
      "jnp.stack([-w_z * error[1], w_z * error[0], jnp.zeros_like(w_z)])", ("tests/test_branches.py", "tests/test_oracle.py"),
      "the coupling terms of (8) with the wrong sign"),
    M("freeze-removed", "loop", "fmomr_jax/engine/closed_loop.py",
      "new_state = jax.tree_util.tree_map(lambda new, old: jnp.where(healthy, new, old), candidate, state)",
      "new_state = candidate", ("tests/test_branches.py", "tests/test_closed_loop.py"),
      "a failed run not frozen"),
    M("filter-one-sided-velocity", "loop", "fmomr_jax/engine/closed_loop.py",
      "0.5 * (state.measured_velocity + measured_velocity)", "measured_velocity",
      ("tests/test_oracle.py", "tests/test_bench.py::test_batched_numpy_loop_equals_the_jax_loop"),
      "the filter's prediction from one end of the sample"),
    M("filter-off-feedback", "loop", "fmomr_jax/engine/closed_loop.py",
      "        estimate, estimator, gain = measured, None, jnp.ones(3, dtype)\n",
      "        estimate, estimator, gain = state.pose, None, jnp.ones(3, dtype)\n", ("tests/test_oracle.py",), "filter off feeds back the true pose, not the measurement"),
    M("omega-d-derivative", "loop", "fmomr_jax/engine/closed_loop.py", "(wheel_speed_d - state.wheel_speed_d_prev) / dt)",
      "(wheel_speed_d - state.wheel_speed) / dt)", ("tests/test_oracle.py",), "omega_d' from the wrong previous value"),
    M("smc-boundary", "loop", "fmomr_jax/model/controllers.py", "jnp.clip(inputs.wheel_error / self.smc_boundary, -1.0, 1.0)",
      "jnp.clip(inputs.wheel_error * self.smc_boundary, -1.0, 1.0)", ("tests/test_oracle.py",), "the SMC boundary layer inverted"),
    M("smooth-saturation-scale", "loop", "fmomr_jax/model/controllers.py", "safe_limit * jnp.tanh(x / safe_limit)",
      "jnp.tanh(x / safe_limit)", ("tests/test_oracle.py",), "L tanh(x/L) without its L"),
    M("kinematic-wheels", "loop", "fmomr_jax/model/plant.py", "        wheel_speed = inputs.wheel_speed_d\n",
      "        wheel_speed = wheel_speed\n", ("tests/test_oracle.py",), "the kinematic plant's wheels never follow"),
    M("velocity-noise-row", "loop", "fmomr_jax/model/sensor.py", "velocity_noise = self.velocity_std * noise[1]",
      "velocity_noise = self.velocity_std * noise[0]", ("tests/test_oracle.py",),
      "position and velocity noise drawn from the same normals"),
    M("sincos-range-guard", "loop", "fmomr_jax/engine/fastmath.py",
      "x = jnp.where(jnp.abs(x) <= _REDUCTION_LIMIT, x, jnp.zeros_like(x))", "x = jnp.asarray(x)", ("tests/test_bench.py", "tests/test_oracle.py"),
      "sin/cos unbounded beyond the argument reduction's range"),
    # --- metrics -------------------------------------------------------------------------------
    M("itae-no-t", "metrics", "fmomr_jax/engine/metrics.py", "itae + t * a * dt", "itae + a * dt",
      ("tests/test_branches.py", "tests/test_closed_loop.py::test_metrics_from_the_series"), "ITAE without the t"),
    M("settling-first-entry", "metrics", "fmomr_jax/engine/metrics.py",
      '"last_outside": jnp.where(a > settings.band, k.astype(jnp.int32), carry["last_outside"]),',
      '"last_outside": jnp.where((a > settings.band) & (carry["last_outside"] == k - 1), k.astype(jnp.int32), '
      'carry["last_outside"]),', ("tests/test_branches.py",),
      "settling as the first entry into the band"),
    M("overshoot-branch", "metrics", "fmomr_jax/engine/metrics.py", "jnp.where(e0 > 0, jnp.minimum(e_min, 0.0),",
      "jnp.where(e0 > 0, jnp.maximum(e_max, 0.0),", ("tests/test_branches.py",), "overshoot on the wrong side for e0 > 0"),
    M("failed-run-settles", "metrics", "fmomr_jax/engine/metrics.py", "never = (last >= n - 1) | (status != STATUS_OK)",
      "never = last >= n - 1", ("tests/test_branches.py", "tests/test_closed_loop.py"),
      "a frozen run reported as settled"),
    # --- sweep ---------------------------------------------------------------------------------
    M("sweep-run-ids", "sweep", "fmomr_jax/experiments/sweep.py",
      "samples = D.sample(spec.distributions, ids.size, spec.seed, run_ids=ids)",
      "samples = D.sample(spec.distributions, ids.size, spec.seed)", ("tests/test_sweep.py",),
      "every chunk draws the inputs of runs 0 .. n-1"),
    M("store-checksum-skipped", "sweep", "fmomr_jax/experiments/sweep_store.py", "if sha256(data) != expected:",
      "if not expected:", ("tests/test_sweep_faults.py::test_corrupted_truncated_or_foreign_chunks_are_recomputed_on_resume",),
      "a corrupted chunk accepted on resume"),
    M("summary-over-all-runs", "sweep", "fmomr_jax/experiments/sweep_summary.py",
      '"settled_by_T": {**{a: _fraction(within[a][ok]) for a in AXES}',
      '"settled_by_T": {**{a: _fraction(within[a]) for a in AXES}',
      ("tests/test_sweep_faults.py::test_failed_runs_are_counted_and_excluded_and_healthy_runs_exact",),
      "failed runs counted in the settled fractions"),
    M("identity-without-seed", "sweep", "fmomr_jax/experiments/sweep.py",
      '"runs": self.runs, "seed": self.seed, "chunk": self.chunk, "block": self.block}',
      '"runs": self.runs, "chunk": self.chunk, "block": self.block}',
      ("tests/test_resume_identity.py",), "a resume that ignores the seed mixes two sweeps' runs"),
    M("store-compares-config-only", "sweep", "fmomr_jax/experiments/sweep_store.py",
      "if stored is None or _canonical(stored) != _canonical(self.identity):",
      'if stored is None or _canonical(stored.get("config")) != _canonical(self.identity.get("config")):',
      ("tests/test_resume_identity.py",), "a resume checks the config, not the runs, chunks or draws"),
    M("foreign-chunk-accepted", "sweep", "fmomr_jax/experiments/sweep_store.py",
      'if table.column("run_id").to_pylist() != [int(i) for i in run_ids]:', "if False:",
      ("tests/test_sweep_faults.py::test_corrupted_truncated_or_foreign_chunks_are_recomputed_on_resume",),
      "a resume reuses a chunk that holds other runs"),
    M("explorer-no-limit-text", "explorer", "fmomr_jax/experiments/explore.py",
      'widget.value = _NO_LIMIT if math.isinf(value) else value', "widget.value = widget.max if math.isinf(value) else value",
      ("tests/test_explore.py::test_a_limit_slider_at_its_top_is_no_limit_and_the_text_field_moves_it",),
      "limits.torque=none in the text field sets the log slider to its exponent (a 6 N m limit)"),
    # --- samplers ([sweep.vary], [tune.vary], [falsify.vary]) -----------------------------------
    M("disk-by-radius", "samplers", "fmomr_jax/experiments/distributions.py",
      "radius = d.args[0] * np.sqrt(u[:, 0])", "radius = d.args[0] * u[:, 0]",
      ("tests/test_sampler_laws.py",), "a start disk uniform in radius, not by area"),
    M("heading-from-angle", "samplers", "fmomr_jax/experiments/distributions.py",
      "d.centre[2] + low + (high - low) * u[:, 2],", "d.centre[2] + low + (high - low) * u[:, 1],",
      ("tests/test_sampler_laws.py",), "the start heading drawn from the disk's angle draw"),
    M("choice-ends-short", "samplers", "fmomr_jax/experiments/distributions.py",
      "picked = values[np.minimum((u[:, 0] * len(d.values)).astype(np.int64), len(d.values) - 1)]",
      "picked = values[np.rint(u[:, 0] * (len(d.values) - 1)).astype(np.int64)]",
      ("tests/test_sampler_laws.py",), "a choice by rounding: its end values half as often"),
    M("log-uniform-in-value", "samplers", "fmomr_jax/experiments/distributions.py",
      "out[d.path] = np.exp(low + (high - low) * u[:, 0])",
      "out[d.path] = np.exp(low) + (np.exp(high) - np.exp(low)) * u[:, 0]",
      ("tests/test_sampler_laws.py",), "log_uniform uniform in the value"),
    M("normal-clipped", "samplers", "fmomr_jax/experiments/distributions.py",
      "lo, hi = (0.0, 1.0) if d.within is None else (_normal_cdf((d.within[0] - mean) / std),",
      "lo, hi = (0.0, 1.0) if True else (_normal_cdf((d.within[0] - mean) / std),",
      ("tests/test_sampler_laws.py",), "a truncated normal clipped at within instead of truncated"),
    M("search-disk-by-radius", "samplers", "fmomr_jax/experiments/search_space.py",
      "r, a = np.sqrt(u[:, o]), 2.0 * np.pi * u[:, o + 1]", "r, a = u[:, o], 2.0 * np.pi * u[:, o + 1]",
      ("tests/test_sampler_laws.py",), "a search's random points uniform in the disk's radius"),
    # --- validation ----------------------------------------------------------------------------
    M("open-low-end", "validation", "fmomr_jax/fields.py",
      "if field.low is not None and (x <= field.low if field.low_open else x < field.low):",
      "if field.low is not None and x < field.low:",
      ("tests/test_validation_edges.py",), "an open lower end accepts its end value (T = 0, dt = 0)"),
    M("covariance-not-rooted", "validation", "fmomr_jax/config.py",
      "value = [math.sqrt(v) for v in value]", "value = list(value)",
      ("tests/test_config_cli.py::test_noise_covariance_alias",), "noise.position_covariance read as a std"),
    M("bounds-not-intersected", "tuning", "fmomr_jax/experiments/reparam.py",
      "low, high = max(low, b_low), min(high, b_high)", "low, high = b_low, b_high",
      ("tests/test_tuning.py::test_constraints_follow_the_schema_dt_and_user_bounds",),
      "[tune.bounds] replace the field's range instead of narrowing it (m below 0)"),
    M("dt-equal-to-T", "validation", "fmomr_jax/fields.py",
      "if dt >= lowest[shortest]:", "if dt > lowest[shortest]:",
      ("tests/test_validation_edges.py",), "a predefined time equal to the sample time accepted"),
    # --- falsification -------------------------------------------------------------------------
    M("lse-no-rescale", "falsification", "fmomr_jax/engine/margin.py",
      'soft_sum = acc["soft_sum"] * rescale + ', 'soft_sum = acc["soft_sum"] + ',
      ("tests/test_margin_formula.py",), "the streaming log-sum-exp not rescaled when its max grows"),
    M("lse-mean", "falsification", "fmomr_jax/engine/margin.py",
      'soft = -temperature * (acc["soft_max"] + jnp.log(jnp.maximum(acc["soft_sum"], jnp.finfo(dtype).tiny)))',
      'soft = -temperature * (acc["soft_max"] + jnp.log(jnp.maximum(acc["soft_sum"], jnp.finfo(dtype).tiny) / acc["k"]))',
      ("tests/test_margin_formula.py",), "a log-mean-exp for the log-sum-exp (still within its bounds)"),
    M("cmaes-fitness-sign", "falsification", "fmomr_jax/experiments/falsification.py",
      "return np.asarray(margin) + np.sum((np.asarray(z) - np.asarray(projected)) ** 2, axis=1)",
      "return np.asarray(margin) - np.sum((np.asarray(z) - np.asarray(projected)) ** 2, axis=1)",
      ("tests/test_search_internals.py",), "CMA-ES rewarded for leaving the set"),
    M("exact-step-unguarded", "model", "fmomr_jax/model/predefined_time.py",
      "u = jnp.where(moving, jnp.minimum(g_inverse(y_safe), a_safe), jnp.zeros_like(a_safe))",
      "u = jnp.where(moving, g_inverse(y_safe), jnp.zeros_like(a_safe))",
      ("tests/test_search_internals.py",), "the exact step without its guard (u never beyond e)"),
    # --- tuning --------------------------------------------------------------------------------
    M("held-out-is-training", "tuning", "fmomr_jax/experiments/tuning.py",
      "return draw(spec.train_runs if (dists or noise) else 1, 0), draw(spec.held_out_runs, spec.train_runs)",
      "return draw(spec.train_runs if (dists or noise) else 1, 0), draw(spec.held_out_runs, 0)",
      ("tests/test_tuning_evidence.py",), "the held-out runs drawn from the training runs' ids"),
    M("fresh-overlaps-held-out", "tuning", "fmomr_jax/experiments/tuning.py",
      "offset = spec.train_runs + spec.held_out_runs + (round_index - 1) * spec.round_runs",
      "offset = spec.train_runs + (round_index - 1) * spec.round_runs",
      ("tests/test_tuning_evidence.py",), "a round's fresh runs start inside the held-out runs"),
    M("patience-off-by-one", "tuning", "fmomr_jax/experiments/tuning.py",
      "if since_best >= spec.patience:", "if since_best > spec.patience:",
      ("tests/test_tuning_evidence.py",), "early stopping one step after patience"),
    M("severed-gradient", "tuning", "fmomr_jax/experiments/objectives.py",
      "outside = _sigmoid((a - band) / (objective.band_softness * band))",
      "outside = jax.lax.stop_gradient(_sigmoid((a - band) / (objective.band_softness * band)))",
      ("tests/test_objectives.py",), "the soft time outside the band cut from the gradient"),
    M("cvar-share", "tuning", "fmomr_jax/experiments/objectives.py", "worst = max(1, math.ceil((1.0 - objective.cvar_alpha) * losses.shape[0]))",
      "worst = max(1, math.ceil(objective.cvar_alpha * losses.shape[0]))",
      ("tests/test_objectives.py::test_aggregates_against_numpy",), "CVaR over the best runs"),
    M("run-clip-direction", "tuning", "fmomr_jax/experiments/tuning.py", "scale = weights * jnp.minimum(1.0, run_clip_norm",
      "scale = weights * jnp.maximum(1.0, run_clip_norm", ("tests/test_tuning.py",), "per-run clipping that amplifies"),
    M("upper-bound-reparam", "tuning", "fmomr_jax/experiments/reparam.py", "return hi - jnp.exp(-u)", "return hi - jnp.exp(u)",
      ("tests/test_tuning.py",), "x = high - exp(u) does not invert"),
]


def _copy_tree(dest: Path):
    """The working tree as git sees it (tracked and untracked-but-not-ignored files)."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def _pytest(tree: Path, tests, timeout):
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path.home() / ".cache" / "fmomr_jax" / "jax-cache"))
    # The tests CI runs: the default suite and the extended checks (not the slow ones).
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not slow", *tests]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0, ""
    out = proc.stdout + proc.stderr
    return proc.returncode, time.perf_counter() - t0, out


def _first_failure(output: str) -> str:
    found = re.search(r"^(?:FAILED|ERROR) (\S+)", output, re.MULTILINE)
    return found.group(1) if found else ""


def run(mutants, timeout: float, baseline: bool = True, log=print) -> list[dict]:
    with tempfile.TemporaryDirectory(prefix="fmomr-mutants-") as scratch:
        tree = Path(scratch)
        _copy_tree(tree)
        probe = subprocess.run([sys.executable, "-c", "import fmomr_jax; print(fmomr_jax.__file__)"], cwd=tree,
                               env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True)
        if not probe.stdout.strip().startswith(str(tree)):
            sys.exit(f"mutation_check: the scratch copy is not the package imported ({probe.stdout.strip()}"
                     f"{probe.stderr.strip()[-300:]})")
        for m in mutants:  # every mutant must still apply before anything runs
            count = (tree / m.file).read_text().count(m.original)
            if count != 1:
                sys.exit(f"mutation_check: mutant {m.id}: its original text occurs {count} times in {m.file} "
                         "(expected once): update the entry")
        if baseline:  # a test that fails anyway would count every mutant as caught
            tests = sorted({t for m in mutants for t in m.tests})
            files = {t for t in tests if "::" not in t}
            tests = [t for t in tests if t.split("::")[0] not in files or "::" not in t]  # no test twice
            code, seconds, out = _pytest(tree, tests, timeout)
            if code != 0:
                sys.exit(f"mutation_check: the unmutated tests fail ({_first_failure(out) or code}); fix them first")
            log(f"unmutated: {len(tests)} test selections pass in {seconds:.0f} s")
        rows = []
        for m in mutants:
            path = tree / m.file
            source = path.read_text()
            path.write_text(source.replace(m.original, m.replacement))
            try:
                code, seconds, out = _pytest(tree, m.tests, timeout)
            finally:
                path.write_text(source)
            verdict = "timeout" if code == "timeout" else ("survived" if code == 0 else "caught")
            row = {**asdict(m), "tests": list(m.tests), "verdict": verdict, "seconds": round(seconds, 1),
                   "caught_by": _first_failure(out) if verdict == "caught" else ""}
            if verdict == "caught" and not row["caught_by"]:
                row["caught_by"] = f"pytest exit {code}"
            rows.append(row)
            log(f"{m.id:28s} {verdict:8s} {seconds:6.1f} s  {row['caught_by']}")
        return rows


def table(rows) -> str:
    lines = ["| mutant | area | bug | verdict | caught by | s |", "|---|---|---|---|---|---:|"]
    for r in rows:
        lines.append(f"| `{r['id']}` | {r['area']} | {r['why']} | {r['verdict']} | `{r['caught_by']}` | {r['seconds']:.0f} |")
    caught = sum(r["verdict"] != "survived" for r in rows)
    lines.append(f"\nscore: {caught} of {len(rows)} caught, {sum(r['seconds'] for r in rows):.0f} s of tests")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Apply each curated one-line bug in a scratch copy of the tree, "
                                                 "run the tests meant to catch it, and print the score.")
    parser.add_argument("ids", nargs="*", help="mutant ids to run (default: all)")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant (default 900)")
    parser.add_argument("--tests", nargs="+", metavar="TEST",
                        help="run these tests for every chosen mutant instead of each mutant's own "
                             "(e.g. to ask whether tests/test_oracle.py alone catches the loop's mutants)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the first run of all the selected tests on the unmutated tree")
    args = parser.parse_args(argv)
    known = {m.id: m for m in MUTANTS}
    unknown = [i for i in args.ids if i not in known]
    if unknown:
        parser.error(f"unknown mutant {unknown[0]!r}: see --list")
    chosen = [known[i] for i in args.ids] if args.ids else MUTANTS
    if args.tests:
        chosen = [dataclasses.replace(m, tests=tuple(args.tests)) for m in chosen]
    if args.list:
        for m in chosen:
            print(f"{m.id:28s} {m.area:8s} {m.file}: {m.why}")
        return 0
    t0 = time.perf_counter()
    rows = run(chosen, args.timeout, baseline=not args.no_baseline)
    print()
    print(table(rows))
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0 if all(r["verdict"] != "survived" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
