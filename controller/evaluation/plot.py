"""The step plot: the fine stage's 100 um step, zoomed on the transient.

Three panels over the time since the step (ms): x with the reference and its settling band,
theta_y with its band, and the actuator efforts the controller sent (f_x1, f_x2 in N on the left,
tau_y in N m on the right). The metrics of the results (overshoot, settling times, theta_y's
peak) are drawn where they happen and written in a box, so the plot and the JSON say the same.

A pure function of data: the run's trace (references, measured, true, commands per cycle) and
its results dict (metrics, rig, L_fx, decoupling, pacing) in, a PNG out. It uses matplotlib's
object API (no pyplot), so it keeps no global state in a long-running process.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

UM, URAD, MS = 1e6, 1e6, 1e3
X_COLOUR, TRUE_COLOUR, BAND_COLOUR, MARK_COLOUR = "tab:blue", "tab:orange", "tab:green", "tab:red"
MIN_WINDOW_S = 0.05
WINDOW_MARGIN = 1.5  # the zoom ends this many times the latest settling (or peak) time after the step


def step_of(t: np.ndarray, reference: np.ndarray) -> tuple[float, float, float]:
    """(start value, step size, time of the step) of a step reference."""
    start, end = float(reference[0]), float(reference[-1])
    moved = np.flatnonzero(np.abs(reference - start) > 0.5 * abs(end - start))
    return start, end - start, float(t[moved[0]]) if moved.size else float(t[0])


def _metrics(results: Mapping) -> tuple[dict, str]:
    """The metrics the summary reports: of the true plant state when the run has it."""
    metrics = results.get("metrics") or {}
    if metrics.get("true") and metrics["true"].get("x"):
        return metrics["true"], "true state"
    return metrics.get("measured") or {"x": None, "theta_y": None}, "measured"


def _title(results: Mapping, step_m: float) -> str:
    rig = str(results.get("rig", "fine_stage")).replace("_", " ")
    parts = [f"{rig}: {step_m * UM:g} um step"]
    if results.get("L_fx") is not None:
        parts.append(f"L_fx = {results['L_fx']:g} m")
    if results.get("decoupling"):
        parts.append(str(results["decoupling"]).replace("_", " "))
    if results.get("pacing"):
        period = results.get("period_s")
        parts.append(f"{results['pacing']} pacing" + (f" at {1 / period:g} Hz" if period else ""))
    return ", ".join(parts)


def _window(x_metrics: dict | None, theta_metrics: dict | None, run_s: float) -> float:
    """Length of the zoom after the step: past the last settling, else the whole run."""
    times = []
    for m, keys in ((x_metrics, ("settling_time_s",)), (theta_metrics, ("settling_time_s", "peak_time_s"))):
        for key in keys:
            value = (m or {}).get(key)
            if value is None and key == "settling_time_s":
                return run_s  # never settled: show all of it
            if value is not None:
                times.append(value)
    return min(run_s, max(MIN_WINDOW_S, WINDOW_MARGIN * max(times, default=run_s)))


def _fmt_ms(seconds: float | None) -> str:
    return "not settled" if seconds is None else f"{seconds * MS:.0f} ms"


def plot_step(trace, results: Mapping, path: str | Path | None = None, title: str | None = None) -> Figure:
    """Draw the step of `trace` (a controller.loop.Trace or anything with t, references,
    measured, true, commands) with the metrics of `results`; write a PNG to `path` if given.
    Returns the figure (tests read its bands, annotations and labels)."""
    t = np.asarray(trace.t, dtype=float)
    reference = np.asarray(trace.references["x_m"], dtype=float)
    x0, step, step_at = step_of(t, reference)
    metrics, source = _metrics(results)
    xm, thm = metrics.get("x") or {}, metrics.get("theta_y") or {}
    window = _window(xm, thm, float(t[-1] - step_at))
    tau = (t - step_at) * MS  # time since the step, ms
    pre = min(0.1 * window, step_at - t[0])
    shown = (t >= step_at - pre) & (t <= step_at + window)

    fig = Figure(figsize=(9, 10.5))
    ax_x, ax_th, ax_f, ax_tau = fig.subplots(4, 1, sharex=True, gridspec_kw={"height_ratios": [1.3, 1.1, 0.6, 0.6]})

    # x: reference, measured, true, the settling band, overshoot and settling time.
    band_m = xm.get("settle_band_m")
    final = x0 + step
    if band_m is not None:
        ax_x.axhspan((final - band_m) * UM, (final + band_m) * UM, color=BAND_COLOUR, alpha=0.2,
                     label=f"settling band +-{band_m * UM:g} um" + (f" ({band_m / abs(step) * 100:g} % of the step)" if step else ""))
    ax_x.plot(tau[shown], reference[shown] * UM, "k--", lw=1, label="reference")
    ax_x.plot(tau[shown], np.asarray(trace.measured["x_m"])[shown] * UM, color=X_COLOUR, lw=1.6, label="x measured")
    if "x_m" in trace.true:
        ax_x.plot(tau[shown], np.asarray(trace.true["x_m"])[shown] * UM, color=TRUE_COLOUR, lw=0.8, label="x true")
    ax_x.set_ylabel("x [um]")
    x_settle = xm.get("settling_time_s")
    if x_settle is not None:
        ax_x.axvline(x_settle * MS, color=MARK_COLOUR, ls=":", lw=1.2)
        ax_x.annotate(f"settled {x_settle * MS:.0f} ms", (x_settle * MS, 0.72), xycoords=ax_x.get_xaxis_transform(),
                      xytext=(4, 0), textcoords="offset points", color=MARK_COLOUR, fontsize=8)
    _zoom_on_band(ax_x, tau[shown], np.asarray(trace.measured["x_m"])[shown], final, band_m, x_settle)

    # theta_y: regulated at zero, its band, its peak and settling time.
    theta_band = thm.get("settle_band_rad")
    if theta_band is not None:
        ax_th.axhspan(-theta_band * URAD, theta_band * URAD, color=BAND_COLOUR, alpha=0.25,
                      label=f"settling band +-{theta_band * URAD:g} urad")
    ax_th.axhline(0.0, color="k", ls="--", lw=1, label="reference")
    theta = np.asarray(trace.measured["theta_y"], dtype=float)
    ax_th.plot(tau[shown], theta[shown] * URAD, color=X_COLOUR, lw=1.6, label="theta_y measured")
    if "theta_y" in trace.true:
        ax_th.plot(tau[shown], np.asarray(trace.true["theta_y"])[shown] * URAD, color=TRUE_COLOUR, lw=0.8,
                   label="theta_y true")
    peak, peak_at = thm.get("peak_rad"), thm.get("peak_time_s")
    if peak is not None and peak_at is not None:
        k = int(np.argmin(np.abs(t - (step_at + peak_at))))
        signed = math.copysign(peak, theta[k]) if np.isfinite(theta[k]) else peak
        ax_th.plot([peak_at * MS], [signed * URAD], "v" if signed > 0 else "^", color=MARK_COLOUR, ms=7)
        ax_th.annotate(f"peak {signed * URAD:.1f} urad at {peak_at * MS:.0f} ms", (peak_at * MS, signed * URAD),
                       xytext=(8, -4 if signed > 0 else 4), textcoords="offset points", color=MARK_COLOUR, fontsize=8,
                       va="top" if signed > 0 else "bottom")
    th_settle = thm.get("settling_time_s")
    if th_settle is not None:
        ax_th.axvline(th_settle * MS, color=MARK_COLOUR, ls=":", lw=1.2)
        ax_th.annotate(f"settled {th_settle * MS:.0f} ms", (th_settle * MS, 0.0), xytext=(4, 6),
                       textcoords="offset points", color=MARK_COLOUR, fontsize=8)
    ax_th.set_ylabel("theta_y [urad]")

    # The efforts the controller commanded: forces and torque on axes of their own (one axis
    # with two zeros would invite misreading the sign of one of them).
    for role, colour in (("f_x1", "tab:blue"), ("f_x2", "tab:cyan")):
        if role in trace.commands:
            ax_f.plot(tau[shown], np.asarray(trace.commands[role])[shown], color=colour, lw=1.2, label=role)
    ax_f.set_ylabel("force [N]")
    ax_f.legend(loc="upper right", fontsize=8)
    ax_f.set_title("actuator efforts commanded", fontsize=9, loc="left")
    if "tau_y" in trace.commands:
        ax_tau.plot(tau[shown], np.asarray(trace.commands["tau_y"])[shown], color="tab:purple", lw=1.2, label="tau_y")
        ax_tau.legend(loc="upper right", fontsize=8)
    ax_tau.set_ylabel("torque [N m]")
    ax_tau.set_xlabel("time since the step [ms]")
    for ax in (ax_f, ax_tau):
        ax.axhline(0.0, color="grey", lw=0.6)

    for ax in (ax_x, ax_th, ax_f, ax_tau):
        ax.grid(True, alpha=0.3)
        ax.set_xlim(tau[shown][0], tau[shown][-1])
    ax_x.legend(loc="lower right", fontsize=8)
    ax_th.legend(loc="upper right", fontsize=8)

    # The metrics as each panel's heading: they never cover a curve.
    ax_x.set_title(f"x: overshoot {_fmt_pct(xm.get('overshoot_percent'))}, settling time {_fmt_ms(x_settle)} "
                   f"into +-{_fmt_band(band_m, UM, 'um')} ({source})", fontsize=9, loc="left")
    ax_th.set_title(f"theta_y: peak |theta_y| {_fmt_val(peak, URAD, 'urad')} at {_fmt_ms(peak_at)}, settling time "
                    f"{_fmt_ms(th_settle)} into +-{_fmt_band(theta_band, URAD, 'urad')} ({source})", fontsize=9, loc="left")
    fig.suptitle(title or _title(results, step))
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
    return fig


def _zoom_on_band(ax, tau: np.ndarray, x: np.ndarray, final: float, band_m: float | None, settle_s: float | None) -> None:
    """An inset on the end of the rise, a few bands either side of the target: there the
    settling time is decided, and on the full 0..100 um scale a 2 % band is a hairline."""
    if band_m is None:
        return
    inset = ax.inset_axes([0.33, 0.08, 0.3, 0.46])
    inset.axhspan(-band_m * UM, band_m * UM, color=BAND_COLOUR, alpha=0.2)
    inset.plot(tau, (x - final) * UM, color=X_COLOUR, lw=1.2)
    inset.axhline(0.0, color="k", ls="--", lw=0.8)
    if settle_s is not None:
        inset.axvline(settle_s * MS, color=MARK_COLOUR, ls=":", lw=1.2)
    inset.set_ylim(-3 * band_m * UM, 3 * band_m * UM)
    near = np.flatnonzero(np.abs(x - final) < 3 * band_m)
    start = tau[near[0]] if near.size else tau[0]
    inset.set_xlim(max(tau[0], start - 0.1 * (tau[-1] - start)), tau[-1])
    inset.set_title("x - target [um]", fontsize=7)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)


def _fmt_pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f} %"


def _fmt_val(value: float | None, scale: float, unit: str) -> str:
    return "n/a" if value is None else f"{value * scale:.1f} {unit}"


def _fmt_band(value: float | None, scale: float, unit: str) -> str:
    return "n/a" if value is None else f"{value * scale:g} {unit}"


def legend_labels(ax) -> list[str]:
    """The labels of an axes' legend (for tests)."""
    legend = ax.get_legend()
    return [] if legend is None else [text.get_text() for text in legend.get_texts()]

