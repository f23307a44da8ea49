"""The dual stage's control law (paper 002): coarse PI through the inverse kinematics, the
gain-scheduled H-infinity fine controller, and the sequential supervisor of Fig. 17.

Per period, with the pose measured by the scales:
- coarse phase: each carriage's target is the inverse kinematics of the reference plus a PI on
  the carriage-height error (the inverse kinematics of the reference less that of the measured
  pose: what the drives' own loops cannot see, the play and the drives' resolution), the PI
  acting only within ten coarse bands of the reference (a long move is the drives' own to make:
  the PI would only wind up on it); the piezos hold their last voltages (the coarse stage takes
  over from wherever the fine one left the platform);
- fine phase: the coarse PI stops, its last correction held: each carriage's target is the
  inverse kinematics of the reference plus that correction (still the drives' pulse reference:
  constant for a standing reference, the path for a moving one); the pose error, in the
  design's units, drives the discretised H-infinity controller; with scheduling on, its output
  goes through the schedule N(pose) = J_f(pose)^-1 J_f(home) (kinematics.py: the voltages that
  move the pose at this pose as the home design's move it at home); the result adds to the
  voltages the stacks held when fine control began (bumpless: the controller's state starts from
  zero), clamped to the amplifiers' range;
- every supervisor period (100 ms in the paper): coarse -> fine once every axis is within the
  coarse band (the fine controller's state reset), fine -> done within the fine band, and back
  to coarse from either when the error leaves the coarse band. A fresh law, or one given a new
  job, looks once before it leaves coarse (so that a move's first look, before its reference has
  gone anywhere, does not start fine). Done keeps the fine loop holding; a moving reference (the
  circle) is followed in fine as long as the error stays within the coarse band.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import control as ct
import numpy as np

from controller.laws.state_space import DiscreteStateSpace
from controller.rigs.dual_stage.config import AXES, COARSE, FINE, POSE_UNITS, DualStageControllerConfig


PI_ZONE_BANDS = 10.0  # CHOSEN: the coarse PI acts within ten coarse bands of the reference


class Phase(enum.Enum):
    COARSE = "coarse"
    FINE = "fine"
    DONE = "done"


@dataclass
class PhaseLog:
    """The supervisor's transitions: (law time, new phase)."""

    switches: list[tuple[float, Phase]] = field(default_factory=list)

    def first(self, phase: Phase) -> float | None:
        return next((t for t, p in self.switches if p is phase), None)


class DualStageLaw:
    def __init__(self, config: DualStageControllerConfig, controller: ct.StateSpace, scheduling: bool,
                 supervised: bool = True):
        """`controller`: the discretised fine controller (fine_design.discretise); `supervised`
        False: fine control alone from the start (the fine step experiments)."""
        self.config = config
        self.scheduling = scheduling
        self.supervised = supervised
        self.fine = DiscreteStateSpace(controller.A, controller.B, controller.C, controller.D)
        self.period = config.timing.period_s
        self.reset()

    def reset(self) -> None:
        self.fine.reset()
        self.phase = Phase.COARSE if self.supervised else Phase.FINE
        self.log = PhaseLog([(0.0, self.phase)])
        self._integral = np.zeros(3)
        self._correction = np.zeros(3)  # the coarse PI's part of the carriages' targets, m
        self._volts = np.zeros(3)  # the amplifiers' last voltages
        self._volts_at_fine = np.zeros(3)  # and those when fine control began
        self._next_look = 0.0
        self._looked = False  # the supervisor has looked since the law (or its job) started

    def look_now(self, t: float) -> None:
        """The supervisor looks at the next cycle from `t` on (a new reference is coming)."""
        self._next_look = t
        self._looked = False

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        reference = np.array([references[a] for a in AXES])
        pose = np.array([measurements[a] for a in AXES])
        error = reference - pose
        if self.supervised and t >= self._next_look - 1e-12:
            self._supervise(t, error, first_look=not self._looked)
            self._looked = True
            self._next_look = t + self.config.bands.period_s
        if self.phase is Phase.COARSE:
            targets = self._coarse(reference, pose)
        else:
            targets = self._limited(self.config.geometry.carriage_heights(reference) + self._correction)
            self._volts = self._fine(error, pose)
        return {**dict(zip(COARSE, targets.tolist())), **dict(zip(FINE, self._volts.tolist()))}

    def _supervise(self, t: float, error: np.ndarray, first_look: bool) -> None:
        bands = self.config.bands
        within_coarse, within_fine = np.all(np.abs(error) <= bands.coarse), np.all(np.abs(error) <= bands.fine)
        new = self.phase
        if not within_coarse or first_look:
            new = Phase.COARSE
        elif self.phase is Phase.COARSE:
            new = Phase.FINE
        elif self.phase is Phase.FINE and within_fine:
            new = Phase.DONE
        if new is not self.phase:
            if new is Phase.FINE:
                self.fine.reset()
                self._volts_at_fine = self._volts.copy()
            if new is Phase.COARSE:
                self._integral[:] = 0.0
            self.phase = new
            self.log.switches.append((t, new))

    def _coarse(self, reference: np.ndarray, pose: np.ndarray) -> np.ndarray:
        geometry = self.config.geometry
        wanted = geometry.carriage_heights(reference)
        height_error = wanted - geometry.carriage_heights(pose)
        self._correction = np.zeros(3)
        if np.all(np.abs(reference - pose) <= PI_ZONE_BANDS * self.config.bands.coarse):
            self._integral += height_error * self.period
            self._correction = (self.config.coarse_proportional * height_error
                                + self.config.coarse_integral_per_s * self._integral)
        return self._limited(wanted + self._correction)

    def _limited(self, targets: np.ndarray) -> np.ndarray:
        limits = np.array(self.config.coarse_limits)
        return np.clip(targets, -limits, limits)

    def _fine(self, error: np.ndarray, pose: np.ndarray) -> np.ndarray:
        volts = self.fine.step(error / POSE_UNITS)
        if self.scheduling:
            volts = self.config.geometry.schedule(pose) @ volts
        limit = self.config.voltage_limit
        return np.clip(self._volts_at_fine + volts, -limit, limit)

    def design(self) -> dict:
        return {"scheduling": self.scheduling, "supervised": self.supervised,
                "controller_states": int(self.fine.A.shape[0])}
