"""Monte Carlo sweeps (issue 3): sweep files, distributions, chunking, devices, summary, plots.

Tiny horizons (0.2 s, 200 samples) and narrow blocks keep this file fast; every sweep here
shares one compiled function per settings within the process.
"""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import TINY_SWEEP, assert_tables_identical, tiny_sweep

import fmomr_jax as fm
from fmomr_jax import cli
from fmomr_jax.experiments import distributions as D
from fmomr_jax.experiments.sweep import BlockRunner, load_sweep, plan, run_config, sweep
from fmomr_jax.experiments.sweep_plots import analytic_curves, violation_map_data
from fmomr_jax.model.predefined_time import band_entry_time

ROOT = Path(__file__).resolve().parents[1]

TINY = TINY_SWEEP
tiny = tiny_sweep


# ---------------------------------------------------------------------------------------------
# Validation: one line, field, value, allowed range; before anything compiles
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d["sweep"].update(runz=10), "sweep.runz is not a known key: allowed ['block', 'chunk', "
                                              "'confidence', 'description', 'margin', 'runs', 'seed', 'vary'] (did you mean 'runs'?)"),
        (lambda d: d["sweep"].update(runs=0), "sweep.runs = 0 is out of range"),
        (lambda d: d["sweep"]["vary"]["limits"].update(torque={"log_uniform": [1e5, 1e2]}),
         "sweep.vary.limits.torque: log_uniform = [100000.0, 100.0] has low >= high: allowed low < high"),
        (lambda d: d["sweep"]["vary"]["limits"].update(torque={"log_uniform": [-1.0, 1e2]}),
         "sweep.vary.limits.torque: log_uniform = [-1.0, 100.0] is out of range: allowed 0 < low < high"),
        (lambda d: d["sweep"]["vary"].update(controller={"m_y": {"uniform": [0.1, 0.7]}}),
         "sweep.vary.predefined_time.m_y: uniform bound predefined_time.m_y = 0.7 is out of range: allowed 0.0 < m_y < 0.5"),
        (lambda d: d["sweep"]["vary"].update(controller={"T_y": {"unifrom": [0.3, 1.0]}}),
         "(did you mean 'uniform'?)"),
        (lambda d: d["sweep"]["vary"].update(controller={"T_yy": {"uniform": [0.3, 1.0]}}),
         "sweep.vary.controller.T_yy is not a known key: allowed controller.KEY for KEY in"),
        (lambda d: d["sweep"]["vary"].update(controller={"fnn_centres": {"uniform": [0.3, 1.0]}}),
         "sweep.vary.compensator.fnn_centres cannot vary: it sets the rule base's shape"),
        (lambda d: d["sweep"]["vary"].update(noise={"seed": {"choice": [1, 2]}}),
         "sweep.vary.noise.seed cannot vary: each run gets its own seed from (sweep seed, run id)"),
        (lambda d: d["sweep"]["vary"].update(settings={"dt": {"uniform": [1e-3, 2e-3]}}),
         "sweep.vary.settings.dt: uniform cannot vary a static setting: allowed ['choice', 'grid']"),
        (lambda d: d["sweep"]["vary"].update(controller={"T_x": {"normal": [1.0, 0.2]}}),
         "can leave the field's range: allowed 0.0 < T_x; add within = [low, high] to truncate"),
        # Cross-field: dt must stay below the shortest T at every end of T's range.
        (lambda d: d["sweep"]["vary"].update(controller={"T_w": {"uniform": [1e-4, 0.2]}}),
         "sweep.vary.inner.T_w = 0.0001: settings.dt = 0.001 is out of range: allowed 0 < dt < inner.T_w"),
    ],
)
def test_bad_sweep_files_give_one_clear_line(change, message):
    data = tiny()
    change(data)
    with pytest.raises(fm.ConfigError) as err:
        load_sweep(data)
    text = str(err.value)
    assert message in text
    assert "\n" not in text


def test_cli_bad_sweep_file_exits_2_with_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('preset = "nominal"\n[sweep]\nruns = 4\n[sweep.vary]\ncontroller.T_y = { uniform = [0.9, 0.3] }\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fmomr sweep: error: sweep.vary.outer.T_y: uniform = [0.9, 0.3] has low >= high: "
                   "allowed low < high"]
    assert not (tmp_path / "o").exists()  # nothing written, nothing compiled


@pytest.mark.parametrize("name", ["settling_bound", "limits", "sampling_noise", "torque_limit_arctan"])
def test_shipped_sweep_files_validate(name):
    spec = load_sweep(ROOT / "sweeps" / f"{name}.toml")
    assert spec.runs >= 1000 and spec.config.data["settings"]["record"] is False
    if name == "settling_bound":
        s = spec.config.data["settings"]
        assert (spec.runs, s["dt"], s["t_final"], s["band"]) == (10000, 1e-3, 10.0, 0.02)
        assert spec.config.data["noise"]["enabled"] is False
        (pose,) = spec.distributions
        assert pose.args == (2.0,) and pose.centre == (0.0, 1.0, 0.0)  # the circle starts at (0, 1)
        assert pose.heading == (-np.pi / 2, np.pi / 2)


# ---------------------------------------------------------------------------------------------
# Distributions: values from (seed, run id) only, and the right laws
# ---------------------------------------------------------------------------------------------


def _dists():
    table = tomllib.loads("""
        outer.T_y = { uniform = [0.3, 1.0] }
        outer.T_x = { normal = [1.0, 0.3], within = [0.6, 1.2] }
        limits.twist = { log_uniform = [0.1, 10.0] }
        inner.k_d = { choice = [1.0, 2.0, 4.0] }
        robot.mass = { grid = [5.0, 6.0] }
        noise.position_std = { grid = [0.0, 0.1, 0.2] }
        initial.pose = { disk = 2.0, heading = [-0.5, 1.0] }
    """)
    return D.parse_vary(table, fm.load_config("nominal").data)


def test_samples_depend_on_seed_and_run_id_only():
    dists = _dists()
    whole = D.sample(dists, 40, seed=7)
    ids = np.random.default_rng(0).permutation(40)
    shuffled = D.sample(dists, 0, seed=7, run_ids=ids)
    tail = D.sample(dists, 15, seed=7, offset=25)  # another chunk
    # Listed in another order (grids excepted: their order sets the cartesian product's).
    reordered = D.sample([d for d in dists[::-1] if d.kind != "grid"], 40, seed=7)
    for path, values in whole.items():
        assert np.array_equal(values[ids], shuffled[path]), path
        assert np.array_equal(values[25:], tail[path]), path
        if path in reordered:
            assert np.array_equal(values, reordered[path]), path
    other = D.sample(dists, 40, seed=8)
    assert not np.array_equal(whole["outer.T_y"], other["outer.T_y"])
    assert np.array_equal(D.run_seeds(7, 40)[25:], D.run_seeds(7, 15, offset=25))
    assert len(set(D.run_seeds(7, 1000).tolist())) == 1000


def test_distribution_laws():
    n = 20000
    s = D.sample(_dists(), n, seed=1)
    # Disk of radius 2 around the circle's start (0, 1): area-uniform, so P(r < 1) = 1/4.
    pose = s["initial.pose"]
    r = np.hypot(pose[:, 0], pose[:, 1] - 1.0)
    assert r.max() <= 2.0
    assert abs(np.mean(r < 1.0) - 0.25) < 4 * np.sqrt(0.25 * 0.75 / n)
    assert abs(np.mean(np.cos(np.arctan2(pose[:, 1] - 1.0, pose[:, 0])))) < 0.03
    assert pose[:, 2].min() >= -0.5 and pose[:, 2].max() <= 1.0
    assert abs(pose[:, 2].mean() - 0.25) < 0.02
    # Log-uniform: log is uniform on [log 0.1, log 10], mean 0, variance (log 100)^2 / 12.
    log_twist = np.log(s["limits.twist"])
    assert abs(log_twist.mean()) < 0.05 and abs(log_twist.var() - np.log(100) ** 2 / 12) < 0.05
    # Truncated normal N(1, 0.3) on [0.6, 1.2]: mean = mu + s (pdf(a) - pdf(b)) / (cdf(b) - cdf(a)).
    from statistics import NormalDist

    z = NormalDist()
    a, b = (0.6 - 1.0) / 0.3, (1.2 - 1.0) / 0.3
    mean = 1.0 + 0.3 * (z.pdf(a) - z.pdf(b)) / (z.cdf(b) - z.cdf(a))
    tx = s["outer.T_x"]
    assert tx.min() >= 0.6 and tx.max() <= 1.2 and abs(tx.mean() - mean) < 0.01
    assert set(np.unique(s["inner.k_d"])) == {1.0, 2.0, 4.0}
    # Grids: the cartesian product, every cell equally often (first grid field slowest).
    cells = list(zip(s["robot.mass"][:6], s["noise.position_std"][:6]))
    assert cells == [(5.0, 0.0), (5.0, 0.1), (5.0, 0.2), (6.0, 0.0), (6.0, 0.1), (6.0, 0.2)]
    _, counts = np.unique(np.column_stack([s["robot.mass"], s["noise.position_std"]]), axis=0, return_counts=True)
    assert counts.tolist() == [n // 6] * 6 or counts.max() - counts.min() <= 1


def test_apply_broadcasts_scalar_draws_to_vectors():
    cfg = fm.load_config("nominal")
    dists = D.parse_vary({"limits": {"torque": {"uniform": [1.0, 2.0]}}}, cfg.data)
    s = D.sample(dists, 5, 0)
    p = D.apply(cfg.params, s)
    assert p.limits.torque.shape == (5, 4)
    assert np.array_equal(np.asarray(p.limits.torque), np.repeat(s["limits.torque"][:, None], 4, axis=1))


# ---------------------------------------------------------------------------------------------
# Running: chunk-size and device-count invariance, rows equal single runs
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference_table():
    """The TINY sweep, uninterrupted, in one chunk."""
    return sweep(tiny(chunk=24), progress=False).table


def test_chunk_size_does_not_change_results(reference_table):
    for chunk in (5, 7):
        assert_tables_identical(sweep(tiny(chunk=chunk), progress=False).table, reference_table)
    assert reference_table.column("run_id").to_pylist() == list(range(24))


@pytest.mark.extended
def test_device_count_does_not_change_results(reference_table, tmp_path):
    out = tmp_path / "four.parquet"
    code = (
        "import sys, json, pyarrow.parquet as pq, jax\n"
        "from fmomr_jax.experiments.sweep import sweep\n"
        "assert len(jax.local_devices()) == 4, jax.local_devices()\n"
        "r = sweep(json.loads(sys.argv[1]), chunk=9, progress=False)\n"
        "pq.write_table(r.table, sys.argv[2])\n"
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    subprocess.run([sys.executable, "-c", code, json.dumps(tiny(block=2)), str(out)], check=True, env=env,
                   timeout=300)
    # 4 devices x block 2 lanes against 1 device x block 8: the same rows, bitwise, only if
    # the per-device width is the same; so compare with a 1-device sweep of block 2.
    one = sweep(tiny(block=2, chunk=24), progress=False).table
    assert_tables_identical(pq.read_table(out), one)
    # And the 1-device block-2 sweep agrees with block 8 to rounding.
    for name in ("iae.x", "iae.y", "peak_torque"):
        np.testing.assert_allclose(one.column(name).to_numpy(), reference_table.column(name).to_numpy(), rtol=1e-9)


@pytest.mark.extended
def test_a_row_is_the_run_of_its_config(reference_table):
    spec = load_sweep(tiny())
    run_id = 13
    data = run_config(spec, reference_table, run_id)
    assert data["noise"]["seed"] == reference_table.column("noise_seed")[run_id].as_py()
    assert data["limits"]["torque"] == [reference_table.column("limits.torque")[run_id].as_py()] * 4
    cfg = fm.Config(data)
    # The same run as one lane of a block of the same width: bitwise.
    runner = BlockRunner(spec.block)
    lane = runner(fm.replace(cfg.params, **{"initial.pose": cfg.params.initial.pose[None]}), 1, cfg.settings)
    row = {k: reference_table.column(k)[run_id].as_py() for k in reference_table.column_names}
    for name in ("settling_time", "iae", "overshoot", "floor_rms"):
        for i, axis in enumerate(fm.AXES):
            assert np.array_equal(lane[name][0, i], row[f"{name}.{axis}"], equal_nan=True), (name, axis)
    # A plain single run (no batch): equal to rounding.
    single = fm.simulate(cfg.params, cfg.settings).metrics
    np.testing.assert_allclose(np.asarray(single["iae"]), [row[f"iae.{a}"] for a in fm.AXES], rtol=1e-9)


@pytest.mark.extended
def test_static_fields_group_runs_one_compilation_each():
    data = tiny(runs=12, chunk=4)
    # A static grid and a traced grid: the cartesian product spans both (dt slowest).
    data["sweep"]["vary"] = {"settings": {"dt": {"grid": [1e-3, 2e-3]}},
                             "limits": {"torque": {"grid": [1e2, 1e5]}},
                             "initial": {"pose": {"disk": 2.0}}}
    spec = load_sweep(data)
    groups, chunks = plan(spec)
    assert groups == [{"settings.dt": 1e-3}, {"settings.dt": 2e-3}]
    # Run i takes cell i mod 4 of dt x torque: runs 0, 1, 4, 5, 8, 9 have dt = 1e-3.
    assert [c.run_ids.tolist() for c in chunks] == [[0, 1, 4, 5], [8, 9], [2, 3, 6, 7], [10, 11]]
    result = sweep(spec, progress=False)
    dt = result.table.column("settings.dt").to_numpy()
    assert result.summary["timing"]["groups"] == 2 and result.summary["timing"]["compilations"] <= 2
    settle = result.table.column("settling_time.y").to_numpy()
    ok = np.isfinite(settle)
    # Settling times are sample times of each run's own dt.
    assert np.allclose(np.round(settle[ok] / dt[ok]) * dt[ok], settle[ok])
    assert sorted(result.table.column("run_id").to_pylist()) == list(range(12))
    # Each row is the run its inputs name, simulated with its own dt (one run per group).
    for run_id in (5, 6):
        cfg = fm.Config(run_config(spec, result.table, run_id))
        row = result.table.filter(result.table.column("run_id").to_numpy() == run_id)
        single = np.asarray(fm.simulate(cfg.params, cfg.settings).metrics["iae"])
        np.testing.assert_allclose(single, [row.column(f"iae.{a}")[0].as_py() for a in fm.AXES], rtol=1e-9)


# ---------------------------------------------------------------------------------------------
# Outputs: table, summary, verdict, plots
# ---------------------------------------------------------------------------------------------


def test_cli_writes_table_summary_plots_and_verdict(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    import tomli_w

    path.write_text(tomli_w.dumps(tiny()))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 0
    stdout = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert pq.read_table(out / "results.parquet").num_rows == 24
    assert stdout.strip().splitlines()[-1].startswith(f"bound held in {summary['bound_held']:,} of 24 runs")
    for png in ("settling_vs_e0.png", "settling_hist.png", "violation_map.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Readable without this package (pandas when installed; pyarrow always).
    pandas = pytest.importorskip("pandas")
    frame = pandas.read_parquet(out / "results.parquet")
    assert len(frame) == 24 and {"run_id", "initial.pose.x", "limits.torque", "settling_time.y", "status"} <= set(frame)
    # Summary counts equal the table's, counted independently here.
    status = frame["status"].to_numpy()
    assert summary["runs"] == 24
    assert (summary["ok"], summary["diverged"], summary["non_finite"]) == (
        (status == 0).sum(), (status == 1).sum(), (status == 2).sum())
    ok = frame[frame["status"] == 0]
    held = (ok["settling_time.x"] <= ok["bound.x"]) & (ok["settling_time.y"] <= ok["bound.y"]) & (
        ok["settling_time.theta"] <= ok["bound.theta"])
    assert summary["bound_held"] == held.sum()
    assert summary["settled_by_T"]["y"] == pytest.approx((ok["settling_time.y"] <= ok["bound.y"]).mean())
    assert summary["peak_torque_quantiles"]["q50"] == pytest.approx(np.median(ok["peak_torque"]))
    assert summary["reproduce"]["seed"] == 3 and summary["reproduce"]["jax"]
    assert summary["results_sha256"]
    # The worst run's config file reproduces its inputs.
    worst = tomllib.loads((out / "worst_run.toml").read_text())
    row = frame[frame["run_id"] == summary["worst"]["inputs"]["run_id"]].iloc[0]
    assert worst["initial"]["pose"] == [row["initial.pose.x"], row["initial.pose.y"], row["initial.pose.theta"]]


def test_plot_curve_is_the_core_band_entry_time():
    spec = load_sweep(tiny())
    curves = analytic_curves(spec, {"x": 2.0, "y": 2.0, "theta": 1.5})
    band = 0.02
    for axis, (T, m, sigma) in {"x": (1.0, 0.2, 0.2), "y": (0.5, 0.2, 0.2), "theta": (1.0, 0.2, 0.2)}.items():
        e0, t_b, bound = curves[axis]
        assert bound == T
        # Independent: t_b = T (h(|e0|) - h(b)) with h(a) = 1 - exp(-a^(2m) / (2 sigma^2)), 0 inside the band.
        h = lambda a: 1.0 - np.exp(-(a ** (2 * m)) / (2 * sigma**2))  # noqa: E731
        expected = np.where(e0 > band, T * (h(e0) - h(band)), 0.0)
        np.testing.assert_allclose(t_b, expected, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(t_b, np.asarray(band_entry_time(e0, band, T, m, sigma)))


def test_violation_map_fractions_match_the_table(reference_table):
    spec = load_sweep(tiny())
    fraction, counts, (t1, _, l1), (t2, _, l2) = violation_map_data(reference_table, spec)
    assert (l1, l2) == ("initial position error [m]", "limits.torque")
    assert counts.sum() == 24
    held = reference_table.column("within_bound.all").to_numpy() & (reference_table.column("status").to_numpy() == 0)
    assert np.nansum(fraction * counts) == pytest.approx(held.sum())


def _synthetic_table(settling_y, floor_y, status):
    """A results table with the columns the summary reads; x and theta settle at 0.1 s."""
    import pyarrow as pa

    n = len(settling_y)
    settling_y = np.asarray(settling_y, float)
    cols = {"run_id": np.arange(n), "noise_seed": np.arange(n, dtype=np.int32) + 100,
            "initial.pose.x": np.linspace(0, 1, n), "status": np.asarray(status, np.int8)}
    bounds = {"x": 1.0, "y": 0.5, "theta": 1.0}
    for axis in fm.AXES:
        ts = settling_y if axis == "y" else np.full(n, 0.1)
        cols[f"settling_time.{axis}"] = ts
        cols[f"bound.{axis}"] = np.full(n, bounds[axis])
        cols[f"within_bound.{axis}"] = ts <= bounds[axis]
        cols[f"floor_rms.{axis}"] = np.asarray(floor_y, float) if axis == "y" else np.full(n, 1e-3)
        cols[f"e0.{axis}"] = np.full(n, 1.0 if axis == "y" else 0.0)
    cols["within_bound.all"] = np.all([cols[f"within_bound.{a}"] for a in fm.AXES], axis=0)
    cols["peak_torque"] = np.arange(n, dtype=float)
    cols["peak_wheel_speed"] = np.arange(n, dtype=float)
    return pa.table(cols)


def test_summary_warns_when_the_band_is_below_three_noise_floors_and_verdict_names_the_worst():
    from fmomr_jax.experiments.sweep_summary import summarize, verdict

    data = tiny()
    data["preset"] = "paper"  # noise on, band 0.05
    data["settings"]["t_final"] = 2.0  # the last second lies past every T
    spec = load_sweep(data)
    # Band 0.05: floors 0.02 (3 x = 0.06 > band) are noise-limited, 0.01 are not.
    table = _synthetic_table(settling_y=[0.2, 0.81, np.nan, 0.3, 0.4], floor_y=[0.01, 0.01, 0.02, 0.02, 0.01],
                             status=[0, 0, 0, 0, 1])
    s = summarize(table, spec, {}, {})
    assert (s["ok"], s["diverged"], s["bound_held"]) == (4, 1, 2)
    assert s["noise_floor"]["floor_limited"] == 2
    assert s["noise_floor"]["settled_by_T_not_floor_limited"] == 0.5  # runs 0 (held) and 1 (0.81 s > 0.5 s)
    assert s["warnings"][0].startswith("band 0.05 is below 3 x the rms noise floor in 2 of 4 ok runs")
    assert s["never_settled"]["y"] == 1
    # The worst ok run: run 2 never settled (the failed run 4 is not a candidate).
    assert s["worst"]["inputs"]["run_id"] == 2 and s["worst"]["settling_time"] is None
    assert verdict(s) == ("bound held in 2 of 5 runs (40.0 %); 1 failed (1 diverged, 0 non-finite); "
                          "violation probability below 0.92 at 95 % confidence (Clopper-Pearson, i.i.d. starts from "
                          "the sweep's distribution); share within the bound in [5.27 %, 85.34 %] at 95 % (two-sided); "
                          "worst: y never settled (T: T_y = 0.5 s) (run 2, e0 = [0, 1, 0])")
    s2 = summarize(_synthetic_table([0.2, 0.81], [0.01, 0.01], [0, 0]), spec, {}, {})
    assert verdict(s2) == ("bound held in 1 of 2 runs (50.0 %); violation probability below 0.97 at 95 % "
                           "confidence (Clopper-Pearson, i.i.d. starts from the sweep's distribution); share within "
                           "the bound in [1.26 %, 98.74 %] at 95 % (two-sided); worst: y settled at 0.81 s > "
                           "T_y = 0.5 s (run 1, e0 = [0, 1, 0])")
    # Without injected noise there is no floor verdict.
    data["preset"] = "nominal"
    assert summarize(table, load_sweep(data), {}, {})["noise_floor"]["floor_limited"] is None
