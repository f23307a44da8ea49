"""The geared joint with backlash (emulator/physics/backlash.py): the dead zone passes nothing, a
flank never pulls, contact events match a fine-step reference, energy balances, a wall only
pushes, and a locked train has its gear ratio.

The parameters are a small DC motor on a 43:1 planetary gearhead with half a degree of play
at the output, the kind the backlash rig (paper 001) uses; the tests do not depend on them
beyond the figures they name.
"""

from __future__ import annotations

import math
import random

import pytest

from emulator.physics.backlash import FREE, PULLING, PUSHING, GearedJoint, Load, Mesh, Rotor, Wall

RATIO = 43.0
BACKLASH = math.radians(0.5)
ROTOR = Rotor(inertia=1.1e-6, viscous=1e-6)
MESH = Mesh(ratio=RATIO, backlash_rad=BACKLASH, stiffness=300.0, damping=0.1)
LOAD = Load(inertia=2e-3, viscous=1e-3, coulomb=0.02)
STEP_S = 50e-6


def joint(motors: int = 2, mesh: Mesh = MESH, load: Load = LOAD, wall: Wall | None = None,
          rotor: Rotor = ROTOR) -> GearedJoint:
    return GearedJoint([rotor] * motors, [mesh] * motors, load, wall)


def run(plant: GearedJoint, torques, seconds: float, step_s: float = STEP_S, locate_events: bool = True,
        state=None):
    """(t, state) rows and (t, contact, mode) events over the run; `torques(t)` gives the motor
    torques held over each step. Without event location, a mode change is dated at the end of
    the step that made it (the fine-step reference: its step is its resolution)."""
    state = plant.rest_state() if state is None else state
    rows, events, steps = [], [], round(seconds / step_s)
    for k in range(steps):
        t = k * step_s
        before = plant.modes(state)
        result = plant.advance(state, torques(t), step_s, locate_events)
        state = result.state
        if locate_events:
            events += [(t + e.at_s, e.contact, e.mode) for e in result.events]
        else:
            events += [(t + step_s, plant.contact_name(j), m)
                       for j, (old, m) in enumerate(zip(before, plant.modes(state))) if old != m]
        rows.append((t + step_s, state))
    return rows, events


def reversing_torque(t: float) -> list[float]:
    """One motor drives back and forth through the play (the conventional configuration), its
    torque held over each STEP_S as a drive holds its command, so a finer step sees the same input."""
    held = math.floor(t / STEP_S + 1e-9) * STEP_S
    return [4e-3 * math.sin(2 * math.pi * 5.0 * held)]


def test_inside_the_play_nothing_passes_to_the_output():
    plant = joint(motors=1, load=Load(inertia=2e-3, viscous=0.0))
    # A torque small and short enough to turn the motor within the play.
    rows, events = run(plant, lambda t: [1e-4 if t < 1e-3 else 0.0], 4e-3)
    for _, state in rows:
        d, _ = plant.deflection(state, 0)
        assert abs(d) < BACKLASH / 2
        assert state[2] == 0.0 and state[3] == 0.0  # the output never moved
    assert events == [] and rows[-1][1][0] > 0.0  # the motor did


def test_a_flank_never_pulls_and_the_play_passes_no_torque():
    plant = joint(motors=2)
    rng = random.Random(7)
    levels = [[rng.uniform(-5e-3, 5e-3), rng.uniform(-5e-3, 5e-3)] for _ in range(40)]
    rows, events = run(plant, lambda t: levels[min(int(t / 5e-3), 39)], 0.2)
    touched = {PUSHING: 0, PULLING: 0}
    for _, state in rows:
        for i in range(2):
            d, _ = plant.deflection(state, i)
            tau = plant.mesh_torque(state, i)
            if abs(d) <= BACKLASH / 2:
                assert tau == 0.0
            else:
                assert tau * d >= 0.0  # it pushes the way it is deflected, or not at all
            mode = plant.train_mode(state, i)
            if mode != FREE:
                touched[mode] += 1
    assert touched[PUSHING] > 100 and touched[PULLING] > 100 and len(events) > 10  # both flanks were used


def test_contact_events_match_a_fine_step_reference():
    """Every flank contact and separation of 0.2 s of reversals, at STEP_S with the events located,
    against a step 100 times finer without: the same events in the same order, each within a few
    reference steps (the reference dates an event at the end of its step), and the output angle
    within a micro-radian; the same coarse step without locating them is far off."""
    plant, seconds = joint(motors=1), 0.2
    coarse, coarse_events = run(plant, reversing_torque, seconds)
    fine, fine_events = run(plant, reversing_torque, seconds, step_s=STEP_S / 100, locate_events=False)
    unlocated, _ = run(plant, reversing_torque, seconds, locate_events=False)
    assert [(c, m) for _, c, m in coarse_events] == [(c, m) for _, c, m in fine_events]
    assert len(coarse_events) >= 8 and {m for _, _, m in coarse_events} == {PUSHING, FREE, PULLING}
    assert max(abs(t - t_ref) for (t, _, _), (t_ref, _, _) in zip(coarse_events, fine_events)) < 4 * STEP_S / 100
    reference = fine[99::100]  # the fine run at the coarse run's instants
    worst = max(abs(a[1][2] - b[1][2]) for a, b in zip(coarse, reference))
    worst_unlocated = max(abs(a[1][2] - b[1][2]) for a, b in zip(unlocated, reference))
    assert worst < 1e-6  # rad at the output
    assert worst_unlocated > 20 * worst  # locating the events is what makes the coarse step right


def test_energy_is_conserved_without_losses_through_impacts():
    lossless = joint(motors=2, mesh=Mesh(RATIO, BACKLASH, stiffness=300.0, damping=0.0), load=Load(2e-3, 0.0),
                     rotor=Rotor(inertia=ROTOR.inertia, viscous=0.0))
    state = lossless.rest_state()
    state[4], state[5] = 0.0, 0.5  # the output spins between the two trains' flanks
    e0 = lossless.energy(state)
    rows, events = run(lossless, lambda t: [0.0, 0.0], 0.5, state=state)
    assert len(events) >= 20  # many impacts, entering and leaving the play
    assert max(abs(lossless.energy(s) - e0) for _, s in rows) < 1e-6 * e0


def test_with_damping_and_friction_energy_only_drains():
    plant = joint(motors=2)
    state = plant.rest_state()
    state[5] = 0.5
    rows, _ = run(plant, lambda t: [0.0, 0.0], 0.5, state=state)
    energies = [plant.energy(state)] + [plant.energy(s) for _, s in rows]
    assert all(b <= a + 1e-15 for a, b in zip(energies, energies[1:]))
    assert energies[-1] < 0.5 * energies[0]


def test_a_locked_train_has_its_gear_ratio_against_a_wall_that_only_pushes():
    wall = Wall(angle=0.01, stiffness=2000.0, damping=2.0)
    plant = joint(motors=1, wall=wall)
    motor_torque = 5e-3
    rows, events = run(plant, lambda t: [motor_torque], 1.0)
    state = rows[-1][1]
    assert {(c, m) for _, c, m in events} >= {("train 1", PUSHING), ("wall", PUSHING)}
    # At rest against the wall: the wall holds N times the motor torque, the mesh passes it.
    assert plant.wall_torque(state) == pytest.approx(-RATIO * motor_torque, rel=1e-3)
    assert plant.mesh_torque(state, 0) == pytest.approx(RATIO * motor_torque, rel=1e-3)
    assert state[2] == pytest.approx(wall.angle + RATIO * motor_torque / wall.stiffness, rel=1e-3)
    # Driven away, the wall lets go rather than pull the output back.
    away, _ = run(plant, lambda t: [-motor_torque], 0.3, state=state)
    assert all(plant.wall_torque(s) <= 0.0 for _, s in away)
    assert away[-1][1][2] < wall.angle and plant.wall_torque(away[-1][1]) == 0.0


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError):
        GearedJoint([ROTOR, ROTOR], [MESH], LOAD)
    with pytest.raises(ValueError):
        GearedJoint([], [], LOAD)
