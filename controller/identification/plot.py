"""Bode plots of an identification (identified points over the model's curve), and Fig. 13 of paper 000.

Magnitudes are in dB relative to one unit of the pair's own transfer, the output's unit over the
input's (m/N, rad/(N m), m/PWM#), from a table of the rig's signal names to units that the rig
passes in; phases in degrees. The band the fidelity check looks at (the tolerance's f_min..f_max)
is shaded, and each pair's worst error there and its verdict are written on it.

Pure functions of data: the identification's entry (frequency response table and fidelity
verdict) and the model in, a PNG out, the matplotlib Figure returned. matplotlib's object API
only (no pyplot): no global state in a long-running process.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from controller.fidelity import FidelityCase, Tolerance
from controller.figures import save_figure
from controller.identification.report import mag_db, pair_name

DENSE_POINTS = 400
BAND_COLOUR = "tab:green"
CURVE_BEYOND = 2.0  # the model curve runs this factor beyond the identified lines and the band


def transfer_unit(output_unit: str | None, input_unit: str | None) -> str | None:
    """The unit of output/input: "m" over "N" is "m/N", "rad" over "N m" is "rad/(N m)"."""
    if not output_unit or not input_unit:
        return None
    wrap = lambda u: f"({u})" if any(c in u for c in " /*") else u  # noqa: E731
    return f"{output_unit}/{wrap(input_unit)}"


def magnitude_label(output: str, input_: str, units: Mapping[str, str] | None) -> str:
    unit = transfer_unit((units or {}).get(output), (units or {}).get(input_))
    return f"|{output}/{input_}| [dB re 1 {unit}]" if unit else f"|{output}/{input_}| [dB]"


def _on_branch(points_deg: Sequence[float], f: np.ndarray, dense: np.ndarray, curve_deg: np.ndarray) -> np.ndarray:
    """Identified phases moved by whole turns onto the model curve's unwrapped branch."""
    ref = np.interp(f, dense, curve_deg)
    return np.asarray(points_deg) + 360.0 * np.round((ref - np.asarray(points_deg)) / 360.0)


def _unwrapped_deg(values: np.ndarray) -> np.ndarray:
    return np.degrees(np.unwrap(np.angle(values)))


def _dense(freqs_hz: Sequence[float], band: tuple[float, float] | None = None) -> np.ndarray:
    """Frequencies for the model curve: the identified lines and the band, and a little beyond,
    so that the shaded band shows where it ends."""
    lo, hi = min(freqs_hz), max(freqs_hz)
    if band is not None:
        lo, hi = min(lo, band[0]), max(hi, band[1])
    return np.logspace(np.log10(lo / CURVE_BEYOND), np.log10(hi * CURVE_BEYOND), DENSE_POINTS)


def _shade_band(ax, tolerance: Tolerance | None, label: bool) -> None:
    if tolerance is None:
        return
    ax.axvspan(tolerance.f_min_hz, tolerance.f_max_hz, color=BAND_COLOUR, alpha=0.08, lw=0,
               label=f"checked band {tolerance.f_min_hz:g}-{tolerance.f_max_hz:g} Hz" if label else None)
    for edge in (tolerance.f_min_hz, tolerance.f_max_hz):
        ax.axvline(edge, color=BAND_COLOUR, lw=0.8, ls="--")


def _verdict(fidelity: Mapping | None, pair: str, tolerance: Tolerance | None) -> str | None:
    checked = (fidelity or {}).get("pairs", {}).get(pair)
    if not checked:
        return None
    limits = f" (limits {tolerance.max_db:g} dB / {tolerance.max_deg:g} deg)" if tolerance else ""
    return (f"{'passed' if checked['passed'] else 'FAILED'}{limits}\n"
            f"worst in band: {checked['max_abs_db']:.3g} dB ({checked['at_hz_db']:g} Hz), "
            f"{checked['max_abs_deg']:.3g} deg ({checked['at_hz_deg']:g} Hz)")


def plot_bode(
    entry: dict, case: FidelityCase, title: str, path: str | Path | None = None,
    units: Mapping[str, str] | None = None,
) -> Figure:
    """Each compared pair a column, magnitude over phase: identified points, model line, the
    checked band shaded. `units`: the rig's signal names to units (e.g. {"x_m": "m", "f_x": "N"})."""
    table = entry["frequency_response"]
    f = np.asarray(table["freqs_hz"])
    tolerance = case.tolerance
    dense = _dense(f, (tolerance.f_min_hz, tolerance.f_max_hz))
    G = case.response(dense)
    pairs = case.checked_pairs()
    columns = min(2, len(pairs))
    rows = -(-len(pairs) // columns)
    fig = Figure(figsize=(5.8 * columns, 5.4 * rows))
    axes = fig.subplots(2 * rows, columns, sharex=True, squeeze=False,
                        gridspec_kw={"height_ratios": [1.3, 1] * rows})
    for n, (i, j, out, inp) in enumerate(pairs):
        name = pair_name(out, inp)
        data = table["pairs"][name]
        row, column = divmod(n, columns)
        ax_m, ax_p = axes[2 * row, column], axes[2 * row + 1, column]
        _shade_band(ax_m, tolerance, label=True)
        _shade_band(ax_p, tolerance, label=False)
        ax_m.semilogx(dense, mag_db(G[:, i, j]), "k-", lw=1, label="model (ZOH + loop delay)")
        ax_m.semilogx(f, data["mag_db"], "o", color="tab:blue", ms=3.5, label="identified through the bus")
        curve = _unwrapped_deg(G[:, i, j])
        ax_p.semilogx(dense, curve, "k-", lw=1)
        ax_p.semilogx(f, _on_branch(data["phase_deg"], f, dense, curve), "o", color="tab:blue", ms=3.5)
        verdict = _verdict(entry.get("fidelity"), name, tolerance)
        ax_m.set_title(name if verdict is None else f"{name}: {verdict}", fontsize=9)  # above: covers no curve
        ax_m.set_ylabel(magnitude_label(out, inp, units))
        ax_p.set_ylabel("phase [deg]")
        if n == 0:  # the same three entries in every panel: once is enough
            ax_m.legend(loc="best", fontsize=7)
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", alpha=0.3)
            ax.set_xlim(dense[0], dense[-1])
    for n in range(len(pairs), rows * columns):  # an odd number of pairs: hide the empty column
        row, column = divmod(n, columns)
        axes[2 * row, column].set_visible(False)
        axes[2 * row + 1, column].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("frequency [Hz]")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    return fig


def plot_fig13(
    entries: list[dict], models: dict[float, Callable[[np.ndarray], np.ndarray]], path: str | Path | None = None,
    units: Mapping[str, str] | None = None, tolerance: Tolerance | None = None,
    pair: tuple[int, int, str, str] = (1, 0, "theta_y", "f_x"),
) -> Figure:
    """g21 = theta_y / f_x for several L_fx (paper 000, Fig. 13): identified points, model lines."""
    i, j, out, inp = pair
    fig = Figure(figsize=(8.5, 7.5))
    ax_m, ax_p = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1.3, 1]})
    everything = np.concatenate([np.asarray(e["frequency_response"]["freqs_hz"]) for e in entries])
    band = (tolerance.f_min_hz, tolerance.f_max_hz) if tolerance else None
    dense = _dense(everything, band)
    _shade_band(ax_m, tolerance, label=True)
    _shade_band(ax_p, tolerance, label=False)
    for entry in entries:
        L_fx = entry["L_fx"]
        table = entry["frequency_response"]
        f = np.asarray(table["freqs_hz"])
        data = table["pairs"][pair_name(out, inp)]
        g21 = models[L_fx](dense)[:, i, j]
        (line,) = ax_m.semilogx(dense, mag_db(g21), lw=1.2, label=f"L_fx = {L_fx:g} m")
        ax_m.semilogx(f, data["mag_db"], "o", ms=3.5, color=line.get_color())
        curve = _unwrapped_deg(g21)
        ax_p.semilogx(dense, curve, lw=1.2, color=line.get_color())
        ax_p.semilogx(f, _on_branch(data["phase_deg"], f, dense, curve), "o", ms=3.5, color=line.get_color())
    ax_m.plot([], [], "ko", ms=3.5, label="points: identified through the bus")
    ax_m.plot([], [], "k-", lw=1.2, label="lines: model, eqs (15)-(19) + ZOH + delay")
    ax_m.set_ylabel(magnitude_label(out, inp, units).replace(f"|{out}/{inp}|", "|g21|"))
    ax_p.set_ylabel("phase of g21 [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.legend(fontsize=8, loc="lower left", ncol=2)
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlim(dense[0], dense[-1])
    fig.suptitle(f"g21 = {out}/{inp} for each virtual actuation point L_fx (paper 000, Fig. 13)")
    fig.tight_layout()
    save_figure(fig, path)
    return fig


