"""Geared drives with backlash on one output: a dead zone, a mesh that can only push, events located.

The backlash rig (paper 001) drives one output through one or two geared motors; a geared
axis with play (the dual stage's ball screw, paper 002) is the same model with one motor. Per
gear train i, with the motor angle theta_i and the output angle theta_o, the deflection at the
output is d_i = theta_i / N - theta_o. Inside the play (|d_i| <= b/2, b the whole backlash at
the output) the teeth do not touch and no torque passes. Outside it a flank touches, and the
mesh acts as a spring and a damper in series with the play that can only push:

    tau_i = max(0, k (d_i - b/2) + c d_i')     for d_i > b/2
    tau_i = min(0, k (d_i + b/2) + c d_i')     for d_i < -b/2

(a damper alone would pull a separating flank back: the clamp makes it let go when the contact
force reaches zero, which is when real teeth separate). The motors and the output:

    J_m theta_i''  = tau_motor_i - b_m theta_i' - tau_i / N
    J_o theta_o''  = sum_i tau_i - b_o theta_o' - tau_c tanh(theta_o' / w_c) - tau_wall

with Coulomb friction at the output regularised over w_c, and an optional wall: a unilateral
spring-damper that pushes the output back once it passes `angle` (in the wall's direction).

Each train is in one of three modes (touching the positive flank, free, touching the
negative one) and the wall in one of two; within a mode the dynamics is smooth. A step is
classical RK4 with the modes frozen; where a mode would change inside the step, the instant
is located by bisection to EVENT_TOLERANCE_S, the step is split there and goes on in the new
mode, so entering and leaving the dead zone happens at the right instant whatever the step. A
change is seen by comparing the modes at the step's ends, so a contact that begins and ends
within one step goes unseen: the step must stay well below a contact's duration (a fraction
of the mesh's period, 2 pi sqrt(J / k)).
Time is the caller's: `advance` takes a state and a duration and returns the new state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

EVENT_TOLERANCE_S = 1e-12  # an event's instant is located to within this
MAX_EVENTS_PER_STEP = 16  # beyond this in one step (a chattering contact) the step goes on unsplit

FREE, PUSHING, PULLING = 0, 1, -1  # a train's mode: no contact, positive flank, negative flank


@dataclass(frozen=True)
class Rotor:
    """A motor's rotor with its first gear, at the motor shaft."""

    inertia: float  # kg m^2
    viscous: float  # N m s / rad


@dataclass(frozen=True)
class Mesh:
    """A gear train from a motor to the output, its play and its mesh, all at the output side."""

    ratio: float  # N: motor angle per output angle
    backlash_rad: float  # the whole play at the output (the dead zone is half of it each way)
    stiffness: float  # N m / rad
    damping: float  # N m s / rad


@dataclass(frozen=True)
class Load:
    """The common output: its inertia and friction."""

    inertia: float  # kg m^2
    viscous: float  # N m s / rad
    coulomb: float = 0.0  # N m
    coulomb_velocity: float = 1e-2  # rad/s: the tanh regularisation of the Coulomb friction


@dataclass(frozen=True)
class Wall:
    """An environment the output can press against: a spring-damper past `angle` that only pushes."""

    angle: float  # rad, at the output
    stiffness: float  # N m / rad
    damping: float  # N m s / rad
    direction: int = 1  # +1: the wall is beyond `angle` in the positive direction, -1: negative


@dataclass
class Event:
    """A mode change inside a step: `at_s` after the step's start, which contact, its new mode."""

    at_s: float
    contact: str  # "train <i>" or "wall"
    mode: int


@dataclass
class StepResult:
    state: list[float]
    events: list[Event] = field(default_factory=list)


class GearedJoint:
    """Motors, each through its own gear train with backlash, on one output (state below).

    The state is a flat list: motor angles theta_1..theta_n, motor velocities, then the output
    angle and velocity (rad, rad/s; motor angles at the motor shaft, the output at the output).
    """

    def __init__(self, rotors: Sequence[Rotor], meshes: Sequence[Mesh], load: Load, wall: Wall | None = None):
        if len(rotors) != len(meshes) or not rotors:
            raise ValueError("one gear train per motor, at least one")
        self.rotors, self.meshes, self.load, self.wall = tuple(rotors), tuple(meshes), load, wall
        self.n = len(rotors)

    # ---- the state -------------------------------------------------------------------

    def rest_state(self, output_angle: float = 0.0) -> list[float]:
        """At rest, each flank in the middle of its play."""
        return [m.ratio * output_angle for m in self.meshes] + [0.0] * self.n + [output_angle, 0.0]

    def deflection(self, state: Sequence[float], i: int) -> tuple[float, float]:
        """Train i's deflection at the output and its rate: (d_i, d_i')."""
        n, ratio = self.n, self.meshes[i].ratio
        return state[i] / ratio - state[2 * n], state[n + i] / ratio - state[2 * n + 1]

    # ---- modes ---------------------------------------------------------------------

    def train_mode(self, state: Sequence[float], i: int) -> int:
        mesh = self.meshes[i]
        d, rate = self.deflection(state, i)
        half = 0.5 * mesh.backlash_rad
        if d > half and mesh.stiffness * (d - half) + mesh.damping * rate > 0.0:
            return PUSHING
        if d < -half and mesh.stiffness * (d + half) + mesh.damping * rate < 0.0:
            return PULLING
        return FREE

    def wall_mode(self, state: Sequence[float]) -> int:
        wall = self.wall
        if wall is None:
            return FREE
        penetration, rate = self._penetration(state)
        return PUSHING if penetration > 0.0 and wall.stiffness * penetration + wall.damping * rate > 0.0 else FREE

    def modes(self, state: Sequence[float]) -> tuple[int, ...]:
        return (*(self.train_mode(state, i) for i in range(self.n)), self.wall_mode(state))

    # ---- torques -------------------------------------------------------------------

    def mesh_torque(self, state: Sequence[float], i: int, mode: int | None = None) -> float:
        """What train i applies to the output (N m); `mode` frozen, or the state's own."""
        mode = self.train_mode(state, i) if mode is None else mode
        if mode == FREE:
            return 0.0
        mesh = self.meshes[i]
        d, rate = self.deflection(state, i)
        return mesh.stiffness * (d - mode * 0.5 * mesh.backlash_rad) + mesh.damping * rate

    def wall_torque(self, state: Sequence[float], mode: int | None = None) -> float:
        """What the wall applies to the output (N m, against its direction)."""
        mode = self.wall_mode(state) if mode is None else mode
        if mode == FREE or self.wall is None:
            return 0.0
        penetration, rate = self._penetration(state)
        return -self.wall.direction * (self.wall.stiffness * penetration + self.wall.damping * rate)

    def _penetration(self, state: Sequence[float]) -> tuple[float, float]:
        wall, n = self.wall, self.n
        return wall.direction * (state[2 * n] - wall.angle), wall.direction * state[2 * n + 1]

    def energy(self, state: Sequence[float]) -> float:
        """Kinetic energy plus the energy stored in the meshes and the wall (J)."""
        n = self.n
        kinetic = sum(0.5 * r.inertia * state[n + i] ** 2 for i, r in enumerate(self.rotors))
        kinetic += 0.5 * self.load.inertia * state[2 * n + 1] ** 2
        stored = 0.0
        for i, mesh in enumerate(self.meshes):
            d, _ = self.deflection(state, i)
            stretch = max(abs(d) - 0.5 * mesh.backlash_rad, 0.0)
            stored += 0.5 * mesh.stiffness * stretch ** 2
        if self.wall is not None:
            stored += 0.5 * self.wall.stiffness * max(self._penetration(state)[0], 0.0) ** 2
        return kinetic + stored

    # ---- dynamics ------------------------------------------------------------------

    def derivative(self, state: Sequence[float], motor_torques: Sequence[float], modes: Sequence[int]) -> list[float]:
        n = self.n
        motor_acc, output_torque = [], 0.0
        for i, (rotor, mesh) in enumerate(zip(self.rotors, self.meshes)):
            tau = self.mesh_torque(state, i, modes[i])
            output_torque += tau
            motor_acc.append((motor_torques[i] - rotor.viscous * state[n + i] - tau / mesh.ratio) / rotor.inertia)
        load, w = self.load, state[2 * n + 1]
        output_torque += self.wall_torque(state, modes[n])
        output_torque -= load.viscous * w + load.coulomb * math.tanh(w / load.coulomb_velocity)
        return [*state[n:2 * n], *motor_acc, w, output_torque / load.inertia]

    def _rk4(self, state: Sequence[float], motor_torques: Sequence[float], modes: Sequence[int], h: float) -> list[float]:
        k1 = self.derivative(state, motor_torques, modes)
        k2 = self.derivative([x + 0.5 * h * k for x, k in zip(state, k1)], motor_torques, modes)
        k3 = self.derivative([x + 0.5 * h * k for x, k in zip(state, k2)], motor_torques, modes)
        k4 = self.derivative([x + h * k for x, k in zip(state, k3)], motor_torques, modes)
        return [x + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for x, a, b, c, d in zip(state, k1, k2, k3, k4)]

    def advance(self, state: Sequence[float], motor_torques: Sequence[float], h: float,
                locate_events: bool = True) -> StepResult:
        """One step of `h` seconds with the motor torques held; mode changes located and split at."""
        result, done, state = StepResult(list(state)), 0.0, list(state)
        while done < h:
            modes = self.modes(state)
            rest = h - done
            trial = self._rk4(state, motor_torques, modes, rest)
            new_modes = self.modes(trial)
            if new_modes == modes or not locate_events or len(result.events) >= MAX_EVENTS_PER_STEP:
                result.state = trial
                return result
            at, state = self._locate(state, motor_torques, modes, rest)
            done += at
            result.events += [Event(done, self.contact_name(j), m)
                              for j, (old, m) in enumerate(zip(modes, self.modes(state))) if old != m]
        result.state = state
        return result

    def _locate(self, state: list[float], motor_torques: Sequence[float], modes: tuple[int, ...],
                span: float) -> tuple[float, list[float]]:
        """The first instant within `span` where the frozen-mode trajectory leaves its modes (to
        EVENT_TOLERANCE_S), and the state just past it."""
        low, high = 0.0, span
        high_state = self._rk4(state, motor_torques, modes, high)
        while high - low > EVENT_TOLERANCE_S:
            middle = 0.5 * (low + high)
            middle_state = self._rk4(state, motor_torques, modes, middle)
            if self.modes(middle_state) == modes:
                low = middle
            else:
                high, high_state = middle, middle_state
        return high, high_state

    def contact_name(self, j: int) -> str:
        """The name of contact j of `modes()`: a train (1-based) or the wall."""
        return "wall" if j == self.n else f"train {j + 1}"
