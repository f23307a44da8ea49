"""An identification's data as JSON and CSV: per pair magnitude, phase, coherence, and the model."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from canwire.pacing import Pacing
from canwire.stats import distribution
from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.fidelity import FidelityCase, compare, fidelity_case
from controller.identification.config import ExcitationPlan
from controller.identification.estimate import FrequencyResponse
from controller.identification.run import Identified
from controller.results import write_columns_csv

METHOD = {"multisine": "multisine (Schroeder phases)", "stepped_sine": "stepped sine, one line per dwell"}


def pair_name(output: str, input_: str) -> str:
    return f"{output}/{input_}"


def mag_db(values: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.abs(values))


def phase_deg(values: np.ndarray) -> np.ndarray:
    return np.degrees(np.angle(values))


def response_table(fr: FrequencyResponse, case: FidelityCase) -> dict:
    """Measured and model Bode data per pair, at the identified lines."""
    model = case.response(fr.freqs_hz)
    pairs = {}
    for i, j, out, inp in case.checked_pairs():
        measured = fr.pair(out, inp)
        pairs[pair_name(out, inp)] = {
            "mag_db": mag_db(measured).tolist(),
            "phase_deg": phase_deg(measured).tolist(),
            "coherence": fr.coherence[:, fr.outputs.index(out), fr.inputs.index(inp)].tolist(),
            "model_mag_db": mag_db(model[:, i, j]).tolist(),
            "model_phase_deg": phase_deg(model[:, i, j]).tolist(),
        }
    return {"freqs_hz": fr.freqs_hz.tolist(), "pairs": pairs}


def summary(fr: FrequencyResponse, case: FidelityCase, gaps_filled: int, **operating_point: object) -> dict:
    """One identified point: `operating_point` names it (the fine stage: L_fx=...)."""
    return {
        **operating_point,
        "frequency_response": response_table(fr, case),
        "fidelity": compare(fr, case),
        "missing_samples_interpolated": gaps_filled,
    }


def write_csv(entry: dict, path: str | Path) -> None:
    """One row per frequency; per pair: magnitude [dB], phase [deg], coherence, model magnitude and phase."""
    table = entry["frequency_response"]
    columns = [("f_hz", table["freqs_hz"])]
    for pair, data in table["pairs"].items():
        tag = pair.replace("/", "_per_")
        columns += [(f"{tag}_{key}", data[key]) for key in ("mag_db", "phase_deg", "coherence", "model_mag_db", "model_phase_deg")]
    write_columns_csv(columns, path)


def common_report(
    config: BusMap, ident: ExcitationPlan, pacing: Pacing, identified: list[Identified], cbus: ControllerBus
) -> dict:
    """What every rig's identification report holds beside its own fidelity verdicts."""
    return {
        "pacing": pacing.value,
        "period_s": config.timing.period_s,
        "model_loop_delay_s": config.timing.analysis_loop_delay_s,
        "excitation": ident.kind,
        "method": f"{METHOD[ident.kind]}, Welch csd/coherence per segment, G = T_ye T_ue^-1",
        "amplitudes_per_line": ident.amplitudes,
        "periods": {"settle": ident.settle_periods, "analysed": ident.periods, "length_s": ident.multisine_period_s},
        "frames": cbus.codec.stats.as_dict(),
        "incomplete_feedback_cycles": sum(r.timing.incomplete_feedback for item in identified for r in item.runs),
        # realtime: cycles whose commands went out after the next SYNC was due (a loop delay of
        # more than a period, which the model's delay does not stand for)
        "deadline_misses": sum(r.timing.deadline_misses for item in identified for r in item.runs),
        # realtime: the sampling instants are the SYNCs' arrivals, so their timing is the sampled
        # sequence's: a skipped slot shifts every later sample a period, lateness jitters each one
        "skipped_slots": sum(r.timing.skipped_slots for item in identified for r in item.runs),
        # answers that came after their cycle's window, in the trace at their SYNC's row all the same
        "late_answers_recorded": sum(r.timing.late_frames_recorded for item in identified for r in item.runs),
        "sync_lateness_s": distribution([x for item in identified for r in item.runs for x in r.timing.sync_lateness_s]),
    }


def with_model_delay(config: BusMap, delay_s: float | None) -> BusMap:
    """The config with the model's loop delay replaced (--model-delay), or as it is."""
    return config if delay_s is None else replace(config, timing=replace(config.timing, analysis_loop_delay_s=delay_s))


def load_configs(args: argparse.Namespace, load_controller: Callable[..., BusMap],
                 load_plan: Callable[..., ExcitationPlan]) -> tuple[BusMap, ExcitationPlan]:
    """A rig's identification configs from `canrig identify`'s arguments: the controller config
    (the loop period overridden, the model's delay set), its plan (periods overridden), and its
    fidelity model checked to exist for that rig; every problem fails here."""
    config = with_model_delay(load_controller(args.config, period_s=args.period), args.model_delay)
    plan = load_plan(args.config, config, periods=args.periods, settle_periods=args.settle_periods)
    fidelity_case(plan.fidelity, config, 0.0)
    return config, plan


def verdict(report: dict) -> str:
    """passed/failed against the model, with the worst error (and where)."""
    cases = report["fidelity"]
    cases = cases if "pairs" not in cases else {"": cases}
    worst_db = max(((pair["max_abs_db"], f"{point} {name} at {pair['at_hz_db']:g} Hz")
                    for point, case in cases.items() for name, pair in case["pairs"].items()), default=(0.0, ""))
    worst_deg = max(((pair["max_abs_deg"], f"{point} {name} at {pair['at_hz_deg']:g} Hz")
                     for point, case in cases.items() for name, pair in case["pairs"].items()), default=(0.0, ""))
    tolerance = next(iter(cases.values()))["tolerance"]
    return (f"identification {'passed' if report['passed'] else 'FAILED'} against the model "
            f"(tolerance {tolerance['max_db']:g} dB / {tolerance['max_deg']:g} deg): worst {worst_db[0]:.3f} dB "
            f"({worst_db[1].strip()}), {worst_deg[0]:.3f} deg ({worst_deg[1].strip()})")
