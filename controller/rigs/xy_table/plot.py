"""The XY table's plots: the contour error against the reference's angle (the quadrant glitches
show at 90, 180 and 270 deg, where an axis reverses and its friction changes sign), for one run
or for every configuration of the contour table; and the friction identification's fit.

Pure functions of data (a run's results dict, the friction identification's JSON) -> PNG, the
matplotlib Figure returned; matplotlib's object API only (no pyplot), so a long-running process
keeps no figures. `python -m controller.rigs.xy_table.plot` draws the contour table's figure
from the runs' JSON files, for a host (the launcher) that imports neither side.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from controller.figures import save_figure

QUADRANTS_DEG = (0, 90, 180, 270, 360)
UM, MM_S = 1e6, 1e3
# One colour per module combination, the same in every panel and figure.
COLOURS = {"servo": "0.35", "fc": "tab:orange", "cc": "tab:blue", "both": "tab:green"}
LABELS = {"servo": "servo only", "fc": "+ friction compensation", "cc": "+ cross-coupling", "both": "both"}

Key = tuple[float, float | None]  # (friction alpha, 0 = off; cross-coupling gain factor, None = off)


def configuration_label(alpha: float, cross_coupling_factor: float | None) -> str:
    """A configuration's readable name: "servo only", "+ friction compensation (alpha 0.5)", ..."""
    if alpha and cross_coupling_factor:
        return f"both (alpha {alpha:g}, cross-coupling x{cross_coupling_factor:g})"
    if alpha:
        return f"{LABELS['fc']} (alpha {alpha:g})"
    if cross_coupling_factor:
        return f"{LABELS['cc']} (gain x{cross_coupling_factor:g})"
    return LABELS["servo"]


def _kind(alpha: float, factor: float | None) -> str:
    return "both" if alpha and factor else "fc" if alpha else "cc" if factor else "servo"


def _mark_quadrants(ax) -> None:
    """Ticks at 0, 90, 180, 270, 360 deg and a line at each axis reversal."""
    for angle in QUADRANTS_DEG[1:-1]:
        ax.axvline(angle, color="grey", lw=0.8, ls="--", zorder=0)
    ax.set_xticks(QUADRANTS_DEG)
    ax.set_xlim(0, 360)
    ax.grid(True, alpha=0.3)


def _quadrant_names(ax) -> None:
    """Which axis reverses at each quadrant: the circle starts at 0 deg along +y (reference.py), so
    y's velocity changes sign at 90 and 270 deg, x's at 180 deg (and x starts from rest at 0)."""
    for angle, text in ((90, "y reverses"), (180, "x reverses"), (270, "y reverses")):
        ax.text(angle, 1.0, text, transform=ax.get_xaxis_transform(), fontsize=7, color="grey",
                ha="center", va="bottom")


def _error_um(results: Mapping) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(results["angle_deg"], dtype=float), np.asarray(results["contour_error_m"], dtype=float) * UM


def _scenario_text(results: Mapping) -> str:
    s = results["scenario"]
    return f"circle r = {s['radius_m'] * 1e3:g} mm at {s['feedrate_m_s'] * 60:.3g} m/min"


def _metrics_text(results: Mapping) -> str:
    m = results.get("metrics") or {}
    if "iae_m_s" not in m:
        return ""
    return f"IAE {m['iae_m_s'] * MM_S:.3g} mm s, max {m['max_m'] * UM:.0f} um"


def run_label(design: Mapping) -> str:
    """A run's configuration named from its results' design (the gains, not a factor: the run
    records the cross-coupling gains it used)."""
    alpha, cc = design["friction_alpha"], design["cross_coupling"]
    kind = _kind(alpha, None if cc is None else 1.0)
    parts = ([f"alpha {alpha:g}"] if alpha else []) + (
        [f"W_P {cc['proportional']:g}, W_I {cc['integral']:g}, W_D {cc['derivative']:g}"] if cc else [])
    return LABELS[kind] + (f" ({'; '.join(parts)})" if parts else "")


def plot_contour_error(results: Mapping, path: str | Path | None = None) -> Figure:
    """One run's contour error around the circle; the configuration named from its design."""
    kind = _kind(results["design"]["friction_alpha"], None if results["design"]["cross_coupling"] is None else 1.0)
    fig = Figure(figsize=(8.5, 4.8))
    ax = fig.subplots()
    angle, error = _error_um(results)
    ax.plot(angle, error, color=COLOURS[kind], lw=1.2)
    _mark_quadrants(ax)
    _quadrant_names(ax)
    ax.set_xlabel("reference angle on the circle [deg]")
    ax.set_ylabel("contour error [um]")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{run_label(results['design'])}: {_metrics_text(results)}", fontsize=9, pad=14)
    fig.suptitle(f"XY table, {_scenario_text(results)}")
    fig.tight_layout()
    save_figure(fig, path)
    return fig


def plot_contour_table(runs: Mapping[Key, Mapping], path: str | Path | None = None) -> Figure:
    """Every configuration of the contour table at one feedrate: a panel per (alpha, cross-coupling
    gain), as the table's rows, each with servo only, + friction compensation, + cross-coupling
    and both. `runs`: (alpha, gain factor) -> the run's results; (0, None) is the servo alone."""
    alphas = sorted({a for a, _ in runs if a})
    factors = sorted({f for _, f in runs if f})
    if (0.0, None) not in runs or not alphas or not factors:
        raise ValueError("the table needs the servo alone and at least one alpha and one cross-coupling gain")
    servo = runs[(0.0, None)]
    top = max(float(np.nanmax(_error_um(r)[1])) for r in runs.values())
    fig = Figure(figsize=(6.2 * len(factors), 3.9 * len(alphas) + 1.0))
    axes = fig.subplots(len(alphas), len(factors), sharex=True, sharey=True, squeeze=False)
    for row, alpha in enumerate(alphas):
        for column, factor in enumerate(factors):
            ax = axes[row, column]
            for key in ((0.0, None), (alpha, None), (0.0, factor), (alpha, factor)):
                if key not in runs:
                    continue
                kind = _kind(*key)
                angle, error = _error_um(runs[key])
                ax.plot(angle, error, color=COLOURS[kind], lw={"both": 1.6, "servo": 0.9}.get(kind, 1.1),
                        label=f"{LABELS[kind]}: {_metrics_text(runs[key])}")
            _mark_quadrants(ax)
            if row == 0:
                _quadrant_names(ax)
            ax.set_title(f"friction compensation alpha {alpha:g}, cross-coupling gain x{factor:g}", fontsize=9,
                         pad=14 if row == 0 else 6)
            ax.legend(loc="upper right", fontsize=7, framealpha=0.95)
            ax.set_ylim(0, 1.35 * top)  # head room for the legend above the curves
            if column == 0:
                ax.set_ylabel("contour error [um]")
            if row == len(alphas) - 1:
                ax.set_xlabel("reference angle on the circle [deg]")
    fig.suptitle(f"XY table, {_scenario_text(servo)}: contour error of every configuration of the table")
    fig.tight_layout()
    save_figure(fig, path)
    return fig


def plot_friction_id(results: Mapping, path: str | Path | None = None) -> Figure:
    """The friction identification: per axis and direction the steady velocities against the
    command, the fitted line v = K (u - F_c) through them, the break-away (stiction) level and,
    dashed, the controller's configured model. `results`: the friction identification's JSON
    (its `identified` list, `experiment.step_levels` and `model`)."""
    levels = np.asarray(results["experiment"]["step_levels"], dtype=float)
    identified = results["identified"]
    model = results.get("model") or {}
    axes_names = list(dict.fromkeys(item["axis"] for item in identified))
    fig = Figure(figsize=(6.0 * len(axes_names), 5.6))
    axes = fig.subplots(1, len(axes_names), squeeze=False)[0]
    colours = {1: "tab:blue", -1: "tab:red"}
    u_max = float(levels.max()) * 1.1
    for ax, axis in zip(axes, axes_names):
        configured = model.get(axis)
        for item in (i for i in identified if i["axis"] == axis):
            d, colour = item["direction"], colours[item["direction"]]
            side = "positive" if d > 0 else "negative"
            if configured:  # underneath, wide and light: where the fit covers it, the two agree
                F_c = configured[f"coulomb_{side}"]
                u_m = d * np.linspace(F_c, u_max, 2)
                ax.plot(u_m, d * configured["gain"] * (np.abs(u_m) - F_c) * MM_S, "-", color="0.6", lw=4, alpha=0.5,
                        label="controller's configured model" if d > 0 else None, zorder=1)
            u = d * levels
            v = np.asarray(item["velocities_m_s"], dtype=float) * MM_S
            line_u = d * np.linspace(item["coulomb"], u_max, 50)
            ax.plot(line_u, d * item["gain"] * (np.abs(line_u) - item["coulomb"]) * MM_S, "-", color=colour, lw=1.2,
                    label="fit v = K (u - F_c)" if d > 0 else None, zorder=2)
            ax.plot(u, v, "o", color=colour, ms=6, label="measured steady velocity" if d > 0 else None, zorder=3)
            ax.plot([d * item["coulomb"]], [0.0], "s", mfc="white", color=colour, ms=6,
                    label="Coulomb level F_c (the fit at v = 0)" if d > 0 else None, zorder=3)
            ax.axvline(d * item["stiction"], color=colour, ls=":", lw=1.4,
                       label="break-away (stiction) F_s" if d > 0 else None)
            # The numbers in the empty quadrant beside each direction's line.
            ax.text(0.97 if d > 0 else 0.03, 0.05 if d > 0 else 0.95,
                    f"{'+' if d > 0 else '-'}{axis}: F_s = {item['stiction']:.3g} PWM#\n"
                    f"F_c = {item['coulomb']:.2f} PWM#\nK = {item['gain'] * MM_S:.4g} (mm/s)/PWM#"
                    + (f"\nconfigured: F_s {configured['stiction_' + side]:g}, F_c {configured['coulomb_' + side]:g}, "
                       f"K {configured['gain'] * MM_S:.4g}" if configured else ""),
                    transform=ax.transAxes, ha="right" if d > 0 else "left", va="bottom" if d > 0 else "top",
                    fontsize=8, color=colour, bbox={"boxstyle": "round", "fc": "white", "ec": colour, "alpha": 0.9})
        ax.axhline(0.0, color="k", lw=0.6)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlim(-u_max, u_max)
        ax.grid(True, alpha=0.3)
        ax.set_title(f"axis {axis} (blue: + direction, red: - direction)", fontsize=10)
        ax.set_xlabel("command u [PWM#]")
        ax.set_ylabel("steady velocity v [mm/s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("XY table friction identification through the bus: v = K (u - F_c) per direction")
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    save_figure(fig, path)
    return fig


def _factor(text: str) -> float | None:
    value = float(text)
    return value if value > 0 else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m controller.rigs.xy_table.plot",
        description="Draw the contour table's figure (one feedrate) from the runs' results JSON.")
    parser.add_argument("--out", required=True, help="the PNG to write")
    parser.add_argument("--run", nargs=3, action="append", required=True, metavar=("ALPHA", "CC_GAIN", "JSON"),
                        help="one run: friction alpha (0: off), cross-coupling gain factor (0: off), its results")
    args = parser.parse_args(argv)
    runs = {(float(alpha), _factor(factor)): json.loads(Path(file).read_text()) for alpha, factor, file in args.run}
    plot_contour_table(runs, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
