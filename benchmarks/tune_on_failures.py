"""Can any gains of this law fix the runs a tuning left outside the bound?

Takes a tuning's output directory (``fmomr tune FILE --out DIR``). It verifies the tuned gains
the way the README does (``DIR/sweep_tuned.toml``, 1,024 fresh runs over 10 s, hard limits) and
collects the runs that break the bound. Then it tunes again on those runs alone: the same file,
the same fields and bounds, the tuned gains as the start, ``--restarts`` paths, one round. Training
and verification batch are both the failing runs, so this asks the easiest question there is:
with the whole objective spent on them, how many of them can the law bring inside the bound?

It also prints, for each axis, the largest body acceleration that the torque limit allows
(|e_axis . J_f M^-1 tau| over |tau_i| <= limit, from the robot's inertia (3) and forward Jacobian)
and the rest-to-rest minimum time 2 sqrt(d / a) for the largest failing error d. That figure
ignores the reference's motion, the damping, the uncertainty and the torque the other axes need:
it says whether the limit alone rules out settling in time, not what this law can do.

    .venv/bin/python benchmarks/tune_on_failures.py runs/t96 [--file tuning/torque_limit.toml]
        [--restarts 4] [--runs 1024] [--t-final 10]
"""

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from fmomr_jax.config import load_config, read_toml
from fmomr_jax.engine.metrics import AXES
from fmomr_jax.experiments.sweep import sweep
from fmomr_jax.experiments.tune_spec import load_tuning_file
from fmomr_jax.experiments.tuning import tune
from fmomr_jax.model.dynamics import inertia_matrix
from fmomr_jax.model.kinematics import forward_jacobian

ROOT = Path(__file__).resolve().parents[1]


def peak_acceleration(data: dict) -> np.ndarray:
    """Per axis, max over |tau_i| <= limit of the body acceleration J_f M^-1 tau (rows' L1 norms)."""
    r = data["robot"]
    Jf = np.asarray(forward_jacobian(r["radius"], r["lx"], r["ly"]), float)
    M = np.asarray(inertia_matrix(np.float64(r["radius"]), np.float64(r["lx"]), np.float64(r["ly"]),
                                  np.float64(r["mass"]), np.float64(r["I_z"]), np.float64(r["I_w"])), float)
    torque = np.asarray(data["limits"]["torque"], float)
    return np.abs(Jf @ np.linalg.inv(M)) @ torque


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tuned_dir", help="an output directory of fmomr tune (tuned.toml, sweep_tuned.toml)")
    parser.add_argument("--file", default=str(ROOT / "tuning/torque_limit.toml"), help="the tuning file it came from")
    parser.add_argument("--restarts", type=int, default=4)
    parser.add_argument("--runs", type=int, default=1024)
    parser.add_argument("--t-final", type=float, default=10.0)
    args = parser.parse_args(argv)
    out = Path(args.tuned_dir)

    check = read_toml(out / "sweep_tuned.toml")
    check["sweep"]["runs"] = args.runs
    check["settings"]["t_final"] = args.t_final
    table = sweep(check, progress=False, plots=False, log=lambda line: None).table
    ok = table.column("status").to_numpy() == 0
    within = table.column("within_bound.all").to_numpy() & ok
    bad = np.flatnonzero(~within)
    print(f"{out / 'sweep_tuned.toml'}: {int(within.sum())} of {within.size} runs within the bound over "
          f"{args.t_final:g} s; {bad.size} outside")
    if not bad.size:
        return 0
    for axis in AXES:
        late = ~table.column(f"within_bound.{axis}").to_numpy()[bad]
        if late.any():
            ts = table.column(f"settling_time.{axis}").to_numpy()[bad][late]
            e0 = np.abs(table.column(f"e0.{axis}").to_numpy()[bad][late])
            print(f"  {axis}: {int(late.sum())} late, settling {ts.min():.3f}-{ts.max():.3f} s, "
                  f"|e0_{axis}| {e0.min():.3f}-{e0.max():.3f}")

    _, spec, _ = load_tuning_file(args.file)
    cfg = load_config(None, out / "tuned.toml")  # the file's config with the tuned values
    poses = np.stack([table.column(f"initial.pose.{a}").to_numpy()[bad] for a in AXES], axis=1)
    batch = {"initial.pose": poses}
    if cfg.data["noise"]["enabled"]:
        batch["noise.seed"] = table.column("noise_seed").to_numpy()[bad].astype(np.int32)

    accel = peak_acceleration(cfg.data)
    for i, axis in enumerate(AXES[:2]):
        d = float(np.abs(table.column(f"e0.{axis}").to_numpy()[bad]).max())
        print(f"  torque limit: peak body acceleration along {axis} {accel[i]:.3g} m/s^2; rest-to-rest over "
              f"{d:.3f} m takes at least {2 * math.sqrt(d / accel[i]):.3f} s (reference motion, damping, "
              f"uncertainty and the other axes ignored)")

    spec = dataclasses.replace(spec, rounds=1, restarts=args.restarts)
    result = tune(cfg, spec, train=batch, held_out=batch, log=None)
    report = result.report
    before = report["before"]["train"]
    print(f"tuned on the {bad.size} failing runs alone ({args.restarts} paths, one round, the file's training "
          f"horizon {cfg.settings.t_final:g} s, hard limits to verify):")
    print(f"  before: {round(before['within_bound_all_axes'] * bad.size)} of {bad.size} within the bound "
          f"(the start nudged inside the bounds), worst y {before['axes']['y']['settling_max']:.3f} s")
    for j, path in enumerate(report["paths"]):
        v = path["held_out"]
        print(f"  path {j}: {round(v['within_bound_all_axes'] * bad.size)} of {bad.size}, worst y "
              f"{v['axes']['y']['settling_max']:.3f} s, {path['steps_run']} steps ({path['stopped']})")
    print(json.dumps({p: f"{x:.6g}" for p, x in result.tuned.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
