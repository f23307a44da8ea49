"""Frequency response matrix from periodic experiments, with scipy's spectral estimators.

One experiment per input j: only excitation e_j is non-zero. From it, for every output y_i
and every plant input u_k, the cross-spectra with the excitation give the columns
T_ye[:, j] = S_{e_j y} / S_{e_j e_j} and T_ue[:, j] = S_{e_j u} / S_{e_j e_j}. The plant is
G = T_ye T_ue^{-1} (the joint input-output, or indirect, method). In closed loop this is
unbiased where the naive S_yu / S_uu is not: the loop feeds output noise back into u, but
the excitation is uncorrelated with that noise. In open loop T_ue is the identity up to the
command quantisation, and the same formula applies.

Welch's averaging with segments of exactly one multisine period and a rectangular window
puts every line on a bin: no leakage, and the averaging over periods is what the coherence
measures (1 for a noise-free periodic response, lower with noise or a drifting transient).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class Experiment:
    """Steady-state samples of one experiment: its excitation, plant inputs and outputs."""

    excited: str  # the input whose excitation is non-zero
    excitation: np.ndarray
    inputs: dict[str, np.ndarray]  # plant input name -> samples (what was commanded)
    outputs: dict[str, np.ndarray]  # output name -> samples (what was measured)


@dataclass(frozen=True)
class FrequencyResponse:
    """G[f, i, j] = output i / input j, with the coherence of output i with excitation j."""

    freqs_hz: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    G: np.ndarray  # complex, (n_freqs, n_outputs, n_inputs)
    coherence: np.ndarray  # real, same shape

    def pair(self, output: str, input_: str) -> np.ndarray:
        return self.G[:, self.outputs.index(output), self.inputs.index(input_)]


def _ratio_to_excitation(e: np.ndarray, x: np.ndarray, fs: float, nperseg: int, bins: np.ndarray) -> np.ndarray:
    welch = dict(fs=fs, window="boxcar", nperseg=nperseg, noverlap=0, detrend=False)
    _, s_ex = signal.csd(e, x, **welch)  # conj(E) X: S_ex
    _, s_ee = signal.welch(e, **welch)
    return s_ex[bins] / s_ee[bins]


def _coherence(e: np.ndarray, y: np.ndarray, fs: float, nperseg: int, bins: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):  # an output that never moves (an axis held still) has none: NaN
        _, c = signal.coherence(e, y, fs=fs, window="boxcar", nperseg=nperseg, noverlap=0, detrend=False)
    return c[bins]


def estimate_frequency_response(
    experiments: list[Experiment], freqs_hz: np.ndarray, sample_period_s: float, segment_samples: int
) -> FrequencyResponse:
    """G at the excited lines from one experiment per input (see the module docstring)."""
    inputs = tuple(x.excited for x in experiments)
    outputs = tuple(experiments[0].outputs)
    fs = 1.0 / sample_period_s
    bins = np.round(np.asarray(freqs_hz) * segment_samples * sample_period_s).astype(int)
    n_f = bins.size
    T_ye = np.empty((n_f, len(outputs), len(inputs)), dtype=complex)
    T_ue = np.empty((n_f, len(inputs), len(inputs)), dtype=complex)
    coherence = np.empty((n_f, len(outputs), len(inputs)))
    for j, x in enumerate(experiments):
        if x.excitation.size < 2 * segment_samples:
            raise ValueError(f"experiment {x.excited}: need at least two periods of {segment_samples} samples")
        for i, name in enumerate(outputs):
            T_ye[:, i, j] = _ratio_to_excitation(x.excitation, x.outputs[name], fs, segment_samples, bins)
            coherence[:, i, j] = _coherence(x.excitation, x.outputs[name], fs, segment_samples, bins)
        for k, name in enumerate(inputs):
            T_ue[:, k, j] = _ratio_to_excitation(x.excitation, x.inputs[name], fs, segment_samples, bins)
    G = T_ye @ np.linalg.inv(T_ue)
    return FrequencyResponse(np.asarray(freqs_hz, dtype=float), inputs, outputs, G, coherence)


def fill_gaps(values: np.ndarray) -> tuple[np.ndarray, int]:
    """Linear interpolation over NaN samples (cycles whose feedback did not arrive), and their count."""
    values = np.asarray(values, dtype=float)
    missing = ~np.isfinite(values)
    if missing.all():
        raise ValueError("no valid sample at all")
    if not missing.any():
        return values, 0
    idx = np.arange(values.size)
    filled = values.copy()
    filled[missing] = np.interp(idx[missing], idx[~missing], values[~missing])
    return filled, int(missing.sum())


def estimate_over_windows(
    experiments_at: Callable[[slice], list[tuple[Experiment, int]]],
    windows: list[tuple[np.ndarray, slice]],
    sample_period_s: float,
    segment_samples: int,
) -> tuple[FrequencyResponse, int]:
    """G from each analysed window's experiments (one window: a multisine; one per line: a
    stepped sine), the windows' lines side by side; and the missing samples the experiments
    interpolated (`experiments_at` gives each experiment with its count)."""
    parts, missing = [], 0
    for freqs, window in windows:
        experiments = experiments_at(window)
        missing += sum(gaps for _, gaps in experiments)
        parts.append(estimate_frequency_response([x for x, _ in experiments], freqs, sample_period_s, segment_samples))
    first = parts[0]
    response = FrequencyResponse(
        np.concatenate([p.freqs_hz for p in parts]), first.inputs, first.outputs,
        np.concatenate([p.G for p in parts]), np.concatenate([p.coherence for p in parts]),
    )
    return response, missing
