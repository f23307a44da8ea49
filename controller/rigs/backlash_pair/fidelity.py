"""The backlash pair's fidelity case: a slave motor with its gear locked on one flank, as the
loop sees it (paper 001's linear part of the drive).

While a bias torque keeps a train pushing one flank, the gear is locked: the motor, the output
seen through the gear and every other slave motor (dragged through its own train, locked on the
other flank) move as one body, and the output's Coulomb friction is a constant torque that moves
the operating point, not the response. From any slave motor's torque to any slave motor's angle,

    G(s) = 1 / (s (J s + b)),   J = n J_rotor + J_output / N^2,   b = n b_rotor + b_output / N^2,

n the slave motors mapped. This is rigid only well below the meshes' modes (the output on the
mesh stiffness, about 87 Hz; a dragged rotor on its mesh, about 61 Hz). ZOH and loop delay as in
the other rigs' cases.
"""

from __future__ import annotations

import numpy as np

from controller.fidelity import FidelityCase, Tolerance, register, sampled_state_space_response
from controller.rigs.backlash_pair.config import ANGLE_OF, BacklashControllerConfig

# CHOSEN (no paper tolerance): the other rigs' 1 dB and 5 degrees, over 1-10 Hz: above the
# operator's band, a decade below the meshes' modes; at 20 Hz the dragged second rotor's mesh
# already bends the pair's response by about 1.7 dB (measured on the emulated plant).
TOLERANCE = Tolerance(max_db=1.0, max_deg=5.0, f_min_hz=1.0, f_max_hz=10.0)


def locked_inertia_and_viscous(config: BacklashControllerConfig) -> tuple[float, float]:
    """(J, b) of the locked gear train seen from one slave motor (module docstring)."""
    n, ratio = len(config.slave_roles), config.ratio
    return (n * config.slave_rotor.inertia + config.output.inertia / ratio**2,
            n * config.slave_rotor.viscous + config.output.viscous / ratio**2)


def sampled_response(config: BacklashControllerConfig, freqs_hz: np.ndarray) -> np.ndarray:
    """Every slave angle from every slave torque, shape (n_f, n, n): one rigid body."""
    inertia, viscous = locked_inertia_and_viscous(config)
    A = np.array([[0.0, 1.0], [0.0, -viscous / inertia]])
    B = np.array([[0.0], [1.0 / inertia]])
    C = np.array([[1.0, 0.0]])
    one = sampled_state_space_response(A, B, C, config.timing.period_s, config.timing.analysis_loop_delay_s, freqs_hz)[:, 0, 0]
    n = len(config.slave_roles)
    return np.repeat(np.repeat(one[:, None, None], n, axis=1), n, axis=2)


def backlash_pair_case(config: BacklashControllerConfig, _operating_point: float) -> FidelityCase:
    inertia, viscous = locked_inertia_and_viscous(config)
    period, delay = config.timing.period_s, config.timing.analysis_loop_delay_s
    return FidelityCase(
        name=(f"paper 001 slave motor with its gear locked, 1/(s(J s + b)), J {inertia:.3g} kg m^2, b {viscous:.3g} N m s/rad "
              f"({len(config.slave_roles)} slave motor(s)), ZOH at {period * 1e3:g} ms, loop delay {delay * 1e3:g} ms"),
        inputs=config.slave_roles,
        outputs=tuple(ANGLE_OF[role] for role in config.slave_roles),
        tolerance=TOLERANCE,
        response=lambda f: sampled_response(config, f),
    )


register("backlash_pair", backlash_pair_case, BacklashControllerConfig)
