"""Identification: multisine, the joint input-output estimate, the fidelity check, its config."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from canwire.config import ConfigError
from controller import identify_cli
from controller.analysis.margins import discretize_with_delay
from controller.rigs.fine_stage.analysis import coupled_state_space
from controller.rigs.fine_stage.config import load_controller_config
from controller.fidelity import Tolerance, compare, fidelity_case, known_cases
from controller.rigs.fine_stage.fidelity import sampled_response, TOLERANCE
from controller.rigs.fine_stage.identification import INPUTS, load_identification_config, OUTPUTS
from controller.identification.estimate import (
    Experiment,
    FrequencyResponse,
    estimate_frequency_response,
    estimate_over_windows,
    fill_gaps,
)
from controller.identification.excitation import Multisine, log_frequency_grid
from controller.rigs.fine_stage.identification import excitation_reference, EXCITE, IdentificationLaw
from controller.rigs.fine_stage.identification import config_at, experiment_from_trace, stabiliser
from controller.identification.run import applied_setpoints, on_slot_grid
from controller.loop import Trace
from controller.rigs.fine_stage.law import build_decoupler

ROOT = Path(__file__).resolve().parents[1]
IDENTIFY_TOML = ROOT / "rigs" / "fine_stage" / "identify.toml"
T = 0.001
N = 1000  # samples per multisine period (1 s)


@pytest.fixture(scope="module")
def controller_config():
    return load_controller_config(IDENTIFY_TOML)


@pytest.fixture(scope="module")
def ident(controller_config):
    return load_identification_config(IDENTIFY_TOML, controller_config)


# ---- excitation ------------------------------------------------------------------------


def test_frequency_grid_is_on_bins_unique_and_holds_the_decades():
    f = log_frequency_grid(1.0, 200.0, 12, 1.0)
    assert np.all(np.diff(f) > 0) and np.allclose(f, np.round(f))
    assert {1.0, 10.0, 100.0} <= set(f.tolist()) and f[-1] == 200.0


def test_multisine_is_periodic_and_its_peak_is_what_it_reports():
    m = Multisine(log_frequency_grid(1.0, 200.0, 12, 1.0), 1.0, 1.0)
    t = np.arange(N) * T
    u = np.array([m(tk) for tk in t])
    assert np.allclose(u, [m(tk + 1.0) for tk in t], atol=1e-9)
    assert m.peak(T) == pytest.approx(np.max(np.abs(u)))
    assert m.peak(T) < m.freqs_hz.size  # Schroeder phases: well below the in-phase worst case


def stepped(ident, **changes):
    return replace(ident, kind="stepped_sine", **changes)


def test_stepped_sine_dwells_on_each_line_and_its_windows_are_the_analysed_segments(ident):
    plan = stepped(ident, freqs_hz=np.array([1.0, 10.0, 100.0]))
    sine = plan.excitation("f_x")
    dwell = round(plan.dwell_s / T)
    assert plan.experiment_s == pytest.approx(3 * plan.dwell_s) and sine.peak(T) == pytest.approx(1.0)
    t = np.arange(3 * dwell) * T
    u = np.array([sine(tk) for tk in t])
    windows = plan.windows(T)
    assert [w[0].tolist() for w in windows] == [[1.0], [10.0], [100.0]]
    for k, (freqs, window) in enumerate(windows):
        assert window == slice(k * dwell + plan.settle_periods * N, (k + 1) * dwell)
        spectrum = np.abs(np.fft.rfft(u[window][:N]))  # one segment: the line on its bin, nothing else
        assert spectrum.argmax() == round(freqs[0]) and np.sort(spectrum)[-2] < 1e-6 * spectrum.max()
    assert "line 2/3 (10 Hz), settling" in plan.phase_at(plan.dwell_s + 0.5)


def test_the_multisine_has_one_window_of_every_line(ident):
    ((freqs, window),) = ident.windows(T)
    assert np.array_equal(freqs, ident.freqs_hz)
    assert window == slice(ident.settle_periods * N, (ident.settle_periods + ident.periods) * N)


# ---- estimation on a simulated sampled plant ---------------------------------------------


def simulate(p, L_fx, excitation_of, feedback_gain=None, n_samples=4 * N):
    """x[k+1] = Ad x[k] + B u[k-1], y = C x (a one-period loop delay); u = -K y + e if K is given."""
    A, B, C = coupled_state_space(p, L_fx)
    Ad, B_late, _, n_delay = discretize_with_delay(A, B, T, T)
    assert n_delay == 1
    x = np.zeros(A.shape[0])
    u_prev = np.zeros(2)
    ys, us, es = [], [], []
    for k in range(n_samples):
        y = C @ x
        e = excitation_of(k * T)
        u = e if feedback_gain is None else e - feedback_gain @ y
        x = Ad @ x + B_late @ u_prev
        u_prev = u
        ys.append(y), us.append(u), es.append(e)
    return np.array(ys), np.array(us), np.array(es)


def experiments_from(p, L_fx, freqs, feedback_gain=None, settle=N):
    experiments = []
    for j, name in enumerate(INPUTS):
        m = Multisine(freqs, (1.0, 0.05)[j], 1.0)
        y, u, e = simulate(p, L_fx, lambda t: np.eye(2)[j] * m(t), feedback_gain)
        w = slice(settle, None)
        experiments.append(Experiment(name, e[w, j], {n: u[w, i] for i, n in enumerate(INPUTS)},
                                      {n: y[w, i] for i, n in enumerate(OUTPUTS)}))
    return experiments


@pytest.mark.parametrize("L_fx", [0.0, 0.051])
def test_open_loop_estimate_equals_the_sampled_model(controller_config, L_fx):
    freqs = log_frequency_grid(1.0, 200.0, 6, 1.0)
    fr = estimate_frequency_response(experiments_from(controller_config.model, L_fx, freqs), freqs, T, N)
    expected = sampled_response(controller_config.model, L_fx, T, T, freqs)
    assert np.max(np.abs(fr.G / expected - 1)) < 2e-3  # only the settle transient's remainder
    assert np.all(fr.coherence > 0.999)


def test_stepped_sine_estimate_equals_the_sampled_model(controller_config, ident):
    p, L_fx = controller_config.model, 0.051
    plan = stepped(ident, freqs_hz=np.array([1.0, 10.0, 100.0]), periods=2)
    n_samples = round(plan.experiment_s / T)
    runs = []
    for j, name in enumerate(INPUTS):
        sine = plan.excitation(name)
        runs.append(simulate(p, L_fx, lambda t: np.eye(2)[j] * sine(t), n_samples=n_samples))

    def experiments(window):
        return [(Experiment(name, e[window, j], {n: u[window, i] for i, n in enumerate(INPUTS)},
                            {n: y[window, i] for i, n in enumerate(OUTPUTS)}), 0)
                for j, (name, (y, u, e)) in enumerate(zip(INPUTS, runs))]

    fr, missing = estimate_over_windows(experiments, plan.windows(T), T, N)
    assert missing == 0
    assert fr.freqs_hz.tolist() == [1.0, 10.0, 100.0]
    expected = sampled_response(p, L_fx, T, T, fr.freqs_hz)
    assert np.max(np.abs(fr.G / expected - 1)) < 2e-3  # the transient from the previous line decays in the settle segment
    assert np.all(fr.coherence > 0.999)


def test_closed_loop_indirect_estimate_is_right_where_the_naive_one_is_not(controller_config):
    """Around a stabilising loop, u2 moves during experiment 1: S_yu1 / S_u1u1 is biased, T_ye T_ue^-1 is not."""
    p, L_fx = controller_config.model, 0.051
    freqs = log_frequency_grid(1.0, 100.0, 6, 1.0)
    K = np.diag([3000.0, 300.0])  # proportional loops on x and theta_y, stable with the delay
    experiments = experiments_from(p, L_fx, freqs, feedback_gain=K, settle=2 * N)
    fr = estimate_frequency_response(experiments, freqs, T, N)
    expected = sampled_response(p, L_fx, T, T, freqs)
    assert np.max(np.abs(20 * np.log10(np.abs(fr.G / expected)))) < 0.05
    # the naive SISO ratio for g21 from the f_x experiment
    x1 = experiments[0]
    naive = estimate_frequency_response(
        [Experiment("f_x", x1.inputs["f_x"], {"f_x": x1.inputs["f_x"]}, {"theta_y": x1.outputs["theta_y"]})],
        freqs, T, N,
    ).G[:, 0, 0]
    assert np.max(np.abs(20 * np.log10(np.abs(naive / expected[:, 1, 0])))) > 3.0


# ---- realtime: the slots the loop skipped, the commands that came late ---------------------

DRIVES = ("f_x1", "f_x2", "tau_y")


def realtime_trace(p, L_fx, decoupler, reference, n_slots, skipped=(), late=()) -> Trace:
    """A trace as the open-loop identification records it in realtime, from the sampled plant
    driven by what drives in cyclic synchronous mode applied: a command sent in slot j takes
    effect at the SYNC of slot j + 1; one that came after that SYNC (`late`) waits for the next
    and is superseded there by its successor; a skipped slot has no SYNC, so no row, and the
    drives hold. Each row's actual values are what the drives applied from its SYNC on."""
    A, B, C = coupled_state_space(p, L_fx)
    Ad, Bd, _, n_delay = discretize_with_delay(A, B, T, 0.0)
    assert n_delay == 0
    x, applied = np.zeros(A.shape[0]), np.zeros(3)
    pending = arriving_late = None
    trace = Trace()
    for j in range(n_slots):
        if j not in skipped:
            if pending is not None:  # the SYNC: the drives take the latest command received
                applied, pending = pending, None
            pending, arriving_late = arriving_late, None
            refs = reference(j * T)
            sent = np.array(decoupler.apply(refs[EXCITE["f_x"]], refs[EXCITE["tau_y"]]))  # the open-loop law
            trace.append(j * T, refs, dict(zip(OUTPUTS, C @ x)), {}, dict(zip(DRIVES, sent)), True, dict(zip(DRIVES, applied)))
            if j in late:
                arriving_late = sent
            else:
                pending = sent
        elif arriving_late is not None:
            pending, arriving_late = arriving_late, None
        x = Ad @ x + Bd @ np.array(decoupler.efforts(*applied))
    return trace


def realtime_errors(controller_config, ident, traces_of) -> tuple[float, float]:
    """The worst dB and degree errors against the model over the issue's band (1-100 Hz)."""
    cfg = config_at(controller_config, ident, 0.051)
    decoupler = build_decoupler(cfg)
    n_slots = round(ident.experiment_s / T)
    traces = [traces_of(decoupler, excitation_reference(name, ident.excitation(name)), n_slots) for name in INPUTS]
    fr, _ = estimate_over_windows(
        lambda window: [experiment_from_trace(trace, name, decoupler, window) for trace, name in zip(traces, INPUTS)],
        ident.windows(T), T, N)
    ratio = (fr.G / sampled_response(controller_config.model, 0.051, T, T, fr.freqs_hz))[fr.freqs_hz <= TOLERANCE.f_max_hz]
    return np.abs(20 * np.log10(np.abs(ratio))).max(), np.abs(np.degrees(np.angle(ratio))).max()


def test_realtime_skipped_slots_and_late_commands_leave_the_estimate_on_the_model(controller_config, ident):
    """A realtime run whose loop skipped 1 % of its slots (no SYNC: the plant's time went on)
    and whose commands came after their SYNC in 1 % of them (the drives applied the previous
    one longer): put on the slot grid, with the drives' actual values as the plant inputs, the
    estimate holds the issue's tolerance (measured: 0.11 dB, 1.6 deg; 0.04 dB, 0.2 deg to 50 Hz).
    Taking the rows as consecutive samples and the commands as applied (the analysis before)
    misses it by far on the same data (6.1 dB, 60 deg; 3.6 dB, 21 deg to 50 Hz)."""
    rng = np.random.default_rng(3)
    n_slots = round(ident.experiment_s / T)
    events = rng.choice(np.arange(1, n_slots - 1), size=2 * n_slots // 100, replace=False)
    skipped, late = set(events[:n_slots // 100].tolist()), set(events[n_slots // 100:].tolist())
    p = controller_config.model

    def on_grid(decoupler, reference, n):
        return on_slot_grid(realtime_trace(p, 0.051, decoupler, reference, n, skipped, late), T, n, reference)

    db, deg = realtime_errors(controller_config, ident, on_grid)
    assert db <= TOLERANCE.max_db and deg <= TOLERANCE.max_deg, (db, deg)

    def as_before(decoupler, reference, n):  # consecutive rows, commands as applied, as long as the window
        trace = realtime_trace(p, 0.051, decoupler, reference, n + len(skipped), skipped, late)
        trace.actuals = {}
        trace.references = {key: [reference(k * T)[key] for k in range(len(trace.t))] for key in trace.references}
        return trace

    db, deg = realtime_errors(controller_config, ident, as_before)
    assert db > TOLERANCE.max_db and deg > TOLERANCE.max_deg, (db, deg)


def test_slot_grid_holds_commands_and_actuals_and_leaves_the_measurements_missing():
    trace = Trace()
    for slot in (0, 1, 3):  # slot 2 skipped
        trace.append(slot * T, {"e": float(slot)}, {"y": 10.0 + slot}, {}, {"d": 20.0 + slot}, True, {"d": 30.0 + slot})
    grid = on_slot_grid(trace, T, 4, lambda t: {"e": round(t / T) + 0.5})
    assert grid.t == [0.0, T, 2 * T, 3 * T] and grid.fresh == [True, True, False, True]
    assert grid.references["e"] == [0.5, 1.5, 2.5, 3.5]  # the run's reference at every slot
    assert grid.measured["y"][:2] == [10.0, 11.0] and np.isnan(grid.measured["y"][2]) and grid.measured["y"][3] == 13.0
    assert grid.commands["d"] == [20.0, 21.0, 21.0, 23.0] and grid.actuals["d"] == [30.0, 31.0, 31.0, 33.0]
    complete = Trace()
    complete.append(0.0, {}, {}, {}, {}, True)
    assert on_slot_grid(complete, T, 1, lambda t: {}) is complete


def test_applied_setpoints_are_the_next_rows_actual_values_the_command_where_none_came():
    trace = Trace()
    for k, actual in enumerate([0.0, 1.0, np.nan, 2.0]):  # row 2's feedback lost
        trace.append(k * T, {}, {}, {}, {"d": float(k + 1), "no_actual": -1.0}, True, {"d": actual})
    applied, lost = applied_setpoints(trace, slice(0, 4))
    assert applied["d"].tolist() == [1.0, 2.0, 2.0, 4.0]  # row 1 from row 2's command, row 3 the run's last
    assert applied["no_actual"].tolist() == [-1.0] * 4 and lost == 1


def test_fill_gaps_interpolates_and_counts():
    filled, n = fill_gaps(np.array([0.0, np.nan, 2.0, np.nan, np.nan, 5.0]))
    assert n == 3 and np.allclose(filled, [0, 1, 2, 3, 4, 5])
    with pytest.raises(ValueError):
        fill_gaps(np.array([np.nan, np.nan]))


# ---- the fidelity check -------------------------------------------------------------------


def as_response(freqs, G) -> FrequencyResponse:
    return FrequencyResponse(freqs, INPUTS, OUTPUTS, G, np.ones(G.shape))


def test_fine_stage_is_registered_with_the_issue_tolerance(controller_config):
    assert "fine_stage" in known_cases()
    case = fidelity_case("fine_stage", controller_config, 0.0)
    assert case.tolerance == Tolerance(max_db=1.0, max_deg=5.0, f_min_hz=1.0, f_max_hz=100.0) == TOLERANCE
    with pytest.raises(ValueError, match="unknown fidelity model"):
        fidelity_case("xy_table_nonexistent", controller_config, 0.0)


def test_compare_passes_the_model_itself_and_fails_a_missing_delay_or_a_gain_error(controller_config):
    freqs = np.array([1.0, 10.0, 100.0, 300.0])
    case = fidelity_case("fine_stage", controller_config, 0.051)
    exact = compare(as_response(freqs, case.response(freqs)), case)
    assert exact["passed"] and all(p["max_abs_db"] < 1e-9 for p in exact["pairs"].values())
    no_delay = sampled_response(controller_config.model, 0.051, T, 0.0, freqs)
    report = compare(as_response(freqs, no_delay), case)
    assert not report["passed"] and report["pairs"]["theta_y/tau_y"]["at_hz_deg"] == 100.0
    assert report["pairs"]["theta_y/tau_y"]["max_abs_deg"] == pytest.approx(36.0, abs=0.5)  # w T at 100 Hz
    louder = compare(as_response(freqs, case.response(freqs) * 10 ** (1.2 / 20)), case)
    assert not louder["passed"] and louder["pairs"]["x_m/f_x"]["max_abs_db"] == pytest.approx(1.2)
    # 300 Hz lies outside the 1-100 Hz band: a wrong value there does not count
    off_band = case.response(freqs)
    off_band[3] *= 10
    assert compare(as_response(freqs, off_band), case)["passed"]


# ---- the law -----------------------------------------------------------------------------


def test_open_loop_law_sends_the_decoupled_excitation(controller_config, ident):
    cfg = config_at(controller_config, ident, 0.051)
    decoupler = build_decoupler(cfg)
    law = IdentificationLaw(decoupler)
    ref = excitation_reference("f_x", ident.excitation("f_x"))
    out = law.update(0.013, ref(0.013), {"x_m": 1e-3, "theta_y": 1e-3})  # measurements ignored
    f_x = ident.excitation("f_x")(0.013)
    assert ref(0.013)[EXCITE["tau_y"]] == 0.0
    assert decoupler.efforts(out["f_x1"], out["f_x2"], out["tau_y"]) == pytest.approx((f_x, 0.0))
    assert out["f_x1"] == pytest.approx(decoupler.a * f_x)


def test_closed_loop_law_adds_the_excitation_to_the_pids(controller_config, ident):
    cfg = config_at(controller_config, ident, 0.0)
    decoupler = replace(build_decoupler(cfg))
    with_pid = IdentificationLaw(decoupler, stabiliser(cfg, decoupler))
    pid_only = stabiliser(cfg, decoupler)
    meas = {"x_m": 2e-6, "theta_y": -1e-6}
    refs = excitation_reference("tau_y", ident.excitation("tau_y"))(0.2)
    f_x, tau_y = decoupler.efforts(**dict(zip(("f_x1", "f_x2", "tau_cmd"), with_pid.update(0.2, refs, meas).values())))
    pid_f_x, pid_tau = pid_only.efforts(0.2, refs, meas)
    assert f_x == pytest.approx(pid_f_x) and pid_f_x != 0.0
    assert tau_y == pytest.approx(pid_tau + refs[EXCITE["tau_y"]])


# ---- config ------------------------------------------------------------------------------


def test_the_rig_config_reads_and_fits_the_limits(controller_config, ident):
    assert ident.L_fx == (-0.021, 0.0, 0.033, 0.051, 0.078) and not ident.closed_loop
    assert ident.excitation("f_x").peak(T) <= controller_config.loop_x.limit
    assert ident.excitation("tau_y").peak(T) <= controller_config.loop_theta.limit


def write_config(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "identify.toml"
    path.write_text(f'extends = "{IDENTIFY_TOML}"\n{body}')
    return path


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("[identification.amplitude]\nf_x = 5.0\n", "identification.amplitude.f_x: multisine peak"),
        ("[identification]\nf_max_hz = 600.0\n", "identification.f_max_hz: must be below the Nyquist"),
        ("[identification]\nperiods = 1\n", "identification.periods: must be at least 2"),
        ("[identification]\nmultisine_period_s = 1.0005\n", "identification.multisine_period_s: must be a whole number"),
        ("[identification]\nL_fx = []\n", "identification.L_fx: expected a non-empty list"),
        ("[identification]\nclosed_loop = 1\n", "identification.closed_loop: expected bool"),
        ("[identification.amplitude]\ntau_y = -0.1\n", "identification.amplitude.tau_y: must be positive"),
        ('[identification]\nexcitation = "chirp"\n', "identification.excitation: must be one of multisine, stepped_sine"),
        ('[identification]\nexcitation = "stepped_sine"\n[identification.amplitude]\ntau_y = 2.5\n',
         "identification.amplitude.tau_y: stepped sine peak 2.5"),
    ],
)
def test_bad_config_fails_with_one_line_naming_the_key(tmp_path, body, message):
    path = write_config(tmp_path, body)
    with pytest.raises(ConfigError) as err:
        load_identification_config(path, load_controller_config(path))
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("body", "args", "message"),
    [
        ("[identification]\nL_fx = [0.0, 0.2]\n", [], "L_fx = 0.2 m needs thrust ratio"),
        ('[identification]\nfidelity = "nope"\n', [], "unknown fidelity model 'nope'"),
        ("", ["--periods", "1"], "must be at least 2"),
    ],
)
def test_cli_refuses_a_bad_config_at_start(tmp_path, capsys, body, args, message):
    path = write_config(tmp_path, body)
    status = identify_cli.main(["--config", str(path), "--interface", "virtual", "--channel", "x", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and message in err[0]


def test_a_late_answer_is_recorded_at_its_sync_only_where_it_cannot_be_an_older_one():
    trace = Trace()
    for k, (x, actual) in enumerate([(1.0, 5.0), (2.0, 6.0), (np.nan, np.nan)]):
        trace.append(k * T, {}, {"x": x, "y": x}, {}, {"d": 0.0}, not np.isnan(x), {"d": actual})
    assert trace.record_late({"x": 3.0}, {"d": 7.0}) == 2
    assert trace.measured["x"] == [1.0, 2.0, 3.0] and trace.actuals["d"] == [5.0, 6.0, 7.0]
    assert np.isnan(trace.measured["y"][-1]) and trace.fresh[-1] is False  # what did not come stays missing
    trace.append(3 * T, {}, {"x": np.nan, "y": np.nan}, {}, {"d": 0.0}, False, {"d": np.nan})
    assert trace.record_late({"y": 9.0}, {}) == 0  # y's last two rows missing: it may answer either SYNC
    assert np.isnan(trace.measured["y"][-1])
