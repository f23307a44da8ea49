"""The plots, each from small synthetic data: a PNG is written, and the figure carries what a
control engineer reads off it (units on the axes, the bands, the annotated metrics, the legend).

The plot functions return their matplotlib Figure (object API, Agg canvas, no pyplot), so the
structure is asserted on the figure itself rather than on pixels."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.patches import Polygon, Rectangle

from controller.evaluation.plot import legend_labels, plot_step, step_of

MIN_PNG_BYTES = 20_000  # a real figure, not an empty canvas


def texts(fig) -> list[str]:
    """Every string drawn on the figure: titles, labels, annotations, text boxes, legends."""
    return [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text") and a.get_text())]


def spans(ax) -> list:
    """The shaded bands (axhspan/axvspan) of an axes."""
    return [p for p in ax.patches if isinstance(p, (Polygon, Rectangle))]


def span_range(patch, axis: str) -> tuple[float, float]:
    """The data range an axhspan ("y") or axvspan ("x") covers (a Rectangle or, in older
    matplotlib, a Polygon)."""
    if isinstance(patch, Rectangle):
        start, length = (patch.get_x(), patch.get_width()) if axis == "x" else (patch.get_y(), patch.get_height())
        return tuple(sorted((start, start + length)))
    values = {v[0 if axis == "x" else 1] for v in patch.get_xy()}
    return min(values), max(values)


def png(tmp_path, name):
    path = tmp_path / name
    return path, lambda: path.stat().st_size


# --- the step plot -------------------------------------------------------------------------

STEP_AT, STEP, PERIOD, DURATION = 0.02, 100e-6, 0.001, 1.0


def step_trace():
    """A damped second-order step on x, a pitch disturbance on theta_y, the efforts."""
    t = np.arange(0.0, DURATION, PERIOD)
    s = np.clip(t - STEP_AT, 0.0, None)
    wn, zeta = 2 * np.pi * 12, 0.6
    wd = wn * np.sqrt(1 - zeta**2)
    x = STEP * (1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * s)))
    theta = 50e-6 * np.exp(-s / 0.02) * np.sin(2 * np.pi * 15 * s)
    ref = np.where(t >= STEP_AT, STEP, 0.0)
    trace = SimpleNamespace(
        t=t.tolist(), references={"x_m": ref.tolist(), "theta_y": [0.0] * t.size},
        measured={"x_m": x.tolist(), "theta_y": theta.tolist()}, true={"x_m": x.tolist(), "theta_y": theta.tolist()},
        commands={"f_x1": (2 * np.exp(-s / 0.02)).tolist(), "f_x2": np.exp(-s / 0.02).tolist(),
                  "tau_y": (-0.05 * np.sin(2 * np.pi * 15 * s) * np.exp(-s / 0.02)).tolist()},
    )
    metrics = {"x": {"overshoot_percent": 9.48, "settling_time_s": 0.06, "final_error": 0.0, "settle_band_m": 2e-6},
               "theta_y": {"peak_rad": 3.9e-5, "peak_time_s": 0.013, "settling_time_s": 0.09, "settle_band_rad": 1e-6}}
    results = {"rig": "fine_stage", "L_fx": 0.051, "decoupling": "thrust_distribution", "pacing": "lockstep",
               "period_s": PERIOD, "metrics": {"measured": metrics, "true": metrics}}
    return trace, results


def test_step_plot_zooms_on_the_transient_with_bands_metrics_and_efforts(tmp_path):
    trace, results = step_trace()
    path, size = png(tmp_path, "step.png")
    fig = plot_step(trace, results, path)
    assert size() > MIN_PNG_BYTES
    ax_x, ax_th, ax_f, ax_tau = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"][:4]
    # units on every axis, time in ms since the step
    assert ax_x.get_ylabel() == "x [um]" and ax_th.get_ylabel() == "theta_y [urad]"
    assert ax_f.get_ylabel() == "force [N]" and ax_tau.get_ylabel() == "torque [N m]"
    assert ax_tau.get_xlabel() == "time since the step [ms]"
    # zoomed: the window ends 1.5 x the latest settling time after the step, not at 1 s
    assert ax_x.get_xlim()[1] == pytest.approx(1.5 * 90, abs=1.5)
    # the two settling bands, at +-2 um around 100 um and +-1 urad around 0
    (x_band,) = spans(ax_x)
    assert span_range(x_band, "y") == pytest.approx((98.0, 102.0))
    (th_band,) = spans(ax_th)
    assert span_range(th_band, "y") == pytest.approx((-1.0, 1.0))
    assert any("settling band +-2 um (2 % of the step)" == label for label in legend_labels(ax_x))
    assert "settling band +-1 urad" in legend_labels(ax_th)
    # the metrics, where they happen and as the panels' headings
    drawn = texts(fig)
    assert "settled 60 ms" in drawn and "settled 90 ms" in drawn
    assert any(t.startswith("peak 39.0 urad at 13 ms") for t in drawn)
    assert ax_x.get_title(loc="left").startswith("x: overshoot 9.48 %, settling time 60 ms into +-2 um")
    assert "peak |theta_y| 39.0 urad at 13 ms, settling time 90 ms into +-1 urad" in ax_th.get_title(loc="left")
    assert legend_labels(ax_f) == ["f_x1", "f_x2"] and legend_labels(ax_tau) == ["tau_y"]
    # the title names the rig, L_fx, the decoupling and the pacing
    title = fig._suptitle.get_text()
    for part in ("fine stage", "100 um step", "L_fx = 0.051 m", "thrust distribution", "lockstep pacing"):
        assert part in title


def test_step_plot_shows_the_whole_run_when_a_signal_never_settles(tmp_path):
    trace, results = step_trace()
    results["metrics"]["true"] = {**results["metrics"]["true"],
                                  "x": {**results["metrics"]["true"]["x"], "settling_time_s": None}}
    fig = plot_step(trace, results)
    assert fig.axes[0].get_xlim()[1] == pytest.approx((DURATION - PERIOD - STEP_AT) * 1e3)
    assert "not settled" in fig.axes[0].get_title(loc="left")


def test_step_is_read_from_the_reference():
    t = np.arange(0.0, 0.1, 0.001)
    assert step_of(t, np.where(t >= 0.03, 5e-5, 1e-5)) == pytest.approx((1e-5, 4e-5, 0.03))
