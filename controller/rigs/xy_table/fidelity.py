"""The XY table's fidelity case: each axis Y/U = K/(s(tau s + 1)) of paper 003, as the loop sees it.

The model holds while the axis slides one way: the friction is then a constant force, which
moves the operating point (a constant velocity) but not the response around it. So the XY
identification keeps each axis sliding (a bias command above its stiction, the multisine on
top; see controller/contouring/identification.py); at a velocity reversal the friction is a
nonlinearity and no transfer function speaks for it. The axes are independent: the model is
compared on x from u_x and y from u_y (zero coupling is all it says of the other pairs).
ZOH and loop delay as in the fine stage's case.
"""

from __future__ import annotations

import numpy as np

from controller.rigs.xy_table.config import AXES, XYControllerConfig
from controller.fidelity import FidelityCase, Tolerance, register, sampled_state_space_response

# CHOSEN (no paper tolerance for this rig): the fine stage's 1 dB and 5 degrees, over 1-20 Hz:
# a decade either side of the axes' corners (2.9 and 3.2 Hz) and the band the contouring loop
# works in. Above 20 Hz the response to a few PWM# per line falls below the 1 um encoder's count
# (|G| at 50 Hz is 0.05 um per PWM#), so quantisation, not the plant, would decide there.
TOLERANCE = Tolerance(max_db=1.0, max_deg=5.0, f_min_hz=1.0, f_max_hz=20.0)
INPUTS = tuple(drive for _, drive in AXES.values())  # u_x, u_y [PWM#]
OUTPUTS = tuple(position for position, _ in AXES.values())  # x_m, y_m [m]
SIGNAL_UNITS = {**{name: "PWM#" for name in INPUTS}, **{name: "m" for name in OUTPUTS}}  # for the Bode plots' axes


def axis_state_space(gain: float, time_constant_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K/(s(tau s + 1)) with states (position, velocity)."""
    A = np.array([[0.0, 1.0], [0.0, -1.0 / time_constant_s]])
    B = np.array([[0.0], [gain / time_constant_s]])
    return A, B, np.array([[1.0, 0.0]])


def sampled_response(config: XYControllerConfig, period_s: float, delay_s: float, freqs_hz: np.ndarray) -> np.ndarray:
    """Both axes, shape (n_f, 2, 2): rows (x_m, y_m), columns (u_x, u_y), zero off the diagonal."""
    f = np.asarray(freqs_hz, dtype=float)
    out = np.zeros((f.size, len(OUTPUTS), len(INPUTS)), dtype=complex)
    for k, axis in enumerate(AXES):
        model = config.axes[axis]
        A, B, C = axis_state_space(model.gain, model.time_constant_s)
        out[:, k, k] = sampled_state_space_response(A, B, C, period_s, delay_s, f)[:, 0, 0]
    return out


def xy_table_case(config: XYControllerConfig, _bias: float) -> FidelityCase:
    period, delay = config.timing.period_s, config.timing.analysis_loop_delay_s
    taus = ", ".join(f"{axis} {config.axes[axis].time_constant_s * 1e3:g} ms" for axis in AXES)
    return FidelityCase(
        name=f"paper 003 K/(s(tau s + 1)) per axis (tau {taus}), ZOH at {period * 1e3:g} ms, loop delay {delay * 1e3:g} ms",
        inputs=INPUTS,
        outputs=OUTPUTS,
        tolerance=TOLERANCE,
        response=lambda f: sampled_response(config, period, delay, f),
        pairs=tuple(zip(OUTPUTS, INPUTS)),
    )


register("xy_table", xy_table_case, XYControllerConfig)
