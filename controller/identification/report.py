"""An identification's data as JSON and CSV: per pair magnitude, phase, coherence, and the model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.fidelity import FidelityCase, compare
from controller.identification.estimate import FrequencyResponse
from controller.results import write_columns_csv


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
