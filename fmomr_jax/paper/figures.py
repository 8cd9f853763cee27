"""Regenerate the paper's Sec. 5 results: Figures 6-15, Table 4, the error indices and its claims.

The runs (all under :func:`fmomr_jax.paper.claims.scenario`, i.e. the reproduction limits):

- ``clean``: preset ``nominal`` (no noise, band 0.02) for ``ptc``, ``ptc_no_fnn``, ``smc``,
  ``fpfnnsmc``: Figs. 6-12 and Table 4;
- ``noisy``: preset ``paper`` (the noise of docs/model.md §8.1, band 0.05), the same four
  controllers, plus ``ptc`` with the filter off: Figs. 13-15, and the claims re-checked
  under noise.

Every number written (tables, claims) is read from the runs' metrics or time series; nothing
is typed in except the paper's own values (:data:`fmomr_jax.paper.claims.TABLE4`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import paper  # noqa: E402
from ..engine.metrics import AXES  # noqa: E402

CONTROLLERS = ("ptc", "fpfnnsmc", "smc", "ptc_no_fnn")
COMPARED = ("ptc", "fpfnnsmc", "smc")  # Figs. 6-10
_UNITS = {"x": "m", "y": "m", "theta": "rad"}
_SYMBOL = {"x": "e_x", "y": "e_y", "theta": r"e_\theta"}
_STYLE = {"ptc": dict(color="C3", lw=1.4), "fpfnnsmc": dict(color="C0", lw=1.2, ls="--"),
          "smc": dict(color="C2", lw=1.2, ls="-."), "ptc_no_fnn": dict(color="C1", lw=1.2, ls="--")}
DPI = 72
ZOOM = 1.5  # s: the transient panels show [0, ZOOM]


@dataclass
class Run:
    """One recorded rollout: its config, metrics (numpy) and series (numpy)."""

    config: object
    metrics: dict
    series: dict


def simulate_run(config) -> Run:
    from ..engine.closed_loop import simulate

    result = simulate(config.params, config.settings)
    as_np = lambda d: {k: np.asarray(v) for k, v in d.items()}  # noqa: E731
    return Run(config, as_np(result.metrics), as_np(result.series))


def run_reproduction(t_final: float = 10.0, sets=(), noisy: bool = True) -> dict:
    """All the runs the figures, tables and claims need: ``{(kind, name): Run}``.

    ``name`` is a controller key, or ``"ptc_unfiltered"`` (noisy, filter off).
    """
    runs = {}
    kinds = ("clean", "noisy") if noisy else ("clean",)
    for kind in kinds:
        for controller in CONTROLLERS:
            runs[kind, controller] = simulate_run(paper.scenario(kind, controller, t_final, sets=sets))
    if noisy:
        runs["noisy", "ptc_unfiltered"] = simulate_run(paper.scenario("noisy", "ptc", t_final, filter=False, sets=sets))
    return runs


# ---------------------------------------------------------------------------------------------
# Table 4
# ---------------------------------------------------------------------------------------------


def table4_rows(runs: dict, kind: str = "clean") -> list[dict]:
    """Overshoot peak and settling time per axis, ours (from the metrics) beside the paper's."""
    rows = []
    for controller in ("ptc", "fpfnnsmc"):
        m = runs[kind, controller].metrics
        for i, axis in enumerate(AXES):
            po, ps = paper.TABLE4[controller][axis]
            rows.append({"axis": axis, "controller": paper.LABELS[controller],
                         "overshoot": float(m["overshoot"][i]), "overshoot_paper": po,
                         "settling_time": float(m["settling_time"][i]), "settling_time_paper": ps,
                         "band": runs[kind, controller].config.settings.band})
    return rows


def _cell(x, fmt="{:.4g}"):
    return "never" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)


def write_table4(rows: list[dict], out: Path, note: str = ""):
    out = Path(out)
    with (out / "table4.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
    unit = {"x": "m", "y": "m", "theta": "rad"}
    lines = ["# Table 4: overshoot peak and settling time, ours beside the paper's", "", provenance(), ""]
    if note:
        lines += [note, ""]
    lines += ["| axis | controller | overshoot (ours) | overshoot (paper) "
              "| settling time, s (ours) | settling time, s (paper) |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['axis']} [{unit[r['axis']]}] | {r['controller']} | {_cell(r['overshoot'])} | "
                     f"{_cell(r['overshoot_paper'])} | {_cell(r['settling_time'])} | "
                     f"{_cell(r['settling_time_paper'])} |")
    (out / "table4.md").write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# Claims
# ---------------------------------------------------------------------------------------------


def _after(run: Run, t_from: float):
    return run.series["t"] >= t_from - 1e-12


def claim_inputs(runs: dict, kind: str) -> dict:
    """The measured numbers each claim of :mod:`fmomr_jax.paper.claims` is judged on, for one scenario."""
    m = {c: runs[kind, c].metrics for c in CONTROLLERS}
    t_final = runs[kind, "ptc"].config.settings.t_final
    t_from = paper.steady_window(t_final)
    data = {
        "position_iae": {c: float(m[c]["iae"][0] + m[c]["iae"][1]) for c in COMPARED},
        "table4": {c: {a: (float(m[c]["overshoot"][i]), float(m[c]["settling_time"][i])) for i, a in enumerate(AXES)}
                   for c in ("ptc", "fpfnnsmc")},
        "wheel1": {},
        "t_from": t_from,
        "indices": {c: {k: m[c][k] for k in ("itae", "iae", "ise")} for c in ("ptc", "ptc_no_fnn")},
        "settling": m["ptc"]["settling_time"], "bound": m["ptc"]["bound"],
    }
    for c in COMPARED:
        s = runs[kind, c].series
        e_w1 = s["wheel_error"][:, 0]
        data["wheel1"][c] = (float(paper.settling_time(s["t"], e_w1, paper.WHEEL_BAND)), float(paper.overshoot(e_w1)))
    for c in ("ptc", "ptc_no_fnn"):
        run = runs[kind, c]
        data[f"wheel_rms_{c}"] = float(paper.rms(run.series["wheel_error"][_after(run, t_from)].ravel()))
    if kind == "noisy":
        s = runs[kind, "ptc"].series
        data["rms_estimate"] = paper.rms(s["estimate"] - s["pose"])
        data["rms_measured"] = paper.rms(s["measured"] - s["pose"])
        filtered, unfiltered = runs[kind, "ptc"], runs[kind, "ptc_unfiltered"]
        data["rms_filtered"] = paper.rms(filtered.series["error"][_after(filtered, t_from)])
        data["rms_unfiltered"] = paper.rms(unfiltered.series["error"][_after(unfiltered, t_from)])
    return data


def judge(data: dict) -> list:
    """The claims of Sec. 5 judged on :func:`claim_inputs`' numbers (list of ClaimResult)."""
    claims = [
        paper.claim_tracking(data["position_iae"]),
        paper.claim_smc_worst(data["position_iae"]),
        paper.claim_table4(data["table4"]["ptc"], data["table4"]["fpfnnsmc"]),
        paper.claim_wheel1(data["wheel1"]),
        paper.claim_network_wheel_error(data["wheel_rms_ptc"], data["wheel_rms_ptc_no_fnn"], data["t_from"]),
        paper.claim_network_indices(data["indices"]["ptc"], data["indices"]["ptc_no_fnn"]),
        paper.claim_predefined_bound(data["settling"], data["bound"]),
    ]
    if "rms_estimate" in data:
        claims += [paper.claim_filter(data["rms_estimate"], data["rms_measured"]),
                   paper.claim_filter_tracking(data["rms_filtered"], data["rms_unfiltered"], data["t_from"])]
    return claims


def _verdict(claim) -> str:
    """'held' or 'did not hold', with the share of sub-comparisons that held when there are several."""
    text = "held" if claim.held else "did not hold"
    if len(claim.checks) > 1:
        text += f" ({sum(claim.checks.values())} of {len(claim.checks)})"
    return text


def provenance() -> str:
    """The line under each written table's title: the command and the version that wrote it."""
    from .. import __version__

    return f"Written by `fmomr figures` (fmomr_jax {__version__})."


def write_claims(judged: dict, out: Path, header: str = ""):
    """``claims.md``: each claim with its numbers and verdict, per scenario (``judged``: kind -> claims)."""
    lines = ["# The claims of Sec. 5, checked", "", provenance(), ""]
    if header:
        lines += [header, ""]
    lines += ["| claim | where | " + " | ".join(f"{k} run" for k in judged) + " |",
              "|---|---|" + "---|" * len(judged)]
    by_key: dict = {}
    for kind, claims in judged.items():
        for c in claims:
            by_key.setdefault(c.key, {})[kind] = c
    for per_kind in by_key.values():
        first = next(iter(per_kind.values()))
        verdicts = " | ".join(_verdict(per_kind[k]) if k in per_kind else "n/a" for k in judged)
        lines.append(f"| {first.statement} | {first.section} | {verdicts} |")
    lines.append("")
    for key, per_kind in by_key.items():
        first = next(iter(per_kind.values()))
        lines += [f"## {key}: {first.statement} ({first.section})", ""]
        for kind, c in per_kind.items():
            lines.append(f"- {kind}: **{'held' if c.held else 'did not hold'}**. {c.evidence}.")
        lines.append("")
    (Path(out) / "claims.md").write_text("\n".join(lines))


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return Path(path)


def fig06_trajectory(runs, path):
    fig, ax = plt.subplots(figsize=(5, 5))
    ref = runs["clean", "ptc"].series["pose_d"]
    ax.plot(ref[:, 0], ref[:, 1], "k:", lw=1.5, label="reference")
    for c in COMPARED:
        pose = runs["clean", c].series["pose"]
        ax.plot(pose[:, 0], pose[:, 1], label=paper.LABELS[c], **_STYLE[c])
    ax.plot(0.0, 0.0, "ko", ms=4, label="start")
    ax.set(xlabel="X [m]", ylabel="Y [m]", title="Fig. 6: circular trajectory tracking")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return _save(fig, path)


def _two_panels(title, ylabel, t_final):
    fig, (full, zoom) = plt.subplots(2, 1, figsize=(6.5, 5))
    full.set(title=title, ylabel=ylabel)
    zoom.set(xlabel="t [s]", ylabel=ylabel, xlim=(0, min(ZOOM, t_final)))
    zoom.set_title(f"first {min(ZOOM, t_final):g} s", fontsize=9)
    return fig, full, zoom


def fig_error(runs, axis_index, path, number):
    axis = AXES[axis_index]
    t_final = runs["clean", "ptc"].config.settings.t_final
    band = runs["clean", "ptc"].config.settings.band
    fig, full, zoom = _two_panels(f"Fig. {number}: tracking error of the {axis} component",
                                  f"${_SYMBOL[axis]}$ [{_UNITS[axis]}]", t_final)
    for c in COMPARED:
        s = runs["clean", c].series
        for a in (full, zoom):
            a.plot(s["t"], s["error"][:, axis_index], label=paper.LABELS[c], **_STYLE[c])
    zoom.axhspan(-band, band, color="0.85", zorder=0, label=f"band ±{band:g}")
    full.legend(fontsize=8)
    zoom.legend(fontsize=8)
    return _save(fig, path)


def fig10_error_w1(runs, path):
    t_final = runs["clean", "ptc"].config.settings.t_final
    fig, full, zoom = _two_panels("Fig. 10: tracking error of wheel 1", r"$e_{\omega 1}$ [rad/s]", t_final)
    for c in COMPARED:
        s = runs["clean", c].series
        for a in (full, zoom):
            a.plot(s["t"], s["wheel_error"][:, 0], label=paper.LABELS[c], **_STYLE[c])
    zoom.axhspan(-paper.WHEEL_BAND, paper.WHEEL_BAND, color="0.85", zorder=0, label=f"±{paper.WHEEL_BAND:g} rad/s")
    full.legend(fontsize=8)
    zoom.legend(fontsize=8)
    return _save(fig, path)


def fig11_wheel_error_fnn(runs, path):
    t_final = runs["clean", "ptc"].config.settings.t_final
    t_from = paper.steady_window(t_final)
    fig, axes = plt.subplots(4, 2, figsize=(8, 7), sharex="col")
    for w in range(4):
        for c in ("ptc", "ptc_no_fnn"):
            s = runs["clean", c].series
            early, late = s["t"] <= min(ZOOM, t_final), s["t"] >= t_from
            label = "with T1FNN" if c == "ptc" else "without T1FNN"
            axes[w, 0].plot(s["t"][early], s["wheel_error"][early, w], label=label, **_STYLE[c])
            axes[w, 1].plot(s["t"][late], s["wheel_error"][late, w], label=label, **_STYLE[c])
        axes[w, 0].set_ylabel(rf"$e_{{\omega {w + 1}}}$ [rad/s]")
    axes[0, 0].set_title(f"transient, t <= {min(ZOOM, t_final):g} s", fontsize=9)
    axes[0, 1].set_title(f"after the transient, t >= {t_from:g} s", fontsize=9)
    axes[0, 1].legend(fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    fig.suptitle("Fig. 11: wheel-speed tracking error with and without the T1FNN", fontsize=11)
    return _save(fig, path)


def fig12_indices(runs, path):
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
    width = 0.8 / len(CONTROLLERS)
    x = np.arange(len(AXES))
    for a, (index, unit) in zip(axes, (("itae", "s^2"), ("iae", "s"), ("ise", "s"))):
        for j, c in enumerate(CONTROLLERS):
            values = runs["clean", c].metrics[index]
            a.bar(x + (j - (len(CONTROLLERS) - 1) / 2) * width, values, width, label=paper.LABELS[c],
                  color=_STYLE[c]["color"])
        a.set_yscale("log")
        a.set_xticks(x, [f"{ax} [{_UNITS[ax]}{'^2' if index == 'ise' else ''} {unit}]" for ax in AXES], fontsize=8)
        a.set_title(index.upper())
    axes[0].legend(fontsize=7)
    fig.suptitle("Fig. 12: error indices (noise-free run, log scale)", fontsize=11)
    return _save(fig, path)


def fig_signal(runs, axis_index, path, number):
    axis = AXES[axis_index]
    s = runs["noisy", "ptc"].series
    t_final = runs["noisy", "ptc"].config.settings.t_final
    fig, (full, zoom) = plt.subplots(2, 1, figsize=(6.5, 5))
    window = (max(0.0, t_final - 1.0), t_final)  # one second of the steady state
    for a in (full, zoom):
        a.plot(s["t"], s["measured"][:, axis_index], color="0.7", lw=0.6, label=f"{axis}_mea (measured)")
        a.plot(s["t"], s["estimate"][:, axis_index], color="C0", lw=1.0, label=f"{axis}_est (Kalman estimate)")
        a.plot(s["t"], s["pose"][:, axis_index], color="k", lw=1.2, label=f"{axis}_real (true)")
        a.set_ylabel(f"{axis} [{_UNITS[axis]}]")
    inside = (s["t"] >= window[0]) & (s["t"] <= window[1])
    lo, hi = s["measured"][inside, axis_index].min(), s["measured"][inside, axis_index].max()
    pad = 0.05 * (hi - lo) + 1e-9
    zoom.set(xlim=window, ylim=(lo - pad, hi + pad), xlabel="t [s]")
    zoom.set_title(f"zoom on t in [{window[0]:g}, {window[1]:g}] s", fontsize=9)
    full.set_title(f"Fig. {number}: signal {axis} (paper noise, T1FNNPTC)")
    full.legend(fontsize=7, loc="upper right")
    return _save(fig, path)


FIGURES = {
    "fig06_trajectory.png": fig06_trajectory,
    "fig07_error_x.png": lambda r, p: fig_error(r, 0, p, 7),
    "fig08_error_y.png": lambda r, p: fig_error(r, 1, p, 8),
    "fig09_error_theta.png": lambda r, p: fig_error(r, 2, p, 9),
    "fig10_error_w1.png": fig10_error_w1,
    "fig11_wheel_error_fnn.png": fig11_wheel_error_fnn,
    "fig12_indices.png": fig12_indices,
    "fig13_signal_x.png": lambda r, p: fig_signal(r, 0, p, 13),
    "fig14_signal_y.png": lambda r, p: fig_signal(r, 1, p, 14),
    "fig15_signal_theta.png": lambda r, p: fig_signal(r, 2, p, 15),
}


# ---------------------------------------------------------------------------------------------
# Sensitivity: how Table 4 and the indices move with the unstated conditions
# ---------------------------------------------------------------------------------------------

#: (label, twist limit, torque limit, baseline gains {key: value} or None for the preset's).
SENSITIVITY_VARIANTS = (
    ("no limits", math.inf, math.inf, None),
    ("torque 1e4 only", math.inf, 1e4, None),
    ("twist 5, torque 1e4", 5.0, 1e4, None),
    ("twist 3, torque 1e4", 3.0, 1e4, None),
    ("twist 2, torque 1e4 (used)", 2.0, 1e4, None),
    ("twist 1.5, torque 1e4", 1.5, 1e4, None),
    ("twist 2, torque 1e3", 2.0, 1e3, None),
    ("used limits, baseline kp = 3", 2.0, 1e4, {"kp": 3.0}),
    ("used limits, baseline kp = 15", 2.0, 1e4, {"kp": 15.0}),
    ("used limits, small baseline gains kp = 5, smc_gain = 50, smc_boundary = 0.5", 2.0, 1e4,
     {"kp": 5.0, "smc_gain": 50.0, "smc_boundary": 0.5}),
)


def sensitivity(t_final: float = 10.0, sets=(), kinds=("clean", "noisy")) -> list[dict]:
    """Settling time, overshoot and position IAE of ptc and fpfnnsmc over :data:`SENSITIVITY_VARIANTS`, per scenario.

    One batched call per (scenario, controller): the variants differ only in traced values.
    """
    import jax.numpy as jnp

    from ..engine.batch import simulate_batch
    from ..params import replace

    rows = []
    n = len(SENSITIVITY_VARIANTS)
    for kind in kinds:
        for controller in ("ptc", "fpfnnsmc"):
            cfg = paper.scenario(kind, controller, t_final, sets=[*sets, ("settings", "record", False)])
            p = cfg.params
            outer, inner = cfg.data["outer"], cfg.data["inner"]
            default = {"kp": float(outer["kp_x"]), "smc_gain": float(inner["smc_gain"]),
                       "smc_boundary": float(inner["smc_boundary"])}
            gains = {k: np.array([(v[3] or {}).get(k, d) for v in SENSITIVITY_VARIANTS]) for k, d in default.items()}
            changes: dict[str, Any] = {
                "limits.twist": jnp.asarray(np.repeat([[v[1]] for v in SENSITIVITY_VARIANTS], 3, axis=1)),
                "limits.torque": jnp.asarray(np.repeat([[v[2]] for v in SENSITIVITY_VARIANTS], 4, axis=1)),
            }
            if controller != "ptc":  # the baselines' gains (ptc's components have none of them)
                changes.update({
                    "outer.kp_x": gains["kp"], "outer.kp_y": gains["kp"], "outer.kp_theta": gains["kp"],
                    "inner.smc_gain": gains["smc_gain"], "inner.smc_boundary": gains["smc_boundary"],
                })
            p = replace(p, **changes)
            m = {k: np.asarray(v) for k, v in simulate_batch(p, cfg.settings).metrics.items()}
            for i in range(n):
                if controller == "ptc" and SENSITIVITY_VARIANTS[i][3] is not None:
                    continue  # ptc's gains are T, m, sigma (Table 3): the baseline gains do not enter
                rows.append({"scenario": kind, "band": cfg.settings.band, "variant": SENSITIVITY_VARIANTS[i][0],
                             "controller": paper.LABELS[controller],
                             "status": int(m["status"][i]),
                             **{f"settling_{a}": float(m["settling_time"][i, j]) for j, a in enumerate(AXES)},
                             **{f"overshoot_{a}": float(m["overshoot"][i, j]) for j, a in enumerate(AXES)},
                             "position_iae": float(m["iae"][i, 0] + m["iae"][i, 1]),
                             "peak_torque": float(m["peak_torque"][i])})
    return rows


def write_sensitivity(rows: list[dict], out: Path):
    from ..engine.metrics import STATUS_NAMES

    lines = ["# How the reproduced numbers move with the unstated conditions", "", provenance(), "",
             "Settling time (s) and overshoot peak per axis, position IAE (IAE_x + IAE_y, m s).", "",
             "| scenario (band) | variant | controller | status | settling x / y / theta "
             "| overshoot x / y / theta | position IAE | peak torque [N m] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        settle = " / ".join(_cell(r[f"settling_{a}"], "{:.3g}") for a in AXES)
        over = " / ".join(_cell(r[f"overshoot_{a}"], "{:.3g}") for a in AXES)
        lines.append(f"| {r['scenario']} ({r['band']:g}) | {r['variant']} | {r['controller']} | "
                     f"{STATUS_NAMES[r['status']]} | {settle} | {over} | {r['position_iae']:.4g} | "
                     f"{r['peak_torque']:.3g} |")
    (Path(out) / "sensitivity.md").write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# Everything
# ---------------------------------------------------------------------------------------------


def conditions_note(runs: dict) -> str:
    s = runs["clean", "ptc"].config.settings
    c = runs["clean", "ptc"].config.data
    lim = c["limits"]
    outer, inner = c["outer"], c["inner"]
    return (f"Conditions: Ts = {s.dt:g} s, horizon {s.t_final:g} s, noise-free (preset `nominal`), settling band "
            f"{s.band:g} (m or rad); limits: twist {lim['twist'][0]:g} (m/s, m/s, rad/s), "
            f"torque {lim['torque'][0]:g} N m; "
            f"baseline gains kp = {outer['kp_x']:g}, {outer['kp_y']:g}, {outer['kp_theta']:g} 1/s, "
            f"smc_gain = {inner['smc_gain']:g} rad/s^2, smc_boundary = {inner['smc_boundary']:g} rad/s.")


def write_all(out, t_final: float = 10.0, sets=(), with_sensitivity: bool = True) -> list[Path]:
    """Run everything and write the figures, ``table4.md/.csv``, ``claims.md`` (and ``sensitivity.md``) to ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = run_reproduction(t_final, sets)
    written = [fn(runs, out / name) for name, fn in FIGURES.items()]
    note = conditions_note(runs)
    write_table4(table4_rows(runs, "clean"), out, note)
    judged = {kind: judge(claim_inputs(runs, kind)) for kind in ("clean", "noisy")}
    noisy = runs["noisy", "ptc"].config.settings
    write_claims(judged, out, note + f" The noisy runs add the paper preset's noise (band {noisy.band:g}).")
    written += [out / "table4.md", out / "table4.csv", out / "claims.md"]
    if with_sensitivity:
        write_sensitivity(sensitivity(t_final, sets), out)
        written.append(out / "sensitivity.md")
    return written
