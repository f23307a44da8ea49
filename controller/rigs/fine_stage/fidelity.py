"""The fine stage's fidelity case: G(s) of paper 000, eqs (15)-(19), as the 1 kHz loop sees it.

The continuous G(s) at the virtual actuation point L_fx is discretised exactly with a
zero-order hold at the loop period, with the loop delay D (the emulator applies each command
D after the SYNC whose measurement it answers) as an input delay, and evaluated at
z = e^{j w T}:  G_d(z) = C (zI - A_d)^{-1} (B_late + B_early z^{-1}) z^{-n}, D = n T + d.
Tolerance: issue 4, 1 dB and 5 degrees from 1 Hz to 100 Hz.
"""

from __future__ import annotations

import numpy as np

from controller.rigs.fine_stage.analysis import coupled_state_space
from controller.rigs.fine_stage.config import ControllerConfig
from controller.fidelity import FidelityCase, Tolerance, register, sampled_state_space_response
from controller.rigs.fine_stage.identification import INPUTS, OUTPUTS
from controller.rigs.fine_stage.model import FineStageModelParams

TOLERANCE = Tolerance(max_db=1.0, max_deg=5.0, f_min_hz=1.0, f_max_hz=100.0)


def sampled_response(
    p: FineStageModelParams, L_fx: float, period_s: float, delay_s: float, freqs_hz: np.ndarray
) -> np.ndarray:
    """G_d(e^{j w T}) of shape (n_f, 2, 2): rows (x_m, theta_y), columns (f_x, tau_y)."""
    A, B, C = coupled_state_space(p, L_fx)
    return sampled_state_space_response(A, B, C, period_s, delay_s, freqs_hz)


def fine_stage_case(config: ControllerConfig, L_fx: float) -> FidelityCase:
    period, delay = config.timing.period_s, config.timing.analysis_loop_delay_s
    return FidelityCase(
        name=f"paper 000 eqs (15)-(19), ZOH at {period * 1e3:g} ms, loop delay {delay * 1e3:g} ms, L_fx = {L_fx:g} m",
        inputs=INPUTS,
        outputs=OUTPUTS,
        tolerance=TOLERANCE,
        response=lambda f: sampled_response(config.model, L_fx, period, delay, f),
    )


register("fine_stage", fine_stage_case, ControllerConfig)
