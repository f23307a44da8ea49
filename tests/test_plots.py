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
from controller.fidelity import FidelityCase, Tolerance
from controller.identification.estimate import FrequencyResponse
from controller.identification.plot import magnitude_label, plot_bode, plot_fig13, transfer_unit
from controller.identification.report import summary
from controller.rigs.fine_stage.identification import SIGNAL_UNITS as FINE_STAGE_UNITS
from controller.rigs.xy_table.fidelity import SIGNAL_UNITS as XY_UNITS
from controller.rigs.xy_table.plot import (
    configuration_label, plot_contour_error, plot_contour_table, plot_friction_id, run_label,
)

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


# --- Bode plots ----------------------------------------------------------------------------

FREQS = np.array([1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0])


def two_by_two_case(tolerance=Tolerance(1.0, 5.0, 1.0, 100.0)) -> FidelityCase:
    def response(f):
        s = 2j * np.pi * np.asarray(f, dtype=float)
        g = np.empty((s.size, 2, 2), dtype=complex)
        g[:, 0, 0], g[:, 0, 1] = 1 / (2 * s**2), 0.1 / (s**2 + 10 * s + 100)
        g[:, 1, 0], g[:, 1, 1] = 0.5 / (s**2 + 3 * s + 4000), 1 / (0.01 * s**2)
        return g
    return FidelityCase("synthetic", ("f_x", "tau_y"), ("x_m", "theta_y"), tolerance, response)


def identified_entry(case: FidelityCase, **operating_point) -> dict:
    g = case.response(FREQS) * 1.02  # identified 0.17 dB above the model
    fr = FrequencyResponse(FREQS, case.inputs, case.outputs, g, np.ones(g.shape))
    return summary(fr, case, 0, **operating_point)


@pytest.mark.parametrize("output, input_, expected", [
    ("m", "N", "m/N"), ("rad", "N m", "rad/(N m)"), ("m", "PWM#", "m/PWM#"), ("m", None, None),
])
def test_transfer_units_are_the_output_over_the_input(output, input_, expected):
    assert transfer_unit(output, input_) == expected


def test_the_rigs_name_the_units_of_their_signals():
    assert magnitude_label("x_m", "f_x", FINE_STAGE_UNITS) == "|x_m/f_x| [dB re 1 m/N]"
    assert magnitude_label("theta_y", "tau_y", FINE_STAGE_UNITS) == "|theta_y/tau_y| [dB re 1 rad/(N m)]"
    assert magnitude_label("x_m", "u_x", XY_UNITS) == "|x_m/u_x| [dB re 1 m/PWM#]"


def test_bode_plot_has_units_the_checked_band_and_the_verdict(tmp_path):
    case = two_by_two_case()
    path, size = png(tmp_path, "bode.png")
    fig = plot_bode(identified_entry(case, L_fx=0.0), case, "synthetic", path, units=FINE_STAGE_UNITS)
    assert size() > MIN_PNG_BYTES
    magnitudes = [ax for ax in fig.axes if ax.get_ylabel().startswith("|")]
    assert sorted(ax.get_ylabel() for ax in magnitudes) == sorted([
        "|x_m/f_x| [dB re 1 m/N]", "|x_m/tau_y| [dB re 1 m/(N m)]",
        "|theta_y/f_x| [dB re 1 rad/N]", "|theta_y/tau_y| [dB re 1 rad/(N m)]"])
    phases = [ax for ax in fig.axes if ax.get_ylabel() == "phase [deg]"]
    assert len(phases) == 4
    for ax in magnitudes + phases:
        (band,) = spans(ax)
        assert span_range(band, "x") == pytest.approx((1.0, 100.0))
        assert ax.get_xlim()[0] < 1.0 and ax.get_xlim()[1] > 100.0  # the band's edges show
    assert legend_labels(magnitudes[0]) == [
        "checked band 1-100 Hz", "model (ZOH + loop delay)", "identified through the bus"]
    headings = [ax.get_title().split("\n") for ax in magnitudes]
    assert all(h[0].endswith(": passed (limits 1 dB / 5 deg)") and h[1].startswith("worst in band: 0.172 dB (")
               for h in headings)
    assert all(ax.get_xlabel() == "frequency [Hz]" for ax in phases[-2:])


def test_bode_plot_of_independent_axes_draws_only_the_checked_pairs(tmp_path):
    def response(f):
        s = 2j * np.pi * np.asarray(f, dtype=float)
        g = np.zeros((s.size, 2, 2), dtype=complex)
        g[:, 0, 0], g[:, 1, 1] = 2.7e-4 / (s * (0.05 * s + 1)), 2.9e-4 / (s * (0.055 * s + 1))
        return g
    case = FidelityCase("axes", ("u_x", "u_y"), ("x_m", "y_m"), Tolerance(1.0, 5.0, 1.0, 20.0), response,
                        pairs=(("x_m", "u_x"), ("y_m", "u_y")))
    path, size = png(tmp_path, "bode_axes.png")
    fig = plot_bode(identified_entry(case), case, "axes", path, units=XY_UNITS)
    assert size() > MIN_PNG_BYTES
    assert [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel().startswith("|")] == [
        "|x_m/u_x| [dB re 1 m/PWM#]", "|y_m/u_y| [dB re 1 m/PWM#]"]


def test_fig13_has_g21_in_rad_per_newton_and_a_line_per_L_fx(tmp_path):
    case = two_by_two_case()
    entries = [identified_entry(case, L_fx=L) for L in (0.0, 0.051)]
    path, size = png(tmp_path, "fig13.png")
    fig = plot_fig13(entries, {0.0: case.response, 0.051: case.response}, path, units=FINE_STAGE_UNITS,
                     tolerance=case.tolerance)
    assert size() > MIN_PNG_BYTES
    ax_m, ax_p = fig.axes
    assert ax_m.get_ylabel() == "|g21| [dB re 1 rad/N]" and ax_p.get_ylabel() == "phase of g21 [deg]"
    labels = legend_labels(ax_m)
    assert "L_fx = 0 m" in labels and "L_fx = 0.051 m" in labels and "checked band 1-100 Hz" in labels


# --- the XY table: contour error and friction identification ----------------------------

def contour_run(alpha: float, gains: dict | None, scale: float) -> dict:
    angle = np.linspace(0.0, 360.0, 721)
    error = scale * 1e-4 * (1 + np.abs(np.sin(np.radians(2 * angle))))
    return {"scenario": {"radius_m": 0.01, "feedrate_m_s": 1.94 / 60, "duration_s": 1.94, "revolutions": 1.0},
            "design": {"friction_alpha": alpha, "cross_coupling": gains},
            "angle_deg": angle.tolist(), "contour_error_m": error.tolist(),
            "metrics": {"iae_m_s": float(error.mean() * 1.94), "max_m": float(error.max()), "itae_m_s2": 0.0}}


GAINS = {"proportional": 30000.0, "integral": 300000.0, "derivative": 0.0}


def contour_runs() -> dict:
    runs = {(0.0, None): contour_run(0.0, None, 1.0)}
    for alpha in (0.5, 0.8):
        runs[(alpha, None)] = contour_run(alpha, None, 1 - alpha / 2)
        for factor in (1.0, 1.5):
            runs[(0.0, factor)] = contour_run(0.0, GAINS, 0.6 / factor)
            runs[(alpha, factor)] = contour_run(alpha, GAINS, 0.3 / factor)
    return runs


def test_contour_table_plot_has_a_panel_per_row_of_the_table(tmp_path):
    path, size = png(tmp_path, "contour_error_1.94.png")
    fig = plot_contour_table(contour_runs(), path)
    assert size() > MIN_PNG_BYTES
    assert len(fig.axes) == 4
    assert sorted(ax.get_title() for ax in fig.axes) == [
        f"friction compensation alpha {a:g}, cross-coupling gain x{f:g}" for a in (0.5, 0.8) for f in (1, 1.5)]
    for ax in fig.axes:
        names = [label.split(":")[0] for label in legend_labels(ax)]
        assert names == ["servo only", "+ friction compensation", "+ cross-coupling", "both"]
        assert list(ax.get_xticks()) == [0, 90, 180, 270, 360]
        assert sorted(line.get_xdata()[0] for line in ax.lines if line.get_linestyle() == "--") == [90, 180, 270]
    assert {ax.get_ylabel() for ax in fig.axes} == {"contour error [um]", ""}
    assert {ax.get_xlabel() for ax in fig.axes} == {"reference angle on the circle [deg]", ""}
    assert legend_labels(fig.axes[0])[0] == "servo only: IAE 0.317 mm s, max 200 um"
    assert "1.94 m/min" in fig._suptitle.get_text() and "r = 10 mm" in fig._suptitle.get_text()
    assert {"y reverses", "x reverses"} <= set(texts(fig))


def test_contour_table_plot_is_drawn_from_the_runs_files_by_its_command(tmp_path):
    import json
    from controller.rigs.xy_table.plot import main

    arguments = []
    for (alpha, factor), run in contour_runs().items():
        file = tmp_path / f"run_{alpha}_{factor}.json"
        file.write_text(json.dumps(run))
        arguments += ["--run", str(alpha), str(factor or 0), str(file)]
    assert main(["--out", str(tmp_path / "table.png"), *arguments]) == 0
    assert (tmp_path / "table.png").stat().st_size > MIN_PNG_BYTES


@pytest.mark.parametrize("alpha, factor, label", [
    (0.0, None, "servo only"), (0.5, None, "+ friction compensation (alpha 0.5)"),
    (0.0, 1.5, "+ cross-coupling (gain x1.5)"), (0.8, 1.0, "both (alpha 0.8, cross-coupling x1)"),
])
def test_configurations_have_readable_names(alpha, factor, label):
    assert configuration_label(alpha, factor) == label


def test_one_runs_contour_plot_names_its_configuration(tmp_path):
    path, size = png(tmp_path, "one.png")
    run = contour_run(0.5, GAINS, 0.3)
    fig = plot_contour_error(run, path)
    assert size() > MIN_PNG_BYTES
    (ax,) = fig.axes
    assert ax.get_title().startswith("both (alpha 0.5; W_P 30000, W_I 300000, W_D 0): IAE")
    assert run_label(contour_run(0.0, None, 1.0)["design"]) == "servo only"
    assert ax.get_ylabel() == "contour error [um]" and ax.get_xlabel() == "reference angle on the circle [deg]"
    assert list(ax.get_xticks()) == [0, 90, 180, 270, 360]


def friction_results() -> dict:
    levels = [40.0, 50.0, 60.0, 70.0]
    identified = []
    for axis, K, (c_pos, c_neg) in (("x", 2.745e-4, (20.0, 18.0)), ("y", 2.867e-4, (16.0, 13.0))):
        for d, F_c in ((1, c_pos), (-1, c_neg)):
            identified.append({"axis": axis, "direction": d, "stiction": 28.0, "coulomb": F_c, "gain": K,
                               "velocities_m_s": [d * K * (u - F_c) for u in levels]})
    model = {a: {"gain": 2.74e-4, "stiction_positive": 28.0, "stiction_negative": 28.0, "coulomb_positive": 20.0,
                 "coulomb_negative": 18.0} for a in ("x", "y")}
    return {"pacing": "lockstep", "identified": identified, "model": model,
            "experiment": {"step_levels": levels, "ramp_rate_per_s": 20.0}}


def test_friction_plot_has_the_points_the_fit_and_the_break_away_in_units(tmp_path):
    path, size = png(tmp_path, "friction_id.png")
    fig = plot_friction_id(friction_results(), path)
    assert size() > MIN_PNG_BYTES
    assert len(fig.axes) == 2
    for ax, axis in zip(fig.axes, ("x", "y")):
        assert ax.get_title().startswith(f"axis {axis}")
        assert ax.get_xlabel() == "command u [PWM#]" and ax.get_ylabel() == "steady velocity v [mm/s]"
        points = [line for line in ax.lines if line.get_marker() == "o"]
        assert len(points) == 2  # both directions
        u, v = points[0].get_xdata(), points[0].get_ydata()
        fits = [line for line in ax.lines if line.get_linestyle() == "-" and line.get_color() == points[0].get_color()
                and len(line.get_xdata()) > 2]
        (fit,) = fits
        assert np.interp(u, fit.get_xdata(), fit.get_ydata()) == pytest.approx(v)  # the fit runs through them
        breakaway = sorted(line.get_xdata()[0] for line in ax.lines if line.get_linestyle() == ":")
        assert breakaway == [-28.0, 28.0]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["controller's configured model", "fit v = K (u - F_c)", "measured steady velocity",
                      "Coulomb level F_c (the fit at v = 0)", "break-away (stiction) F_s"]
    assert any(t.startswith("+x: F_s = 28 PWM#\nF_c = 20.00 PWM#\nK = 0.2745 (mm/s)/PWM#") for t in texts(fig))
