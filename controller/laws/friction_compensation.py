"""Friction compensation of paper 003: feed forward a fraction alpha of the identified friction.

The compensation evaluates the paper's friction model, eq. (3), on what the controller knows:
the velocity estimated from the encoder and the servo's own command. Moving (|v| > delta): the
Coulomb level against the motion. At rest: the stiction that the command is about to meet, up to
its level. The paper compensates alpha = 0.5 and 0.8 of the friction (eqs (4)-(5)).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FrictionModel:
    """Friction magnitudes of one axis in command units (PWM#), per direction of motion."""

    stiction_positive: float
    stiction_negative: float
    coulomb_positive: float
    coulomb_negative: float

    def scaled(self, alpha: float) -> "FrictionModel":
        """The identified values F-hat = alpha F, eqs (4)-(5)."""
        return FrictionModel(
            alpha * self.stiction_positive, alpha * self.stiction_negative,
            alpha * self.coulomb_positive, alpha * self.coulomb_negative,
        )


def friction_feedforward(model: FrictionModel, velocity: float, command: float, band: float) -> float:
    """Eq. (3) with the estimated velocity and the servo's command: the friction to add to it."""
    if velocity > band:
        return model.coulomb_positive
    if velocity < -band:
        return -model.coulomb_negative
    if -model.stiction_negative < command < model.stiction_positive:
        return command
    return model.stiction_positive if command > 0.0 else -model.stiction_negative
