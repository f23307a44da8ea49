"""The dual stage's fidelity case: the fine dynamics at home, eq (10) of paper 002, as the
sampled loop sees it (zero-order hold and loop delay, as the other rigs' cases).

Eq (10) in SI: numerators times the rig's unit scale, x and y in m and alpha in rad per volt.
One common denominator: a state-space realisation with two states per input (each piezo
stack's mass-spring-damper) and the numerators as its output map. Eq (10) sets x/V3 to zero
("much lower than the other transfer functions"): nothing to compare in dB, so that pair is left out.
"""

from __future__ import annotations

import numpy as np

from controller.fidelity import FidelityCase, Tolerance, register, sampled_state_space_response
from controller.rigs.dual_stage.config import AXES, FINE, POSE_UNITS, DualStageControllerConfig

# The 1 dB / 5 deg, over 4-100 Hz: through the 35 Hz resonance and the loop's band.
TOLERANCE = Tolerance(max_db=1.0, max_deg=5.0, f_min_hz=4.0, f_max_hz=100.0)


def home_state_space(config: DualStageControllerConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model = config.fine_model
    one = np.array([[0.0, 1.0], [-model.a0, -model.a1]])
    A = np.kron(np.eye(3), one)
    B = np.kron(np.eye(3), np.array([[0.0], [1.0]]))
    C = np.kron(POSE_UNITS[:, None] * model.numerators, np.array([[1.0, 0.0]]))
    return A, B, C


def dual_stage_case(config: DualStageControllerConfig, _operating_point: float) -> FidelityCase:
    A, B, C = home_state_space(config)
    period, delay = config.timing.period_s, config.timing.analysis_loop_delay_s
    numerators = config.fine_model.numerators
    pairs = tuple((out, inp) for i, out in enumerate(AXES) for j, inp in enumerate(FINE) if numerators[i, j] != 0.0)
    return FidelityCase(
        name=(f"paper 002 eq (10), the fine dynamics at home: numerators / (s^2 + {config.fine_model.a1:g} s + "
              f"{config.fine_model.a0:g}), ZOH at {period * 1e3:g} ms, loop delay {delay * 1e3:g} ms"),
        inputs=FINE, outputs=AXES, tolerance=TOLERANCE,
        response=lambda f: sampled_state_space_response(A, B, C, period, delay, f),
        pairs=pairs,
    )


register("dual_stage", dual_stage_case, DualStageControllerConfig)
